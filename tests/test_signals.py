"""SIGTERM and SIGINT during ``process``: prompt exit, no partial output, earlier output intact."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.io.report import write_reports
from dynmap_cli.replay import Replay
from tests.conftest import SAMPLES


def _earlier(tmp_path: Path) -> tuple[Path, bytes]:
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["-q", "process", str(SAMPLES / "box_placed"), "-o", str(out), "--end", "5"])
    assert result.exit_code == 0, result.stderr
    return out, (out / "map.yaml").read_bytes()


def _no_partial(tmp_path: Path) -> None:
    assert not [p for p in tmp_path.iterdir() if ".partial-" in p.name or ".old-" in p.name]


@pytest.mark.parametrize(
    ("sig", "code", "word"), [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")]
)
def test_signal_while_replaying(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sig: int, code: int, word: str
) -> None:
    out, before = _earlier(tmp_path)
    feed = Replay.feed

    def feed_then_signal(self: Any, records: Any) -> Iterator[Any]:
        for k, item in enumerate(feed(self, records)):
            if k == 50:
                os.kill(os.getpid(), sig)
            yield item

    monkeypatch.setattr(Replay, "feed", feed_then_signal)
    result = CliRunner().invoke(main, ["-q", "process", str(SAMPLES / "box_placed"), "-o", str(out), "--overwrite"])
    assert result.exit_code == code
    assert word in result.stderr
    assert (out / "map.yaml").read_bytes() == before
    _no_partial(tmp_path)


def test_sigterm_while_writing_removes_the_temporary_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out, before = _earlier(tmp_path)
    write = write_reports

    def write_then_signal(folder: Path, *args: Any, **kwargs: Any) -> Any:
        assert ".partial-" in folder.name
        (folder / "half-written").write_text("x")
        os.kill(os.getpid(), signal.SIGTERM)
        return write(folder, *args, **kwargs)

    monkeypatch.setattr("dynmap_cli.mapping.folder.write_reports", write_then_signal)
    result = CliRunner().invoke(main, ["-q", "process", str(SAMPLES / "box_placed"), "-o", str(out), "--overwrite"])
    assert result.exit_code == 143
    assert (out / "map.yaml").read_bytes() == before
    assert not (out / "half-written").exists()
    _no_partial(tmp_path)


def test_the_previous_sigterm_handler_comes_back() -> None:
    before = signal.getsignal(signal.SIGTERM)
    CliRunner().invoke(main, ["--version"])
    result = CliRunner().invoke(main, ["info", str(SAMPLES / "doors.mcap"), "--json"])
    assert result.exit_code == 0
    assert signal.getsignal(signal.SIGTERM) == before


def test_a_full_disk_leaves_nothing_and_keeps_the_earlier_output(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    import numpy as np

    out, before = _earlier(tmp_path)

    def full(*_a: Any, **_k: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    # the statistics file's arrays are written by numpy's array writer (io/mapfile.write_npz): the disk fills there
    monkeypatch.setattr(np.lib.format, "write_array", full)
    result = CliRunner().invoke(main, ["process", str(SAMPLES / "box_placed"), "-o", str(out), "--overwrite"])
    assert result.exit_code == 2
    assert "No space left on device" in result.output
    assert str(out) in result.output
    assert (out / "map.yaml").read_bytes() == before
    _no_partial(tmp_path)


def test_an_output_that_cannot_be_a_folder(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for target in (blocker, blocker / "out"):
        result = CliRunner().invoke(main, ["process", str(SAMPLES / "box_placed"), "-o", str(target)])
        assert result.exit_code == 2
        assert result.output.startswith("Error: ")
        assert "file" in result.output
    assert blocker.read_text() == "x"
