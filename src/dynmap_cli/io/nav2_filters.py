"""``dynmap export --nav2-filters``: the speed and keepout masks as map_server maps, and nav2 parameters.

The masks are computed in :mod:`dynmap_cli.core.costmap_filters`; this module writes
them the way nav2's map_server (``map_io``) loads them:

- ``speed_mask.pgm`` + ``speed_mask.yaml``, ``mode: raw``: the grey value is the
  OccupancyGrid value, 0..100;
- ``keepout_mask.pgm`` + ``keepout_mask.yaml``, ``mode: trinary``: black (occupied, 100)
  in keepout areas, white (free, 0) elsewhere;
- ``nav2_filters.yaml``: two filter mask servers, two ``costmap_filter_info_server``
  nodes and the ``KeepoutFilter`` / ``SpeedFilter`` plugins of the costmaps;
- ``nav2_filters.png``: a preview of both masks over the map, each cell a square of
  :func:`dynmap_cli.io.picture.cell_scale` pixels (as ``map.png``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from dynmap_cli import __version__
from dynmap_cli.core.costmap_filters import KEEPOUT_OCCUPANCY, SPEED_MARGIN_M, filter_masks
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.plan import Gate
from dynmap_cli.io.images import grey_of, write_png, write_pnm
from dynmap_cli.io.outputs import map_server_meta

FILES = (
    "speed_mask.yaml",
    "speed_mask.pgm",
    "keepout_mask.yaml",
    "keepout_mask.pgm",
    "nav2_filters.yaml",
    "nav2_filters.png",
)
SPEED_RGB = (255, 140, 0)
KEEPOUT_RGB = (150, 0, 200)


class _NoAliases(yaml.SafeDumper):
    """A YAML dumper that writes a repeated value again instead of an anchor and alias.

    ROS 2's parameter file parser (``rcl_yaml_param_parser``) refuses anchors and aliases.
    """

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _mask_yaml(path: Path, geo: GridGeometry, image: str, mode: str) -> None:
    path.write_text(yaml.safe_dump(map_server_meta(geo, image, mode), sort_keys=False), encoding="utf-8")


def nav2_params(folder: Path) -> dict[str, Any]:
    """The nav2 parameters that load the masks in ``folder`` (absolute ``yaml_filename``)."""
    speed_info, keepout_info = "/speed_costmap_filter_info", "/keepout_costmap_filter_info"
    keepout = {"plugin": "nav2_costmap_2d::KeepoutFilter", "enabled": True, "filter_info_topic": keepout_info}
    speed = {
        "plugin": "nav2_costmap_2d::SpeedFilter",
        "enabled": True,
        "filter_info_topic": speed_info,
        "speed_limit_topic": "/speed_limit",
    }
    return {
        "speed_filter_mask_server": {
            "ros__parameters": {
                "topic_name": "/speed_filter_mask",
                "frame_id": "map",
                "yaml_filename": str(folder / "speed_mask.yaml"),
            }
        },
        "speed_costmap_filter_info_server": {
            "ros__parameters": {
                "type": 1,
                "filter_info_topic": speed_info,
                "mask_topic": "/speed_filter_mask",
                "base": 100.0,
                "multiplier": -1.0,
            }
        },
        "keepout_filter_mask_server": {
            "ros__parameters": {
                "topic_name": "/keepout_filter_mask",
                "frame_id": "map",
                "yaml_filename": str(folder / "keepout_mask.yaml"),
            }
        },
        "keepout_costmap_filter_info_server": {
            "ros__parameters": {
                "type": 0,
                "filter_info_topic": keepout_info,
                "mask_topic": "/keepout_filter_mask",
                "base": 0.0,
                "multiplier": 1.0,
            }
        },
        "global_costmap": {
            "global_costmap": {
                "ros__parameters": {
                    "filters": ["keepout_filter", "speed_filter"],
                    "keepout_filter": keepout,
                    "speed_filter": speed,
                }
            }
        },
        "local_costmap": {
            "local_costmap": {"ros__parameters": {"filters": ["keepout_filter"], "keepout_filter": keepout}}
        },
        "controller_server": {"ros__parameters": {"speed_limit_topic": "/speed_limit"}},
    }


def preview(data: NDArray[np.int8], speed: NDArray[np.uint8], keepout: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """The map in grey with the speed limit in orange (stronger = slower) and keepout cells in purple."""
    grey = np.clip(grey_of(data), 0, 255).astype(np.float64)
    grey[data < 0] = 200.0
    rgb = np.repeat(grey[..., None], 3, axis=2)
    a = (speed.astype(np.float64) / 50.0)[..., None] * 0.5 + (speed > 0)[..., None] * 0.3
    rgb = rgb * (1 - a) + np.asarray(SPEED_RGB, np.float64) * a
    rgb[keepout] = KEEPOUT_RGB
    return np.asarray(np.clip(np.rint(rgb), 0, 255), dtype=np.uint8)


def write_nav2_filters(
    folder: Path,
    final: Path,
    geo: GridGeometry,
    data: NDArray[np.int8],
    labels: NDArray[np.int32],
    gates: list[Gate],
) -> list[str]:
    """Write the masks, ``nav2_filters.yaml`` and a preview into ``folder`` (renamed ``final``); returns the names.

    ``data``: occupancy 0..100, -1 unknown (for the preview), shape (H, W), row 0 = lowest y.
    """
    speed, keepout = filter_masks(labels, gates, geo.resolution)
    from dynmap_cli.io.picture import cell_scale  # noqa: PLC0415 (loads matplotlib only when needed)

    scale = cell_scale(geo)  # whole pixels per cell, as map.png
    big = np.repeat(np.repeat(preview(data, speed, keepout), scale, axis=0), scale, axis=1)
    write_png(folder / "nav2_filters.png", big)
    write_pnm(folder / "speed_mask.pgm", speed)
    _mask_yaml(folder / "speed_mask.yaml", geo, "speed_mask.pgm", "raw")
    write_pnm(folder / "keepout_mask.pgm", np.where(keepout, 0, 254).astype(np.uint8))
    _mask_yaml(folder / "keepout_mask.yaml", geo, "keepout_mask.pgm", "trinary")
    header = (
        f"# nav2 costmap filters written by dynmap {__version__}: speed limit round(100 / (1 + P(blocked))) % "
        f"within {SPEED_MARGIN_M} m of each dynamic area,\n# keepout where P(blocked) >= {KEEPOUT_OCCUPANCY}. "
        "Start the mask servers and info servers as lifecycle nodes (nav2_map_server).\n"
    )
    body = yaml.dump(nav2_params(final.resolve()), Dumper=_NoAliases, sort_keys=False, default_flow_style=False)
    (folder / "nav2_filters.yaml").write_text(header + body, encoding="utf-8")
    return list(FILES)
