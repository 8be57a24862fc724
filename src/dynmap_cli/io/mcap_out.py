"""MCAP output for Foxglove and ROS tools: the map, its layers and areas as messages.

Every message is CDR with a ``ros2msg`` schema (the MCAP ``ros2`` profile), so the
same bytes go into a plain MCAP file and into a ROS 2 bag:

- ``/map``: ``nav_msgs/msg/OccupancyGrid``, occupancy 0..100 and -1 for unknown (REP 117, map_server);
- ``/dynmap/grid``: ``foxglove_msgs/msg/Grid`` (Foxglove's ``foxglove.Grid``), one float32 field a layer;
- ``/dynmap/areas``: ``foxglove_msgs/msg/SceneUpdate`` (``foxglove.SceneUpdate``), an outline and a label
  for each dynamic area;
- ``/dynmap/pose``: ``geometry_msgs/msg/PoseStamped``, the pose of every scan (timeline only).

The ``foxglove_msgs`` definitions below are Foxglove's published ROS 2 schemas
(``schemas/ros2`` of the foxglove SDK), field for field; docs/formats.md lists the
topics and fields.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import IO, Any, cast

import numpy as np
from mcap.writer import CompressionType, IndexType, Writer
from numpy.typing import NDArray
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as BagWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from dynmap_cli import __version__
from dynmap_cli.core.areas import Area
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.markov.posterior import combined_estimates, mean_time_until_change

FRAME_ID = "map"
TOPIC_MAP = "/map"
TOPIC_GRID = "/dynmap/grid"
TOPIC_AREAS = "/dynmap/areas"
TOPIC_POSE = "/dynmap/pose"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
GRID = "foxglove_msgs/msg/Grid"
SCENE_UPDATE = "foxglove_msgs/msg/SceneUpdate"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TOPIC_TYPES = {TOPIC_MAP: OCCUPANCY_GRID, TOPIC_GRID: GRID, TOPIC_AREAS: SCENE_UPDATE, TOPIC_POSE: POSE_STAMPED}
NS = 1_000_000_000

#: the fields of /dynmap/grid, in order, before any extra layer of the map
GRID_FIELDS = (
    "occupancy",
    "time_until_change",
    "lambda_e",
    "lambda_x",
    "mean_time_until_change",
    "occupancy_long_run",
)
RATE_FIELDS = GRID_FIELDS[2:]
FLOAT32 = 7  # foxglove_msgs/PackedElementField FLOAT32

_FOXGLOVE_MSGS = {
    "Vector2": "float64 x\nfloat64 y\n",
    "Color": "float64 r\nfloat64 g\nfloat64 b\nfloat64 a\n",
    "KeyValuePair": "string key\nstring value\n",
    "PackedElementField": (
        "uint8 UNKNOWN=0\nuint8 UINT8=1\nuint8 INT8=2\nuint8 UINT16=3\nuint8 INT16=4\nuint8 UINT32=5\n"
        "uint8 INT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 type\n"
    ),
    "Grid": (
        "builtin_interfaces/Time timestamp\nstring frame_id\ngeometry_msgs/Pose pose\nuint32 column_count\n"
        "foxglove_msgs/Vector2 cell_size\nuint32 row_stride\nuint32 cell_stride\n"
        "foxglove_msgs/PackedElementField[] fields\nuint8[] data\n"
    ),
    "ArrowPrimitive": (
        "geometry_msgs/Pose pose\nfloat64 shaft_length\nfloat64 shaft_diameter\nfloat64 head_length\n"
        "float64 head_diameter\nfoxglove_msgs/Color color\n"
    ),
    "CubePrimitive": "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 size\nfoxglove_msgs/Color color\n",
    "SpherePrimitive": "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 size\nfoxglove_msgs/Color color\n",
    "CylinderPrimitive": (
        "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 size\nfloat64 bottom_scale\nfloat64 top_scale\n"
        "foxglove_msgs/Color color\n"
    ),
    "LinePrimitive": (
        "uint8 LINE_STRIP=0\nuint8 LINE_LOOP=1\nuint8 LINE_LIST=2\nuint8 type\ngeometry_msgs/Pose pose\n"
        "float64 thickness\nbool scale_invariant\ngeometry_msgs/Point[] points\nfoxglove_msgs/Color color\n"
        "foxglove_msgs/Color[] colors\nuint32[] indices\n"
    ),
    "TriangleListPrimitive": (
        "geometry_msgs/Pose pose\ngeometry_msgs/Point[] points\nfoxglove_msgs/Color color\n"
        "foxglove_msgs/Color[] colors\nuint32[] indices\n"
    ),
    "TextPrimitive": (
        "geometry_msgs/Pose pose\nbool billboard\nfloat64 font_size\nbool scale_invariant\n"
        "foxglove_msgs/Color color\nstring text\n"
    ),
    "ModelPrimitive": (
        "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nfoxglove_msgs/Color color\nbool override_color\n"
        "string url\nstring media_type\nuint8[] data\n"
    ),
    "SceneEntityDeletion": (
        "builtin_interfaces/Time timestamp\nuint8 MATCHING_ID=0\nuint8 ALL=1\nuint8 type\nstring id\n"
    ),
    "SceneEntity": (
        "builtin_interfaces/Time timestamp\nstring frame_id\nstring id\nbuiltin_interfaces/Duration lifetime\n"
        "bool frame_locked\nfoxglove_msgs/KeyValuePair[] metadata\nfoxglove_msgs/ArrowPrimitive[] arrows\n"
        "foxglove_msgs/CubePrimitive[] cubes\nfoxglove_msgs/SpherePrimitive[] spheres\n"
        "foxglove_msgs/CylinderPrimitive[] cylinders\nfoxglove_msgs/LinePrimitive[] lines\n"
        "foxglove_msgs/TriangleListPrimitive[] triangles\nfoxglove_msgs/TextPrimitive[] texts\n"
        "foxglove_msgs/ModelPrimitive[] models\n"
    ),
    "SceneUpdate": "foxglove_msgs/SceneEntityDeletion[] deletions\nfoxglove_msgs/SceneEntity[] entities\n",
}

#: outline colours (r, g, b) by area class
KIND_COLOURS = {
    "door-like": (0.9, 0.1, 0.1),
    "walking path": (1.0, 0.6, 0.0),
    "moved object": (0.2, 0.4, 1.0),
    "unclassified": (0.6, 0.6, 0.6),
}


@cache
def typestore() -> Typestore:
    """The ROS 2 (Humble) message types plus ``foxglove_msgs``."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in _FOXGLOVE_MSGS.items():
        types.update(get_types_from_msg(text, f"foxglove_msgs/msg/{name}"))
    store.register(types)
    return store


