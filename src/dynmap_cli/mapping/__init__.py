"""How a run is assembled (docs/architecture.md).

The :class:`~dynmap_cli.mapping.run.MappingRun` stages, their typed
:class:`~dynmap_cli.mapping.result.RunResult`, the report built from it, checkpoints, map folders
and the merging of sessions.
"""
