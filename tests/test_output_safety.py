"""Outputs never destroy inputs or files dynmap did not write; locks, recovery, umask; batch results are true.

docs/robustness.md, "Outputs, overwrites and batches": one test (or more) per case.
"""

from __future__ import annotations

import fcntl
import gzip
import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.io.outdir import MANIFEST, read_manifest
from tests.conftest import ROOT, SAMPLES

CARMEN = """# a tiny CARMEN log
PARAM robot_front_laser_max 50.0
ODOM 0.0 0.0 0.0 0 0 0 1.0 host 1.0
FLASER 5 1.0 1.0 1.0 1.0 1.0 0.0 0.0 0.0 0.0 0.0 0.0 0 0 0 1.0 host 1.0
"""


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, ["-q", *args])
    return result.exit_code, result.output


def tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def carmen(path: Path, extra: str = "") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(path, "wt") as f:
        f.write(CARMEN + extra)
    return path


def second_scan() -> str:
    return "FLASER 5 2.0 2.0 2.0 2.0 2.0 0.0 0.0 0.0 0.0 0.0 0.0 0 0 0 2.0 host 2.0\n"


@pytest.fixture
def bags(tmp_path: Path) -> Path:
    """``bags/run`` (a ROS 2 bag folder) and ``bags/box.bag``."""
    root = tmp_path / "bags"
    root.mkdir()
    shutil.copytree(SAMPLES / "walking", root / "run")
    shutil.copy(SAMPLES / "box_removed.bag", root / "box.bag")
    return root


# --- data loss ------------------------------------------------------------------------------


def test_batch_never_writes_into_or_over_its_inputs(bags: Path) -> None:
    before = tree(bags)
    for args in (
        [str(bags), "-o", str(bags)],
        [str(bags / "run"), "-o", str(bags)],
        [str(bags), "-o", str(bags / "run")],
        [str(bags / "run"), "-o", str(bags / "run" / "maps")],
        ["--overwrite", str(bags), "-o", str(bags)],
    ):
        code, out = run("batch", *args)
        assert code == 2, (args, out)
        assert out.startswith("Error: "), out
        assert "input" in out, out
    assert tree(bags) == before


def test_batch_with_a_relative_output_inside_its_input_leaves_it_out(
    bags: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (bags / "box.bag").unlink()
    carmen(bags / "t.log.gz")
    shutil.rmtree(bags / "run")
    monkeypatch.chdir(bags.parent)
    code, out = run("batch", "bags", "-o", "bags/maps")
    assert code == 0, out
    code, out = run("batch", "bags", "-o", "bags/maps")  # the maps are not taken for logs
    assert code == 0, out
    assert json.loads((bags / "maps" / "batch.json").read_text())["counts"] == {"ok": 0, "skipped": 1, "failed": 0}


def test_process_refuses_an_output_that_is_holds_or_lies_in_its_input(bags: Path) -> None:
    before = tree(bags)
    run_ = bags / "run"
    for out in (run_, run_ / "maps", bags):
        code, text = run("process", str(run_), "-o", str(out), "--overwrite")
        assert code == 2, text
        assert "input" in text
    code, text = run("process", str(bags / "box.bag"), "-o", str(bags), "--overwrite")
    assert code == 2
    assert "holds the input" in text
    assert tree(bags) == before


def test_export_into_the_maps_own_folder_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "m"
    assert run("process", str(SAMPLES / "box_placed"), "-o", str(out), "--end", "3")[0] == 0
    before = tree(out)
    code, text = run("export", str(out / "map.yaml"), "-o", str(out), "--overwrite", "--grey")
    assert code == 2
    assert "holds the input" in text
    assert tree(out) == before
    assert (out / "map.stats.npz").exists()


def test_overwrite_replaces_only_what_dynmap_wrote(tmp_path: Path) -> None:
    log = carmen(tmp_path / "t.log.gz")
    out = tmp_path / "o"
    assert run("process", str(log), "-o", str(out))[0] == 0
    listed = read_manifest(out)
    assert listed is not None
    assert "map.yaml" in listed
    assert "figures/coverage.png" in listed
    (out / "figures" / "mine.txt").write_text("my notes")
    code, text = run("process", str(log), "-o", str(out), "--overwrite")
    assert code == 2
    assert "figures/mine.txt is not one of its files" in text
    assert (out / "figures" / "mine.txt").read_text() == "my notes"
    (out / "figures" / "mine.txt").unlink()
    assert run("process", str(log), "-o", str(out), "--overwrite")[0] == 0
    # a folder dynmap did not write (no manifest) is never replaced
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "a.txt").write_text("x")
    for cmd in (
        ["process", str(log), "-o", str(theirs), "--overwrite"],
        ["export", str(out / "map.yaml"), "-o", str(theirs), "--overwrite"],
        ["merge", str(out / "map.yaml"), "-o", str(theirs), "--overwrite"],
    ):
        code, text = run(*cmd)
        assert code == 2, text
        assert f"no {MANIFEST}" in text
        assert "a.txt" in text
    assert tree(theirs) == {"a.txt": b"x"}