def schema_text(msgtype: str) -> str:
    """The ``ros2msg`` schema of a type: its definition and every type it uses (rosbag2's format)."""
    return typestore().generate_msgdef(msgtype, ros_version=2)[0]


# -- layers ----------------------------------------------------------------------------------------


def markov_fields(layers: Mapping[str, NDArray[Any]]) -> dict[str, NDArray[np.float32]]:
    """λe, λx (1/s), mean time until change (s), long-run occupancy of every cell; NaN where unknown.

    The same values as :func:`dynmap_cli.core.markov.rate_layers` (float32-exact), without
    the intervals, so that timeline frames stay cheap.
    """
    t_occ, t_free = layers["t_occ"], layers["t_free"]
    ne, nx = layers["n_entry"], layers["n_exit"]
    shape = t_occ.shape

    def ratio(a: NDArray[Any], b: NDArray[Any]) -> NDArray[np.float32]:
        """The quotient in float64 where the divisor is positive, NaN elsewhere, as float32."""
        q: NDArray[np.float64] = np.divide(a, b, out=np.full(shape, np.nan), where=b > 0, dtype=np.float64)
        return q.astype(np.float32)

    out = {"lambda_e": ratio(ne, t_free), "lambda_x": ratio(nx, t_occ)}
    out["mean_time_until_change"] = ratio(t_occ + t_free, ne.astype(np.float64) + nx)
    if "pair_0_00" in layers:  # cells that saw changes across gaps: the estimate from both kinds of evidence
        idx, est = combined_estimates(dict(layers))
        out["lambda_e"].reshape(-1)[idx] = est[:, 0]
        out["lambda_x"].reshape(-1)[idx] = est[:, 1]
        out["mean_time_until_change"].reshape(-1)[idx] = mean_time_until_change(est[:, 0], est[:, 1])
    le, lx = out["lambda_e"].astype(np.float64), out["lambda_x"].astype(np.float64)
    with np.errstate(invalid="ignore"):
        out["occupancy_long_run"] = ratio(le, le + lx)
    return out


#: occupancy by the byte of an int8 cell: 0..100 -> 0..1 (float32 of v / 100), anything else (-1) -> NaN
_OCC_LUT = np.full(256, np.nan, np.float32)
_OCC_LUT[:101] = np.arange(101, dtype=np.float32) / np.float32(100.0)


