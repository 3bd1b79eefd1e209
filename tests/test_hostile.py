"""Issue 34 (reliability III): a run never writes through a planted link, never certifies a
file it did not check, and a config that cannot be meant is refused. Runs are tiny (2 s
episodes = 10 control steps)."""

import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_run_integrity import fast, interrupted, one_line

from repro import artifacts, runs
from repro.__main__ import main
from repro.runs import RunConflict, RunLock, run_dir
from repro.schema import REFERENCE_RULES
from repro.train import train


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("finished")
    (d,) = train(fast(), [0], out, progress=False)
    return d


def run_main(argv, capsys):
    """(exit status, stderr) of the CLI in this process."""
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


def train_argv(out, tmp_path, *extra):
    path = tmp_path / "fast.json"
    path.write_text(json.dumps({"task": {"time_limit": 2.0}}))
    argv = ["train", "--method", "dqn", "--seeds", "0", "--out", str(out), "--no-progress"]
    argv += ["--episodes", "4", "--checkpoints", "2,4", "--eval-episodes", "2"]
    return argv + ["--snapshot-every", "2", "--config", str(path), *extra]


# -- 1: a planted lock or snapshot link -------------------------------------------------------
@pytest.mark.parametrize("state", ["finished", "new"])
def test_a_lock_that_is_a_symlink_is_refused_and_its_target_untouched(
    finished, tmp_path, capsys, state
):
    out = tmp_path / "runs"
    d = run_dir(out, "dqn", 0)
    if state == "finished":
        shutil.copytree(finished, d)
    else:
        d.mkdir(parents=True)
    victim = tmp_path / "victim"
    victim.write_text("precious\n")
    (d / runs.LOCK).symlink_to(victim)
    code, err = run_main(train_argv(out, tmp_path), capsys)
    assert code == 2 and "symlink" in one_line(err) and str(d / runs.LOCK) in err
    assert victim.read_text() == "precious\n"


