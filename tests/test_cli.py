"""Bad input: a one-line error naming the value and what is allowed, exit status 2, and
nothing already written is touched."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from repro.__main__ import main, parse_seeds

ROOT = Path(__file__).resolve().parents[1]


def run_main(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err
    return exit_info.value.code, err


@pytest.fixture
def existing_output(tmp_path):
    """An output directory with a file in it; the bad commands must leave it untouched."""
    out = tmp_path / "runs"
    (out / "dqn" / "seed0").mkdir(parents=True)
    keep = out / "dqn" / "seed0" / "episodes.csv"
    keep.write_text("episode\n1\n")
    return out, keep, keep.stat().st_mtime_ns


def config_file(tmp_path, obj):
    path = tmp_path / "config.json"
    path.write_text(json.dumps(obj))
    return str(path)


CASES = {
    "unknown method": (["train", "--method", "ppo"], "ppo"),
    "negative seed": (["train", "--method", "dqn", "--seeds", "-1"], "-1"),
    "non-integer seed": (["train", "--method", "dqn", "--seeds", "1.5"], "1.5"),
    "duplicate seeds": (["train", "--method", "dqn", "--seeds", "0,0"], "distinct"),
    "zero episodes": (["train", "--method", "dqn", "--episodes", "0"], "'0'"),
    "non-integer episodes": (["train", "--method", "dqn", "--episodes", "2.5"], "2.5"),
    "decreasing checkpoints": (
        ["train", "--method", "dqn", "--episodes", "30", "--checkpoints", "20,10"],
        "strictly increasing",
    ),
    "checkpoint beyond episodes": (
        ["train", "--method", "dqn", "--episodes", "10", "--checkpoints", "5,20"],
        "exceed episodes",
    ),
    "zero eval episodes": (["train", "--method", "dqn", "--eval-episodes", "0"], "'0'"),
    "unknown methods list": (["reproduce", "--methods", "dqn,a2c"], "a2c"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_arguments_exit_2_with_one_line(name, capsys, existing_output):
    argv, expected = CASES[name]
    out, keep, stamp = existing_output
    argv = argv + (["--out", str(out)] if argv[0] == "train" else ["--data", str(out)])
    code, err = run_main(argv, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and expected in lines[0], err
    assert keep.read_text() == "episode\n1\n" and keep.stat().st_mtime_ns == stamp


CONFIGS = {
    "skip < 1": ({"agent": {"action_skip": 0}}, "action_skip"),
    "history < 1": ({"agent": {"history": 0}}, "history"),
    "epsilon > 1": ({"agent": {"epsilon_start": 1.5}}, "epsilon_start"),
    "epsilon < 0": ({"agent": {"epsilon_min": -0.5}}, "epsilon_min"),
    "unknown stage": ({"task": {"stage": 7}}, "stage"),
    "unknown top-level key": ({"foo": 1}, "foo"),
    "unknown agent key": ({"agent": {"lr": 0.1}}, "lr"),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_bad_config_files_exit_2_with_one_line(name, capsys, tmp_path, existing_output):
    obj, expected = CONFIGS[name]
    out, keep, stamp = existing_output
    argv = [
        "train",
        "--method",
        "dqn_gru",
        "--out",
        str(out),
        "--config",
        config_file(tmp_path, obj),
    ]
    code, err = run_main(argv, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], err
    assert keep.stat().st_mtime_ns == stamp


def test_unreadable_config_file(capsys, tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text("{not json")
    code, err = run_main(["train", "--method", "dqn", "--config", str(bad)], capsys)
    assert code == 2 and str(bad) in err


@pytest.mark.parametrize(
    "argv",
    [
        ["figures", "--data", "/nonexistent/data"],
        ["evaluate", "--run", "/nonexistent/run", "--checkpoint", "10"],
    ],
)
def test_missing_directories(argv, capsys):
    code, err = run_main(argv, capsys)
    assert code == 2 and "/nonexistent" in err and "does not exist" in err


def test_evaluate_names_the_available_checkpoints(capsys, tmp_path):
    (tmp_path / "checkpoint_5.pt").write_bytes(b"")
    code, err = run_main(["evaluate", "--run", str(tmp_path), "--checkpoint", "7"], capsys)
    assert code == 2 and "checkpoint_7.pt; available: 5" in err


def test_seed_lists():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,1,2") == [0, 1, 2]
    assert parse_seeds("3") == [3]
    assert parse_seeds("0-2,7") == [0, 1, 2, 7]


def test_real_process_exit_status():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, "-m", "repro", "train", "--method", "dqn", "--seeds", "x"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "'x'" in proc.stderr


# Watching, help texts, evaluate's output place, train's summary.


def _options(parser):
    """(command, action) for every option of the parser and of every subcommand."""
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                for a in sub._actions:
                    if not isinstance(a, argparse._HelpAction):
                        yield name, a
        elif not isinstance(action, argparse._HelpAction):
            yield "", action


def test_every_option_has_a_help_text_without_rst():
    from repro.__main__ import build_parser

    parser = build_parser()
    assert "``" not in parser.format_help() and parser.description
    options = list(_options(parser))
    assert {name for name, _ in options} >= {"train", "evaluate", "record", "view"}
    for name, action in options:
        if action.option_strings:
            assert action.help and action.help.strip(), (name, action.option_strings)
            assert "``" not in action.help, (name, action.option_strings)
    for name, sub in parser._subparsers._group_actions[0].choices.items():
        assert "``" not in sub.format_help(), name


def test_view_without_a_display_points_to_record(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert main(["view", "--policy", "heading_rule"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no display" in err[0] and "record" in err[0]


def test_time_to_goal_without_success_reads_n_a():
    from repro.__main__ import format_time_to_goal

    assert format_time_to_goal(float("nan")) == "n/a (no success)"
    assert format_time_to_goal(12.345) == "12.35 s"


def test_evaluate_of_committed_data_writes_outside_data(monkeypatch, tmp_path, capsys):
    run = ROOT / "data" / "runs" / "dqn" / "seed0"
    before = sorted(p.name for p in run.iterdir())
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert main(["evaluate", "--run", str(run), "--checkpoint", "3000", "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    expected = tmp_path / "repro" / "evaluations" / "data/runs/dqn/seed0" / "eval_3000_2.csv"
    assert expected.is_file() and str(expected) in out
    assert sorted(p.name for p in run.iterdir()) == before  # no evaluations/ in data/
    # A run elsewhere keeps the old default, <run>/evaluations/.
    from repro.__main__ import default_evaluation_path

    args = type("Args", (), {"run": tmp_path / "mine", "checkpoint": 5, "episodes": 3})
    assert default_evaluation_path(args) == tmp_path / "mine" / "evaluations" / "eval_5_3.csv"


def test_train_ends_with_a_summary_per_seed(tmp_path, capsys):
    argv = ["train", "--method", "dqn", "--seeds", "0,1", "--episodes", "2"]
    argv += ["--checkpoints", "2", "--eval-episodes", "1", "--no-progress"]
    assert main(argv + ["--out", str(tmp_path)]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if "goals/episode" in line]
    assert len(lines) == 2
    for seed, line in enumerate(lines):
        assert line.startswith(str(tmp_path / "dqn" / f"seed{seed}"))
        assert "2 episodes; last 2:" in line and "collisions" in line and "wall time" in line


def test_summary_of_a_committed_run():
    from repro.runs import training_summary

    line = training_summary(ROOT / "data" / "runs" / "dqn_gru_skip" / "seed0")
    assert "3000 episodes; last 100:" in line and " min " in line


def test_train_tensorboard_without_the_package_exits_2_before_training(
    monkeypatch, tmp_path, capsys
):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import fails
    argv = ["train", "--method", "dqn", "--episodes", "2", "--checkpoints", "2"]
    argv += ["--out", str(tmp_path), "--tensorboard", str(tmp_path / "tb")]
    code, err = run_main(argv, capsys)
    assert code == 2 and "pip install tensorboard" in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_train_tensorboard_writes_per_episode_scalars(tmp_path, capsys):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    argv = ["train", "--method", "dqn", "--episodes", "3", "--checkpoints", "3"]
    argv += ["--eval-episodes", "1", "--no-progress", "--out", str(tmp_path / "runs")]
    assert main(argv + ["--tensorboard", str(tmp_path / "tb")]) == 0
    assert "TensorBoard logs:" in capsys.readouterr().out
    events = EventAccumulator(str(tmp_path / "tb" / "dqn" / "seed0"))
    events.Reload()
    rewards = events.Scalars("train/total_reward")
    assert [e.step for e in rewards] == [1, 2, 3]
    episodes = pd.read_csv(tmp_path / "runs" / "dqn" / "seed0" / "episodes.csv")
    assert [e.value for e in rewards] == pytest.approx(episodes["total_reward"].tolist())
    tags = set(events.Tags()["scalars"])
    assert {"train/mean_max_q", "train/epsilon", "train/goals_reached", "train/collided"} <= tags
    evaluation = pd.read_csv(tmp_path / "runs" / "dqn" / "seed0" / "eval_3.csv")
    success = events.Scalars("eval/success_rate")
    assert [(e.step, e.value) for e in success] == [(3, evaluation["success"].mean())]


def test_train_tensorboard_scalars_are_live_while_training(tmp_path):
    """Episode 1's scalars are on disk before episode 2 ends (not written after training)."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from repro.config import make_run_config
    from repro.train import train

    seen = {}

    def on_episode(method, seed, episode):
        events = EventAccumulator(str(tmp_path / "tb" / method / f"seed{seed}"))
        events.Reload()
        seen[episode] = [e.step for e in events.Scalars("train/total_reward")]

    config = make_run_config("dqn", episodes=2, checkpoints=(2,), eval_episodes=1)
    train(
        config,
        [0],
        tmp_path / "runs",
        progress=False,
        on_episode=on_episode,
        tensorboard=tmp_path / "tb",
    )
    assert seen == {1: [1], 2: [1, 2]}