def grid_fields(
    data: NDArray[np.int8],
    dynamic: NDArray[np.uint32],
    rates: Mapping[str, NDArray[np.float32]] | None,
    extra: Mapping[str, NDArray[Any]] | None = None,
) -> dict[str, NDArray[np.float32]]:
    """The float32 layers of ``/dynmap/grid``, each shape (H, W), row 0 = lowest y.

    Args:
        data: occupancy 0..100, -1 unknown; becomes ``occupancy`` 0..1 (NaN unknown).
        dynamic: the map's time until change in ms (0 = not dynamic); becomes ``time_until_change`` in s
            (NaN where 0).
        rates: ``lambda_e``, ``lambda_x``, ``mean_time_until_change``, ``occupancy_long_run`` (NaN where the
            map has no statistics).
        extra: further per-cell layers of the map (for example ``traffic``), each written as its own field.
    """
    shape = data.shape
    occ = _OCC_LUT[np.ascontiguousarray(data, np.int8).view(np.uint8)]
    dyn = np.full(shape, np.nan, np.float32)
    at = np.flatnonzero(dynamic)  # few cells are dynamic
    dyn.reshape(-1)[at] = (dynamic.reshape(-1)[at].astype(np.float64) / 1000.0).astype(np.float32)
    out = {"occupancy": occ, "time_until_change": dyn}
    for key in RATE_FIELDS:
        out[key] = np.asarray(rates[key], np.float32) if rates is not None else np.full(shape, np.nan, np.float32)
    for key, arr in (extra or {}).items():
        if key in out:
            msg = f"extra layer {key!r} has the name of a standard field"
            raise ValueError(msg)
        out[key] = np.asarray(arr, np.float32)
    for key, arr in out.items():
        if arr.shape != shape:
            msg = f"layer {key!r} has shape {arr.shape}, the map {shape}"
            raise ValueError(msg)
    return out


# -- messages --------------------------------------------------------------------------------------


def _time(stamp_ns: int) -> Any:
    sec, nsec = divmod(int(stamp_ns), NS)
    return typestore().types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def _pose(x: float, y: float, yaw: float) -> Any:
    t = typestore().types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )


