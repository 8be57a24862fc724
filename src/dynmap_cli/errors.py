"""The one error family of dynmap.

Library code raises these with whole sentences naming the file, topic or value;
the command line prints ``Error: <message>`` and exits with code 2.
"""

from __future__ import annotations


class DynmapError(Exception):
    """Base class of every error dynmap reports to a user."""


class BagError(DynmapError):
    """A log file cannot be opened or read."""


class UnsupportedFormatError(BagError):
    """A file is not in a format dynmap reads (or in a version it does not read)."""


class TopicError(DynmapError):
    """A topic is missing or ambiguous; the message lists the candidates."""


class ConfigError(DynmapError):
    """A parameter or configuration file is invalid."""


class MapFileError(DynmapError):
    """A map file (YAML, image, npz) is missing, damaged or inconsistent."""


def reason(err: BaseException) -> str:
    """A plain one-line reason for a message: an OSError's own text, without "[Errno N]" and the path."""
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    return " ".join(str(err).split())


class Terminated(BaseException):
    """SIGTERM arrived: unwind (removing temporary output) and exit with 143."""
