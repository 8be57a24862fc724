"""Outputs that are one file (``diff --image``, ``export --mcap``): never an input, never a file dynmap did not write.

The rules (docs/robustness.md, "Outputs, overwrites and batches"):

- the output may not be an input, nor a file of an input map: its YAML, its image and statistics, and
  every file the manifest of its folder lists;
- the output may not be a file listed in the manifest of the folder it lies in (it is part of an
  output folder, which is replaced as a whole or not at all);
- an existing file is replaced only with ``--overwrite`` and only when it carries dynmap's marker:
  a PNG whose ``tEXt`` chunk ``Software`` starts with ``dynmap`` (the text dynmap writes into its
  single-file PNGs), or an MCAP file holding the metadata record ``dynmap`` (which ``export --mcap``
  writes).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable
from pathlib import Path

from mcap.reader import make_reader

from dynmap_cli import __version__
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.outdir import MANIFEST, read_manifest, resolved

#: the ``Software`` text dynmap writes into a PNG it writes as a single file
SOFTWARE = f"dynmap {__version__}"

_PNG = b"\x89PNG\r\n\x1a\n"
_MCAP = b"\x89MCAP0\r\n"
_MAX_TEXT = 4096  # a tEXt chunk longer than this is not dynmap's
_MAX_CHUNKS = 64  # dynmap writes its Software chunk among the first few


def _map_names(yaml_path: Path) -> set[str]:
    """The image and statistics names a map YAML gives (read as plain lines; nothing is parsed further)."""
    names: set[str] = set()
    try:
        with yaml_path.open(encoding="utf-8", errors="replace") as f:
            lines = [f.readline(4096) for _ in range(64)]
    except OSError:
        return names
    for line in lines:
        key, sep, value = line.partition(":")
        if sep and key.strip() in ("image", "stats"):
            name = value.strip().strip("'\"")
            if name:
                names.add(name)
    return names


def input_files(inputs: Iterable[str | Path]) -> set[Path]:
    """Every resolved file that belongs to ``inputs``: each input, and for a map YAML its map's files."""
    protected: set[Path] = set()
    for inp in inputs:
        p = Path(inp)
        r = resolved(p)
        protected.add(r)
        if p.suffix.lower() in (".yaml", ".yml") and p.is_file():
            folder = r.parent
            protected |= {resolved(folder / n) for n in _map_names(p)}
            listed = read_manifest(folder)
            if listed is not None:
                protected.add(folder / MANIFEST)
                protected |= {resolved(folder / n) for n in listed}
    return protected


def png_is_dynmap(path: Path) -> bool:
    """True when ``path`` is a PNG whose ``Software`` text chunk names dynmap."""
    try:
        with path.open("rb") as f:
            if f.read(8) != _PNG:
                return False
            for _ in range(_MAX_CHUNKS):
                head = f.read(8)
                if len(head) < 8:
                    return False
                length, kind = struct.unpack(">I4s", head)
                if kind in (b"IDAT", b"IEND"):
                    return False
                if kind == b"tEXt" and length <= _MAX_TEXT:
                    key, _, value = f.read(length).partition(b"\x00")
                    if key == b"Software" and value.startswith(b"dynmap "):
                        return True
                    f.seek(4, 1)
                else:
                    f.seek(length + 4, 1)
    except OSError:
        return False
    return False


def mcap_is_dynmap(path: Path) -> bool:
    """True when ``path`` is an MCAP file with the metadata record ``dynmap`` (written by ``export --mcap``)."""
    try:
        with path.open("rb") as f:
            if f.read(8) != _MCAP:
                return False
            f.seek(0)
            return any(m.name == "dynmap" for m in make_reader(f).iter_metadata())
    except Exception:  # noqa: BLE001 (any file that cannot be read as such is not dynmap's)
        return False


def written_by_dynmap(path: Path) -> bool:
    """True when the file ``path`` carries one of dynmap's markers."""
    return png_is_dynmap(path) or mcap_is_dynmap(path)


def check_file_output(out: Path, *, overwrite: bool, inputs: Iterable[str | Path] = ()) -> None:
    """Refuse a single-file output over an input, a file of an output folder, or a file dynmap did not write.

    Raises:
        DynmapError: the output cannot be written there.
    """
    r = resolved(out)
    if r in input_files(inputs):
        raise DynmapError(f"{out}: is an input or a file of an input map; choose another output file")
    if out.is_dir():
        raise DynmapError(f"{out}: is a folder; this option writes one file")
    listed = read_manifest(r.parent)
    if r.name == MANIFEST or (listed is not None and r.name in listed):
        raise DynmapError(f"{out}: is a file of the dynmap output folder {r.parent}; choose another output file")
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise DynmapError(f"{out}: exists (use --overwrite to replace the file)")
        if out.is_symlink() or not out.is_file() or not written_by_dynmap(out):
            raise DynmapError(
                f"{out}: --overwrite replaces only a file dynmap wrote, and this one has no dynmap marker; "
                "move it away or choose another file"
            )


def _truth_names(truth: Path, name: str) -> bool:
    """True when ``truth`` is the ground truth dynmap's ``simulate`` wrote for the log ``name``."""
    try:
        if truth.is_symlink() or not truth.is_file() or truth.stat().st_size > 64 << 20:
            return False
        data = json.loads(truth.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("file") == name and "scenario" in data


def check_simulated_output(out: Path, *, overwrite: bool) -> None:
    """Refuse to replace a log (file or folder) or a truth file that ``simulate`` did not write.

    A simulated log is recognised by the ground truth dynmap writes beside it: ``<out>.truth.json``
    naming it (``"file"``) and its scenario.

    Raises:
        DynmapError: the output or its truth file exists and is not replaceable.
    """
    truth = out.parent / (out.name + ".truth.json")
    for path in (out, truth):
        if not (path.exists() or path.is_symlink()):
            continue
        if not overwrite:
            raise DynmapError(f"{path}: already exists (use --overwrite to replace it)")
        if not _truth_names(truth, out.name) or out.is_symlink():
            raise DynmapError(
                f"{path}: --overwrite replaces only a log dynmap simulated (with its {truth.name} naming it); "
                "move it away or choose another output"
            )
    if overwrite and out.is_dir() and not out.is_symlink():
        # a simulated ROS 2 bag folder holds metadata.yaml and its storage files, nothing else
        own = {"metadata.yaml", f"{out.name}.mcap", f"{out.name}.db3", f"{out.name}_0.mcap", f"{out.name}_0.db3"}
        foreign = sorted(p.name for p in out.iterdir() if p.name not in own)
        if foreign:
            raise DynmapError(
                f"{out}: {foreign[0]} is not one of the files dynmap simulated there; move it away first "
                "(--overwrite replaces only what simulate wrote)"
            )


__all__ = ["SOFTWARE", "check_file_output", "input_files", "mcap_is_dynmap", "png_is_dynmap", "written_by_dynmap"]
