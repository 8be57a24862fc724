"""``python -m benchmarks.realmaps --perturb``: refinement on real logs whose poses were made worse.

The corrected poses of each CARMEN log are perturbed with the simulator's
localisation-noise model (``dynmap_cli.sim.localisation``, ``amcl``: about 3 cm
and 0.5 degrees, new errors 4 times a second, now and then a jump) and written
as a TUM trajectory; ``dynmap process LOG --poses PERTURBED.tum`` runs without
and with ``--refine-poses``, each is exported (``--grey``) and compared, as in
``make realmaps``, with the reference grid built from the unperturbed poses.
A third run refines the unperturbed poses: how far the matcher's consensus lies
from the poses the reference is built on, which no refinement of perturbed poses
can be expected to beat on these figures. Writes its own section of
``docs/realmaps.md`` between the markers below.
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

from benchmarks.realmaps import (
    common,
    compare,
    posed_stamped_scans,
    reference,
    run_child,
    trinary_of_export,
)
from benchmarks.reference_grid import RESOLUTION
from benchmarks.sections import splice_marked
from dynmap_cli.poses import write_tum
from dynmap_cli.replay import compose
from dynmap_cli.sim.localisation import MODELS, NoisyLocaliser

BEGIN = "<!-- perturbed: written by python -m benchmarks.realmaps --perturb -->"
END = "<!-- /perturbed -->"
TARGETS = {"wall_recall": 0.95, "leaks": 0.01}
#: the logs of the perturbed test (small ones: the test runs two mappings each)
LOGS = ("intel-corrected", "aces-corrected", "freiburg-079-corrected")


@dataclass
class Perturbed:
    """One log's figures, without and with refinement."""

    name: str
    scans: int
    plain: dict[str, float]
    refined: dict[str, float]
    corrections: dict[str, object]
    seconds: tuple[float, float]
    #: the unperturbed poses refined, against the same reference
    floor: dict[str, float]

    def meets(self) -> bool:
        """Whether the refined export meets the real-logs targets."""
        return self.refined["wall_recall"] >= TARGETS["wall_recall"] and self.refined["leaks"] <= TARGETS["leaks"]


def perturbed_trajectory(log: Path, dst: Path, seed: int = 0) -> int:
    """The log's scan poses with the localiser's errors, as TUM; the number of poses."""
    scans = posed_stamped_scans(log)
    t0 = scans[0][0]
    noise = NoisyLocaliser(MODELS["amcl"], (scans[-1][0] - t0) / 1e9 + 1.0, seed)
    poses = [compose(p, noise.at((t - t0) / 1e9)) for t, p, _a, _r in scans]
    write_tum(dst, [s[0] for s in scans], poses)
    return len(scans)


def measure(log: Path, work: Path) -> Perturbed:
    """Both runs of one log against the reference of its unperturbed poses."""
    import json

    name = log.name.split(".")[0]
    traj = work / f"{name}.tum"
    n = perturbed_trajectory(log, traj)
    figs, secs, corr = {}, [], {}
    runs = (
        ("plain", ["--poses", str(traj)]),
        ("refined", ["--poses", str(traj), "--refine-poses"]),
        ("floor", ["--refine-poses"]),
    )
    for tag, extra in runs:
        out, nav = work / f"{name}-{tag}", work / f"{name}-{tag}-nav"
        _, s1 = run_child(["--quiet", "process", str(log), "-o", str(out), "--overwrite", *extra])
        _, s2 = run_child(["--quiet", "export", str(out / "map.yaml"), "-o", str(nav), "--grey", "--overwrite"])
        secs.append(s1 + s2)
        exp, ex0, ey0 = trinary_of_export(nav / "map.yaml")
        scans = [(p[0], p[1], a, r) for _t, p, a, r in posed_stamped_scans(log, with_beams=True)]
        ref = reference(scans, ex0, ey0)
        a, b = common(ref.trinary(), ref.x0, ref.y0, exp, ex0, ey0, RESOLUTION)
        figs[tag] = compare(a, b)
        if tag == "refined":
            corr = json.loads((out / "report.json").read_text())["refine_poses"]
    return Perturbed(name, n, figs["plain"], figs["refined"], corr, (secs[0], secs[1]), figs["floor"])


