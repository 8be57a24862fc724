"""Small hostile files, built on the spot, and the command that reads each under a memory limit.

``tests/test_bounds.py`` asserts on them; ``make robustness`` (``benchmarks/robustness.py``) runs the
fast ones and writes their outcomes (the one-line error, the peak RSS) into docs/robustness.md.
Each file is small on disk and would cost gigabytes if read without its bound.
"""

from __future__ import annotations

import bz2
import gzip
import os
import struct
import subprocess
import sys
import time
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_bags"
#: address space of the child (``RLIMIT_AS``): a safety net; the bound asserted is the peak RSS
AS_LIMIT = 3 << 30

# The peak is the VmHWM of the child's own memory map: ru_maxrss would keep the peak of the process
# it was forked from (Linux carries it across exec), which is the size of the test runner.
CHILD = """
import resource, sys
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
from dynmap_cli.cli import main

def peak_kb():
    try:
        with open("/proc/self/status") as f:
            return next(int(x.split()[1]) for x in f if x.startswith("VmHWM:"))
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

try:
    main(sys.argv[2:], prog_name="dynmap")
finally:
    print(f"PEAK_RSS_KB {peak_kb()}", file=sys.stderr)
"""


def run_limited(*args: object, limit: int = AS_LIMIT) -> tuple[int, str, str, int]:
    """``dynmap ARGS`` in a child process under ``RLIMIT_AS``: exit code, stdout, stderr, peak RSS (bytes).

    The stderr returned lacks the child's last line, which carries its peak RSS.
    """
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(limit), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        check=False,
    )
    lines = done.stderr.rstrip("\n").splitlines()
    if not lines or not lines[-1].startswith("PEAK_RSS_KB"):
        return done.returncode, done.stdout, done.stderr, -1
    return done.returncode, done.stdout, "\n".join(lines[:-1]), int(lines[-1].split()[1]) * 1024


# -- builders ---------------------------------------------------------------------------------------

#: nine levels of ten aliases each: 10**9 items once expanded
LAUGHS = "l0: &l0 lol\n" + "".join(f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 10)}]\n" for i in range(1, 10))


def pgm(path: Path, w: int = 8, h: int = 8) -> Path:
    """A small all-free PGM."""
    path.write_bytes(b"P5\n%d %d\n255\n" % (w, h) + bytes([254]) * (w * h))
    return path


def map_yaml(folder: Path, body: str, image: str = "map.pgm") -> Path:
    """``folder/map.yaml`` with ``image:`` and ``body``; a small PGM is written when the image is missing."""
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / image).exists():
        pgm(folder / image)
    path = folder / "map.yaml"
    path.write_text(f"image: {image}\n{body}", encoding="utf-8")
    return path


def laughs_map(folder: Path, key: str) -> Path:
    """A map YAML whose ``key`` is a billion-laughs alias."""
    rest = {"resolution": "0.05", "origin": "[0, 0, 0]"}
    rest.pop(key, None)
    return map_yaml(folder, LAUGHS + "".join(f"{k}: {v}\n" for k, v in rest.items()) + f"{key}: *l9\n")


