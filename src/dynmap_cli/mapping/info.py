"""``dynmap info``: what is in a log and what ``process`` would use."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dynmap_cli.bags import open_bag
from dynmap_cli.bounds import short
from dynmap_cli.core.beams import NO_RETURN_RANGE, BeamStats, classify
from dynmap_cli.errors import TopicError
from dynmap_cli.records import Odometry, Scan, Transform
from dynmap_cli.replay import choose_pose_source

NS = 1_000_000_000


@dataclass
class _TopicStats:
    count: int = 0
    first: int | None = None
    last: int | None = None


@dataclass
class _Edge:
    parent: str
    child: str
    static: bool
    count: int = 0


@dataclass
class LogInfo:
    """The summary ``dynmap info`` prints; :meth:`as_dict` is its JSON form."""

    paths: list[str]
    format: str
    storage: str
    start_ns: int | None
    end_ns: int | None
    topics: list[dict[str, Any]]
    tf_tree: list[dict[str, Any]]
    scans: list[dict[str, Any]]
    use: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    salvage: list[dict[str, Any]] | None = None

    @property
    def duration_s(self) -> float:
        """Seconds between the first and the last message (0 when empty)."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / NS

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {
            "paths": self.paths,
            "format": self.format,
            "storage": self.storage,
            "start": None if self.start_ns is None else self.start_ns / NS,
            "end": None if self.end_ns is None else self.end_ns / NS,
            "duration": self.duration_s,
            "messages": sum(t["count"] for t in self.topics),
            "topics": self.topics,
            "tf_tree": self.tf_tree,
            "scans": self.scans,
            "use": self.use,
            "warnings": self.warnings,
            "salvage": self.salvage,
        }


def _connected(edges: Sequence[_Edge], source: str, target: str) -> bool:
    """True when a chain of transforms leads from ``source`` down to ``target``."""
    if source == target:
        return True
    children: dict[str, list[str]] = {}
    for e in edges:
        children.setdefault(e.parent, []).append(e.child)
    seen = {source}
    todo = deque([source])
    while todo:
        node = todo.popleft()
        for child in children.get(node, []):
            if child == target:
                return True
            if child not in seen:
                seen.add(child)
                todo.append(child)
    return False


