"""Peak memory per grid cell of ``dynmap process``, for each estimator: the number behind ``--max-memory``.

Runs ``sample_bags/box_removed.bag`` with a fixed ``--extent`` of two sizes (4 M and 16 M cells at
0.05 m), each as its own process, reads the child's peak RSS (VmHWM), and prints the difference over
the difference in cells. ``BYTES_PER_CELL`` in ``src/dynmap_cli/bounds.py`` must be at least this.

    python -m benchmarks.cellcost
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from benchmarks.hostile import SAMPLES, run_limited

EXTENTS = {4_000_000: "-50,-50,50,50", 16_000_000: "-100,-100,100,100"}


def measure(estimator: str) -> dict[int, int]:
    """Peak RSS (bytes) of one run per extent."""
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for cells, extent in EXTENTS.items():
            code, _o, err, peak = run_limited(
                "-q",
                "process",
                SAMPLES / "box_removed.bag",
                "-o",
                Path(tmp) / f"o{cells}",
                "--estimator",
                estimator,
                f"--extent={extent}",
                limit=-1,
            )
            if code != 0:
                raise SystemExit(f"{estimator} {extent}: {err.strip()}")
            out[cells] = peak
    return out


def main() -> None:
    """Print the table of docs/robustness.md ("--max-memory: the grid's cost at peak")."""
    (small, large) = EXTENTS
    print("| estimator | 4 M cells | 16 M cells | bytes per cell |")
    print("|---|---|---|---|")
    for estimator in ("markov", "thesis"):
        peak = measure(estimator)
        per_cell = (peak[large] - peak[small]) / (large - small)
        print(
            f"| {estimator} | {peak[small] >> 10:,} KB | {peak[large] >> 10:,} KB | {per_cell:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
