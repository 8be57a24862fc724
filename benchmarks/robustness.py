"""``make robustness``: every file of ../shared/data/readers and ../shared/data/real through ``dynmap info``
and, where it has scans, ``dynmap process``; the outcomes as a table in docs/robustness.md.

Each is run as its own process (the command a user types), so a crash shows as what it is; an outcome
is ``ok``, or the one-line error, or ``CRASH`` with the last line of a traceback.

Then the small hostile files of ``benchmarks/hostile.py`` (a few seconds each), each under a memory
limit, with their outcome and peak RSS, into the section "Small files and bounded cost"
(``--hostile-only`` runs just those).
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import hostile
from benchmarks.scenarios import DATA, ROOT

MARKER = "<!-- outcomes -->"
END_MARKER = "<!-- /outcomes -->"
SMALL_MARKER = "<!-- small-files -->"
SMALL_END = "<!-- /small-files -->"


def replace_block(text: str, start: str, end: str, body: list[str]) -> str:
    """``text`` with what stands between the markers ``start`` and ``end`` replaced by ``body``
    (the block is appended when the markers are absent); everything else is kept."""
    block = "\n".join([start, "", *body, end])
    if start in text:
        head, _, rest = text.partition(start)
        tail = rest.partition(end)[2] if end in rest else ""
        return head + block + tail
    return text.rstrip("\n") + "\n\n" + block + "\n"


def units() -> list[Path]:
    """Every file below the two folders, and every ROS 2 bag folder (a folder with metadata.yaml)."""
    out: list[Path] = []
    for top in (DATA / "readers", DATA / "real"):
        if not top.exists():
            continue
        for p in sorted(top.rglob("*")):
            if p.is_file() or (p.is_dir() and (p / "metadata.yaml").is_file()):
                out.append(p)
    return out


def run(args: list[str], timeout: float) -> tuple[int, str, str, float]:
    t0 = time.perf_counter()
    try:
        done = subprocess.run(
            [sys.executable, "-m", "dynmap_cli.cli", *args],
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return -1, "", f"timed out after {timeout:.0f} s", time.perf_counter() - t0
    return done.returncode, done.stdout, done.stderr, time.perf_counter() - t0


def outcome(code: int, err: str) -> str:
    if code == 0:
        return "ok"
    if "Traceback" in err or "internal error" in err:
        return "CRASH " + (err.strip().splitlines() or ["?"])[-1][:160]
    line = next((x for x in err.splitlines() if x.startswith("Error:")), err.strip()[:160])
    return line.replace("Error: ", "").replace(str(DATA) + "/", "")[:200]


def main() -> None:
    """Run everything, write the table into docs/robustness.md below its marker."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    parser.add_argument(
        "--hostile-only", action="store_true", help="Only the small hostile files (benchmarks/hostile.py)."
    )
    args = parser.parse_args()
    rows = []
    crashes = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i, unit in enumerate([] if args.hostile_only else units()):
            rel = unit.relative_to(DATA).as_posix()
            code, out, err, _t = run(["info", "--json", str(unit)], 120)
            info = outcome(code, err)
            if code != 0 and "--salvage" in err:
                code_s, out_s, err_s, _t = run(["info", "--json", "--salvage", str(unit)], 120)
                if code_s == 0:
                    sv = (json.loads(out_s).get("salvage") or [{}])[0]
                    stop = f"; stopped: {sv['stopped']}" if sv.get("stopped") else "; read to the end"
                    info += f"; **with --salvage**: {sv.get('messages')} messages{stop}"
                    code, out = code_s, out_s
                else:
                    info += f"; with --salvage: {outcome(code_s, err_s)}"
            proc = "-"
            if code == 0:
                data = json.loads(out)
                if data["use"]["scan_topic"]:
                    extra = (
                        [] if data["use"]["pose_source"] else ["--fixed-frame", data["scans"][0]["frame"] or "laser"]
                    )
                    if data["format"] == "carmen":
                        extra += ["--max-urange", "20"]
                    if data.get("salvage"):
                        extra.append("--salvage")
                    code2, _o, err2, t2 = run(["-q", "process", str(unit), "-o", f"{tmp}/o{i}", *extra], 900)
                    proc = outcome(code2, err2)
                    if code2 == 0:
                        rep = json.loads((Path(tmp) / f"o{i}" / "report.json").read_text())
                        s = rep["scans"]
                        skipped = ", ".join(f"{n} {why}" for why, n in s["skipped"].items())
                        proc = f"ok: {s['used']} scans ({skipped or 'none skipped'}), {t2:.1f} s"
                        if extra:
                            proc += f" (`{' '.join(extra)}`)"
            crashes += info.startswith("CRASH") or proc.startswith("CRASH")
            rows.append(f"| `{rel}` | {info} | {proc} |")
            print(rows[-1], flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        small = hostile.rows(Path(tmp))
    doc = args.docs / "robustness.md"
    text = doc.read_text(encoding="utf-8") if doc.exists() else ""
    small_table = [
        f"Written by `make robustness` (`benchmarks/hostile.py`) on {datetime.date.today().isoformat()}: "
        f"each file built on the spot, run under `RLIMIT_AS` {hostile.AS_LIMIT >> 30} GiB.",
        "",
        "| small file | command | outcome | peak RSS | time |",
        "|---|---|---|---|---|",
        *small,
        "",
    ]
    text = replace_block(text, SMALL_MARKER, SMALL_END, small_table)
    if args.hostile_only:
        doc.write_text(text, encoding="utf-8")
        print(f"wrote {doc}: {len(small)} small-file rows")
        return
    table = [
        f"Written by `make robustness` (`benchmarks/robustness.py`) on {datetime.date.today().isoformat()}: "
        f"{len(rows)} files and ROS 2 bag folders, {crashes} crashes.",
        "",
        "| file | `dynmap info` | `dynmap process` |",
        "|---|---|---|",
        *rows,
        "",
    ]
    doc.write_text(replace_block(text, MARKER, END_MARKER, table), encoding="utf-8")
    print(f"wrote {doc}: {len(rows)} rows, {crashes} crashes")


if __name__ == "__main__":
    main()