def test_a_lock_hard_linked_to_another_file_is_refused(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    victim = tmp_path / "victim"
    victim.write_text("precious\n")
    os.link(victim, d / runs.LOCK)
    with pytest.raises(RunConflict, match="not a lock file"):
        RunLock(d).acquire()
    assert victim.read_text() == "precious\n"


def test_a_snapshot_directory_that_is_a_symlink_is_refused(tmp_path, capsys):
    cfg = fast(episodes=6, checkpoints=(6,))
    d = interrupted(cfg, tmp_path / "runs")
    elsewhere = tmp_path / "elsewhere"
    shutil.move(d / "snapshot", elsewhere)
    (d / "snapshot").symlink_to(elsewhere)
    before = {p.name: p.read_bytes() for p in elsewhere.iterdir()}
    with pytest.raises(artifacts.CorruptFileError, match="symlink"):
        train(cfg, [0], tmp_path / "runs", progress=False)
    assert {p.name: p.read_bytes() for p in elsewhere.iterdir()} == before


# -- 2, 3: a partial run's files are checked against what it recorded when it wrote them ----
def partial(out):
    """A run stopped in episode 3: checkpoint, evaluation and snapshot of episode 2."""
    return interrupted(fast(), out)


def edit(path):
    if path.suffix == ".csv":  # one success becomes a collision, as a hand edit would
        lines = path.read_text().splitlines(keepends=True)
        lines[1] = lines[1][:-2] + ("1\n" if lines[1][-2] == "0" else "0\n")
        path.write_text("".join(lines))
    else:
        raw = bytearray(path.read_bytes())
        raw[len(raw) // 2] ^= 0x01
        path.write_bytes(bytes(raw))


@pytest.mark.parametrize("name", ["checkpoint_2.pt", "eval_2.csv", "paths_2.csv"])
def test_a_tampered_file_of_a_partial_run_is_refused_on_resume(tmp_path, capsys, name):
    out = tmp_path / "runs"
    d = partial(out)
    edit(d / name)
    code, err = run_main(train_argv(out, tmp_path), capsys)
    line = one_line(err)
    assert code == 2 and str(d / name) in line and "snapshot/state.pt" in line
    assert not (d / "manifest.json").exists()


def test_evaluate_and_load_policy_refuse_a_tampered_checkpoint_of_a_partial_run(tmp_path, capsys):
    import repro

    d = partial(tmp_path / "runs")
    edit(d / "checkpoint_2.pt")
    argv = ["evaluate", "--run", str(d), "--checkpoint", "2", "--episodes", "2"]
    code, err = run_main(argv + ["--out", str(tmp_path / "e.csv")], capsys)
    assert code == 2 and "checksum differs" in one_line(err) and "checkpoint_2.pt" in err
    with pytest.raises(artifacts.CorruptFileError, match="checksum differs"):
        repro.load_policy(d, 2)


def test_evaluate_refuses_a_tampered_recorded_evaluation(tmp_path, capsys):
    d = partial(tmp_path / "runs")
    edit(d / "eval_2.csv")
    argv = ["evaluate", "--run", str(d), "--checkpoint", "2", "--episodes", "2"]
    code, err = run_main(argv + ["--out", str(tmp_path / "e.csv")], capsys)
    assert code == 2 and "eval_2.csv: checksum differs" in one_line(err)


def test_a_lost_evaluation_is_recomputed_from_its_checkpoint(finished, tmp_path, capsys):
    out = tmp_path / "runs"
    d = partial(out)
    (d / "eval_2.csv").unlink()
    (d / "paths_2.csv").unlink()
    code, err = run_main(train_argv(out, tmp_path), capsys)
    assert code == 0, err
    artifacts.verify_run(d)
    for name in ("episodes.csv", "eval_2.csv", "paths_2.csv", "eval_4.csv"):
        assert (d / name).read_bytes() == (finished / name).read_bytes(), name


def test_a_lost_checkpoint_is_refused_before_training_and_force_restart_helps(tmp_path, capsys):
    out = tmp_path / "runs"
    d = partial(out)
    (d / "checkpoint_2.pt").unlink()
    episodes = (d / "episodes.csv").read_bytes()
    code, err = run_main(train_argv(out, tmp_path), capsys)
    line = one_line(err)
    assert code == 2 and "checkpoint_2.pt" in line and "--force-restart" in line
    assert (d / "episodes.csv").read_bytes() == episodes  # refused before training
    code, err = run_main(train_argv(out, tmp_path, "--force-restart"), capsys)
    assert code == 0, err
    artifacts.verify_run(d)
    assert list(d.parent.glob("seed0.old-*"))


# -- 6: a finished run copied under another method or seed directory --------------------------
@pytest.mark.parametrize("place", [("dqn", "seed1"), ("dqn_gru", "seed0")])
def test_a_run_copied_under_another_directory_is_refused_everywhere(
    finished, tmp_path, capsys, place
):
    import repro

    d = tmp_path.joinpath("runs", *place)
    shutil.copytree(finished, d)
    with pytest.raises(artifacts.CorruptFileError, match="does not match its directory"):
        repro.load_policy(d, 4)
    argv = ["evaluate", "--run", str(d), "--checkpoint", "4", "--episodes", "1"]
    code, err = run_main(argv + ["--out", str(tmp_path / "e.csv")], capsys)
    assert code == 2 and "does not match its directory" in one_line(err)
    data = tmp_path / "data"
    shutil.copytree(tmp_path / "runs", data / "runs")
    code, err = run_main(["figures", "--data", str(data), "--figures", str(tmp_path / "f")], capsys)
    assert code == 2 and "does not match its directory" in one_line(err)


# -- 4: the conditions cache is checksummed ----------------------------------------------------
@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    from repro import conditions as C
    from repro.config import make_run_config

    data = tmp_path_factory.mktemp("data")
    cfg = make_run_config("dqn", episodes=2, checkpoints=(2,), eval_episodes=2, snapshot_every=1)
    train(cfg, [0], data / "runs", progress=False)
    computed = C.run_sweep(data, eval_episodes=3, jobs=1, progress=False, only=["ideal"])
    assert computed == len(REFERENCE_RULES) + 1  # the reference rules and the run
    return data


def cached(data):
    return data / "conditions" / "ideal" / "runs" / "dqn" / "seed0" / "eval_2.csv"


def flip_first_success(text):
    header, first, *rest = text.splitlines(keepends=True)
    cells = first.rstrip("\n").split(",")
    cells[4], cells[5] = ("0", "1") if cells[4] == "1" else ("1", "0")
    return "".join([header, ",".join(cells) + "\n", *rest])


ATTACKS = {
    "a success changed": flip_first_success,
    "the last row cut": lambda text: "".join(text.splitlines(keepends=True)[:-1]),
    "a word for a number": lambda text: text.replace("\n0,", "\nyes,", 1),
}


# A spec written before the checksum has none: there only the file's shape can be checked
# (a changed value of the right shape holds, as it did before).
@pytest.mark.parametrize(
    "attack, legacy",
    [(a, False) for a in ATTACKS] + [(a, True) for a in ATTACKS if a != "a success changed"],
)
def test_a_changed_cached_evaluation_is_refused_by_the_report_and_recomputed(swept, attack, legacy):
    from repro import conditions as C
    from repro.report import conditions as R

    f = cached(swept)
    good, spec = f.read_bytes(), f.with_suffix(".json").read_bytes()
    try:
        if legacy:
            stored = json.loads(spec)
            del stored["csv_sha256"]
            f.with_suffix(".json").write_text(json.dumps(stored))
        f.write_text(ATTACKS[attack](good.decode()))
        with pytest.raises(artifacts.CorruptFileError, match=f"{f}: .*rerun repro conditions"):
            R.conditions_table(swept)
        assert C.run_sweep(swept, eval_episodes=3, jobs=1, progress=False, only=["ideal"]) == 1
        assert f.read_bytes() == good
        R.conditions_table(swept)
    finally:
        f.write_bytes(good)
        f.with_suffix(".json").write_bytes(spec)


# -- 5: configs that do nothing or never end ---------------------------------------------------
@pytest.mark.parametrize("value", [float("nan"), float("inf"), -1.0, 0.0, "50"])
def test_the_gym_env_refuses_a_time_limit_that_never_truncates(value):
    import gymnasium

    import repro.env  # noqa: F401  (registers the ids)

    with pytest.raises(ValueError, match="time_limit"):
        gymnasium.make("repro/NavStage1-v0", time_limit=value)


# -- signals always stop the process ----------------------------------------------------------
def test_a_stop_signal_during_a_checkpoint_evaluation_stops_between_cases(tmp_path, monkeypatch):
    import signal

    from repro import evaluate, lifecycle

    cases = []
    reset_to = evaluate.nav.reset_to

    def reset_and_signal(env, **kw):
        cases.append(kw["goal"])
        if len(cases) == 3:
            os.kill(os.getpid(), signal.SIGTERM)  # deferred by the training loop
        return reset_to(env, **kw)

    monkeypatch.setattr(evaluate.nav, "reset_to", reset_and_signal)
    cfg = dataclasses.replace(fast(), eval_episodes=50)
    previous = lifecycle.install()
    try:
        with pytest.raises(lifecycle.Interrupted) as info:
            train(cfg, [0], tmp_path, progress=False)
    finally:
        lifecycle.restore(previous)
    assert len(cases) == 3  # not the 50 cases of the evaluation
    assert info.value.where == "episode 2 (evaluation case 4 of 50)"
    assert not (run_dir(tmp_path, "dqn", 0) / "eval_2.csv").exists()


def test_an_evaluation_of_a_billion_cases_is_refused(finished, capsys):
    argv = ["evaluate", "--run", str(finished), "--checkpoint", "4", "--episodes", "1000000000"]
    code, err = run_main(argv, capsys)
    assert code == 2 and "cases must be an integer in [1, 100000]" in one_line(err)


def test_the_conditions_sweep_stops_at_once_on_a_stop_signal(swept, tmp_path):
    import signal
    import time

    from cli_helpers import _cli

    data = tmp_path / "data"
    shutil.copytree(swept / "runs", data / "runs")
    done = data / "conditions" / "ideal" / "baselines" / "heading_rule" / "seed0" / "eval_0.json"
    proc = _cli(
        "conditions", "--data", str(data), "--eval-episodes", "100", "--jobs", "1", "--no-progress"
    )
    deadline = time.time() + 180
    while not done.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert done.exists(), "no evaluation finished"
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=30)  # the whole sweep takes many minutes
    finally:
        proc.kill()
    assert proc.returncode == 143 and "interrupted" in one_line(err.decode())
    assert done.exists()  # a finished evaluation stays cached


# -- one line instead of a traceback: malformed JSON files (property-based) -------------------
JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**40), 2**40)
    | st.floats(allow_nan=False)
    | st.sampled_from(["x", "", "dqn", "0" * 64]),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=3)
    ),
    max_leaves=6,
)
MANIFEST_PLACES = ["files", "files.eval_4.csv", "files.eval_4.csv.sha256", "seed", "method"]
MANIFEST_PLACES += ["config", "config.checkpoints", "versions", "format"]