def big_png(path: Path, w: int, h: int) -> Path:
    """A real PNG of ``w x h`` grey pixels (all zero) whose IDAT is compressed zeros: small on disk."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    comp = zlib.compressobj(9)
    row = bytes(w + 1)  # filter byte 0, then the row
    idat = b"".join(comp.compress(row) for _ in range(h)) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path


def zip_bomb_npz(path: Path, side: int = 8000) -> Path:
    """An npz whose ``state_data`` declares ``side x side`` int8 cells, all there as compressed zeros."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, arr in (("version", np.int64(2)), ("geometry", np.array([0.05, 0, 0, side, side], np.float64))):
            with z.open(f"{name}.npy", "w") as f:
                np.lib.format.write_array(f, np.asarray(arr))
        with z.open("state_data.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "|i1", "fortran_order": False, "shape": (side, side)})
            block = bytes(1 << 22)
            for _ in range(side * side // len(block) + 1):
                f.write(block)
    return path


def huge_line_gz(path: Path, mib: int = 1152) -> Path:
    """A CARMEN ``.log.gz`` whose second line is ``mib`` MiB long (gzip members of 16 MiB, concatenated)."""
    member = gzip.compress(b"1" * (1 << 24), 9)
    path.write_bytes(gzip.compress(b"PARAM laser_front_laser_fov 180\nFLASER 3 ", 9) + member * (mib // 16))
    return path


def _record(fields: dict[str, bytes], data: bytes) -> bytes:
    header = b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields.items())
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(data)) + data


def bz2_bomb_bag(path: Path, declared: int) -> Path:
    """A ROS 1 bag without an index: its bag header, then one bz2 chunk of 1 GiB of zeros in about 3 KB.

    ``declared`` is the chunk's ``size`` field (its uncompressed size as the header claims it).
    """
    bomb = bz2.compress(bytes(1 << 24), 9) * 64
    fields = {"op": b"\x03", "index_pos": struct.pack("<Q", 0), "conn_count": b"\0" * 4, "chunk_count": b"\0" * 4}
    head = _record(fields, b"")
    head = head[:-4] + struct.pack("<I", 4096 - len(head)) + b" " * (4096 - len(head))
    chunk = _record({"op": b"\x05", "compression": b"bz2", "size": struct.pack("<I", declared)}, bomb)
    path.write_bytes(b"#ROSBAG V2.0\n" + head + chunk)
    return path


def robotlaser_log(path: Path, reach: float, lines: int) -> Path:
    """CARMEN ``ROBOTLASER1`` lines whose 181 beams reach from ``reach`` / 2 to ``reach`` m (a far
    wall seen at a slant; the laser's own max range 200 m), spread evenly so they are no repeated cap."""
    rows = []
    ranges = " ".join(f"{reach * (0.5 + 0.5 * j / 180):.2f}" for j in range(181))
    for i in range(lines):
        pose = f"{i * 0.1:.2f} 0 0"
        rows.append(
            f"ROBOTLASER1 0 -1.5708 3.14159 0.01745 200 0.01 0 181 {ranges} 0 {pose} {pose} 0 0 0 0 0 "
            f"{100 + i * 0.1:.3f} host {100 + i * 0.1:.3f}"
        )
    path.write_text("\n".join(rows) + "\n", encoding="ascii")
    return path


# -- the cases make robustness runs ------------------------------------------------------------------


def cases(tmp: Path) -> list[tuple[str, Callable[[], list[object]]]]:
    """(description, build) pairs; ``build`` writes the file(s) below ``tmp`` and returns dynmap's arguments."""

    def laughs() -> list[object]:
        return ["areas", laughs_map(tmp / "laughs", "resolution")]

    def laughs_config() -> list[object]:
        cfg = tmp / "laughs.yaml"
        cfg.write_text(LAUGHS + "estimator: *l9\n", encoding="utf-8")
        return ["process", SAMPLES / "box_removed.bag", "-o", tmp / "o1", "--config", cfg]

    def npz() -> list[object]:
        folder = tmp / "npz"
        path = map_yaml(folder, "resolution: 0.05\norigin: [0, 0, 0]\nstats: map.stats.npz\n")
        zip_bomb_npz(folder / "map.stats.npz")
        return ["areas", path]

    def png() -> list[object]:
        folder = tmp / "png"
        folder.mkdir()
        big_png(folder / "map.png", 12_500, 12_000)
        return ["areas", map_yaml(folder, "resolution: 0.05\norigin: [0, 0, 0]\n", image="map.png")]

    def png_import() -> list[object]:
        return ["process", SAMPLES / "box_removed.bag", "-o", tmp / "o2", "--import", tmp / "png" / "map.yaml"]

    def pgm_header() -> list[object]:
        folder = tmp / "pgm"
        folder.mkdir()
        (folder / "map.pgm").write_bytes(b"P5\n100000 100000\n255\n" + bytes(100))
        return ["areas", map_yaml(folder, "resolution: 0.05\norigin: [0, 0, 0]\n")]

    def gz() -> list[object]:
        return ["info", huge_line_gz(tmp / "huge.log.gz")]

    def bag() -> list[object]:
        return ["info", "--salvage", bz2_bomb_bag(tmp / "bomb.bag", 1_000_000)]

    def indexed_bag() -> list[object]:
        return ["info", indexed_bz2_bomb_bag(tmp / "ibomb.bag")]

    def far() -> list[object]:
        return ["process", robotlaser_log(tmp / "far.log", 165.0, 30), "-o", tmp / "o3"]

    return [
        ("1 KB map.yaml, billion-laughs alias in `resolution`", laughs),
        ("config file, billion-laughs alias in `estimator`", laughs_config),
        ("zip-bomb map.stats.npz (64 M cells of zeros in 70 KB)", npz),
        ("PNG of 12500 x 12000 = 150 M pixels (150 KB), `areas`", png),
        ("the same PNG as `process --import`", png_import),
        ("PGM header claiming 100000 x 100000", pgm_header),
        ("1 MB .log.gz holding a 1.1 GiB line", gz),
        ("/dev/zero as a log", lambda: ["info", "/dev/zero"]),
        ("7 KB ROS 1 bag, bz2 chunk of 1 GiB declaring 1 MB, `--salvage`", bag),
        ("7 KB indexed ROS 1 bag, bz2 chunk of 1 GiB", indexed_bag),
        ("33 KB CARMEN log whose scans reach 165 m", far),
    ]


def rows(tmp: Path) -> list[str]:
    """One markdown table row per case: what, command, outcome, peak RSS, time."""
    out = []
    for what, build in cases(tmp):
        args = build()
        t0 = time.perf_counter()
        code, stdout, err, peak = run_limited(*args)
        wall = time.perf_counter() - t0
        line = next((x for x in err.splitlines() if x.startswith("Error:")), "")
        if code == 0:
            skipped = [x.strip() for x in stdout.splitlines() + err.splitlines() if "skipped chunk" in x]
            result = "exit 0" + (f"; {skipped[0]}" if skipped else "")
        elif "internal error" in err or "Traceback" in err or not line:
            result = f"**FAILED** (exit {code}) {(err.strip().splitlines() or ['?'])[-1][:160]}"
        else:
            result = f"exit {code}: `{line.replace(str(tmp) + '/', '')[:320]}`"
        cmd = " ".join(str(a).replace(str(tmp) + "/", "").replace(str(ROOT) + "/", "") for a in args)
        mb = f"{peak / 2**20:.0f} MB" if peak >= 0 else "?"
        out.append(f"| {what} | `dynmap {cmd}` | {result} | {mb} | {wall:.1f} s |")
        print(out[-1], flush=True)
    return out


def indexed_bz2_bomb_bag(path: Path) -> Path:
    """A whole, indexed ROS 1 bag (one std_msgs/String) whose bz2 chunk holds 1 GiB of zeros."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    src = path.with_suffix(".src.bag")
    w = Writer(src)
    w.set_compression(Writer.CompressionFormat.BZ2)
    with w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        msg = store.types["std_msgs/msg/String"](data="hello")
        w.write(conn, 1_000_000_000, store.serialize_ros1(msg, "std_msgs/msg/String"))
    raw = bytearray(src.read_bytes())
    src.unlink()
    pos = 13 + 4096  # the first chunk record, after the magic line and the padded bag header
    hlen = struct.unpack_from("<I", raw, pos)[0]
    dpos = pos + 4 + hlen
    dlen = struct.unpack_from("<I", raw, dpos)[0]
    bomb = bz2.compress(bytes(1 << 24), 9) * 64
    at = raw.index(b"index_pos=") + len(b"index_pos=")
    struct.pack_into("<Q", raw, at, struct.unpack_from("<Q", raw, at)[0] + len(bomb) - dlen)
    raw[dpos : dpos + 4 + dlen] = struct.pack("<I", len(bomb)) + bomb
    path.write_bytes(bytes(raw))
    return path
