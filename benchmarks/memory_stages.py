"""Where the memory of ``dynmap process`` peaks: the peak RSS of each stage of one run.

    python -m benchmarks.memory_stages LOG [dynmap process options]

Runs ``dynmap process LOG -o TMP`` in this process with the stages of the run (the replay, the
final result, each writer of the output folder) wrapped: before a stage the kernel's peak
(VmHWM) is reset through ``/proc/self/clear_refs``, after it the peak is read. Prints one line
per stage: RSS on entry, the peak within the stage, RSS on exit (MB), and the observed share of
the grid with the share of 32 x 32 and 64 x 64 blocks that hold an observed cell (what a
block-sparse store would allocate). Linux only (``clear_refs`` and ``/proc/self/status``).
"""

from __future__ import annotations

import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

#: (object, attribute) of each stage measured, in the order they run
STAGES = (
    ("dynmap_cli.mapping.run:MappingRun", "replay"),
    ("dynmap_cli.core.mapper:Mapper", "result"),
    ("dynmap_cli.mapping.folder", "traffic_yaml"),
    ("dynmap_cli.mapping.folder", "shown_occupancy"),
    ("dynmap_cli.mapping.folder", "write_colour_map"),
    ("dynmap_cli.mapping.folder", "rate_layers"),
    ("dynmap_cli.mapping.folder", "traffic_layers"),
    ("dynmap_cli.mapping.folder", "save_state"),
    ("dynmap_cli.mapping.folder", "write_reports"),
)


def _status_mb(key: str) -> int:
    with Path("/proc/self/status").open(encoding="ascii") as f:
        for line in f:
            if line.startswith(key):
                return int(line.split()[1]) >> 10
    return 0


def _reset_peak() -> None:
    Path("/proc/self/clear_refs").write_text("5", encoding="ascii")


def _wrap(owner: Any, name: str, rows: list[tuple[str, int, int, int, float]]) -> None:
    fn: Callable[..., Any] = getattr(owner, name)

    def measured(*args: Any, **kwargs: Any) -> Any:
        before = _status_mb("VmRSS:")
        _reset_peak()
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            rows.append((name, before, _status_mb("VmHWM:"), _status_mb("VmRSS:"), time.perf_counter() - t0))
            _reset_peak()

    setattr(owner, name, measured)


def _target(spec: str) -> Any:
    module, _, attr = spec.partition(":")
    obj: Any = __import__(module, fromlist=["_"])
    return getattr(obj, attr) if attr else obj


def block_shares(stats: Path) -> tuple[int, int, float, dict[int, float]]:
    """Width, height, observed share of the cells and, per block side, the share of blocks with an observed cell."""
    with np.load(stats) as z:
        seen = (z["state_visits"] > 0) | (z["state_ray_visits"] > 0) | (z["state_ray_clear"] > 0) | (z["out_data"] >= 0)
    h, w = seen.shape
    shares = {}
    for b in (32, 64):
        padded = np.zeros((-(-h // b) * b, -(-w // b) * b), bool)
        padded[:h, :w] = seen
        shares[b] = float(padded.reshape(padded.shape[0] // b, b, padded.shape[1] // b, b).any(axis=(1, 3)).mean())
    return w, h, float(seen.mean()), shares


def main() -> None:
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    rows: list[tuple[str, int, int, int, float]] = []
    for spec, name in STAGES:
        _wrap(_target(spec), name, rows)
    from dynmap_cli.cli import main as cli

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        start = _status_mb("VmRSS:")
        cli(["-q", "process", sys.argv[1], "-o", str(out), *sys.argv[2:]], standalone_mode=False)
        w, h, seen, shares = block_shares(out / "map.stats.npz")
    print(f"{Path(sys.argv[1]).name}: {w} x {h} = {w * h:,} cells; {start} MB before the run")
    print("| stage | RSS on entry MB | peak MB | RSS on exit MB | s |")
    print("|---|---|---|---|---|")
    for name, before, peak, after, sec in rows:
        print(f"| {name} | {before} | {peak} | {after} | {sec:.1f} |")
    blocks = ", ".join(f"{b} x {b} blocks {share:.1%}" for b, share in shares.items())
    print(f"observed cells {seen:.1%} of the grid; blocks holding one: {blocks}")


if __name__ == "__main__":
    main()