def put(obj: dict, place: str, value) -> None:
    """Set the field ``place`` (dotted; a file name keeps its dot) of a manifest."""
    if place.startswith("files.eval_4.csv"):
        keys = ["files", "eval_4.csv"] + place.removeprefix("files.eval_4.csv").split(".")[1:]
    else:
        keys = place.split(".")
    for key in keys[:-1]:
        obj = obj[key]
    obj[keys[-1]] = value


def outcome(argv, capsys):
    code, err = run_main(argv, capsys)
    assert code in (0, 2), err
    if code == 2:
        assert "error" in one_line(err), err
    return code


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(place=st.sampled_from(MANIFEST_PLACES), value=JSON, signed=st.booleans())
def test_a_manifest_of_the_wrong_shape_is_one_line_exit_2(finished, capsys, place, value, signed):
    tmp = Path(tempfile.mkdtemp())
    try:
        d = tmp / "dqn" / "seed0"
        shutil.copytree(finished, d)
        manifest = json.loads((d / "manifest.json").read_text())
        if not signed:  # a manifest written before its checksum: its shape is checked
            del manifest[artifacts.SELF_CHECKSUM]
        put(manifest, place, value)
        (d / "manifest.json").write_text(json.dumps(manifest))
        argv = ["evaluate", "--run", str(d), "--checkpoint", "4", "--episodes", "2"]
        code = outcome(argv + ["--out", str(tmp / "e.csv")], capsys)
        if signed:  # any change to a signed manifest is refused
            assert code == 2
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(at=st.integers(0, 10**6), bit=st.integers(0, 7))
def test_a_bit_flip_anywhere_in_a_manifest_is_refused_in_one_line(finished, capsys, at, bit):
    tmp = Path(tempfile.mkdtemp())
    try:
        d = tmp / "dqn" / "seed0"
        shutil.copytree(finished, d)
        raw = bytearray((d / "manifest.json").read_bytes())
        raw[at % len(raw)] ^= 1 << bit
        (d / "manifest.json").write_bytes(bytes(raw))
        argv = ["evaluate", "--run", str(d), "--checkpoint", "4", "--episodes", "2"]
        assert outcome(argv + ["--out", str(tmp / "e.csv")], capsys) == 2
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    target=st.sampled_from(
        [
            "grid.json",
            "grid.json:seeds",
            "grid.json:checkpoints",
            "config.json:checkpoints",
            "conditions.json",
        ]
    ),
    value=JSON,
)
def test_a_report_input_of_the_wrong_shape_is_refused_naming_it(finished, target, value):
    from repro.report import conditions as R
    from repro.report.data import load

    tmp = Path(tempfile.mkdtemp())
    try:
        data = tmp / "data"
        shutil.copytree(finished, data / "runs" / "dqn" / "seed0")
        partial = data / "runs" / "dqn" / "seed1"
        partial.mkdir()
        (partial / "config.json").write_text(json.dumps(fast().to_dict()))
        (data / "conditions").mkdir()
        (data / "conditions" / "conditions.json").write_text("[]")
        (data / "grid.json").write_text(json.dumps({"methods": ["dqn"], "seeds": [0, 1]}))
        name, _, key = target.partition(":")
        path = {
            "grid.json": data / "grid.json",
            "config.json": partial / "config.json",
            "conditions.json": data / "conditions" / "conditions.json",
        }[name]
        if key:
            obj = json.loads(path.read_text())
            obj[key] = value
        else:
            obj = value
        path.write_text(json.dumps(obj))
        try:
            load(data)
            R.per_seed(data)
        except artifacts.CorruptFileError as e:
            assert str(path) in str(e) or str(path.parent) in str(e)
            assert "\n" not in str(e)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# -- a re-signed snapshot of the wrong content ------------------------------------------------