def log_info(
    path: str | Path | Sequence[str | Path],
    *,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    map_topic: str | None = None,
    fixed_frame: str | None = None,
    salvage: bool = False,
) -> LogInfo:
    """Read a log once (undecoded, but TF and the first scan of each scan topic).

    Raises:
        BagError: the log cannot be read.
        TopicError: a topic chosen with an option is not in the log or of another type.
    """
    with open_bag(path, scan_topic=scan_topic, odom_topic=odom_topic, map_topic=map_topic, salvage=salvage) as bag:
        chosen = bag.selection()
        if chosen.bad_choices:
            raise TopicError(chosen.bad_choices[0])
        kinds = {t.name: t.kind for t in bag.topics}
        stats: dict[str, _TopicStats] = {t.name: _TopicStats() for t in bag.topics}
        edges: dict[tuple[str, str, bool], _Edge] = {}
        first_scan: dict[str, Scan] = {}
        beam_stats: dict[str, BeamStats] = {}
        odom_frame: str | None = None
        for msg in bag.raw():
            st = stats.setdefault(msg.topic, _TopicStats())
            st.count += 1
            if st.first is None:
                st.first = msg.stamp
            st.last = msg.stamp
            kind = kinds.get(msg.topic)
            if kind == "tf":
                for rec in bag.backend.decode(msg):
                    assert isinstance(rec, Transform)
                    key = (rec.parent, rec.child, rec.static)
                    edge = edges.setdefault(key, _Edge(rec.parent, rec.child, rec.static))
                    edge.count += 1
            elif kind == "odom" and msg.topic == chosen.odom and odom_frame is None:
                odom0 = bag.backend.decode(msg)[0]
                assert isinstance(odom0, Odometry)
                odom_frame = odom0.frame
            elif kind == "scan":
                rec0 = bag.backend.decode(msg)[0]
                assert isinstance(rec0, Scan)
                first_scan.setdefault(msg.topic, rec0)
                classify(
                    rec0.ranges, rec0.range_min, rec0.range_max, stats=beam_stats.setdefault(msg.topic, BeamStats())
                )
        selection = bag.selection()
        topics = []
        for t in bag.topics:
            st = stats[t.name]
            span = (st.last - st.first) / NS if st.first is not None and st.last is not None else 0.0
            topics.append(
                {
                    "name": t.name,
                    "type": t.msgtype,
                    "count": st.count,
                    "indexed_count": t.count,
                    "rate_hz": round((st.count - 1) / span, 3) if span > 0 and st.count > 1 else None,
                    "kind": t.kind,
                    "serialization": t.serialization,
                }
            )
        starts = [s.first for s in stats.values() if s.first is not None]
        ends = [s.last for s in stats.values() if s.last is not None]
        tree = [
            {"parent": e.parent, "child": e.child, "static": e.static, "count": e.count}
            for e in sorted(edges.values(), key=lambda e: (e.parent, e.child))
        ]
        scans = []
        for name, s in sorted(first_scan.items()):
            scans.append(
                {
                    "topic": name,
                    "frame": s.frame,
                    "beams": s.beams,
                    "angle_min": s.angle_min,
                    "angle_max": s.angle_max,
                    "angle_increment": s.angle_increment,
                    "range_min": s.range_min,
                    "range_max": s.range_max,
                    "pose_in_log": s.pose is not None,
                    "beam_stats": beam_stats[name].as_dict() if name in beam_stats else None,
                    "hits_up_to": s.range_max,
                    "no_return_clears_up_to": min(NO_RETURN_RANGE, s.range_max),
                }
            )
        warnings = list(selection.warnings) + list(selection.problems)
        frames = {e.parent for e in edges.values()} | {e.child for e in edges.values()}
        fixed = fixed_frame or ("map" if "map" in frames else "odom" if "odom" in frames else None)
        pose_source = None
        scan0 = first_scan.get(selection.scan) if selection.scan is not None else None
        if scan0 is not None:
            # the replay's own rule, on what the whole log holds
            source, use_fixed = choose_pose_source(
                fixed_frame=fixed_frame,
                frames=frames,
                scan=scan0,
                connected=lambda parent, child: _connected(list(edges.values()), parent, child),
                has_odometry=odom_frame is not None,
                odom_frame=odom_frame,
            )
            pose_source = None if source == "none" else source
            if source == "odometry" and fixed is not None:
                warnings.append(
                    f"no transform from the fixed frame {short(fixed)} to the scan frame {short(scan0.frame)}; "
                    f"poses would come from {selection.odom} plus --laser-offset"
                )
            elif source == "tf" and fixed is not None and not _connected(list(edges.values()), fixed, scan0.frame):
                warnings.append(
                    f"no transform from the fixed frame {short(fixed)} to the scan frame {short(scan0.frame)}; "
                    "its scans are skipped until one arrives"
                )
            elif source == "none":
                if fixed is not None:
                    warnings.append(
                        f"no transform from the fixed frame {short(fixed)} to the scan frame {short(scan0.frame)}"
                    )
                warnings.append(
                    "no pose source at all: no TF to the scan frame, no odometry and no pose in the log; "
                    f"only a sensor-frame map can be made: --fixed-frame {scan0.frame}"
                )
            fixed = use_fixed
        elif selection.scan is not None:  # a scan topic without a message: no scan to decide on
            if selection.odom is not None:
                pose_source = "odometry"
            else:
                warnings.append(
                    "no pose source at all: no TF to the scan frame, no odometry and no pose in the log; "
                    "only a sensor-frame map can be made (--fixed-frame set to the scan frame)"
                )
        if bag.format == "carmen":
            raised = getattr(bag.backend, "stamps_raised", 0)
            if raised:
                warnings.append(
                    f"{raised} lines had a stamp out of order (lower than the line before, a lone stamp far ahead, "
                    "or past the year 2116); set to the stamp of the line before"
                )
        use = {
            "scan_topic": selection.scan,
            "odom_topic": selection.odom,
            "tf_topics": list(selection.tf),
            "map_topic": selection.map,
            "fixed_frame": fixed,
            "pose_source": pose_source,
        }
        return LogInfo(
            paths=[str(p) for p in bag.paths],
            format=bag.format,
            storage=bag.storage,
            start_ns=min(starts) if starts else None,
            end_ns=max(ends) if ends else None,
            topics=topics,
            tf_tree=tree,
            scans=scans,
            use=use,
            warnings=warnings,
            salvage=bag.salvage,
        )