def test_report_never_replaces_a_file_dynmap_did_not_write(tmp_path: Path) -> None:
    log = carmen(tmp_path / "t.log.gz")
    out = tmp_path / "o"
    assert run("process", str(log), "-o", str(out))[0] == 0
    assert run("report", str(out / "map.yaml"))[0] == 0  # its own folder: dynmap's files
    other = tmp_path / "other"
    other.mkdir()
    (other / "report.md").write_text("my report")
    code, text = run("report", str(out / "map.yaml"), "-o", str(other))
    assert code == 2
    assert "report.md: exists and dynmap did not write it" in text
    assert tree(other) == {"report.md": b"my report"}
    (other / "report.md").unlink()
    assert run("report", str(out / "map.yaml"), "-o", str(other))[0] == 0
    assert "report.md" in (read_manifest(other) or set())


@pytest.mark.parametrize("target", [".", "..", "./", "sub/.."])
def test_dot_outputs_are_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, target: str) -> None:
    log = carmen(tmp_path / "logs" / "t.log.gz")
    work = tmp_path / "work"
    (work / "sub").mkdir(parents=True)
    monkeypatch.chdir(work)
    for cmd in (["process", str(log)], ["batch", str(log)], ["export", str(log)], ["merge", str(log)]):
        code, text = run(*cmd, "-o", target, "--overwrite")
        assert code == 2, (cmd, text)
        assert "cannot be the current folder" in text, (cmd, text)
        assert "internal error" not in text
    assert sorted(p.name for p in work.iterdir()) == ["sub"]


def test_a_second_run_on_a_locked_output_is_refused(tmp_path: Path) -> None:
    log = carmen(tmp_path / "t.log.gz")
    out = tmp_path / "o"
    with (tmp_path / ".o.lock").open("w") as held:  # what a running dynmap holds
        fcntl.flock(held, fcntl.LOCK_EX)
        for cmd in (["process", str(log)], ["batch", str(log)]):
            code, text = run(*cmd, "-o", str(out))
            assert code == 2
            assert "another dynmap run is writing this output" in text
        assert not out.exists()
    assert run("process", str(log), "-o", str(out))[0] == 0
    assert not (tmp_path / ".o.lock").exists()


def test_two_concurrent_runs_on_one_output(tmp_path: Path) -> None:
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "dynmap_cli.cli", "-q", "process", str(SAMPLES / "walking"), "-o", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    first = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    lock = tmp_path / ".o.lock"
    for _ in range(1200):
        if lock.exists() and lock.read_text().strip():  # the pid is written once the lock is held
            break
        time.sleep(0.05)
    first.send_signal(signal.SIGSTOP)  # holds the lock, paused, while the second run starts
    try:
        second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, check=False)
    finally:
        first.send_signal(signal.SIGCONT)
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert second.returncode == 2
    assert "another dynmap run is writing this output" in second.stderr


def _earlier_output(tmp_path: Path) -> tuple[Path, Path, dict[str, bytes]]:
    log = carmen(tmp_path / "t.log.gz")
    out = tmp_path / "o"
    assert run("process", str(log), "-o", str(out))[0] == 0
    return log, out, tree(out)


