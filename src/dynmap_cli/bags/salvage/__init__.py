"""``--salvage``: reading damaged logs as far as they go, saying exactly what was lost.

- ROS 1 bags: the records are read one after the other from the start, without
  the index (which is written last, so it is missing when a recording was cut
  off, and may be damaged). Chunks are decompressed one at a time; a chunk that
  does not decompress is skipped and reported; after bytes that are not a
  record the reader looks for the next record and reports how much it skipped;
  an index record whose length field disagrees with its entry count is read by
  its count. Reading stops at the end of the file or where a record runs past
  it (a truncated file).
- MCAP: the records are streamed from the start (the summary at the end is not
  needed); reading stops at the first record that is cut off or damaged.
- ROS 2 sqlite3: the messages table is read in row order until sqlite reports
  damage.

One module per format (``ros1``, ``mcap``, ``sqlite``); every backend keeps a
:class:`SalvageReport` (messages recovered, bytes read, where and why reading
stopped, what was skipped) that goes into the report.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dynmap_cli.bags.salvage.mcap import McapSalvageBackend
from dynmap_cli.bags.salvage.report import SalvageReport
from dynmap_cli.bags.salvage.ros1 import Ros1SalvageBackend
from dynmap_cli.bags.salvage.sqlite import Sqlite3SalvageBackend
from dynmap_cli.errors import BagError


def salvage_backend(path: Path, fmt: str) -> Any:
    """The salvaging backend for one log of format ``fmt`` (as :func:`detect_format` names it).

    Raises:
        BagError: the format cannot be salvaged, or not even its start can be read.
    """
    if fmt == "ros1":
        return Ros1SalvageBackend([path])
    if fmt == "mcap" or (fmt == "ros2" and path.is_file() and path.suffix == ".mcap"):
        return McapSalvageBackend(path)
    if fmt == "ros2" and path.is_file():
        return Sqlite3SalvageBackend(path)
    if fmt == "ros2":
        files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
        if len(files) != 1:
            raise BagError(
                f"{path}: --salvage reads one storage file; this bag has {len(files)} "
                f"({', '.join(f.name for f in files) or 'none'}): give the file to salvage"
            )
        return McapSalvageBackend(files[0]) if files[0].suffix == ".mcap" else Sqlite3SalvageBackend(files[0])
    raise BagError(f"{path}: --salvage reads ROS 1 bags, MCAP files and ROS 2 bags, not {fmt} logs")


__all__ = ["McapSalvageBackend", "Ros1SalvageBackend", "SalvageReport", "Sqlite3SalvageBackend", "salvage_backend"]
