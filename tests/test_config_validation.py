"""Config validation from the dataclasses: every config either trains or exits 2 with one
line, never a traceback (property-based, mostly refused configs; the valid ones train two
2-step episodes)."""

import dataclasses
import json
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from repro.__main__ import _run_options, build_parser, main
from repro.config import AgentConfig, ConfigError, RunConfig, TaskConfig, make_run_config

TINY_TASK = {"time_limit": 0.4}  # 2 control steps per episode
TINY_RUN = {"episodes": 2, "checkpoints": [2], "eval_episodes": 1}
AGENT_KEYS = [f.name for f in dataclasses.fields(AgentConfig)]
TASK_KEYS = [f.name for f in dataclasses.fields(TaskConfig)]
RUN_KEYS = [f.name for f in dataclasses.fields(RunConfig) if f.name not in ("agent", "task")]

ANY_VALUE = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 3),
    st.integers(-(10**15), 10**15),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["1", "0.5", "x", "mlp", "gru", "steps", "per_episode", "Infinity"]),
    st.lists(st.integers(-2, 5), max_size=3),
    st.dictionaries(st.sampled_from(["a", "gamma"]), st.integers(0, 2), max_size=1),
)


@st.composite
def configs(draw):
    """A config-file object: one key of one section (or the section itself) set to an
    arbitrary value, on top of the tiny task, or one of a few valid configs."""
    if draw(st.integers(0, 4)) == 0:
        return TINY_RUN | draw(
            st.sampled_from(
                [
                    {"task": dict(TINY_TASK)},
                    {"task": {**TINY_TASK, "lidar_noise": 0}},
                    {"task": dict(TINY_TASK), "agent": {"target_update": "per_episode"}},
                    {"task": dict(TINY_TASK), "agent": {"replay_capacity": 65}},
                    {"task": dict(TINY_TASK), "eval_seed": 0},
                ]
            )
        )
    section = draw(st.sampled_from(["agent", "task", "run", "agent!", "task!"]))
    value = draw(ANY_VALUE)
    obj = TINY_RUN | {"task": dict(TINY_TASK)}
    if section.endswith("!"):  # the section itself is not an object of options
        obj[section[:-1]] = value
        return obj
    keys = {"agent": AGENT_KEYS, "task": TASK_KEYS, "run": RUN_KEYS}[section]
    key = draw(st.sampled_from([*keys, "bogus"]))
    if section == "run":
        obj[key] = value
    else:
        obj.setdefault(section, {})[key] = value
    return obj


def _cheap(obj, method) -> bool:
    """Valid configs that would train for long (huge networks, batches, episodes) are not
    the point here; refused ones always are."""
    if "method" in obj:  # refused by the CLI: the method comes from --method
        return True
    try:
        cfg = make_run_config(method, **json.loads(json.dumps(obj)))
    except ConfigError:
        return True
    a = cfg.agent
    return (
        a.hidden <= 128
        and a.batch_size <= 256
        and a.history <= 8
        and cfg.task.time_limit <= 2.0
        and cfg.eval_episodes <= 5
        and cfg.episodes <= 4
    )


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.filter_too_much],
)
@given(obj=configs(), method=st.sampled_from(["dqn", "dqn_gru"]))
def test_every_config_trains_or_exits_2_with_one_line(obj, method, capsys):
    from hypothesis import assume

    assume(_cheap(obj, method))
    tmp = Path(tempfile.mkdtemp())
    try:
        path = tmp / "config.json"
        path.write_text(json.dumps(obj))
        argv = ["train", "--method", method, "--out", str(tmp / "runs"), "--no-progress"]
        argv += ["--config", str(path)]
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
        err = capsys.readouterr().err
        assert code in (0, 2), (obj, err)
        if code == 2:
            lines = err.strip().splitlines()
            assert len(lines) == 1 and "error" in lines[0], (obj, err)
            assert not (tmp / "runs").exists(), obj  # refused before writing anything
        else:
            assert (tmp / "runs" / method / "seed0" / "manifest.json").exists()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.mark.parametrize(
    "obj, expected",
    [
        ({"task": {"lidar_noise": "0.01"}}, "lidar_noise"),
        ({"agent": 5}, "agent"),
        ({"agent": None}, "agent"),
        ({"task": [1]}, "task"),
        ({"task": {"stage": 1.0}}, "stage"),
        ({"task": {"stage": True}}, "stage"),
        ({"task": {"lidar_noise": float("inf")}}, "lidar_noise"),
        ({"task": {"collision_penalty": float("nan")}}, "collision_penalty"),
        ({"task": {"time_limit": float("inf")}}, "time_limit"),
        ({"eval_seed": -1}, "eval_seed"),
        ({"eval_seed": "x"}, "eval_seed"),
        ({"eval_seed": 1.5}, "eval_seed"),
        ({"agent": {"rmsprop_eps": -1}}, "rmsprop_eps"),
        ({"agent": {"rmsprop_rho": 5}}, "rmsprop_rho"),
        ({"agent": {"replay_capacity": 1e12}}, "replay_capacity"),
        ({"agent": {"replay_capacity": 10**12}}, "memory"),
        ({"agent": {"learning_starts": 200, "replay_capacity": 100}}, "learning_starts"),
        ({"agent": {"replay_capacity": 64}}, "learning_starts"),  # 63 transitions at most
        ({"task": {"time_limit": 1e300}}, "time_limit"),
        ({"eval_episodes": 10**9}, "eval_episodes"),
        ({"agent": {"hidden": 200000}}, "hidden"),
        ({"checkpoints": ["x"]}, "checkpoints"),
        ({"checkpoints": 5}, "checkpoints"),
        ({"checkpoints": [True]}, "checkpoints"),
        ({"method": "dqn_gru"}, "--method"),
    ],
)
def test_the_issues_bad_configs_exit_2_with_one_line(obj, expected, capsys, tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps(obj))
    out = tmp_path / "runs"
    with pytest.raises(SystemExit) as info:
        main(["train", "--method", "dqn", "--out", str(out), "--config", str(path)])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert info.value.code == 2 and len(lines) == 1 and expected in lines[0], err
    assert not out.exists()