def test_a_stop_between_the_renames_is_undone(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="dynmap")
    log, out, before = _earlier_output(tmp_path)
    out.rename(tmp_path / ".o.old-abc123")  # the first rename happened, the new folder was lost
    code, text = run("process", str(log), "-o", str(out))
    assert code == 2  # the earlier output is back, and this run has no --overwrite
    assert "not empty" in text
    assert tree(out) == before
    assert "restored the earlier output" in caplog.text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o", "t.log.gz"]


def test_a_stop_between_the_renames_is_finished(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="dynmap")
    log, out, before = _earlier_output(tmp_path)
    shutil.copytree(out, tmp_path / ".o.partial-xyz789")  # complete: it has its manifest
    (tmp_path / ".o.partial-xyz789" / "map.png").write_bytes(b"new")
    (tmp_path / ".o.partial-xyz789" / MANIFEST).touch()
    out.rename(tmp_path / ".o.old-xyz789")
    assert run("process", str(log), "-o", str(out), "--overwrite")[0] == 0
    assert "finished the replacement" in caplog.text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o", "t.log.gz"]
    assert tree(out).keys() == before.keys()


def test_a_killed_runs_partial_folder_is_cleaned(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="dynmap")
    log, out, _before = _earlier_output(tmp_path)
    (tmp_path / ".o.partial-k1ll3d").mkdir()
    (tmp_path / ".o.partial-k1ll3d" / "map.ppm").write_bytes(b"half")
    (tmp_path / ".o.partial-k1ll3d.keep").mkdir()  # not dynmap's name pattern: left alone
    assert run("process", str(log), "-o", str(out), "--overwrite")[0] == 0
    assert "removed .o.partial-k1ll3d" in caplog.text
    assert sorted(p.name for p in tmp_path.iterdir()) == [".o.partial-k1ll3d.keep", "o", "t.log.gz"]


@pytest.fixture
def umask022() -> Iterator[None]:
    old = os.umask(0o022)
    yield
    os.umask(old)


@pytest.mark.usefixtures("umask022")
def test_outputs_get_the_users_umask(tmp_path: Path) -> None:
    log = carmen(tmp_path / "logs" / "t.log.gz")
    assert run("process", str(log), "-o", str(tmp_path / "o"))[0] == 0
    assert run("batch", str(log), "-o", str(tmp_path / "b"))[0] == 0
    assert run("export", str(tmp_path / "o" / "map.yaml"), "-o", str(tmp_path / "e"), "--grey")[0] == 0
    for folder in (tmp_path / "o", tmp_path / "b", tmp_path / "b" / "t", tmp_path / "e", tmp_path / "o" / "figures"):
        assert folder.stat().st_mode & 0o777 == 0o755, folder
    for f in (tmp_path / "o" / "map.yaml", tmp_path / "b" / "batch.json", tmp_path / "e" / "map.pgm"):
        assert f.stat().st_mode & 0o777 == 0o644, f


# --- batch results --------------------------------------------------------------------------


def _status(out: Path) -> dict[str, str]:
    return {e["name"]: e["status"] for e in json.loads((out / "batch.json").read_text())["logs"]}


def test_resume_counts_only_the_same_log_with_the_same_options(tmp_path: Path) -> None:
    log = carmen(tmp_path / "logs" / "t.log.gz")
    out = tmp_path / "out"
    assert run("batch", str(log), "-o", str(out))[0] == 0
    assert run("batch", str(log), "-o", str(out))[0] == 0
    assert _status(out) == {"t": "skipped"}
    assert run("batch", str(log), "-o", str(out), "--resolution", "0.1")[0] == 0
    assert _status(out) == {"t": "ok"}  # other options: processed again
    carmen(log, second_scan())  # other content at the same path
    assert run("batch", str(log), "-o", str(out), "--resolution", "0.1")[0] == 0
    assert _status(out) == {"t": "ok"}
    report = json.loads((out / "t" / "report.json").read_text())
    assert report["input_files"][0]["path"] == str(log.resolve())
    assert report["input_files"][0]["size"] == log.stat().st_size