@pytest.mark.parametrize("flag", [["--profile", "ros_gazebo"], ["--stage", "3"]])
def test_evaluate_refuses_task_flags_it_would_ignore_for_a_run(flag, capsys):
    from repro.__main__ import main

    run = Path(__file__).resolve().parents[1] / "data" / "runs" / "dqn_gru" / "seed0"
    if not run.exists():
        pytest.skip("no committed run")
    with pytest.raises(SystemExit) as info:
        main(["evaluate", "--run", str(run), "--checkpoint", "3000", *flag])
    err = capsys.readouterr().err.strip().splitlines()
    assert info.value.code == 2 and len(err) == 1 and "a run evaluates in its own task" in err[0]


def test_a_missing_checkpoint_lists_what_exists_in_episode_order(capsys):
    import repro
    from repro.__main__ import main

    runs = Path(__file__).resolve().parents[1] / "data" / "runs" / "dqn_gru"
    if not (runs / "seed0").exists():
        pytest.skip("no committed run")
    with pytest.raises(FileNotFoundError, match=r"available: 500, 1000, 3000$"):
        repro.load_policy(runs / "seed0", 2000)
    with pytest.raises(SystemExit) as info:
        main(["evaluate", "--run", str(runs), "--checkpoint", "3000"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "pass one of its runs (seed0, seed1" in err


def test_figures_says_what_it_wrote(tmp_path, monkeypatch, capsys):
    import repro.report
    from repro.__main__ import main

    def fake_make_all(data, figures, tables):
        for d, name in ((figures, "a.png"), (tables, "t.md"), (tables, "t.csv")):
            Path(d).mkdir(parents=True, exist_ok=True)
            (Path(d) / name).write_text("x")
        return ["one warning"]

    monkeypatch.setattr(repro.report, "make_all", fake_make_all)
    (tmp_path / "data").mkdir()
    argv = ["figures", "--data", str(tmp_path / "data"), "--figures", str(tmp_path / "f")]
    assert main([*argv, "--tables", str(tmp_path / "t")]) == 0
    out = capsys.readouterr().out
    assert f"1 files in {tmp_path / 'f'}, 2 files in {tmp_path / 't'}" in out
    assert "1 warning(s) above" in out


# Skipping at evaluation (issue 29): the skip a trained policy holds is an explicit choice.

SKIP_RUN = ROOT / "data" / "runs" / "dqn_gru_skip" / "seed0"


@pytest.mark.skipif(not SKIP_RUN.exists(), reason="no committed skipping run")
def test_load_policy_holds_the_runs_skip_unless_told_another():
    import repro

    assert repro.load_policy(SKIP_RUN, 500).action_skip == 10  # the run's own
    assert repro.load_policy(SKIP_RUN, 500, action_skip=1).action_skip == 1
    for bad in (0, -1, 1.5, True, "1"):
        with pytest.raises(ValueError, match="action_skip must be None or an int >= 1"):
            repro.load_policy(SKIP_RUN, 500, action_skip=bad)


@pytest.mark.skipif(not SKIP_RUN.exists(), reason="no committed skipping run")
def test_evaluate_eval_skip_records_the_skip_it_used(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    argv = ["evaluate", "--run", str(SKIP_RUN), "--checkpoint", "3000", "--episodes", "4"]
    assert main(argv) == 0
    assert main(argv + ["--eval-skip", "1"]) == 0
    out = capsys.readouterr().out
    assert "(skip 10)" in out and "(skip 1, not its own 10)" in out
    d = tmp_path / "repro" / "evaluations" / "data/runs/dqn_gru_skip/seed0"
    own, one = d / "eval_3000_4.csv", d / "eval_3000_4_skip1.csv"
    spec_own = json.loads(own.with_suffix(".json").read_text())
    spec_one = json.loads(one.with_suffix(".json").read_text())
    assert (spec_own["action_skip"], spec_own["run_action_skip"]) == (10, 10)
    assert (spec_one["action_skip"], spec_one["run_action_skip"]) == (1, 10)
    # The default is the run's own skip: the recorded Table IV evaluation, case for case.
    recorded = pd.read_csv(SKIP_RUN / "eval_3000.csv").head(4)
    pd.testing.assert_frame_equal(pd.read_csv(own), recorded)
    assert not pd.read_csv(one).equals(recorded)  # another policy's behaviour


def test_eval_skip_and_skip_each_go_with_their_own_source(capsys):
    run = str(SKIP_RUN)
    for argv, expected in [
        (
            ["evaluate", "--policy", "heading_rule", "--eval-skip", "1", "--out", "x.csv"],
            "--eval-skip goes with --run",
        ),
        (
            ["evaluate", "--run", run, "--checkpoint", "500", "--skip", "1"],
            "--skip is for --policy",
        ),
        (["record", "--policy", "heading_rule", "--eval-skip", "1", "--out", "a.gif"], "--run"),
        (
            ["record", "--run", run, "--checkpoint", "500", "--skip", "2", "--out", "a.gif"],
            "--skip",
        ),
        (["evaluate", "--run", run, "--checkpoint", "500", "--eval-skip", "0"], "0"),
        (["conditions", "--only", "no_such"], "unknown condition"),
    ]:
        code, err = run_main(argv, capsys)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and expected in lines[0], (argv, err)
