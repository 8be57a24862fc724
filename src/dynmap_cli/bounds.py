"""Limits that keep the cost of reading an input bounded before it is paid.

Every reader of untrusted input goes through these helpers: a YAML loader that
refuses aliases and duplicate keys, a capped ``repr`` for messages, the size of
an npz member from its ``.npy`` header (before anything is decompressed), the
pixel count of an image from its header, a line reader with a length cap, a
decompressor with an output limit, and the memory a grid costs at peak.
"""

from __future__ import annotations

import ctypes
import io
import re
import resource
import stat
import zipfile
from collections.abc import Callable, Hashable
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml
from numpy.typing import NDArray

from dynmap_cli.errors import DynmapError

#: Default of ``--max-cells`` (cells of one grid).
DEFAULT_MAX_CELLS = 50_000_000
#: Default of ``--max-memory`` (MB, 2**20 bytes): what the grid of one run may cost at peak.
DEFAULT_MAX_MEMORY_MB = 8192
#: Largest ``--max-cells`` and ``--max-memory`` (MB) accepted.
MAX_CELLS_LIMIT = 10**12
MAX_MEMORY_LIMIT = 1 << 30
#: Peak bytes per grid cell of ``dynmap process`` (``python -m benchmarks.cellcost``: the peak RSS of 4 M and
#: 16 M cell runs, the difference over 12 M cells, measured 306 and 311, with a margin of 3 %; measured 277 and
#: 298 since the output stage works in row blocks), plus the 16 bytes of the two int64 layers of the
#: moved-object change times (``m_moved_from_ns``, ``m_moved_to_ns``) added since, and the 8 of the two uint32
#: pass counts of the ray trace (``ray_passes``, ``ray_near_passes``): kept at the larger figure.
BYTES_PER_CELL = {"markov": 340, "thesis": 345}
#: A text log line longer than this is refused (a CARMEN line of 1081 beams is about 10 KB).
MAX_LINE_CHARS = 1 << 20
#: A ROS 1 chunk that decompresses to more than this is skipped (rosbag writes 768 KiB chunks).
MAX_CHUNK_BYTES = 256 << 20
#: Characters of an untrusted value shown in a message.
REPR_CHARS = 60


def short(value: Any, limit: int = REPR_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters (with ``...``), safe for a one-line message.

    Containers are not expanded past the limit: their repr is built from a cut copy.
    """
    if isinstance(value, (list, tuple, dict, set)) and len(value) > 8:
        text = f"<{type(value).__name__} of {len(value)} items>"
    elif isinstance(value, str) and len(value) > limit:
        text = repr(value[:limit])
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def cut(text: str, limit: int = 200) -> str:
    """``text`` on one line, cut to ``limit`` characters (with ``...``)."""
    line = " ".join(text.split()) if len(text) < 100 * limit else " ".join(text[: 2 * limit].split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def memory_cells(estimator: str, max_memory_mb: int) -> int:
    """Cells a grid of ``estimator`` may have within ``max_memory_mb`` at peak."""
    return max(1, (max_memory_mb << 20) // BYTES_PER_CELL.get(estimator, max(BYTES_PER_CELL.values())))


def memory_budget_mb(max_memory_mb: int) -> int:
    """``max_memory_mb``, or less when the process may not have that much address space (``ulimit -v``)."""
    try:
        soft, _hard = resource.getrlimit(resource.RLIMIT_AS)
    except (OSError, ValueError):  # pragma: no cover - every POSIX system has it
        return max_memory_mb
    if soft == resource.RLIM_INFINITY or soft <= 0:
        return max_memory_mb
    return max(1, min(max_memory_mb, (soft >> 20) - _address_space_mb() - AS_RESERVE_MB))


#: address space (MB) kept free under ``ulimit -v`` for what is mapped after the grid is sized
#: (the libraries of the outputs, thread stacks, compiled kernels)
AS_RESERVE_MB = 512


def _address_space_mb() -> int:
    """The address space this process already maps (VmSize, MB); 0 where /proc is not there."""
    try:
        with Path("/proc/self/status").open(encoding="ascii") as f:
            for line in f:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) >> 10
    except (OSError, ValueError):  # pragma: no cover - not Linux
        return 0
    return 0  # pragma: no cover - every Linux status file has VmSize


#: with glibc, allocations of at least this many bytes get pages of their own (``M_MMAP_THRESHOLD``)
MMAP_THRESHOLD = 1 << 20
_M_MMAP_THRESHOLD = -3


def return_freed_arrays() -> bool:
    """Have the C allocator return the memory of every freed array of ``MMAP_THRESHOLD`` bytes or more.

    glibc raises its mmap threshold to the size of each large block freed (up to 32 MB), so the
    layers of a grid below 32 MB would be reallocated from the heap and their old copies, freed at
    each growth of the grid, stay resident (some 40 bytes a cell on a 5 M cell grid). A fixed
    threshold keeps every array of 1 MB or more on pages of its own, unmapped when freed.
    Returns False where the C library has no ``mallopt`` (not glibc) or refused it.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # pragma: no cover - not a glibc system
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD))


