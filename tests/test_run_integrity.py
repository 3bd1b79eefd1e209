"""Every file read back is verified; a run on disk of another config or code is refused; one
writer per run; signals, OS errors and bad devices end in one line. Runs here are tiny (2 s
episodes = 10 control steps) so the file stays fast."""

import errno
import json
import os
import shutil
import signal
import stat
import sys
import time
from pathlib import Path

import pytest
import torch
from cli_helpers import _cli

from repro import artifacts, numerics, runs
from repro.__main__ import main
from repro.agents.dqn import DQNAgent
from repro.config import make_run_config
from repro.runs import RunConflict, RunLock, check_run, run_dir
from repro.train import train

ROOT = Path(__file__).resolve().parents[1]
FAST = {"task": {"time_limit": 2.0}}


def fast(episodes=4, checkpoints=(2, 4), **kw):
    options = {"task": dict(FAST["task"]), **kw}
    return make_run_config(
        "dqn",
        episodes=episodes,
        checkpoints=checkpoints,
        eval_episodes=2,
        snapshot_every=2,
        **options,
    )


def config_file(tmp_path, obj=FAST, name="fast.json"):
    path = tmp_path / name
    path.write_text(json.dumps(obj))
    return str(path)


def run_main(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    return info.value.code, capsys.readouterr().err


def one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def interrupted(cfg, out, after=3):
    """A run stopped in episode ``after`` (its snapshot is from episode 2)."""

    def stop(method, seed, episode):
        if episode == after:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, [0], out, progress=False, on_episode=stop)
    return run_dir(out, cfg.method, 0)


def flip(path, at):
    raw = bytearray(path.read_bytes())
    raw[at] ^= 0x01
    path.write_bytes(bytes(raw))


# -- 1: snapshots -----------------------------------------------------------------------------
def test_a_bit_flip_anywhere_in_the_snapshot_state_is_refused(tmp_path):
    cfg = fast(episodes=6, checkpoints=(6,))
    d = interrupted(cfg, tmp_path)
    state = d / "snapshot" / "state.pt"
    good = state.read_bytes()
    for frac in (0.25, 0.5, 0.75, 0.9):
        flip(state, int(len(good) * frac))
        with pytest.raises(artifacts.CorruptFileError, match=r"state\.pt"):
            train(cfg, [0], tmp_path, progress=False)
        state.write_bytes(good)
    (d2,) = train(cfg, [0], tmp_path, progress=False)  # the intact snapshot still resumes
    artifacts.verify_run(d2)


def test_a_resume_under_another_update_path_is_refused(tmp_path, monkeypatch):
    # The fused step rounds differently from autograd: one run must not mix the two.
    monkeypatch.setenv("REPRO_COMPILE", "0")  # fused-eager: no compile in the test
    cfg = fast(episodes=6, checkpoints=(6,))
    d = interrupted(cfg, tmp_path)
    with pytest.raises(RunConflict, match=r"update 'autograd .*' -> 'fused-eager"):
        train(cfg, [0], tmp_path, progress=False, update="fused")
    (d2,) = train(cfg, [0], tmp_path, progress=False, update="autograd")
    manifest = json.loads((d2 / "manifest.json").read_text())
    assert d2 == d and manifest["versions"]["update"] == f"autograd torch {torch.__version__} cpu"


# -- 2: checkpoints ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("finished")
    (d,) = train(fast(), [0], out, progress=False)
    return d


