"""The fast paths of reading maps: libyaml for plain YAML, the own npz reader, Gamma quantiles without scipy.stats."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from dynmap_cli import bounds
from dynmap_cli.bounds import NpzArrays, load_yaml, npz_members
from dynmap_cli.core.area_posterior import rate_posterior
from dynmap_cli.errors import MapFileError
from dynmap_cli.io.mapfile import _problem, load_state


@pytest.mark.skipif(not hasattr(yaml, "CSafeLoader"), reason="PyYAML was built without libyaml")
def test_plain_yaml_takes_libyaml_and_reads_as_the_python_loader() -> None:
    text = "a: {b: [1, 2.5, null, yes, 0x10, 1e3, 2026-12-25]}\nc: 'x & y'\nd:\n  - e: f\n"
    assert bounds._loader_for("a: 1\n") is not bounds._StrictLoader
    assert bounds._loader_for(text) is bounds._StrictLoader  # an '&', even in a string, takes the Python loader
    plain = text.replace("&", "and")
    assert load_yaml(plain) == yaml.load(plain, Loader=yaml.SafeLoader)
    assert (
        bounds._loader_for("[" * 20_000) is bounds._StrictLoader
    )  # deep flow nesting: Python's recursion limit applies


def test_both_loaders_refuse_duplicate_keys_and_aliases() -> None:
    with pytest.raises(yaml.YAMLError, match="duplicate key 'a'"):
        load_yaml("a: 1\na: 2\n")  # libyaml
    with pytest.raises(yaml.YAMLError, match="duplicate key 'a'"):
        load_yaml("x: '&'\na: 1\na: 2\n")  # Python
    with pytest.raises(yaml.YAMLError, match="aliases"):
        load_yaml("a: &x 1\nb: *x\n")
    with pytest.raises(yaml.YAMLError):
        load_yaml("\n".join(" " * i + f"k{i}:" for i in range(3000)) + " 1")  # deep block nesting


def _npz(tmp_path: Path, **arrays: np.ndarray) -> Path:
    buf = io.BytesIO()
    np.savez_compressed(buf, allow_pickle=False, **arrays)
    path = tmp_path / "a.npz"
    path.write_bytes(buf.getvalue())
    return path


def test_the_npz_reader_reads_what_numpy_reads(tmp_path: Path) -> None:
    arrays = {
        "f": np.asfortranarray(np.arange(12, dtype=np.int64).reshape(3, 4)),
        "scalar": np.array(5),
        "empty": np.zeros((0, 3)),
        "text": np.array(["ab", "cde"]),
        "flags": np.array([True, False]),
        "big_endian": np.arange(5, dtype=">u4"),
        "grid": np.random.default_rng(0).random((40, 30)).astype(np.float32),
        "record": np.zeros(2, dtype=[("x", "<f4"), ("y", "<i2")]),  # another header form: numpy's parser
    }
    path = _npz(tmp_path, **arrays)
    with NpzArrays(path) as z, np.load(path) as ref:
        assert sorted(z.files) == sorted(ref.files)
        for k in ref.files:
            got = z[k]
            assert got.dtype == ref[k].dtype, k
            assert got.shape == ref[k].shape, k
            np.testing.assert_array_equal(got, ref[k])
            assert got.flags.writeable
        assert "grid" in z
        assert "nothing" not in z
        with pytest.raises(KeyError, match="nothing is not a file in the archive"):
            z["nothing"]
    assert npz_members(path)["grid"] == ((40, 30), np.dtype(np.float32))


def test_the_npz_reader_refuses_objects_and_a_damaged_member(tmp_path: Path) -> None:
    path = tmp_path / "obj.npz"
    with zipfile.ZipFile(path, "w") as zf, zf.open("o.npy", "w") as f:
        np.lib.format.write_array(f, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with NpzArrays(path) as z, pytest.raises(ValueError, match="Python objects"):
        z["o"]
    stored = tmp_path / "stored.npz"
    with zipfile.ZipFile(stored, "w", compression=zipfile.ZIP_STORED) as zf, zf.open("grid.npy", "w") as f:
        np.lib.format.write_array(f, np.arange(1000.0))
    raw = bytearray(stored.read_bytes())
    raw[400] ^= 0xFF  # inside the stored array data: only the CRC notices
    stored.write_bytes(bytes(raw))
    with NpzArrays(stored) as z, pytest.raises(zipfile.BadZipFile) as err:
        z["grid"]
    assert _problem(err.value) == "member 'grid.npy' is damaged: its CRC-32 does not match"
    assert _problem(KeyError("geometry is not a file in the archive")) == "the member 'geometry' is missing"


def test_a_statistics_file_without_its_geometry_names_the_missing_member(tmp_path: Path) -> None:
    path = _npz(tmp_path, version=np.array(2))
    with pytest.raises(MapFileError, match="cannot read the map statistics"):
        load_state(path)


def test_rate_intervals_are_scipy_stats_gamma_quantiles() -> None:
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(3)
    n = np.concatenate([rng.integers(0, 500, 2000).astype(np.float64), [0.0, 1.0]])
    t = np.concatenate([rng.uniform(1, 1e5, 2000), [0.0, 10.0]])
    phi = rng.uniform(1.0, 3.0, n.size)
    med, lo, hi = rate_posterior(n, t, phi=phi)
    shape = n / phi + 0.5
    lo_q = (1 - 0.9) / 2  # the quantiles rate_posterior asks for at its level 0.9
    for got, q in ((med, 0.5), (lo, lo_q), (hi, 1 - lo_q)):
        want = np.where(t > 0, stats.gamma.ppf(q, shape) * (phi / np.where(t > 0, t, 1.0)), np.nan)
        np.testing.assert_array_equal(got, want)
