"""The report's time-of-day figure: occupancy of the largest areas against the local hour (docs/markov.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dynmap_cli.core.areas import Area
from dynmap_cli.core.timeofday import week_slots
from dynmap_cli.io.picture import pyplot

#: areas drawn, largest first
FIGURE_AREAS = 6


def _model(periodic: dict[str, Any], profile: str, hours_of_week: Any) -> Any:
    """The chosen periodic model of ``areas --json`` at local hours of the week, as it is.

    ``steps`` and ``slots``: the value of each hour's slot (``slot_values``); ``harmonics``
    and ``flat``: the mean plus the harmonics (``periods_h``, ``coef``); clipped to ``bounds``.
    """
    h = np.asarray(hours_of_week, dtype=np.float64)
    values = periodic.get("slot_values")
    if periodic.get("kind") in ("steps", "slots") and values:
        ws = week_slots(profile)
        v = np.asarray(values, dtype=np.float64)[ws[np.floor(h).astype(np.int64) % 168]]
    else:
        coef = periodic["coef"]
        v = np.full(h.shape, coef[0], dtype=np.float64)
        for i, p in enumerate(periodic["periods_h"]):
            w = 2 * math.pi / p
            v = v + coef[1 + 2 * i] * np.cos(w * h) + coef[2 + 2 * i] * np.sin(w * h)
    return np.clip(v, periodic["bounds"][0], periodic["bounds"][1])


def draw_time_of_day(path: Path, areas: Sequence[Area]) -> bool:
    """Draw the figure into ``path`` when an area has a time-of-day profile; returns whether it did.

    Per area: the pooled occupancy of each slot (points, with the 90% interval) and the
    chosen periodic model as it is (line: steps, slots, harmonics or flat, labelled with
    its ``chosen`` name) against the local hour; a profile with weekdays gets one panel
    for Monday-Friday and one for the weekend, the model averaged over the panel's days.
    """
    shown = [a for a in areas if a.time_of_day is not None][:FIGURE_AREAS]
    if not shown:
        return False
    first = shown[0].time_of_day
    assert first is not None
    profile = first["profile"]
    ws = week_slots(profile)
    panels = (
        [("Monday to Friday", range(5)), ("Saturday and Sunday", range(5, 7))]
        if profile == "weekday-hours"
        else [("", range(1))]
    )
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels) + 1.5, 4.2), squeeze=False)
    colours = plt.get_cmap("tab10")
    fine = np.linspace(0.0, 24.0, 241)
    for (title, days), ax in zip(panels, axes[0], strict=True):
        day = days[0]
        for k, a in enumerate(shown):
            tod = a.time_of_day
            assert tod is not None
            slots = tod["slots"]
            hours = np.arange(24)
            idx = ws[day * 24 + hours]
            occ = np.asarray([slots[i]["occupancy"] for i in idx], dtype=np.float64)
            lo = np.asarray([slots[i]["occupancy_interval"][0] for i in idx], dtype=np.float64)
            hi = np.asarray([slots[i]["occupancy_interval"][1] for i in idx], dtype=np.float64)
            c = colours(k % 10)
            ax.errorbar(hours + 0.5, occ, yerr=[occ - lo, hi - occ], fmt="o", ms=3, color=c, alpha=0.6, lw=0.8)
            periodic = tod["periodic"]
            label = f"area {a.id} ({a.kind}, {periodic.get('chosen', periodic['kind'])})"
            # the model over the panel's days, their mean where the model tells the days apart
            model = np.mean([_model(periodic, profile, d * 24 + np.minimum(fine, 24 - 1e-6)) for d in days], axis=0)
            ax.plot(fine, model, color=c, lw=1.6, label=label)
        ax.set_xlim(0, 24)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xticks(range(0, 25, 3))
        ax.set_xlabel("local hour")
        ax.set_ylabel("occupancy")
        ax.set_title(title or f"Occupancy by hour of the day ({profile})")
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


__all__ = ["FIGURE_AREAS", "draw_time_of_day"]