def require_regular_file(path: Path, what: str, error: type[DynmapError]) -> None:
    """Refuse a path that is not a regular file (a FIFO, a device such as /dev/zero, a socket).

    Raises:
        DynmapError (``error``): missing or not a regular file.
    """
    try:
        mode = path.stat().st_mode
    except OSError as err:
        raise error(f"{path}: cannot read the {what} ({err.strerror})") from err
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a folder" if stat.S_ISDIR(mode) else "not a regular file"
        raise error(f"{path}: the {what} is {kind}; dynmap reads regular files only")


class _NoDuplicateKeys(yaml.constructor.SafeConstructor):
    """Refuses a key given twice in one mapping (PyYAML keeps the last)."""

    def construct_mapping(self, node: Any, deep: bool = False) -> dict[Hashable, Any]:
        seen: set[Any] = set()
        for key_node, _value in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:
                continue  # an unhashable key: the base class reports it
            if duplicate:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {short(key)}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


class _StrictLoader(_NoDuplicateKeys, yaml.SafeLoader):
    """The safe loader without aliases (no billion laughs) and without duplicate keys."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()  # type: ignore[no-untyped-call]
            raise yaml.constructor.ConstructorError(
                None, None, "YAML aliases (*name) are not accepted here", event.start_mark
            )
        return super().compose_node(parent, index)


#: libyaml's parser when PyYAML has it (several times faster: a map's YAML, a session's info)
_CSafeLoader: Any = getattr(yaml, "CSafeLoader", None)
#: flow collections ([ or {) up to which a text goes to libyaml: its composer recurses in C, without
#: Python's recursion limit, so deeply nested text takes the pure-Python loader and its limit
C_LOADER_MAX_FLOWS = 10_000

if _CSafeLoader is not None:

    class _StrictCLoader(_NoDuplicateKeys, _CSafeLoader):  # type: ignore[misc]
        """libyaml's safe loader without duplicate keys; for texts without anchors or aliases only."""


