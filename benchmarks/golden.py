"""Byte-identity check of every command's outputs on the bundled sample logs.

``python -m benchmarks.golden record DIR`` runs ``dynmap process`` on each sample log
(both estimators, ``--timeline`` on one), ``export --grey`` / ``--mcap``, ``merge``,
``batch`` on two samples, ``diff`` and ``plan`` on a small map, and writes every output
file under DIR. ``python -m benchmarks.golden compare BEFORE AFTER`` compares two such
folders file by file (sha256); in ``report.json`` and ``batch.json`` only the timing
fields may differ
(report.json's ``timing``, batch.json's ``wall_s`` and each log's ``duration_s``). Exit 1 when anything else differs.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
SAMPLES = REPO / "sample_bags"
LOGS = ("box_removed.bag", "doors.mcap", "box_placed", "walking")
#: Lines of report.md / report.html that print the timing section.
TIMING_LINES = ("- wall time ", "<li>wall time ")


def _dynmap(*args: str) -> None:
    cmd = [sys.executable, "-m", "dynmap_cli.cli", "-q", *args]
    subprocess.run(cmd, check=True, cwd=REPO)


def record(out: Path, logs: tuple[str, ...] = LOGS) -> None:
    """Run the commands and keep their outputs under OUT."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for name in logs:
        stem = name.split(".")[0]
        for est in ("markov", "thesis"):
            extra = ["--timeline", "10s"] if (stem == "doors" and est == "markov") else []
            _dynmap("process", str(SAMPLES / name), "-o", str(out / f"{stem}-{est}"), "--estimator", est, *extra)
    first = out / f"{logs[0].split('.')[0]}-markov" / "map.yaml"
    _dynmap("export", str(first), "-o", str(out / "export-grey"), "--grey")
    _dynmap("export", str(first), "-o", str(out / "export.mcap"), "--mcap")
    if len(logs) >= 2:
        a, b = (out / f"{n.split('.')[0]}-markov" / "map.yaml" for n in logs[:2])
        _dynmap("merge", str(a), str(b), "-o", str(out / "merge"))
        _dynmap(
            "batch",
            str(SAMPLES / logs[0]),
            str(SAMPLES / logs[1]),
            "-o",
            str(out / "batch"),
            "--jobs",
            "1",
            "--merge",
            "all",
        )
        diff = subprocess.run(
            [sys.executable, "-m", "dynmap_cli.cli", "-q", "diff", str(a), str(a), "--json"],
            cwd=REPO,
            capture_output=True,
            check=False,
        )
        (out / "diff.json").write_bytes(diff.stdout)
        (out / "diff.rc").write_text(f"{diff.returncode}\n")
    _dynmap(
        # through door_b (the doors lie in the wall at y = 2): a plan with one gate
        "plan",
        str(out / "doors-markov" / "map.yaml"),
        "--start",
        "0.5,0.5",
        "--goal",
        "2,2.8",
        "-o",
        str(out / "plan"),
    )


def _strip_timing(obj: Any) -> Any:
    """``obj`` with the timing fields blanked (``duration_s`` only where it is wall time: batch logs)."""
    if isinstance(obj, dict):
        wall = {"timing", "wall_s"} | ({"duration_s"} if "status" in obj else set())
        return {k: ("<timing>" if k in wall else _strip_timing(v)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_strip_timing(v) for v in obj]
    return obj


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _json_same(a: bytes, b: bytes) -> bool:
    try:
        return bool(_strip_timing(json.loads(a)) == _strip_timing(json.loads(b)))
    except ValueError:
        return False


def _text_lines(raw: bytes) -> list[str]:
    """The lines of a report without its timing line (in report.html it goes on to the line that ends the item)."""
    out: list[str] = []
    timing = False
    for line in raw.decode("utf-8").splitlines():
        if line.startswith(TIMING_LINES):
            timing = line.startswith("<li>") and not line.endswith("</li>")
            continue
        if timing:
            timing = not line.endswith("</li>")
            continue
        out.append(line)
    return out


def _mcap_records(path: Path) -> list[tuple[str, Any]]:
    from mcap.reader import make_reader

    out: list[tuple[str, Any]] = []
    with path.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            out.append(("message", (schema.name if schema else None, channel.topic, msg.log_time, msg.data)))
        for att in reader.iter_attachments():
            out.append(("attachment", (att.name, att.media_type, att.data)))
        for meta in reader.iter_metadata():
            out.append(("metadata", (meta.name, sorted(meta.metadata.items()))))
    return out


def _npz_same(pb: Path, pa: Path, roots: tuple[str, str]) -> bool:
    """Whether two ``.npz`` files hold the same arrays (names, dtypes, shapes, bytes), whatever their zlib level."""
    import numpy as np

    with np.load(pb, allow_pickle=False) as zb, np.load(pa, allow_pickle=False) as za:
        if zb.files != za.files:
            return False
        for k in zb.files:
            b, a = zb[k], za[k]
            if b.dtype.kind == "U" and a.dtype.kind == "U":
                b = np.char.replace(b, roots[0], roots[1])
            if b.dtype != a.dtype or b.shape != a.shape or b.tobytes() != a.tobytes():
                return False
    return True


def _same_but_timing(pb: Path, pa: Path, roots: tuple[Path, Path]) -> bool:
    """Whether two files that differ in bytes differ only in timing fields and their folder's name."""
    before, after = (str(r).encode() for r in roots)
    raw_b, raw_a = pb.read_bytes().replace(before, after), pa.read_bytes()
    if raw_b == raw_a:
        return True
    if pb.suffix == ".json":
        return _json_same(raw_b, raw_a)
    if pb.suffix in (".md", ".html"):
        return _text_lines(raw_b) == _text_lines(raw_a)
    if pb.suffix == ".npz":
        return _npz_same(pb, pa, (before.decode(), after.decode()))
    if pb.suffix == ".mcap":
        rb, ra = _mcap_records(pb), _mcap_records(pa)
        if len(rb) != len(ra):
            return False
        for (kb, vb), (ka, va) in zip(rb, ra, strict=True):
            if kb != ka:
                return False
            if vb != va and not (kb == "attachment" and vb[0] == va[0] and _json_same(vb[2], va[2])):
                return False
        return True
    return False


def compare(before: Path, after: Path) -> list[str]:
    """The relative paths whose contents differ (beyond timing fields)."""
    problems: list[str] = []
    files_b = {p.relative_to(before) for p in before.rglob("*") if p.is_file()}
    files_a = {p.relative_to(after) for p in after.rglob("*") if p.is_file()}
    for rel in sorted(files_b ^ files_a):
        problems.append(f"{rel}: only in {'before' if rel in files_b else 'after'}")
    for rel in sorted(files_b & files_a):
        pb, pa = before / rel, after / rel
        if _digest(pb) == _digest(pa):
            continue
        if _same_but_timing(pb, pa, (before, after)):
            continue
        problems.append(f"{rel}: differs")
    return problems


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "record":
        record(Path(argv[1]))
        return 0
    if len(argv) == 3 and argv[0] == "compare":
        problems = compare(Path(argv[1]), Path(argv[2]))
        for line in problems:
            print(line)
        print(f"{len(problems)} difference(s)")
        return 1 if problems else 0
    print(__doc__)
    return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
