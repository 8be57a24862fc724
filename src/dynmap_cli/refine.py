"""``--poses`` and ``--refine-poses`` between the replay and the mapper, and what the report says of them."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from dynmap_cli.core.registration import PoseRefiner, RefineParams
from dynmap_cli.errors import DynmapError
from dynmap_cli.poses import IN_GAP, OUTSIDE, Trajectory, read_tum
from dynmap_cli.replay import PosedScan, Replay

#: The note of a run whose poses come from odometry alone (no localiser, no SLAM), without --refine-poses.
ODOMETRY_NOTE = (
    "poses from odometry only (no map frame): drift may smear walls into dynamic cells; "
    "try --refine-poses or --poses FILE"
)


#: a refinement of odometry-only poses whose corrections reach this far (m) gets a note: it followed a drift
#: that no loop closed (the search itself reaches 0.2 m past the last correction)
DRIFT_NOTE_M = 0.5


def check_options(refine_poses: bool, *, checkpoint: bool, resume: bool) -> None:
    """Refuse what refinement cannot do: its map of hits is not part of a checkpoint.

    Raises:
        DynmapError: ``--refine-poses`` with ``--checkpoint-every`` or ``--resume``.
    """
    if refine_poses and (checkpoint or resume):
        raise DynmapError(
            "--refine-poses cannot be combined with --checkpoint-every or --resume "
            "(the matcher's map is not saved in the checkpoint)"
        )


def trajectory(path: str | None) -> Trajectory | None:
    """The ``--poses`` trajectory, read before the log is opened.

    Raises:
        PosesError: see :func:`dynmap_cli.poses.read_tum`.
    """
    return None if path is None else read_tum(path)


def refiner(enabled: bool, resolution: float) -> PoseRefiner | None:
    """The matcher of ``--refine-poses`` (its grid at the map's resolution, kept within 2.5 to 10 cm)."""
    return PoseRefiner(RefineParams(resolution=min(0.1, max(0.025, resolution)))) if enabled else None


def reference(ref: PoseRefiner, item: PosedScan, replay: Replay) -> bool:
    """The first pass of ``--refine-poses``: the scan's hits at its input pose join the matcher's fixed map.

    Returns False (and adds nothing) when the poses come from odometry alone: they drift, and their
    scans are matched against the map of the scans before them instead.
    """
    if _odometry_only(replay):
        return False
    s = item.scan
    local = s.angle_min + s.angle_increment * np.arange(s.beams, dtype=np.float64)
    ref.add_reference(item.pose, local, s.ranges, s.range_min, s.range_max)
    return True


def refined(ref: PoseRefiner | None, item: PosedScan, replay: Replay) -> PosedScan:
    """The scan with its refined pose (the same scan without a refiner).

    Poses of a localiser or a SLAM map (unbiased, jittering) anchor the matcher's prior; poses from
    odometry alone drift, and the prior follows the last correction instead.
    """
    if ref is None:
        return item
    if ref.scans == 0 and _odometry_only(replay):
        ref.p = replace(ref.p, anchor="previous")
    s = item.scan
    local = s.angle_min + s.angle_increment * np.arange(s.beams, dtype=np.float64)
    pose = ref.refine(item.pose, local, s.ranges, s.range_min, s.range_max)
    return PosedScan(s, item.stamp, pose)


def _odometry_only(replay: Replay) -> bool:
    return replay.source == "odometry" or (replay.source == "tf" and replay.fixed_frame == "odom")


def pose_report(replay: Replay, ref: PoseRefiner | None) -> dict[str, Any]:
    """Report keys of ``--poses`` / ``--refine-poses``, and the odometry-only note (empty when none applies)."""
    out: dict[str, Any] = {}
    if replay.trajectory is not None:
        out["poses"] = {
            **replay.trajectory.summary(),
            "scans_outside": replay.stats.skipped.get(OUTSIDE, 0),
            "scans_in_gaps": replay.stats.skipped.get(IN_GAP, 0),
        }
    if ref is not None:
        out["refine_poses"] = {
            **ref.corrections.summary(),
            "prior": ref.p.anchor,
            "matched_against": "every scan of the run" if ref.fixed else "the scans before",
        }
        tr = ref.corrections.summary().get("translation_m")
        if not ref.fixed and isinstance(tr, dict) and float(tr["max"]) > DRIFT_NOTE_M:
            replay.stats.notes[
                f"scans refined along odometry that drifted up to {float(tr['max']):.2f} m: matching against the "
                "scans before closes no loop, so a place seen again after a loop may appear twice; give a SLAM "
                "trajectory with --poses"
            ] = replay.stats.scans_used
    if ref is None and _odometry_only(replay):
        replay.stats.notes[ODOMETRY_NOTE] = replay.stats.scans_used
    return out


__all__ = ["ODOMETRY_NOTE", "check_options", "pose_report", "reference", "refined", "refiner", "trajectory"]