def test_names_are_stable_when_logs_are_added(tmp_path: Path) -> None:
    first = carmen(tmp_path / "day1" / "run.log.gz")
    out = tmp_path / "out"
    assert run("batch", str(first), "-o", str(out), "--merge", "fleet")[0] == 0
    second = carmen(tmp_path / "day2" / "run.log.gz", second_scan())
    code, text = run("batch", str(second), str(first), "-o", str(out), "--merge", "fleet")
    assert code == 0, text
    data = json.loads((out / "batch.json").read_text())
    by_input = {e["input"]: (e["name"], e["status"]) for e in data["logs"]}
    assert by_input[str(first)] == ("run", "skipped")  # the earlier log keeps its folder
    name, status = by_input[str(second)]
    assert name.startswith("run-")  # the new one is processed, into its own folder
    assert status == "ok"
    merged = json.loads((out / "fleet" / "report.json").read_text())
    assert sorted(s["inputs"][0] for s in merged["sessions"]) == sorted([str(first), str(second)])


def test_merge_name_of_a_log_or_batch_json_is_refused_up_front(tmp_path: Path) -> None:
    log = carmen(tmp_path / "logs" / "fleet.log.gz")
    for name in ("fleet", "FLEET", "batch.json"):
        code, text = run("batch", str(log), "-o", str(tmp_path / "out"), "--merge", name)
        assert code == 2
        assert f"--merge '{name}'" in text
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_a_foreign_batch_json_is_not_replaced(tmp_path: Path) -> None:
    log = carmen(tmp_path / "logs" / "t.log.gz")
    out = tmp_path / "out"
    out.mkdir()
    (out / "batch.json").write_text('{"mine": 1}')
    code, text = run("batch", str(log), "-o", str(out))
    assert code == 2
    assert "batch.json: exists and dynmap did not write it" in text
    assert (out / "batch.json").read_text() == '{"mine": 1}'


def test_a_text_log_that_is_not_carmen_is_skipped_with_a_note(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    carmen(logs / "t.log.gz")
    (logs / "syslog.log").write_text("Dec 15 kernel: started\n" * 20)
    result = CliRunner().invoke(main, ["batch", str(logs), "-o", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "out" / "batch.json").read_text())
    assert [e["name"] for e in data["logs"]] == ["t"]
    assert data["counts"]["failed"] == 0
    assert any("syslog.log: skipped, not a CARMEN log" in n for n in data["notes"])
    assert "syslog.log: skipped" in result.stderr


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            kids = Path(f"/proc/{p}/task/{p}/children").read_text().split()
        except OSError:
            continue
        out += [int(k) for k in kids]
        todo += [int(k) for k in kids]
    return out


def _workers(main_pid: int) -> list[int]:
    """The batch's worker processes: children of its fork server (grandchildren of the batch)."""
    children = Path(f"/proc/{main_pid}/task/{main_pid}/children").read_text().split()
    direct = {int(c) for c in children}
    return [p for p in _descendants(main_pid) if p not in direct]


def _batch_subprocess(tmp_path: Path, n: int) -> tuple[subprocess.Popen[str], Path]:
    logs = tmp_path / "logs"
    logs.mkdir()
    for k in range(n):
        shutil.copytree(SAMPLES / "walking", logs / f"w{k}")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "dynmap_cli.cli", "batch", str(logs), "-o", str(out), "--jobs", "2"]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), out


def _wait_for_workers(proc: subprocess.Popen[str]) -> list[int]:
    for _ in range(1200):
        workers = _workers(proc.pid) if proc.poll() is None else []
        if workers:
            return workers
        time.sleep(0.05)
    pytest.fail("no worker process appeared")


def test_a_killed_worker_fails_only_its_own_log(tmp_path: Path) -> None:
    proc, out = _batch_subprocess(tmp_path, 4)
    victim = _wait_for_workers(proc)[0]
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 2, err
    data = json.loads((out / "batch.json").read_text())
    failed = [e for e in data["logs"] if e["status"] == "failed"]
    assert len(failed) == 1, data
    assert "SIGKILL" in failed[0]["error"]
    assert data["counts"]["ok"] == 3