def resign(state_path, change):
    """Rewrite state.pt with ``change(state, snapshot directory)`` applied and a matching
    sha256, as a hand that knows the format could."""
    import hashlib
    import io

    import torch

    state = runs._read_snapshot(state_path.parent)
    change(state, state_path.parent)
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    outer = {"format": runs.SNAPSHOT_FORMAT, "sha256": hashlib.sha256(payload).hexdigest()}
    buf = io.BytesIO()
    torch.save({**outer, "state": payload}, buf)
    state_path.write_bytes(buf.getvalue())


def _wrong_shape(state, snap):
    name = next(iter(state["agent"]["online"]))
    state["agent"]["online"][name] = state["agent"]["online"][name][..., :1].clone()


def _env_version_99(state, snap):
    state["task"]["version"] = 99


def _object_chunk(state, snap):
    import hashlib
    import io

    import numpy as np

    chunk = state["chunks"][0]
    buf = io.BytesIO()
    np.savez(buf, obs=np.array([{"a": 1}, None], dtype=object))
    data = buf.getvalue()
    (snap / chunk["name"]).write_bytes(data)
    chunk["sha256"] = hashlib.sha256(data).hexdigest()


@pytest.mark.parametrize(
    "change, expected",
    [
        (_wrong_shape, "not a state of this run"),
        (_env_version_99, "not a state of this run"),
        (_object_chunk, "not a replay chunk of this run"),
    ],
)
def test_a_resigned_snapshot_of_the_wrong_content_is_one_line(tmp_path, capsys, change, expected):
    out = tmp_path / "runs"
    d = partial(out)
    resign(d / "snapshot" / "state.pt", change)
    code, err = run_main(train_argv(out, tmp_path), capsys)
    assert code == 2 and expected in one_line(err) and str(d / "snapshot") in err