def occupancy_grid_cdr(
    geo: GridGeometry, yaw: float, data: NDArray[np.int8], stamp_ns: int, frame_id: str = FRAME_ID
) -> bytes:
    """``nav_msgs/msg/OccupancyGrid`` of ``data`` (0..100, -1) in ``frame_id``, origin = the lower-left cell corner."""
    t = typestore().types
    msg = t[OCCUPANCY_GRID](
        header=t["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id=frame_id),
        info=t["nav_msgs/msg/MapMetaData"](
            map_load_time=_time(stamp_ns),
            resolution=float(geo.resolution),
            width=geo.width,
            height=geo.height,
            origin=_pose(geo.x0, geo.y0, yaw),
        ),
        data=np.ascontiguousarray(data, np.int8).reshape(-1),
    )
    return bytes(typestore().serialize_cdr(msg, OCCUPANCY_GRID))


def grid_cdr(
    geo: GridGeometry,
    yaw: float,
    fields: Mapping[str, NDArray[np.float32]],
    stamp_ns: int,
    frame_id: str = FRAME_ID,
) -> bytes:
    """``foxglove_msgs/msg/Grid`` in ``frame_id``: one little-endian float32 per field per cell, rows of y."""
    return bytes(GridPacker().pack(geo, yaw, fields, stamp_ns, frame_id))


class GridPacker:
    """Serialises ``foxglove_msgs/msg/Grid`` messages into one buffer reused from frame to frame.

    The cell data is the message's last field (uint32 length, then the bytes): the
    rest is serialised by rosbags, the cells are written straight into the buffer.
    A field given as the same array object as in the previous message of the same
    grid is not written again (the timeline passes one read-only all-NaN array for
    layers a map does not have).
    """

    def __init__(self) -> None:
        self._key: tuple[Any, ...] | None = None
        self._buf = bytearray()
        self._cells: NDArray[np.float32] = np.zeros((0, 0, 0), "<f4")
        self._last: dict[str, NDArray[np.float32]] = {}

    def pack(
        self,
        geo: GridGeometry,
        yaw: float,
        fields: Mapping[str, NDArray[np.float32]],
        stamp_ns: int,
        frame_id: str = FRAME_ID,
    ) -> memoryview:
        """The message's CDR bytes (a view of the buffer, valid until the next call)."""
        t = typestore().types
        names = list(fields)
        cell_stride = 4 * len(names)
        msg = t[GRID](
            timestamp=_time(stamp_ns),
            frame_id=frame_id,
            pose=_pose(geo.x0, geo.y0, yaw),
            column_count=geo.width,
            cell_size=t["foxglove_msgs/msg/Vector2"](x=float(geo.resolution), y=float(geo.resolution)),
            row_stride=cell_stride * geo.width,
            cell_stride=cell_stride,
            fields=[
                t["foxglove_msgs/msg/PackedElementField"](name=name, offset=4 * k, type=FLOAT32)
                for k, name in enumerate(names)
            ],
            data=np.zeros(0, np.uint8),
        )
        head = bytes(typestore().serialize_cdr(msg, GRID))[:-4]
        nbytes = geo.cells * cell_stride
        key = (len(head), geo.height, geo.width, tuple(names))
        if key != self._key:
            self._key = key
            self._buf = bytearray(len(head) + 4 + nbytes)
            self._cells = np.frombuffer(self._buf, "<f4", offset=len(head) + 4).reshape(
                geo.height, geo.width, len(names)
            )
            self._last = {}
        self._buf[: len(head)] = head
        struct.pack_into("<I", self._buf, len(head), nbytes)
        for k, name in enumerate(names):
            arr = fields[name]
            if self._last.get(name) is not arr:
                self._cells[:, :, k] = arr
                self._last[name] = arr
        return memoryview(self._buf)


def area_outline(labels: NDArray[np.int32], area_id: int) -> NDArray[np.float64]:
    """The cell edges between an area and the rest, shape (E, 2, 2): E segments of two (col, row) corners.

    Corners are in cell units from the grid's lower-left corner; holes are outlined too.
    """
    inside = labels == area_id
    pad = np.pad(inside, 1)
    core = pad[1:-1, 1:-1]
    segs = []
    # (neighbour, first corner offset, second corner offset) in (col, row)
    for nb, a, b in (
        (pad[1:-1, :-2], (0, 0), (0, 1)),  # left
        (pad[1:-1, 2:], (1, 0), (1, 1)),  # right
        (pad[:-2, 1:-1], (0, 0), (1, 0)),  # below
        (pad[2:, 1:-1], (0, 1), (1, 1)),  # above
    ):
        rows, cols = np.nonzero(core & ~nb)
        seg = np.empty((rows.size, 2, 2), np.float64)
        seg[:, 0, 0], seg[:, 0, 1] = cols + a[0], rows + a[1]
        seg[:, 1, 0], seg[:, 1, 1] = cols + b[0], rows + b[1]
        segs.append(seg)
    return np.concatenate(segs)


def area_label(area: Area) -> str:
    """The text shown at an area: id, class, time until change."""
    return f"#{area.id} {area.kind}, changes every {area.time_until_change_s:.1f} s"


def scene_update_cdr(
    areas: list[Area],
    labels: NDArray[np.int32],
    geo: GridGeometry,
    yaw: float,
    stamp_ns: int,
    frame_id: str = FRAME_ID,
) -> bytes:
    """``foxglove_msgs/msg/SceneUpdate`` in ``frame_id``: delete all, then one entity per area (outline + label)."""
    t = typestore().types
    colour = t["foxglove_msgs/msg/Color"]
    point = t["geometry_msgs/msg/Point"]
    origin = _pose(geo.x0, geo.y0, yaw)
    entities = []
    c, s = math.cos(yaw), math.sin(yaw)
    for area in areas:
        r, g, b = KIND_COLOURS.get(area.kind, KIND_COLOURS["unclassified"])
        seg = area_outline(labels, area.id).reshape(-1, 2) * geo.resolution
        line = t["foxglove_msgs/msg/LinePrimitive"](
            type=2,  # LINE_LIST
            pose=origin,
            thickness=2.0,
            scale_invariant=True,
            points=[point(x=float(px), y=float(py), z=0.01) for px, py in seg.tolist()],
            color=colour(r=r, g=g, b=b, a=1.0),
            colors=[],
            indices=np.zeros(0, np.uint32),
        )
        # the centroid is in the grid's axes from its origin corner (areas ignore a rotated origin)
        lx, ly = area.centroid[0] - geo.x0, area.centroid[1] - geo.y0
        text = t["foxglove_msgs/msg/TextPrimitive"](
            pose=_pose(geo.x0 + c * lx - s * ly, geo.y0 + s * lx + c * ly, 0.0),
            billboard=True,
            font_size=14.0,
            scale_invariant=True,
            color=colour(r=r, g=g, b=b, a=1.0),
            text=area_label(area),
        )
        meta = {k: v for k, v in area.as_dict().items() if k != "id"}
        entities.append(
            t["foxglove_msgs/msg/SceneEntity"](
                timestamp=_time(stamp_ns),
                frame_id=frame_id,
                id=f"area-{area.id}",
                lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                frame_locked=False,
                metadata=[t["foxglove_msgs/msg/KeyValuePair"](key=k, value=json.dumps(v)) for k, v in meta.items()],
                arrows=[],
                cubes=[],
                spheres=[],
                cylinders=[],
                lines=[line],
                triangles=[],
                texts=[text],
                models=[],
            )
        )
    msg = t[SCENE_UPDATE](
        deletions=[t["foxglove_msgs/msg/SceneEntityDeletion"](timestamp=_time(stamp_ns), type=1, id="")],
        entities=entities,
    )
    return bytes(typestore().serialize_cdr(msg, SCENE_UPDATE))


_POSE_HEAD = struct.Struct("<4siII")
_POSE_BODY = struct.Struct("<7d")


def pose_cdr(stamp_ns: int, x: float, y: float, yaw: float, frame_id: str = FRAME_ID) -> bytes:
    """``geometry_msgs/msg/PoseStamped`` in ``frame_id``, packed directly (the same bytes as rosbags)."""
    sec, nsec = divmod(int(stamp_ns), NS)
    name = frame_id.encode() + b"\x00"
    pad = b"\x00" * (-(12 + len(name)) % 8)  # the pose's float64s are 8-aligned in the CDR body
    head = _POSE_HEAD.pack(b"\x00\x01\x00\x00", sec, nsec, len(name)) + name + pad
    return head + _POSE_BODY.pack(x, y, 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


# -- files -----------------------------------------------------------------------------------------


class McapSink:
    """An MCAP file being written: ros2 profile, zstd chunks, every index, summary with offsets and CRCs.

    Channels are registered on first use, one per topic of :data:`TOPIC_TYPES`.
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 4 * 1024 * 1024) -> None:
        self._writer = Writer(
            stream,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._writer.start(profile="ros2", library=f"dynmap {__version__}")
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}

    def write(self, topic: str, stamp_ns: int, data: bytes | memoryview) -> None:
        """One message on ``topic`` at log and publish time ``stamp_ns``."""
        cid = self._channels.get(topic)
        if cid is None:
            msgtype = TOPIC_TYPES[topic]
            sid = self._writer.register_schema(msgtype, "ros2msg", schema_text(msgtype).encode())
            cid = self._writer.register_channel(topic, "cdr", sid)
            self._channels[topic] = cid
            self._seq[topic] = 0
        self._seq[topic] += 1
        # the writer copies ``data`` into its chunk at once, so a view of a reused buffer is fine
        self._writer.add_message(cid, int(stamp_ns), cast("bytes", data), int(stamp_ns), self._seq[topic])

    def attach(self, name: str, media_type: str, data: bytes, stamp_ns: int) -> None:
        """An attachment (for example ``report.json``)."""
        self._writer.add_attachment(
            create_time=int(stamp_ns), log_time=int(stamp_ns), name=name, media_type=media_type, data=data
        )

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record."""
        self._writer.add_metadata(name, values)

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer."""
        self._writer.finish()  # type: ignore[no-untyped-call]


def write_ros2_bag(folder: Path, messages: list[tuple[str, int, bytes]], custom: dict[str, str]) -> None:
    """A ROS 2 bag folder (mcap storage, metadata.yaml version 9) with ``messages`` (topic, stamp, CDR).

    ``folder`` must not exist; ``custom`` goes into metadata.yaml's ``custom_data``.
    """
    store = typestore()
    writer = BagWriter(folder, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        conns = {}
        for topic, stamp, data in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, TOPIC_TYPES[topic], typestore=store)
            writer.write(conns[topic], stamp, data)
        for key, value in custom.items():
            writer.set_custom_data(key, value)
    finally:
        writer.close()


__all__ = [
    "FRAME_ID",
    "GRID_FIELDS",
    "TOPIC_AREAS",
    "TOPIC_GRID",
    "TOPIC_MAP",
    "TOPIC_POSE",
    "TOPIC_TYPES",
    "GridPacker",
    "McapSink",
    "area_outline",
    "grid_cdr",
    "grid_fields",
    "markov_fields",
    "occupancy_grid_cdr",
    "pose_cdr",
    "scene_update_cdr",
    "schema_text",
    "typestore",
    "write_ros2_bag",
]
