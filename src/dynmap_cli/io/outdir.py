"""Output folders that appear complete or not at all."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from dynmap_cli.errors import DynmapError


def check_output(out: Path, *, overwrite: bool) -> None:
    """Refuse a non-empty output folder (or a file in its place) without ``overwrite``.

    Raises:
        DynmapError: the folder is not empty, or the path is a file.
    """
    if out.exists() and not out.is_dir():
        raise DynmapError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise DynmapError(f"{out}: output folder is not empty (use --overwrite to replace it)")


@contextmanager
def atomic_folder(out: Path, *, overwrite: bool) -> Iterator[Path]:
    """A temporary folder beside ``out``, renamed to ``out`` when the block succeeds.

    On an error (or an interrupt) the temporary folder is removed and an earlier
    ``out`` is left untouched.

    Raises:
        DynmapError: the output cannot be created (no permission, no space...).
    """
    check_output(out, overwrite=overwrite)
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=parent))
    except OSError as err:
        raise DynmapError(f"{out}: cannot create the output folder ({err.strerror})") from err
    try:
        yield tmp
        old = None
        if out.exists():
            old = parent / f".{out.name}.old-{tmp.name.rsplit('-', 1)[-1]}"
            out.rename(old)
        tmp.rename(out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        raise DynmapError(f"{out}: cannot write the results ({err.strerror or err})") from err
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextmanager
def atomic_file(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path``, renamed to ``path`` when the block succeeds, removed otherwise.

    Raises:
        DynmapError: the file cannot be written.
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    except OSError as err:
        raise DynmapError(f"{path}: cannot write ({err.strerror or err})") from err
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        tmp.replace(path)
    except OSError as err:
        raise DynmapError(f"{path}: cannot write ({err.strerror or err})") from err
    finally:
        tmp.unlink(missing_ok=True)
