"""Writers of ``dynmap plan``: ``plan.md``, ``plan.png`` and the path as ``nav_msgs/Path`` in MCAP.

They render the plan's result and compute nothing of the plan.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.font_manager import FontProperties
from numpy.typing import NDArray
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from dynmap_cli.core.estimator import DEFAULT_REMOVE_TIME_MS
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.io.images import encode_colour
from dynmap_cli.io.labels import Label, place_labels
from dynmap_cli.io.picture import pyplot

if TYPE_CHECKING:
    from dynmap_cli.core.plan import Plan
    from dynmap_cli.io.mapfile import LoadedMap

PATH_TOPIC = "/plan"
#: gates labelled in plan.png besides those on a route: the largest, with at least this many cells
MAX_LABELS = 8
MIN_LABEL_CELLS = 3
LABEL_FONT = 7
PATH_TYPE = "nav_msgs/msg/Path"


def _s(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def write_plan_md(path: Path, result: dict[str, Any]) -> None:
    """A short human-readable account of the plan (``result`` is the content of ``plan.json``)."""
    lines = [
        "# Plan",
        "",
        f"Map `{result['map']}`, from ({result['start'][0]:g}, {result['start'][1]:g}) to "
        f"({result['goal'][0]:g}, {result['goal'][1]:g}) in the `map` frame, {result['speed_m_s']:g} m/s, "
        f"criterion **{result['criterion']}**"
        + (f", departure {result['departure']}" if result["departure"] else "")
        + ".",
        "",
        f"Expected time **{_s(result['expected_time_s'])} s** (travel {_s(result['travel_time_s'])} s), "
        f"P(every gate open) **{result['p_all_open']:.3f}**, {result['length_m']:.2f} m.",
        "",
        "## Routes by criterion",
        "",
        "| criterion | expected time (s) | travel (s) | P(all open) | length (m) | gates |",
        "|---|---|---|---|---|---|",
    ]
    for crit, r in result["routes"].items():
        if r is None:
            lines.append(f"| {crit} | no path | - | - | - | - |")
            continue
        gates = ", ".join(str(g) for g in r["gates"]) or "none"
        lines.append(
            f"| {crit} | {_s(r['expected_time_s'])} | {_s(r['travel_time_s'])} | {r['p_all_open']:.3f} | "
            f"{r['length_m']:.2f} | {gates} |"
        )
    lines += ["", "## Gates crossed", ""]
    if result["crossings"]:
        lines += [
            "| gate | arrival (s) | P(blocked) | wait if blocked (s) | expected delay (s) | decision |",
            "|---|---|---|---|---|---|",
        ]
        for c in result["crossings"]:
            d = c["detour"]
            if d is None:
                decision = f"{c['decision']}: no other way"
            elif d["extra_s"] is not None and d["extra_s"] < 0:
                decision = (
                    f"{c['decision']}: the detour would take {_s(d['expected_time_s'])} s ({_s(-d['extra_s'])} s less) "
                    f"but is less sure (P(all open) {d['p_all_open']:.3f} against {result['p_all_open']:.3f})"
                )
            else:
                decision = f"{c['decision']}: the detour takes {_s(d['expected_time_s'])} s ({_s(d['extra_s'])} s more)"
            if c["wait_before_try_s"] > 0:
                decision += f"; wait {c['wait_before_try_s']:.1f} s before trying"
            lines.append(
                f"| {c['gate']} | {c['arrival_s']:.1f} | {c['p_blocked_at_arrival']:.3f} | "
                f"{_s(c['expected_wait_if_blocked_s'])} | {_s(c['expected_delay_s'])} | {decision} |"
            )
    else:
        lines.append("None: the path crosses no dynamic area.")
    lines += [
        "",
        "## Gates of the map",
        "",
        "| gate | class | cells | P(blocked) | λe (1/s) | λx (1/s) | E[1/λx] (s) | 1/E[λx] (s) | observation |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for g in result["gates"]:
        obs = "-" if g["observation"] is None else f"{g['observation']['state']} at {g['observation']['t_s']:g} s"
        le = "-" if g["lambda_e"] is None else f"{g['lambda_e']:.4f}"
        lx = "-" if g["lambda_x"] is None else f"{g['lambda_x']:.4f}"
        lines.append(
            f"| {g['id']} | {g['class']} | {g['cells']} | {g['p_blocked_long_run']:.3f} | {le} | {lx} | "
            f"{_s(g['expected_wait_s'])} | {_s(g['wait_1_over_mean_rate_s'])} | {obs} |"
        )
    for note in result.get("notes", []):
        lines += ["", f"Note: {note}."]
    lines += ["", "Times are seconds after departure. `docs/plan.md` explains the model.", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def write_plan_png(
    path: Path,
    m: LoadedMap,
    data: NDArray[np.int8],
    plans: dict[str, Plan],
    criterion: str,
    result: dict[str, Any],
) -> list[Label]:
    """The map (its colours) with the chosen path (blue), the other criterion's (dashed), and the gates.

    Returns the gate labels placed (boxes in metres that do not overlap; a label with no free
    place is left out, its gate stays in ``plan.md``).
    """
    geo = m.geometry
    remove = int(m.meta.get("dynamic_remove_time", DEFAULT_REMOVE_TIME_MS))
    rgb = encode_colour(data, m.dynamic if m.output is None else m.output["dynamic"], m.dynamic_time_max, remove)
    extent = (geo.x0, geo.x1, geo.y0, geo.y1)
    aspect = geo.height / max(geo.width, 1)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.0, max(3.0, min(12.0, 7.0 * aspect))), dpi=110)
    ax.imshow(rgb, origin="lower", extent=extent, interpolation="nearest")
    res = geo.resolution

    def xy(cells: list[tuple[int, int]]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        a = np.asarray(cells, dtype=np.float64)
        return geo.x0 + (a[:, 1] + 0.5) * res, geo.y0 + (a[:, 0] + 0.5) * res

    for crit, p in plans.items():
        if crit != criterion and p.cells != plans[criterion].cells:
            x, y = xy(p.cells)
            ax.plot(x, y, "--", color="orange", lw=1.5, label=f"{crit} criterion", zorder=4)
    x, y = xy(plans[criterion].cells)
    ax.plot(x, y, "-", color="tab:blue", lw=2.0, label=f"plan ({criterion})", zorder=5)
    ax.plot(*result["start"], "o", color="tab:green", ms=8, label="start", zorder=6)
    ax.plot(*result["goal"], "*", color="tab:green", ms=12, label="goal", zorder=6)
    crossed = {c["gate"]: c for c in result["crossings"]}
    on_routes = {gid for r in result["routes"].values() if r is not None for gid in r["gates"]}
    largest = {g["id"] for g in sorted(result["gates"], key=lambda g: -g["cells"])[:MAX_LABELS]}
    shown = [
        g for g in result["gates"] if g["id"] in on_routes or (g["id"] in largest and g["cells"] >= MIN_LABEL_CELLS)
    ]
    # crossed gates first, then those on the other route, then the largest: they get the best places
    shown.sort(key=lambda g: (g["id"] not in crossed, g["id"] not in on_routes, -g["cells"]))
    texts = {}
    for g in shown:
        text = f"{g['id']}: P {g['p_blocked_long_run']:.2f}"
        if g["expected_wait_s"] is not None:
            text += f", {g['expected_wait_s']:.0f} s"
        texts[g["id"]] = text
    title = f"expected {result['expected_time_s']:.1f} s, P(all open) {result['p_all_open']:.2f}"
    if result["expected_time_s"] is None or not math.isfinite(result["expected_time_s"]):
        title = f"P(all open) {result['p_all_open']:.2f}"
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.tight_layout()
    xl, yl = ax.get_xlim(), ax.get_ylim()
    placed = _place_gate_labels(fig, ax, geo, plans[criterion].cells, shown, texts)
    for lab in placed:
        cx, cy = (lab.box[0] + lab.box[2]) / 2, (lab.box[1] + lab.box[3]) / 2
        ax.annotate(
            texts[lab.id],
            lab.anchor,
            xytext=(cx, cy),
            textcoords="data",
            ha="center",
            va="center",
            fontsize=LABEL_FONT,
            color="black" if lab.id in crossed else "dimgray",
            bbox={"boxstyle": "round,pad=0.2", "fc": "white", "alpha": 0.8, "lw": 0},
            arrowprops={"arrowstyle": "-", "color": "dimgray", "lw": 0.6, "shrinkA": 0, "shrinkB": 1}
            if lab.leader
            else None,
            zorder=7,
        )
    ax.set_xlim(xl)
    ax.set_ylim(yl)
    ax.legend(fontsize=7, loc="best")
    fig.savefig(path)
    plt.close(fig)
    return placed


def _place_gate_labels(
    fig: Any,
    ax: Any,
    geo: GridGeometry,
    path_cells: list[tuple[int, int]],
    gates: list[dict[str, Any]],
    texts: dict[int, str],
) -> list[Label]:
    """Boxes for the gate labels that do not overlap one another and avoid the path (io/labels.py)."""
    fig.canvas.draw()
    to_px = ax.transData
    px_per_m = abs(to_px.transform((1.0, 0.0))[0] - to_px.transform((0.0, 0.0))[0])
    renderer = fig.canvas.get_renderer()
    font = FontProperties(size=LABEL_FONT)
    pad_px = 0.2 * LABEL_FONT * fig.dpi / 72.0
    sizes = {}
    for g in gates:
        w, h, _d = renderer.get_text_width_height_descent(texts[g["id"]], font, ismath=False)
        sizes[g["id"]] = ((w + 2 * pad_px + 2) / px_per_m, (h + 2 * pad_px + 2) / px_per_m)
    mask = np.zeros((geo.height, geo.width), bool)
    if path_cells:
        a = np.asarray(path_cells)
        mask[a[:, 0], a[:, 1]] = True
    points = {g["id"]: (float(g["centroid"][0]), float(g["centroid"][1])) for g in gates}
    xl, yl = ax.get_xlim(), ax.get_ylim()
    return place_labels(geo, mask, points, sizes, dict.fromkeys(points, 0.0), (xl[0], yl[0], xl[1], yl[1]))


def write_path_mcap(path: Path, poses: list[dict[str, float]], stamp_ns: int) -> None:
    """The path as one ``nav_msgs/msg/Path`` message on ``/plan`` (frame ``map``) in a ros2-profile MCAP."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    header = t["std_msgs/msg/Header"](stamp=stamp, frame_id="map")
    msgs = []
    for p in poses:
        yaw = p["yaw"]
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=p["x"], y=p["y"], z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        )
        msgs.append(t["geometry_msgs/msg/PoseStamped"](header=header, pose=pose))
    msg = t[PATH_TYPE](header=header, poses=msgs)
    folder = path.parent / (path.name + ".d")
    with Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(PATH_TOPIC, PATH_TYPE, typestore=store)
        writer.write(conn, stamp_ns, store.serialize_cdr(msg, PATH_TYPE))
    (folder / f"{folder.name}.mcap").rename(path)
    shutil.rmtree(folder)
