"""``dynmap plan``: a path through a dynamic map (the planning run is :mod:`dynmap_cli.mapping.plan`)."""

from __future__ import annotations

from dynmap_cli.mapping.plan import PlanRequest, plan_route

__all__ = ["PlanRequest", "plan_route"]
