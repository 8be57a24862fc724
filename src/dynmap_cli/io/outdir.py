"""Output folders that appear complete or not at all, never over an input or a file dynmap did not write.

The rules (docs/robustness.md, "Outputs, overwrites and batches"):

- an output may never be, contain, or lie inside an input (resolved paths, checked before any work);
- ``--overwrite`` replaces only a folder dynmap wrote: one whose :data:`MANIFEST` lists every file in it;
- one run at a time writes an output: a lock file ``.OUT.lock`` beside it (``fcntl.flock``);
- a run that stopped between the two renames of the output swap is finished or undone by the
  next run on that output, and a ``.OUT.partial-*`` folder left by a killed run is removed.
"""

from __future__ import annotations

import fcntl
import glob
import json
import logging
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from dynmap_cli.errors import DynmapError

#: the file in every output folder that lists the files dynmap wrote there
MANIFEST = "dynmap-manifest.json"

log = logging.getLogger("dynmap")

_HELD: dict[Path, int] = {}  # locks this process holds, so that nested blocks of one run share them
_SUFFIX = re.compile(r"[A-Za-z0-9_]+")  # what tempfile puts after the prefix


def resolved(path: str | Path) -> Path:
    """``path`` made absolute with every symbolic link and ``..`` resolved (it need not exist)."""
    return Path(os.path.abspath(path)).resolve()  # noqa: PTH100 (abspath keeps a missing path's '..' right)


