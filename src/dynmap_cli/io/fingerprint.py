"""What a run read: each input file's resolved path, size, mtime and a hash of its head and tail.

A batch resumes a log only when the report of its output names the same files
with the same fingerprints; a checkpoint resumes only the same files; ``merge``
recognises one session given twice by the hashes (docs/robustness.md).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from dynmap_cli.errors import DynmapError
from dynmap_cli.io.outdir import resolved

#: bytes hashed at each end of a file
CHUNK = 1 << 20


def file_fingerprint(path: Path) -> dict[str, Any]:
    """``path`` (resolved), ``size``, ``mtime_ns`` and ``sha256`` of the size, the first and the last MiB.

    Raises:
        DynmapError: the file cannot be read.
    """
    try:
        st = path.stat()
        h = hashlib.sha256(str(st.st_size).encode())
        with path.open("rb") as f:
            h.update(f.read(CHUNK))
            if st.st_size > CHUNK:
                f.seek(max(CHUNK, st.st_size - CHUNK))
                h.update(f.read(CHUNK))
    except OSError as err:
        raise DynmapError(f"{path}: cannot read the file ({err.strerror or err})") from err
    return {"path": str(resolved(path)), "size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": h.hexdigest()}


def _files(path: Path) -> Iterable[Path]:
    if not path.is_dir():
        yield path
        return
    for root, dirs, files in os.walk(path):
        dirs.sort()
        for name in sorted(files):
            yield Path(root) / name


def input_fingerprints(inputs: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The fingerprint of every file of ``inputs`` (a ROS 2 bag folder: each file in it), in order.

    Raises:
        DynmapError: a file cannot be read.
    """
    return [file_fingerprint(f) for p in inputs for f in _files(resolved(p))]


def input_paths(inputs: Sequence[str | Path]) -> list[str]:
    """The resolved paths :func:`input_fingerprints` would list, without reading the files."""
    return [str(resolved(f)) for p in inputs for f in _files(resolved(p))]


def content_key(prints: Sequence[dict[str, Any]]) -> str:
    """One hash of the sizes and contents (not the paths or times): equal for copies of the same log."""
    h = hashlib.sha256()
    for p in prints:
        h.update(f"{p.get('size')}:{p.get('sha256')};".encode())
    return h.hexdigest()


def changed(old: Sequence[dict[str, Any]] | None, new: Sequence[dict[str, Any]]) -> str | None:
    """What differs between two lists of fingerprints (None when nothing does)."""
    if not old:
        return "no fingerprint of the input was recorded"
    if [o.get("path") for o in old] != [n["path"] for n in new]:
        return "other files"
    for o, n in zip(old, new, strict=True):
        for key, what in (("size", "size"), ("mtime_ns", "modification time"), ("sha256", "content")):
            if o.get(key) != n[key]:
                return f"{n['path']} changed ({what})"
    return None