def _loader_for(text: str) -> Any:
    """``_StrictCLoader`` for a text without anchors (&), aliases (*) and deep flow nesting, else ``_StrictLoader``.

    Without an anchor there is nothing an alias could repeat; a text with either character (also in a
    string or a comment) takes the pure-Python loader, which names an alias as refused.
    """
    if _CSafeLoader is None or "&" in text or "*" in text or text.count("[") + text.count("{") > C_LOADER_MAX_FLOWS:
        return _StrictLoader
    return _StrictCLoader


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` that refuses aliases and duplicate keys.

    Raises:
        yaml.YAMLError: not valid YAML, an alias, or a key given twice (the message is short).
    """
    try:
        return yaml.load(text, Loader=_loader_for(text))  # noqa: S506 - SafeLoader subclasses
    except RecursionError:
        raise yaml.YAMLError("nested too deeply") from None
    except ValueError as err:  # an integer of more digits than Python converts (sys.get_int_max_str_digits)
        digits = re.search(r"has (\d+) digits", str(err))
        if digits:
            raise yaml.YAMLError(f"a number of {digits.group(1)} digits is too long") from None
        raise yaml.YAMLError(f"a value cannot be read ({cut(str(err), 120)})") from None


def yaml_problem(err: yaml.YAMLError) -> str:
    """A one-line, capped description of a YAML error."""
    return cut(str(err), 300)


#: a ``.npy`` header as numpy writes it (``numpy.lib.format``); any other form is read by numpy's own parser
_NPY_HEADER = re.compile(
    r"\{'descr': '(?P<descr>[<>|=]?[a-zA-Z]\d*)', 'fortran_order': (?P<fortran>True|False), "
    r"'shape': \((?P<shape>(?:\d+, ?)*\d*)\), \}\s*"
)
#: bytes read at a time into an array (numpy reads zip members 256 KiB at a time)
NPY_CHUNK = 1 << 22


def _npy_header(f: IO[bytes], name: str) -> tuple[tuple[int, ...], bool, np.dtype[Any]]:
    """Shape, Fortran order and dtype from the ``.npy`` header at the start of ``f`` (left just past it).

    Raises:
        ValueError: not an ``.npy`` header, another version, or a dtype holding Python objects.
    """
    magic = f.read(8)
    if len(magic) < 8 or magic[:6] != b"\x93NUMPY":
        raise ValueError(f"member {short(name)} is not an .npy array")
    version = (magic[6], magic[7])
    if version == (1, 0):
        size = int.from_bytes(f.read(2), "little")
    elif version in ((2, 0), (3, 0)):
        size = int.from_bytes(f.read(4), "little")
    else:
        raise ValueError(f"member {short(name)} has npy version {version}")
    raw = f.read(size)
    if len(raw) < size:
        raise ValueError(f"member {short(name)} is cut off in its header")
    header = raw.decode("utf8" if version == (3, 0) else "latin1")
    found = _NPY_HEADER.fullmatch(header)
    if found is not None:
        shape = tuple(int(n) for n in found["shape"].replace(" ", "").split(",") if n)
        fortran = found["fortran"] == "True"
        dtype = np.dtype(found["descr"])
    else:  # numpy's own (safe) parser for any other spelling
        head_size = len(raw).to_bytes(2 if version == (1, 0) else 4, "little")
        head = io.BytesIO(magic + head_size + raw)
        np.lib.format.read_magic(head)
        reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        try:
            got_shape, fortran, dtype = reader(head)
        except (ValueError, SyntaxError, TypeError) as err:
            raise ValueError(f"member {short(name)} has an unreadable .npy header") from err
        shape = tuple(int(n) for n in got_shape)
    if dtype.hasobject:
        raise ValueError(f"member {short(name)} holds Python objects; refused")
    return shape, fortran, dtype


def npz_members(path: Path) -> dict[str, tuple[tuple[int, ...], np.dtype[Any]]]:
    """Shape and dtype of each array of an npz, read from the ``.npy`` headers (nothing is decompressed past them).

    Raises:
        OSError, ValueError, zipfile.BadZipFile: not a readable npz.
    """
    out: dict[str, tuple[tuple[int, ...], np.dtype[Any]]] = {}
    with zipfile.ZipFile(path) as z:
        for info in z.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            with z.open(info) as f:
                shape, _fortran, dtype = _npy_header(f, info.filename)
            out[name] = (shape, dtype)
    return out


class NpzArrays:
    """The arrays of an npz, each read when asked for; ``np.load(path, allow_pickle=False)`` for dynmap's files.

    ``name in z``, ``z[name]`` and ``z.files`` as on numpy's ``NpzFile``. Each member is
    read straight into its array (no copy of the whole member in memory), its header
    parsed without ``ast``: reading a small map's 90 members took half the time of
    numpy's reader. The zip's CRC of each member is checked as it is read.
    """

    def __init__(self, path: Path) -> None:
        self._zip = zipfile.ZipFile(path)
        self._infos = {
            (i.filename[:-4] if i.filename.endswith(".npy") else i.filename): i for i in self._zip.infolist()
        }
        self.files = list(self._infos)

    def __enter__(self) -> NpzArrays:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the zip file."""
        self._zip.close()

    def __contains__(self, name: object) -> bool:
        return name in self._infos

    def __getitem__(self, name: str) -> NDArray[Any]:
        info = self._infos.get(name)
        if info is None:
            raise KeyError(f"{name} is not a file in the archive")
        with self._zip.open(info) as f:
            shape, fortran, dtype = _npy_header(f, info.filename)
            count = int(np.prod(shape, dtype=np.int64)) if shape else 1
            out = np.empty(count, dtype=dtype)
            view = memoryview(out.view(np.uint8))  # type: ignore[arg-type]
            done = 0
            while done < view.nbytes:
                n = f.readinto(view[done : done + NPY_CHUNK])  # type: ignore[attr-defined]
                if not n:
                    raise ValueError(f"member {short(info.filename)} is cut off")
                done += n
            f.read(1)  # to its end: zipfile checks the CRC there
        if fortran:
            return out.reshape(shape[::-1]).transpose()
        return out.reshape(shape)


def npz_bytes(members: dict[str, tuple[tuple[int, ...], np.dtype[Any]]]) -> int:
    """Bytes the arrays take once loaded."""
    return sum(int(np.prod(shape, dtype=object)) * dtype.itemsize for shape, dtype in members.values())


def read_line(f: IO[str], path: Path, lineno: int, error: type[DynmapError]) -> str:
    """One line of a text log, at most :data:`MAX_LINE_CHARS` long.

    Raises:
        DynmapError (``error``): a longer line (the file is not a text log, or is damaged).
    """
    line = f.readline(MAX_LINE_CHARS + 1)
    if len(line) > MAX_LINE_CHARS:
        raise error(f"{path}: line {lineno} is longer than {MAX_LINE_CHARS:,} characters; not a text log")
    return line


def decompress_bounded(factory: Callable[[], Any], data: bytes, limit: int) -> tuple[bytes | None, bool]:
    """``data`` decompressed as a stream of one or more concatenated streams, never past ``limit`` bytes.

    ``factory`` makes a ``bz2.BZ2Decompressor`` or ``lz4.frame.LZ4FrameDecompressor``
    (both take ``max_length`` and keep what they did not return yet); memory
    stays within ``limit`` plus one block, whatever the ratio of the data.

    Returns:
        (the output, or None when it would exceed ``limit``; whether the last stream ended).
    """
    out = bytearray()
    dec = factory()
    pending = data
    while True:
        chunk = dec.decompress(pending, max_length=min(limit + 1 - len(out), 1 << 24))
        pending = b""
        out += chunk
        if len(out) > limit:
            return None, False
        if dec.eof:
            rest = bytes(dec.unused_data or b"")
            if not rest:
                return bytes(out), True
            dec, pending = factory(), rest
        elif dec.needs_input:
            return bytes(out), False