def umask() -> int:
    """The process's file mode creation mask."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def apply_umask(path: Path, *, folder: bool) -> None:
    """Give ``path`` the mode a new file (or folder) of this user gets (tempfile's are 0600 / 0700)."""
    os.chmod(path, (0o777 if folder else 0o666) & ~umask())  # noqa: PTH101 (a plain chmod)


def check_output_name(out: Path) -> Path:
    """``out`` resolved; refuses ``.``, ``..``, the root and any folder holding the working folder.

    Raises:
        DynmapError: the output would be the current folder or one of its parents.
    """
    r = resolved(out)
    cwd = resolved(Path.cwd())
    if r == cwd or r in cwd.parents or r.parent == r:
        raise DynmapError(
            f"{out}: the output cannot be the current folder or one that holds it; name a new folder (-o maps/run1)"
        )
    return r


def check_not_input(out: Path, inputs: Iterable[str | Path]) -> None:
    """Refuse an output that is, holds, or lies inside one of ``inputs`` (resolved paths).

    Raises:
        DynmapError: naming the input.
    """
    r = resolved(out)
    for inp in inputs:
        ri = resolved(inp)
        if r == ri:
            raise DynmapError(f"{out}: the output is the input {inp}; choose another output folder")
        if ri in r.parents:
            raise DynmapError(f"{out}: the output lies inside the input {inp}; choose a folder outside it")
        if r in ri.parents:
            raise DynmapError(f"{out}: the output folder holds the input {inp}; choose another output folder")


def map_files(yaml_path: Path, meta: dict[str, Any]) -> list[Path]:
    """The files a map consists of: its YAML, its image and its statistics (those named and present)."""
    files = [yaml_path]
    for key in ("image", "stats"):
        if isinstance(meta.get(key), str):
            p = yaml_path.parent / str(meta[key])
            if p.exists():
                files.append(p)
    return files


def _files(folder: Path) -> list[str]:
    """Every file (and symbolic link) below ``folder``, as sorted relative POSIX paths."""
    found = []
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        links = [d for d in dirs if (here / d).is_symlink()]
        dirs[:] = sorted(d for d in dirs if d not in links)
        found += [(here / f).relative_to(folder).as_posix() for f in files + links]
    return sorted(found)


def read_manifest(folder: Path) -> set[str] | None:
    """The files the manifest of ``folder`` lists, or None when it has none (or an unreadable one)."""
    try:
        data = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or not isinstance(data.get("files"), list):
        return None
    return {str(f) for f in data["files"]}


def write_manifest(folder: Path, extra: Iterable[str] = ()) -> None:
    """List every file now in ``folder`` (and ``extra``) in its manifest."""
    names = sorted({f for f in _files(folder) if f != MANIFEST} | set(extra))
    text = json.dumps({"dynmap_manifest": 1, "files": names}, indent=1) + "\n"
    (folder / MANIFEST).write_text(text, encoding="utf-8")


def add_to_manifest(folder: Path, names: Iterable[str]) -> None:
    """Add ``names`` to the manifest of ``folder`` (created when it has none; other files stay unlisted)."""
    listed = read_manifest(folder) or set()
    text = json.dumps({"dynmap_manifest": 1, "files": sorted(listed | set(names))}, indent=1) + "\n"
    with atomic_file(folder / MANIFEST) as tmp:
        tmp.write_text(text, encoding="utf-8")


def foreign_file(folder: Path) -> str | None:
    """The first file in ``folder`` that its manifest does not list (``MANIFEST`` itself when it has none)."""
    listed = read_manifest(folder)
    files = _files(folder)
    if listed is None:
        return files[0] if files else None
    return next((f for f in files if f != MANIFEST and f not in listed), None)


def check_output(out: Path, *, overwrite: bool, inputs: Iterable[str | Path] = ()) -> None:
    """Refuse an output over an input, a file in its place, or a non-empty folder without ``overwrite``.

    With ``overwrite``, only a folder dynmap wrote (its manifest lists every file in it) is accepted.

    Raises:
        DynmapError: the output cannot be written there.
    """
    check_output_name(out)
    check_not_input(out, inputs)
    if out.exists() and not out.is_dir():
        raise DynmapError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        files = _files(out)
        held = _held(files)
        if read_manifest(out) is None:
            unreadable = (out / MANIFEST).exists()
            if not overwrite:  # --overwrite would not help: it replaces only a folder dynmap wrote
                why = f"its {MANIFEST} is unreadable; " if unreadable else ""
                raise DynmapError(
                    f"{out}: output folder is not empty and dynmap did not write it ({why}it holds {held}); "
                    "choose another folder"
                )
            what = f"its {MANIFEST} is unreadable" if unreadable else f"this one has no {MANIFEST}"
            raise DynmapError(
                f"{out}: --overwrite replaces only a folder dynmap wrote, and {what} (it holds {held}); "
                "move it away or choose another folder"
            )
        foreign = foreign_file(out)
        if foreign is not None:
            lead = "--overwrite replaces only what dynmap wrote" if overwrite else "output folder is not empty"
            raise DynmapError(f"{out}: {lead}, and {foreign} is not one of its files; move it away first")
        if not overwrite:
            raise DynmapError(f"{out}: output folder is not empty (use --overwrite to replace it)")


def _held(files: list[str]) -> str:
    """What a folder holds, for a message: its first file and how many more, or that it holds only folders."""
    if not files:
        return "folders only"
    return files[0] if len(files) == 1 else f"{files[0]} and {len(files) - 1} more"


def _leftovers(parent: Path, name: str, kind: str) -> list[Path]:
    prefix = f".{name}.{kind}-"
    found = []
    for p in glob.glob(glob.escape(str(parent / prefix)) + "*"):  # noqa: PTH207 (an escaped literal prefix)
        path = Path(p)
        if _SUFFIX.fullmatch(path.name[len(prefix) :]) and path.is_dir() and not path.is_symlink():
            found.append(path)
    return sorted(found)


def recover(out: Path) -> list[str]:
    """Finish or undo a swap of ``out`` that a stopped run left half done; remove stale temporary folders.

    Call it only while holding the output's lock. Returns what was done (also logged as warnings).
    """
    r = resolved(out)
    parent, name = r.parent, r.name
    done: list[str] = []
    for old in _leftovers(parent, name, "old"):
        partial = parent / f".{name}.partial-{old.name.rsplit('-', 1)[-1]}"
        if r.exists():
            shutil.rmtree(old, ignore_errors=True)
            done.append(f"{out}: removed {old.name}, left by a run that stopped after replacing the output")
        elif partial.is_dir() and read_manifest(partial) is not None:
            partial.rename(r)
            shutil.rmtree(old, ignore_errors=True)
            done.append(f"{out}: finished the replacement a stopped run had begun (its new output is now in place)")
        else:
            old.rename(r)
            done.append(f"{out}: restored the earlier output from {old.name}, which a stopped run had moved away")
    for partial in _leftovers(parent, name, "partial"):
        shutil.rmtree(partial, ignore_errors=True)
        done.append(f"{out}: removed {partial.name}, left by a run that was killed")
    for line in done:
        log.warning(line)
    return done


def _lock_path(r: Path) -> Path:
    return r.parent / f".{r.name}.lock"


@contextmanager
def output_lock(out: Path, *, inside: bool = False) -> Iterator[None]:
    """Hold the lock of ``out`` for the block (nested blocks of one process share it); recovers ``out`` first.

    ``inside``: the lock file is ``out/.dynmap.lock`` and nothing is recovered (for files written
    into an existing folder, like ``dynmap report`` does, where ``out`` may be the working folder).

    Raises:
        DynmapError: another run holds the lock, or its folder cannot be created.
    """
    r = resolved(out) if inside else check_output_name(out)
    if r in _HELD:
        _HELD[r] += 1
        try:
            yield
        finally:
            _HELD[r] -= 1
        return
    lock = r / ".dynmap.lock" if inside else _lock_path(r)
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DynmapError(f"{out}: cannot create the output folder ({err.strerror})") from err
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as err:
            raise DynmapError(f"{out}: cannot create the lock file {lock.name} ({err.strerror})") from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise DynmapError(
                f"{out}: another dynmap run is writing this output (it holds {lock}); wait for it to end"
            ) from None
        try:
            same = lock.stat().st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed the file between our open and lock: take the new one
    _HELD[r] = 1
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        if not inside:
            recover(r)
        yield
    finally:
        del _HELD[r]
        lock.unlink(missing_ok=True)
        os.close(fd)


@contextmanager
def atomic_folder(out: Path, *, overwrite: bool, inputs: Iterable[str | Path] = ()) -> Iterator[Path]:
    """A temporary folder beside ``out``, renamed to ``out`` when the block succeeds.

    On an error (or an interrupt) the temporary folder is removed and an earlier
    ``out`` is left untouched. The folder gets a manifest of its files and the
    permissions of the user's umask.

    Raises:
        DynmapError: the output cannot be created (no permission, no space...), or must not be (see
            :func:`check_output`), or another run holds it.
    """
    with output_lock(out):
        check_output(out, overwrite=overwrite, inputs=inputs)
        r = resolved(out)
        parent = r.parent
        try:
            tmp = Path(tempfile.mkdtemp(prefix=f".{r.name}.partial-", dir=parent))
        except OSError as err:
            raise DynmapError(f"{out}: cannot create the output folder ({err.strerror})") from err
        try:
            yield tmp
            apply_umask(tmp, folder=True)
            write_manifest(tmp)
            old = None
            if r.exists():
                old = parent / f".{r.name}.old-{tmp.name.rsplit('-', 1)[-1]}"
                r.rename(old)
            tmp.rename(r)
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

    The file gets the permissions of the user's umask.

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
        apply_umask(tmp, folder=False)
        tmp.replace(path)
    except OSError as err:
        raise DynmapError(f"{path}: cannot write ({err.strerror or err})") from err
    finally:
        tmp.unlink(missing_ok=True)
