"""dynmap: dynamic probabilistic maps from recorded robot logs."""

__version__ = "0.1.0"
