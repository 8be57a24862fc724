"""Hypothesis fuzzing of the readers of text and image inputs: only a DynmapError, or success."""

from __future__ import annotations

import contextlib
import gzip
import os
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dynmap_cli.bags import open_bag
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.images import read_image
from dynmap_cli.io.mapfile import load_map, read_map_yaml
from tests.conftest import SAMPLES

#: more examples: DYNMAP_FUZZ_EXAMPLES=3000 make pytest
SETTINGS = settings(
    max_examples=int(os.environ.get("DYNMAP_FUZZ_EXAMPLES", "150")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)

CARMEN = (
    "PARAM robot_front_laser_max 50.0\n"
    "ODOM 0.0 0.0 0.0 0 0 0 1.0 host 1.0\n"
    "FLASER 5 1.0 1.0 1.0 1.0 1.0 0.0 0.0 0.0 0.0 0.0 0.0 0 0 0 1.0 host 1.0\n"
    "ROBOTLASER1 0 -1.57 3.14 0.785 50.0 0.0 0 5 1 2 3 4 5 0 0 0 0 0 0 0 0 0 0 0 0 1.1 host 1.1\n"
    "FLASER 3 2.0 nan inf 1.0 1.0 0.1 1.0 1.0 0.1 0 0 0 1.2 host 1.2\n"
)
YAML = (
    "image: map.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\n"
    "free_thresh: 0.196\nwidth: 2\nheight: 2\ndynamic: [0,1,2,3]\ndynamic_trend: [1,0,-1,1]\n"
)
PGM = b"P5\n2 2\n255\n\x00\x80\xfe\xff"


def _mutate(data: bytes, edits: list[tuple[int, int]], cut: int | None) -> bytes:
    out = bytearray(data)
    for pos, value in edits:
        if out:
            out[pos % len(out)] = value
    return bytes(out[:cut] if cut is not None else out)


def _read_carmen(data: bytes, gz: bool) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("log.log.gz" if gz else "log.log")
        path.write_bytes(gzip.compress(data) if gz else data)
        try:
            with open_bag(path) as bag:
                bag.topics  # noqa: B018
                for _ in bag.raw():
                    pass
                sel = bag.selection()
                if not sel.problems:
                    for _ in bag.records():
                        pass
        except DynmapError:
            pass


@SETTINGS
@given(st.binary(max_size=400), st.booleans())
def test_carmen_arbitrary_bytes(data: bytes, gz: bool) -> None:
    _read_carmen(data, gz)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=8), st.none() | st.integers(0, 400))
def test_carmen_mutated(edits: list[tuple[int, int]], cut: int | None) -> None:
    _read_carmen(_mutate(CARMEN.encode(), edits, cut), gz=False)


@SETTINGS
@given(st.lists(st.sampled_from(CARMEN.split()) | st.text(max_size=6), max_size=40))
def test_carmen_shuffled_words(words: list[str]) -> None:
    text = "FLASER " + " ".join(words) + "\n"
    _read_carmen(text.encode("utf-8", "replace"), gz=False)


def _load_yaml(yaml_bytes: bytes, image: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "map.yaml").write_bytes(yaml_bytes)
        (folder / "map.pgm").write_bytes(image)
        try:
            read_map_yaml(folder / "map.yaml")
            load_map(folder / "map.yaml")
        except DynmapError:
            pass


@SETTINGS
@given(st.binary(max_size=300))
def test_map_yaml_arbitrary_bytes(data: bytes) -> None:
    _load_yaml(data, PGM)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=6), st.none() | st.integers(0, 250))
def test_map_yaml_mutated(edits: list[tuple[int, int]], cut: int | None) -> None:
    _load_yaml(_mutate(YAML.encode(), edits, cut), PGM)


@SETTINGS
@given(st.binary(max_size=200))
def test_pgm_ppm_arbitrary_bytes(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("m.pgm", "m.ppm"):
            path = Path(tmp) / name
            path.write_bytes(data)
            with contextlib.suppress(DynmapError):
                read_image(path)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 10**7), st.integers(0, 255)), max_size=6), st.none() | st.integers(0, 4000))
def test_map_images_mutated(edits: list[tuple[int, int]], cut: int | None) -> None:
    ppm = b"P6\n4 3\n255\n" + bytes(range(36))
    pgm = b"P5\n4 3\n255\n" + bytes(range(12))
    with tempfile.TemporaryDirectory() as tmp:
        for suffix, data in ((".ppm", ppm), (".pgm", pgm)):
            path = Path(tmp) / f"m{suffix}"
            path.write_bytes(_mutate(data, edits, cut))
            with contextlib.suppress(DynmapError):
                read_image(path)


_WRITTEN: dict[str, bytes] = {}


def _written_map() -> dict[str, bytes]:
    """map.yaml and map.ppm of a real processed map (made once)."""
    if not _WRITTEN:
        from dynmap_cli.commands.process import process
        from dynmap_cli.config import build_config

        with tempfile.TemporaryDirectory() as tmp:
            process([SAMPLES / "box_removed.bag"], Path(tmp) / "o", build_config(end=3.0, trend=True, time=True))
            for name in ("map.yaml", "map.ppm"):
                _WRITTEN[name] = (Path(tmp) / "o" / name).read_bytes()
    return _WRITTEN


@SETTINGS
@given(
    st.lists(st.tuples(st.integers(0, 10**7), st.integers(0, 255)), max_size=6),
    st.none() | st.integers(0, 10**6),
    st.booleans(),
)
def test_a_written_map_mutated(edits: list[tuple[int, int]], cut: int | None, image: bool) -> None:
    files = dict(_written_map())
    key = "map.ppm" if image else "map.yaml"
    files[key] = _mutate(files[key], edits, cut)
    with tempfile.TemporaryDirectory() as tmp:
        for name, data in files.items():
            (Path(tmp) / name).write_bytes(data)
        with contextlib.suppress(DynmapError):
            load_map(Path(tmp) / "map.yaml")


def test_carmen_infinite_and_nan_fields_are_errors(tmp_path: Path) -> None:
    """Found by the fuzzer: an ``inf`` where an integer or a stamp belongs."""
    import pytest

    for line in (
        "FLASER inf 1 1 1 1 1 1 1 1 1 1 1 1 host 1.0",
        "FLASER 1 1.0 0 0 0 0 0 0 host inf",
        "ODOM 0 0 0 0 0 0 nan host nan",
    ):
        path = tmp_path / "x.log"
        path.write_text(line + "\n")
        with pytest.raises(DynmapError), open_bag(path) as bag:
            list(bag.records(topics={t.name for t in bag.topics}))