def section(results: list[Perturbed]) -> list[str]:
    """The Markdown section (between the markers)."""
    lines = [
        BEGIN,
        "## Perturbed poses: `--refine-poses` on real logs",
        "",
        "The corrected poses of each log are perturbed with the simulator's localisation-noise model",
        f"(`dynmap simulate --pose-noise amcl`: {100 * MODELS['amcl'].sigma_xy:.0f} cm and "
        f"{MODELS['amcl'].sigma_yaw * 57.29578:.1f} deg per axis, new errors {MODELS['amcl'].rate:g} times a second, "
        "now and then a jump) and given as `--poses FILE`; the export is compared with the reference built "
        "from the unperturbed poses (same figures and targets as above: wall recall >= 0.95, leaks <= 1%). "
        "The last figures refine the unperturbed poses themselves, against the same reference: the leaks the "
        "matcher's own consensus makes where it disagrees with the poses the reference is built on (a "
        "few centimetres: the corrected logs' poses are a scan matcher's too), and the export's wall cells "
        "(fewer than the export walls of the first table, made from the unperturbed poses without refinement: "
        "thinner walls).",
        "",
        "| log | scans | recall, perturbed | leaks, perturbed | recall, refined | leaks, refined | "
        "precision, refined | correction median / p95 / max (cm) | (deg) | s (plain, refined) | targets "
        "| unperturbed refined: leaks | export walls: unperturbed refined, perturbed refined, reference |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        tr, rot = r.corrections.get("translation_m"), r.corrections.get("rotation_deg")
        cm = "/".join(f"{100 * tr[k]:.1f}" for k in ("median", "p95", "max")) if isinstance(tr, dict) else "-"
        deg = "/".join(f"{rot[k]:.2f}" for k in ("median", "p95", "max")) if isinstance(rot, dict) else "-"
        lines.append(
            f"| {r.name} | {r.scans} | {r.plain['wall_recall']:.3f} | {100 * r.plain['leaks']:.2f}% | "
            f"{r.refined['wall_recall']:.3f} | {100 * r.refined['leaks']:.2f}% | {r.refined['wall_precision']:.3f} | "
            f"{cm} | {deg} | {r.seconds[0]:.0f}, {r.seconds[1]:.0f} | {'met' if r.meets() else 'NOT met'} | "
            f"{100 * r.floor['leaks']:.2f}% | {r.floor['export_walls']:,.0f}, {r.refined['export_walls']:,.0f}, "
            f"{r.refined['ref_walls']:,.0f} |"
        )
    lines += ["", END]
    return lines


def splice(doc: Path, lines: list[str]) -> None:
    """Put the section into ``doc`` (replacing the one between the markers, or at the end)."""
    splice_marked(doc, lines, BEGIN, END)


def kept_section(doc: Path) -> list[str]:
    """The section as it stands in ``doc`` (for ``make realmaps``, which rewrites the rest), or nothing."""
    if not doc.exists():
        return []
    m = re.search(re.escape(BEGIN) + r".*?" + re.escape(END), doc.read_text(encoding="utf-8"), re.S)
    return m.group(0).splitlines() if m else []


def run(logs: list[Path], doc: Path) -> int:
    """Measure the logs, write the section; 1 when a target is missed."""
    import sys

    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for log in logs:
            r = measure(log, Path(tmp))
            print(
                f"{r.name}: perturbed recall {r.plain['wall_recall']:.3f} leaks {100 * r.plain['leaks']:.2f}%, "
                f"refined recall {r.refined['wall_recall']:.3f} leaks {100 * r.refined['leaks']:.2f}%",
                file=sys.stderr,
            )
            results.append(r)
            splice(doc, section(results))
    return 0 if all(r.meets() for r in results) else 1