def test_sigterm_on_batch_cancels_the_queued_logs(tmp_path: Path) -> None:
    proc, out = _batch_subprocess(tmp_path, 6)
    _wait_for_workers(proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "terminated" in err
    done = [p for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")] if out.exists() else []
    assert len(done) <= 2  # at most the two that were running had finished; none of the queued ones ran
    assert not list(tmp_path.rglob(".*partial-*"))
    assert not (tmp_path / "out" / "batch.json").exists()


def test_resume_of_a_checkpoint_refuses_a_changed_log(tmp_path: Path) -> None:
    log = tmp_path / "walking"
    shutil.copytree(SAMPLES / "walking", log)
    out = tmp_path / "o"
    from dynmap_cli.commands.process import process
    from dynmap_cli.config import build_config
    from dynmap_cli.errors import DynmapError

    class StopError(Exception):
        pass

    def stop(scans: int, _total: int | None) -> None:
        if scans >= 400:
            raise StopError

    with pytest.raises(StopError):
        process([log], out, build_config(), progress=stop, checkpoint_every=5.0)
    assert (tmp_path / "o.checkpoint" / "checkpoint.json").exists()
    data = max((p for p in log.iterdir() if p.name != "metadata.yaml"), key=lambda p: p.stat().st_size)
    with data.open("r+b") as f:  # the same path and size, other content at the end
        f.seek(-8, os.SEEK_END)
        f.write(b"\x00" * 8)
    with pytest.raises(DynmapError, match="not the one the checkpoint was made of"):
        process([log], out, build_config(), resume=True)
    assert not out.exists()


def test_merge_refuses_a_session_given_twice(tmp_path: Path) -> None:
    log = carmen(tmp_path / "t.log.gz")
    a = tmp_path / "a"
    assert run("process", str(log), "-o", str(a))[0] == 0
    shutil.copytree(a, tmp_path / "copy")
    for other in (a / "map.yaml", tmp_path / "copy" / "map.yaml"):
        code, text = run("merge", str(a / "map.yaml"), str(other), "-o", str(tmp_path / "m"))
        assert code == 2
        assert "count it twice" in text
    assert not (tmp_path / "m").exists()
    assert (
        run("merge", str(a / "map.yaml"), str(a / "map.yaml"), "-o", str(tmp_path / "m"), "--allow-duplicates")[0] == 0
    )
    # a merged map carries its sessions: merging it with one of them again is refused too
    code, text = run("merge", str(tmp_path / "m" / "map.yaml"), str(a / "map.yaml"), "-o", str(tmp_path / "m2"))
    assert code == 2
    assert "count it twice" in text


def test_merge_takes_windows_of_one_log_that_do_not_overlap(tmp_path: Path) -> None:
    lines = [f"FLASER 5 1.0 1.0 1.0 1.0 1.0 0.0 0.0 0.0 0.0 0.0 0.0 0 0 0 {t}.0 host {t}.0\n" for t in range(1, 11)]
    odom = [f"ODOM 0.0 0.0 0.0 0 0 0 {t}.0 host {t}.0\n" for t in range(1, 11)]
    log = carmen(tmp_path / "t.log.gz", "".join(o + f for o, f in zip(odom, lines, strict=True)))
    for name, window in (("early", ("--end", "4")), ("late", ("--start", "6")), ("middle", ("--start", "3"))):
        assert run("process", str(log), "-o", str(tmp_path / name), *window)[0] == 0
    early, late, middle = (str(tmp_path / n / "map.yaml") for n in ("early", "late", "middle"))
    assert run("merge", early, late, "-o", str(tmp_path / "m"))[0] == 0
    for a, b in ((early, middle), (middle, late)):  # windows that share scans are one session twice
        code, text = run("merge", a, b, "-o", str(tmp_path / "x"))
        assert code == 2
        assert "count it twice" in text
    assert not (tmp_path / "x").exists()


def test_session_keys_of_windows() -> None:
    from dynmap_cli.mapping.sessions import same_session

    assert same_session("h", "h")
    assert not same_session("h", "g")
    assert not same_session("h@:4.0", "h@6.0:")
    assert same_session("h@:4.0", "h@3.0:")
    assert same_session("h", "h@6.0:")
    assert not same_session("h@1.0:2.0", "g@1.0:2.0")


def test_merge_refuses_a_yaml_that_disagrees_with_its_npz(tmp_path: Path) -> None:
    log = carmen(tmp_path / "t.log.gz")
    a, b = tmp_path / "a", tmp_path / "b"
    assert run("process", str(log), "-o", str(a))[0] == 0
    assert run("process", str(carmen(tmp_path / "u.log.gz", second_scan())), "-o", str(b))[0] == 0
    text = (b / "map.yaml").read_text()
    lines = [ln if not ln.startswith("origin:") else "origin: [100.0, 100.0, 0.0]" for ln in text.splitlines()]
    (b / "map.yaml").write_text("\n".join(lines) + "\n")
    code, out = run("merge", str(a / "map.yaml"), str(b / "map.yaml"), "-o", str(tmp_path / "m"))
    assert code == 2
    assert "disagree with its map.stats.npz" in out


def test_scheduler_addresses(tmp_path: Path) -> None:
    pytest.importorskip("distributed", reason="the dask extra (distributed) is not installed")
    log = carmen(tmp_path / "t.log.gz")
    code, text = run("batch", str(log), "-o", str(tmp_path / "out"), "--scheduler", "foo://bar")
    assert code == 2
    assert "not a Dask scheduler address" in text
    assert "internal error" not in text
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(8)  # accepts connections (the kernel does), never answers
    http = subprocess.Popen([sys.executable, "-c", _HTTP], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert http.stdout is not None
        http_port = int(http.stdout.readline())
        for port in (silent.getsockname()[1], http_port):
            address = f"tcp://127.0.0.1:{port}"
            cmd = [sys.executable, "-m", "dynmap_cli.cli", "batch", str(log), "-o", str(tmp_path / "out")]
            cmd += ["--scheduler", address, "--scheduler-timeout", "1"]
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=90, check=False)
            assert done.returncode == 2, done.stderr
            assert f"{address}: cannot reach the Dask scheduler within 1 s" in done.stderr
    finally:
        silent.close()
        http.kill()
        http.wait()
        if http.stdout is not None:
            http.stdout.close()
    assert not (tmp_path / "out").exists()


_HTTP = """
import http.server, threading
class H(http.server.BaseHTTPRequestHandler):
    def do_GET(self):
        self.send_response(200); self.end_headers(); self.wfile.write(b"hello")
s = http.server.HTTPServer(("127.0.0.1", 0), H)
print(s.server_address[1], flush=True)
s.serve_forever()
"""


def test_a_checkpoint_folder_dynmap_did_not_write_is_kept(tmp_path: Path) -> None:
    log = carmen(tmp_path / "t.log.gz")
    theirs = tmp_path / "o.checkpoint"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("mine")
    code, text = run("process", str(log), "-o", str(tmp_path / "o"), "--checkpoint-every", "1s")
    assert code == 2
    assert "notes.txt" in text
    assert not (tmp_path / "o").exists()
    assert run("process", str(log), "-o", str(tmp_path / "o"))[0] == 0  # a complete run removes only its own
    assert (theirs / "notes.txt").read_text() == "mine"


def _parent(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


def test_a_killed_fork_server_does_not_stop_the_batch(tmp_path: Path) -> None:
    proc, out = _batch_subprocess(tmp_path, 4)
    server = _parent(_wait_for_workers(proc)[0])
    assert server != proc.pid
    os.kill(server, signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert "Traceback" not in err, err
    assert "internal error" not in err, err
    data = json.loads((out / "batch.json").read_text())
    assert len(data["logs"]) == 4
    assert proc.returncode == (2 if data["counts"]["failed"] else 0), err
    for entry in data["logs"]:
        assert entry["status"] == "ok" or "fork server" in entry["error"], entry


def test_a_worker_killed_after_its_fork_server_fails_only_its_log(tmp_path: Path) -> None:
    proc, out = _batch_subprocess(tmp_path, 4)
    victim = _wait_for_workers(proc)[0]
    os.kill(_parent(victim), signal.SIGKILL)
    time.sleep(0.3)
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert "Traceback" not in err, err
    assert proc.returncode == 2, err
    data = json.loads((out / "batch.json").read_text())
    failed = [e for e in data["logs"] if e["status"] == "failed"]
    assert len(failed) == 1, data
    # when the worker dies before the batch saw its fork server go, multiprocessing reports exit code 255
    assert failed[0]["error"] in ("worker died after its fork server was killed", "worker exited with code 255")
    assert data["counts"]["ok"] == 3
