"""Render frames of a ``timeline.mcap`` with matplotlib (the picture in docs/formats.md).

``python -m benchmarks.timeline_frame`` processes ``sample_bags/doors.mcap`` with
``--timeline 10s`` into ``benchmarks/.cache`` and draws two consecutive frames read
back from the file: occupancy in grey, cells with a time until change in red
(their mean time until change as the shade), the dynamic areas' outlines of the
last frame, and the scan poses up to the frame's time.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import matplotlib as mpl

mpl.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from mcap.reader import make_reader

from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.io.mcap_out import typestore

ROOT = Path(__file__).resolve().parents[1]
CACHE = Path(__file__).resolve().parent / ".cache"
NS = 1_000_000_000


def read_timeline(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message of a timeline file by topic: (log time ns, decoded message)."""
    ts = typestore()
    out: dict[str, list[tuple[int, Any]]] = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f, validate_crcs=True).iter_messages(log_time_order=True):
            assert schema is not None
            out.setdefault(channel.topic, []).append((message.log_time, ts.deserialize_cdr(message.data, schema.name)))
    return out


def grid_layers(msg: Any) -> dict[str, np.ndarray[Any, Any]]:
    """The float32 fields of a ``foxglove_msgs/msg/Grid``, each (rows, columns), row 0 = lowest y."""
    cols = msg.column_count
    rows = msg.data.size // msg.row_stride
    cells = msg.data.view("<f4").reshape(rows, cols, msg.cell_stride // 4)
    return {f.name: cells[:, :, f.offset // 4] for f in msg.fields}


def changed_pair(grids: list[tuple[int, Any]], first: int) -> int:
    """The first frame from ``first`` on whose occupancy differs from the next frame's (else ``first``)."""
    for k in range(first, len(grids) - 2):
        a, b = grid_layers(grids[k][1])["occupancy"], grid_layers(grids[k + 1][1])["occupancy"]
        if a.shape == b.shape and not np.array_equal(a, b, equal_nan=True):
            return k
    return first


def render(timeline: Path, out_png: Path, first: int) -> None:
    """Draw two consecutive frames of ``timeline`` that differ, from frame ``first`` on, into ``out_png``."""
    msgs = read_timeline(timeline)
    grids = msgs["/dynmap/grid"]
    poses = msgs["/dynmap/pose"]
    areas = msgs["/dynmap/areas"][-1][1]
    start = poses[0][0]
    frame = changed_pair(grids, first)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4), constrained_layout=True)
    for ax, (stamp, msg) in zip(axes, grids[frame : frame + 2], strict=True):
        lay = grid_layers(msg)
        res = msg.cell_size.x
        x0, y0 = msg.pose.position.x, msg.pose.position.y
        rows, cols = lay["occupancy"].shape
        extent = (x0, x0 + cols * res, y0, y0 + rows * res)
        occ = lay["occupancy"]
        grey = np.where(np.isnan(occ), 0.75, 1.0 - occ)
        ax.imshow(grey, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        mean = lay["mean_time_until_change"]
        shade = np.where(np.isfinite(mean), np.clip(mean / 30.0, 0.0, 1.0), np.nan)
        ax.imshow(
            np.ma.masked_invalid(shade),
            origin="lower",
            extent=extent,
            cmap="Reds_r",
            vmin=0,
            vmax=1.3,
            alpha=0.8,
            interpolation="nearest",
        )
        for e in areas.entities:
            line = e.lines[0]
            px = np.array([p.x for p in line.points]) + line.pose.position.x
            py = np.array([p.y for p in line.points]) + line.pose.position.y
            for k in range(0, px.size, 2):
                ax.plot(px[k : k + 2], py[k : k + 2], color="tab:blue", lw=0.8)
            t = e.texts[0]
            ax.text(t.pose.position.x, t.pose.position.y, t.text.split(",")[0], color="tab:blue", fontsize=7)
        trail = np.array([(p.pose.position.x, p.pose.position.y) for t, p in poses if t <= stamp])
        if trail.size:
            ax.plot(trail[:, 0], trail[:, 1], color="tab:green", lw=1.0)
            ax.plot(trail[-1, 0], trail[-1, 1], "o", color="tab:green", ms=4)
        ax.set_title(f"/dynmap/grid at {(stamp - start) / NS:.1f} s of bag time", fontsize=9)
        known = np.argwhere(np.isfinite(occ))
        (r0, c0), (r1, c1) = known.min(axis=0), known.max(axis=0)
        ax.set_xlim(x0 + (c0 - 5) * res, x0 + (c1 + 6) * res)
        ax.set_ylim(y0 + (r0 - 5) * res, y0 + (r1 + 6) * res)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.suptitle(
        "timeline.mcap of sample_bags/doors.mcap: occupancy (grey), mean time until change (red, darker = more often), "
        "areas (blue), scan poses (green)",
        fontsize=8,
    )
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def main() -> None:
    """Process the doors sample with a timeline and render two of its frames."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--output", type=Path, default=ROOT / "docs" / "images" / "timeline_frame.png")
    parser.add_argument("--frame", type=int, default=5)
    args = parser.parse_args()
    out = CACHE / "timeline-doors"
    process([ROOT / "sample_bags" / "doors.mcap"], out, build_config(), overwrite=True, timeline=10.0)
    render(out / "timeline.mcap", args.output, args.frame)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