def salvage_lines(reports: list[dict[str, Any]] | None) -> list[str]:
    """What a salvaging read recovered and lost, for people."""
    lines: list[str] = []
    for r in reports or []:
        lines.append(
            f"salvaged {r['path']}: {r['messages']} messages from {r['bytes_read']} of {r['bytes_total']} bytes"
            + (f", {r['chunks']} chunks" if r.get("chunks") else "")
        )
        lines += [f"  stopped: {r['stopped']}"] if r.get("stopped") else ["  read to the end"]
        lines += [f"  skipped {x}" for x in r.get("chunks_skipped", []) + r.get("skipped_bytes", [])]
        lines += [f"  note: {x}" for x in r.get("notes", [])]
    return lines


def format_info(info: LogInfo) -> str:
    """The human summary."""
    d = info.as_dict()
    lines = [
        f"path:      {', '.join(info.paths)}",
        f"format:    {info.format} ({info.storage})",
    ]
    if info.start_ns is not None:
        lines.append(f"time:      {d['start']:.3f} .. {d['end']:.3f} s  (duration {info.duration_s:.3f} s)")
    lines.append(f"messages:  {d['messages']}")
    lines.append("topics:")
    width = max((len(t["name"]) for t in info.topics), default=5)
    for t in info.topics:
        rate = f"{t['rate_hz']:.2f} Hz" if t["rate_hz"] else "-"
        mark = f"  [{t['kind']}]" if t["kind"] else ""
        lines.append(f"  {t['name']:<{width}}  {t['type']:<32} {t['count']:>8}  {rate:>10}{mark}")
    if info.tf_tree:
        lines.append("tf tree:")
        for e in info.tf_tree:
            kind = "static" if e["static"] else "dynamic"
            lines.append(f"  {e['parent']} -> {e['child']}  ({kind}, {e['count']})")
    for s in info.scans:
        lines.append(
            f"scan {s['topic']}: frame {short(s['frame'])}, {s['beams']} beams, "
            f"angle {s['angle_min']:.4f}..{s['angle_max']:.4f} rad (inc {s['angle_increment']:.6f}), "
            f"range {s['range_min']:.3f}..{s['range_max']:.3f} m"
        )
        b = s.get("beam_stats")
        if b:
            n = max(b["beams"], 1)
            lines.append(
                f"  beams: {b['beams']}: hits {b['hits']} ({100 * b['hits'] / n:.1f}%), "
                f"no return {b['no_return']} ({100 * b['no_return'] / n:.1f}%), NaN {b['nan']} "
                f"({100 * b['nan'] / n:.1f}%), -Inf {b['neg_inf']}, below range_min {b['below_min']}"
            )
            lines.append(
                f"  process would use hits up to {s['hits_up_to']:.3f} m (--max-range) and clear "
                f"{s['no_return_clears_up_to']:.3f} m along beams without a return (--no-return-range)"
            )
    u = info.use
    lines.append("process would use:")
    lines.append(f"  scans:        {u['scan_topic'] or '-'}")
    lines.append(f"  odometry:     {u['odom_topic'] or '-'}")
    lines.append(f"  tf:           {', '.join(u['tf_topics']) or '-'}")
    lines.append(f"  map:          {u['map_topic'] or '- (own counting map)'}")
    lines.append(f"  fixed frame:  {u['fixed_frame'] or '-'}")
    lines.append(f"  scan poses:   {u['pose_source'] or '-'}")
    lines += salvage_lines(info.salvage)
    for w in info.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)
