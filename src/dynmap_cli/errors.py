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


#: The signal that asked the run to stop ("SIGTERM" or "SIGINT"), set by the CLI's handlers.  The handler
#: also raises at once; the run checks this between records too, so that a raise lost in a finalizer or
#: a library's cleanup still stops it before anything is written.
PENDING_SIGNAL: list[str] = []


def check_signal() -> None:
    """Raise :class:`Terminated` or :class:`KeyboardInterrupt` if a stop signal arrived.

    Raises:
        Terminated: SIGTERM arrived.
        KeyboardInterrupt: SIGINT arrived.
    """
    if PENDING_SIGNAL:
        if PENDING_SIGNAL[0] == "SIGTERM":
            raise Terminated
        raise KeyboardInterrupt