def test_config_file_run_keys_are_not_overridden_by_cli_defaults(tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"episodes": 7, "checkpoints": [3, 7], "eval_episodes": 4}))
    parser = build_parser()
    args = parser.parse_args(["train", "--method", "dqn", "--config", str(path)])
    cfg = make_run_config("dqn", **_run_options(args))
    assert (cfg.episodes, cfg.checkpoints, cfg.eval_episodes) == (7, (3, 7), 4)
    assert cfg.snapshot_every == RunConfig().snapshot_every
    # flags given on the command line win over the file
    args = parser.parse_args(
        ["train", "--method", "dqn", "--config", str(path), "--eval-episodes", "2"]
    )
    assert make_run_config("dqn", **_run_options(args)).eval_episodes == 2
    # without --episodes or a file's episodes, training runs to the last checkpoint
    path.write_text(json.dumps({"checkpoints": [2, 5]}))
    args = parser.parse_args(["train", "--method", "dqn", "--config", str(path)])
    assert make_run_config("dqn", **_run_options(args)).episodes == 5


def _refused(argv, capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert info.value.code == 2 and len(lines) == 1 and "error" in lines[0], err
    return lines[0]


@pytest.mark.parametrize("content", ["[" * 100_000 + "]" * 100_000, "/dev/zero"])
def test_a_config_file_nested_too_deep_or_endless_is_one_line(content, capsys, tmp_path):
    path = content if content == "/dev/zero" else tmp_path / "deep.json"
    if content != "/dev/zero":
        path.write_text(content)
    out = tmp_path / "runs"
    line = _refused(["train", "--method", "dqn", "--out", str(out), "--config", str(path)], capsys)
    assert "cannot read config file" in line and not out.exists()


@pytest.mark.parametrize(
    "variable, value, expected",
    [("MUJOCO_GL", "bogus", "MUJOCO_GL")],
)
def test_a_bad_environment_variable_is_one_line(variable, value, expected, capsys, tmp_path):
    import subprocess
    import sys

    # MUJOCO_GL is read when mujoco is first imported: a fresh interpreter.
    env = {**__import__("os").environ, variable: value}
    out = tmp_path / "runs"
    proc = subprocess.run(
        [sys.executable, "-m", "repro", "train", "--method", "dqn", "--out", str(out)],
        env=env, capture_output=True, text=True, timeout=300, cwd=Path(__file__).parents[1],
    )  # fmt: skip
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and expected in lines[0], proc.stderr
    assert not out.exists()


def test_a_speedup_that_overflows_a_frame_time_is_one_line(capsys, tmp_path):
    argv = ["record", "--policy", "heading_rule", "--out", str(tmp_path / "x.gif")]
    line = _refused(argv + ["--speedup", "1e-300"], capsys)
    assert "speedup" in line and not (tmp_path / "x.gif").exists()


def test_derive_task_is_the_one_way_a_task_changes():
    from repro.config import TaskConfig, derive_task
    from repro.record import with_task_overrides

    slow = TaskConfig(profile="ros_gazebo", compute_latency=0.3, latency_jitter=0.0, stage=2)
    # a stage alone keeps the loop the run trained in
    assert derive_task(slow, {"stage": 3}) == TaskConfig(
        profile="ros_gazebo", compute_latency=0.3, latency_jitter=0.0, stage=3
    )
    # a profile brings its own options, unless they are given beside it
    assert (
        derive_task(slow, {"profile": "ideal"}).profile_options() == TaskConfig().profile_options()
    )
    kept = derive_task(slow, {"profile": "ros_gazebo", "compute_latency": 0.3})
    assert (kept.compute_latency, kept.latency_jitter) == (0.3, None)
    # record's --stage/--profile and a sweep condition go through it
    assert with_task_overrides(slow, profile="ros_gazebo") == TaskConfig(
        profile="ros_gazebo", stage=2
    )
    with pytest.raises(ConfigError, match="unknown task option"):
        derive_task(slow, {"stages": 2})
    with pytest.raises(ConfigError, match="stage must be one of"):
        derive_task(slow, {"stage": 4})