def test_evaluate_refuses_a_checkpoint_that_differs_from_the_manifest(finished, tmp_path, capsys):
    d = tmp_path / "dqn" / "seed0"
    shutil.copytree(finished, d)
    ckpt = d / "checkpoint_4.pt"
    flip(ckpt, ckpt.stat().st_size // 2)
    code, err = run_main(
        ["evaluate", "--run", str(d), "--checkpoint", "4", "--episodes", "1"], capsys
    )
    assert code == 2 and "checksum" in one_line(err) and str(ckpt) in err


@pytest.mark.parametrize(
    "place, expected",
    [(("dqn", "seed1"), "seed"), (("dqn_gru", "seed0"), "method")],
)
def test_evaluate_refuses_a_checkpoint_of_another_run_directory(
    finished, tmp_path, capsys, place, expected
):
    d = tmp_path.joinpath(*place)
    d.mkdir(parents=True)
    shutil.copy(finished / "checkpoint_4.pt", d)  # no manifest: the directory decides
    code, err = run_main(
        ["evaluate", "--run", str(d), "--checkpoint", "4", "--episodes", "1"], capsys
    )
    assert code == 2 and expected in one_line(err)


def test_evaluate_refuses_a_checkpoint_of_another_config(finished, tmp_path, capsys):
    d = tmp_path / "dqn" / "seed0"
    d.mkdir(parents=True)
    shutil.copy(finished / "checkpoint_4.pt", d)
    other = fast(eval_seed=7).to_dict()
    (d / "config.json").write_text(json.dumps(other))
    code, err = run_main(
        ["evaluate", "--run", str(d), "--checkpoint", "4", "--episodes", "1"], capsys
    )
    assert code == 2 and "eval_seed" in one_line(err)


# -- 3: a replay smaller than a snapshot interval ---------------------------------------------
def test_a_replay_smaller_than_a_snapshot_interval_snapshots_and_resumes_identically(tmp_path):
    # 10 s episodes (50 steps): ~100 rows between two snapshots, more than the replay holds.
    cfg = make_run_config(
        "dqn",
        episodes=6,
        checkpoints=(6,),
        eval_episodes=1,
        snapshot_every=2,
        agent={"replay_capacity": 70},
        task={"time_limit": 10.0},
    )
    (ref,) = train(cfg, [0], tmp_path / "ref", progress=False)
    d = interrupted(cfg, tmp_path / "cut", after=5)  # snapshots at 2 and 4, both base chunks
    (chunk,) = (d / "snapshot").glob("replay_*.npz")  # the older base chunk is gone
    assert int(chunk.stem.split("_")[1]) > 0
    train(cfg, [0], tmp_path / "cut", progress=False)
    for name in ("episodes.csv", "eval_6.csv", "paths_6.csv"):
        assert (d / name).read_bytes() == (ref / name).read_bytes(), name


# -- 4 and 6: another config or code on existing data -----------------------------------------
def test_training_more_episodes_into_a_finished_run_is_refused(finished, tmp_path, capsys):
    out = tmp_path / "runs"
    shutil.copytree(finished, out / "dqn" / "seed0")
    argv = ["train", "--method", "dqn", "--out", str(out), "--config", config_file(tmp_path)]
    code, err = run_main(argv + ["--episodes", "6", "--checkpoints", "2,4"], capsys)
    line = one_line(err)
    assert code == 2 and "episodes 4 -> 6" in line and "--force-restart" in line
    assert len(json.loads((out / "dqn/seed0/manifest.json").read_text())["files"]) > 0


def test_reproduce_with_other_checkpoints_refuses_before_writing_grid_json(
    finished, tmp_path, capsys
):
    data = tmp_path / "data"
    shutil.copytree(finished, data / "runs" / "dqn" / "seed0")
    (data / "grid.json").write_text("{}\n")
    argv = ["reproduce", "--methods", "dqn", "--seeds", "0", "--data", str(data)]
    argv += ["--checkpoints", "1,4", "--eval-episodes", "2", "--config", config_file(tmp_path)]
    code, err = run_main(argv, capsys)
    assert code == 2 and "checkpoints [2, 4] -> [1, 4]" in one_line(err)
    assert (data / "grid.json").read_text() == "{}\n"


def test_a_partial_run_of_other_source_text_but_the_same_numerics_resumes(
    tmp_path, monkeypatch, capsys
):
    # A comment or a docstring changes the source hash, not what the code computes.
    cfg = fast(episodes=6, checkpoints=(6,))
    d = interrupted(cfg, tmp_path)
    assert runs.has_snapshot(d)
    monkeypatch.setattr(runs, "CODE_VERSION", "0123456789abcdef")
    capsys.readouterr()
    (d2,) = train(cfg, [0], tmp_path, progress=False)
    info = [line for line in capsys.readouterr().err.splitlines() if line.startswith("info:")]
    assert len(info) == 1 and "0123456789abcdef" in info[0] and "same numerics" in info[0]
    manifest = artifacts.verify_run(d2)
    assert manifest["versions"]["repro_code"] == "0123456789abcdef"
    assert manifest["versions"]["numerics"] == numerics.NUMERICS
    assert manifest["versions"]["platform"] == numerics.platform_key()
    assert check_run(d2, cfg) == "finished"


def test_a_partial_run_of_other_numerics_is_refused_and_force_restart_moves_it_aside(
    tmp_path, monkeypatch, capsys
):
    cfg = fast(episodes=6, checkpoints=(6,))
    d = interrupted(cfg, tmp_path)
    monkeypatch.setattr(numerics, "NUMERICS", numerics.NUMERICS + 1)
    new = numerics.NUMERICS
    with pytest.raises(RunConflict, match=f"numerics {new - 1} -> numerics {new}"):
        train(cfg, [0], tmp_path, progress=False)
    argv = ["train", "--method", "dqn", "--seeds", "0", "--out", str(tmp_path), "--no-progress"]
    argv += ["--episodes", "6", "--checkpoints", "6", "--eval-episodes", "2"]
    argv += ["--snapshot-every", "2", "--config", config_file(tmp_path)]
    code, err = run_main(argv, capsys)
    assert code == 2 and f"numerics {new - 1} -> numerics {new}" in one_line(err)
    (d2,) = train(cfg, [0], tmp_path, progress=False, force_restart=True)
    (old,) = d.parent.glob("seed0.old-*")
    assert (old / "snapshot" / "state.pt").exists()  # moved, never deleted
    assert artifacts.verify_run(d2)["versions"]["numerics"] == new


def test_a_finished_run_of_other_numerics_is_refused(finished, tmp_path, monkeypatch):
    d = tmp_path / "dqn" / "seed0"
    shutil.copytree(finished, d)
    assert check_run(d, fast()) == "finished"
    monkeypatch.setattr(numerics, "NUMERICS", numerics.NUMERICS + 1)
    with pytest.raises(RunConflict, match="finished run differs .*numerics"):
        check_run(d, fast())


def test_the_numerics_of_manifests_written_before_the_field_come_from_their_source_hash():
    assert numerics.numerics_of({"repro_code": "90f267b63e4395fc"}) == numerics.NUMERICS
    assert numerics.numerics_of({"repro_code": "cb03921e3fe6ff7f"}) == 1
    assert numerics.numerics_of({"code": "90f267b63e4395fc"}) == numerics.NUMERICS  # snapshots
    assert numerics.numerics_of({"repro_code": "0123456789abcdef"}) is None
    assert numerics.numerics_of({"numerics": 7, "repro_code": "cb03921e3fe6ff7f"}) == 7
    assert (
        "unknown numerics (code version 0123456789abcdef)"
        in runs.numerics_differences({"repro_code": "0123456789abcdef"})[0]
    )


def test_the_report_ignores_evaluations_of_another_config(finished, tmp_path):
    from repro.report.data import load

    data = tmp_path / "data"
    done = data / "runs" / "dqn" / "seed0"
    shutil.copytree(finished, done)
    shutil.copy(done / "eval_2.csv", done / "eval_3.csv")  # not in the manifest
    partial = data / "runs" / "dqn" / "seed1"
    partial.mkdir()
    (partial / "config.json").write_text(json.dumps(fast(checkpoints=(4,)).to_dict()))
    shutil.copy(done / "eval_2.csv", partial / "eval_2.csv")  # left by a config with 2
    ds = load(data)
    assert set(ds.runs[("dqn", 0)].evals) == {2, 4} and ds.runs[("dqn", 1)].evals == {}
    assert any("eval_3.csv" in w and "ignored" in w for w in ds.warnings)
    assert any("seed1/eval_2.csv" in w and "another config" in w for w in ds.warnings)


def test_figures_refuses_a_run_in_another_method_directory(finished, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(finished, data / "runs" / "dqn_gru" / "seed0")
    code, err = run_main(["figures", "--data", str(data), "--figures", str(tmp_path / "f")], capsys)
    assert code == 2 and "does not match its directory" in one_line(err)


# -- 5: one writer per run --------------------------------------------------------------------
def test_a_second_writer_is_refused_with_the_holders_pid(tmp_path, capsys):
    d = run_dir(tmp_path, "dqn", 0)
    with RunLock(d):
        argv = ["train", "--method", "dqn", "--out", str(tmp_path), "--no-progress"]
        code, err = run_main(argv + ["--config", config_file(tmp_path)], capsys)
        assert code == 2 and f"run in use by PID {os.getpid()}" in one_line(err)
    assert not (d / runs.LOCK).exists()  # released and removed


def test_duplicate_methods_are_refused(capsys, tmp_path):
    code, err = run_main(["reproduce", "--methods", "dqn,dqn", "--data", str(tmp_path)], capsys)
    assert code == 2 and "distinct" in one_line(err)


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0] not in "ZX"
    except (OSError, IndexError):
        return False


def _wait_for(predicate, timeout):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_grid_workers_die_with_their_parent(tmp_path, sig):
    data = tmp_path / "data"
    lock = run_dir(data / "runs", "dqn", 0) / runs.LOCK
    proc = _cli(
        "reproduce", "--methods", "dqn", "--seeds", "0", "--data", str(data), "--jobs", "1",
        "--episodes", "400", "--checkpoints", "400", "--eval-episodes", "1", "--no-progress",
    )  # fmt: skip
    assert _wait_for(lambda: lock.exists() and lock.read_text().strip(), 120), "no worker"
    worker = int(lock.read_text())
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert _wait_for(lambda: not _alive(worker), 30), f"worker {worker} outlived its parent"
    if sig != signal.SIGKILL:  # a clean stop: one line, 128 + the signal
        assert proc.returncode == 128 + sig and "interrupted" in one_line(err.decode())


# -- 8: signals, OS errors, devices, non-finite losses ----------------------------------------
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_ends_training_in_one_line_and_resume_is_identical(tmp_path, sig, finished):
    out = tmp_path / "out"
    snap = run_dir(out, "dqn", 0) / "snapshot" / "state.pt"
    args = ["train", "--method", "dqn", "--seeds", "0", "--out", str(out), "--no-progress"]
    args += ["--episodes", "300", "--checkpoints", "2,4,300", "--eval-episodes", "2"]
    args += ["--snapshot-every", "2", "--config", config_file(tmp_path)]
    proc = _cli(*args)
    assert _wait_for(snap.exists, 120), "no snapshot"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, err.decode()
    line = one_line(err.decode())
    assert "interrupted at episode" in line and "rerun the same command to resume" in line
    d = run_dir(out, "dqn", 0)
    assert not (d / runs.LOCK).exists() and not (d / "manifest.json").exists()
    # the evaluations made so far are those of an uninterrupted run
    for name in ("eval_2.csv", "eval_4.csv"):
        if (d / name).exists():
            assert (d / name).read_bytes() == (finished / name).read_bytes()


def test_os_errors_name_the_path_in_one_line(tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    base = ["train", "--method", "dqn", "--no-progress", "--config", config_file(tmp_path)]
    code, err = run_main(base + ["--out", str(blocker / "runs")], capsys)
    assert code == 1 and str(blocker) in one_line(err) and "Not a directory" in err

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(artifacts.os, "fsync", full)
    code, err = run_main(base + ["--out", str(tmp_path / "runs")], capsys)
    line = one_line(err)
    assert code == 1 and "No space left on device" in line and "config.json" in line


@pytest.mark.parametrize("device, expected", [("bogus", "invalid --device"), ("cuda", "CUDA")])
def test_bad_devices_are_one_line(tmp_path, capsys, device, expected):
    if device == "cuda" and torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    train_argv = ["train", "--method", "dqn", "--out", str(tmp_path), "--device", device]
    eval_argv = ["evaluate", "--run", str(tmp_path), "--checkpoint", "1", "--device", device]
    for argv in (train_argv, eval_argv):
        code, err = run_main(argv, capsys)
        assert code == 2 and expected in one_line(err)


def test_a_non_finite_loss_is_one_line_and_failed_json_says_no_snapshot(
    tmp_path, capsys, monkeypatch
):
    original = DQNAgent.learn

    def poisoned(self):
        with torch.no_grad():
            self.online.w3[:] = float("nan")
        return original(self)

    monkeypatch.setattr(DQNAgent, "learn", poisoned)
    argv = ["train", "--method", "dqn", "--out", str(tmp_path), "--no-progress"]
    code, err = run_main(argv + ["--config", config_file(tmp_path)], capsys)
    assert code == 1 and "non-finite" in one_line(err) and "no snapshot yet" in err
    failed = json.loads((run_dir(tmp_path, "dqn", 0) / "failed.json").read_text())
    assert "no snapshot yet" in failed["error"]


# -- 9: file modes, leftover snapshots --------------------------------------------------------
@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_files_get_the_umask_mode(tmp_path, mask, mode):
    old = os.umask(mask)
    try:
        artifacts.atomic_write_text(tmp_path / "f.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "f.txt").stat().st_mode) == mode


def test_a_snapshot_left_next_to_a_manifest_is_removed_on_the_next_run(finished, tmp_path):
    d = tmp_path / "dqn" / "seed0"
    shutil.copytree(finished, d)
    (d / "snapshot").mkdir()
    (d / "snapshot" / "replay_0000000000.npz").write_bytes(b"left by a kill")
    before = (d / "episodes.csv").read_bytes()
    train(fast(), [0], tmp_path, progress=False)
    assert not (d / "snapshot").exists() and (d / "episodes.csv").read_bytes() == before


def test_a_failing_figures_run_leaves_the_previous_outputs_whole(tmp_path, monkeypatch):
    from test_report import make_data

    import repro.report as report

    data = make_data(tmp_path / "data", seeds=(0, 1))
    figures, tables = tmp_path / "figures", tmp_path / "tables"
    report.make_all(data, figures, tables)
    before = {p: p.read_bytes() for p in [*figures.rglob("*"), *tables.rglob("*")] if p.is_file()}
    shutil.rmtree(data / "runs" / "dqn" / "seed1")  # Table IV would change

    def broken(*args, **kwargs):
        raise RuntimeError("figure failed")

    monkeypatch.setattr(report, "make_figures", broken)
    with pytest.raises(RuntimeError, match="figure failed"):
        report.make_all(data, figures, tables)
    after = {p: p.read_bytes() for p in [*figures.rglob("*"), *tables.rglob("*")] if p.is_file()}
    assert after == before
    assert not list(tmp_path.glob(".*.tmp-*"))  # the staging directories are gone