# -- low ---------------------------------------------------------------------------------------
def test_the_human_render_mode_without_a_display_is_a_clear_error(monkeypatch):
    import gymnasium

    import repro.env  # noqa: F401  (registers the ids)

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ValueError, match="needs a display"):
        gymnasium.make("repro/NavStage1-v0", render_mode="human")


def test_status_does_not_show_a_run_with_a_corrupt_manifest_as_done(finished, tmp_path):
    from repro.status import status_text

    d = tmp_path / "runs" / "dqn" / "seed0"
    shutil.copytree(finished, d)
    (tmp_path / "grid.json").write_text(json.dumps({"methods": ["dqn"], "seeds": [0]}))
    assert " done" in status_text(tmp_path)
    manifest = json.loads((d / "manifest.json").read_text())
    manifest["config"]["episodes"] = 3000  # a changed config: the manifest's checksum differs
    (d / "manifest.json").write_text(json.dumps(manifest))
    text = status_text(tmp_path)
    assert " done" not in text and "1 corrupt" in text and "0/1" in text


def test_figures_removes_the_staging_directories_of_a_killed_run(tmp_path):
    from test_report import make_data

    import repro.report as report

    data = make_data(tmp_path / "data", seeds=(0,))
    dead = tmp_path / ".figures.tmp-999999999-abc"  # the PID of no process
    old = tmp_path / ".tables.tmp-k2j3h4g5"  # named by older code: removed after a day
    live = tmp_path / f".figures.tmp-{os.getpid()}-xyz"  # a figures run still going
    for d in (dead, old, live):
        d.mkdir()
        (d / "fig.png").write_bytes(b"half")
    os.utime(old, (0, 0))
    report.make_all(data, tmp_path / "figures", tmp_path / "tables")
    assert not dead.exists() and not old.exists() and live.exists()


def test_an_update_path_refusal_does_not_suggest_force_restart(tmp_path, monkeypatch):
    monkeypatch.setenv("REPRO_COMPILE", "0")
    cfg = fast(episodes=6, checkpoints=(6,))
    interrupted(cfg, tmp_path)
    with pytest.raises(RunConflict) as info:
        train(cfg, [0], tmp_path, progress=False, update="fused", force_restart=True)
    assert "--force-restart" not in str(info.value) and "--update as it was" in str(info.value)


def test_load_policy_names_a_bad_checkpoint_or_device(finished):
    import torch

    import repro

    with pytest.raises(TypeError, match="checkpoint must be an int"):
        repro.load_policy(finished, "4")
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="no CUDA GPU"):
            repro.load_policy(finished, 4, device="cuda")
    assert repro.load_policy(finished, 4).config.episodes == 4


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_a_killed_grid_worker_fails_its_group_in_one_line_and_the_others_finish(tmp_path):
    import signal
    import time

    from cli_helpers import _cli

    data = tmp_path / "data"
    config = tmp_path / "fast.json"
    config.write_text(json.dumps({"task": {"time_limit": 2.0}}))
    locks = [run_dir(data / "runs", m, 0) / runs.LOCK for m in ("dqn", "dqn_skip")]
    proc = _cli(
        "reproduce", "--methods", "dqn,dqn_skip", "--seeds", "0", "--data", str(data),
        "--jobs", "2", "--episodes", "300", "--checkpoints", "300", "--eval-episodes", "1",
        "--snapshot-every", "50", "--no-progress", "--config", str(config),
    )  # fmt: skip

    def pids():
        try:
            return [int(lock.read_text()) for lock in locks]
        except (OSError, ValueError):
            return None

    deadline = time.time() + 180
    while pids() is None and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    victim, _ = pids() or pytest.fail("the two groups never both started")
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    err = err.decode()
    assert proc.returncode == 1 and "Traceback" not in err and "BrokenProcessPool" not in err
    failed = [line for line in err.splitlines() if line.startswith("run group")]
    assert len(failed) == 1 and failed[0].startswith("run group dqn[0] failed"), err
    assert (locks[1].parent / "manifest.json").exists()  # the other group finished
    assert not (locks[0].parent / "manifest.json").exists()
