"""The conditions sweep: the fixed list, caching, and its report against hand computation."""

import json
from dataclasses import asdict

import numpy as np
import pandas as pd
import pytest

from repro import conditions as C
from repro.artifacts import atomic_write_csv
from repro.config import make_run_config
from repro.report import conditions as R
from repro.schema import EVAL_COLUMNS, REFERENCE_RULES
from repro.train import train


def test_the_condition_list_is_the_one_fixed_in_advance():
    from repro.schema import ENV_PROFILES as PROFILES

    names = [c.name for c in C.conditions()]
    assert names[:2] == ["ideal", "ros_gazebo"]
    assert [f"ros_gazebo_C{c:g}" for c in (0, 0.05, 0.1, 0.2, 0.3, 0.4)] == names[2:8]
    assert names[-5:] == [
        "ideal_random_start",
        "ideal_stage2",
        "ideal_stage3",
        "ros_gazebo_stage2",
        "ros_gazebo_stage3",
    ]
    assert len(names) == len(set(names))
    ideal, ros = asdict(PROFILES["ideal"]), asdict(PROFILES["ros_gazebo"])
    elements = [n for n in names if n.startswith("ros_gazebo_without_")]
    # leave-one-out: every element of the profile is switched back once, and nothing else
    switched = set()
    for c in C.conditions():
        if c.name in elements:
            changed = {k for k, v in c.task.items() if k != "profile"}
            assert all(c.task[k] == ideal[k] for k in changed)
            switched |= changed
    assert switched == {k for k in ros if ros[k] != ideal[k]}
    latency = {c.name: c.task for c in C.conditions() if c.name.startswith("ros_gazebo_C")}
    assert latency["ros_gazebo_C0.3"]["compute_latency"] == 0.3
    assert all(t["latency_jitter"] == 0.0 for t in latency.values())


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    data = tmp_path_factory.mktemp("data")
    cfg = make_run_config("dqn", episodes=2, checkpoints=(2,), eval_episodes=2, snapshot_every=1)
    train(cfg, [0], data / "runs", progress=False)
    return data


def test_the_sweep_caches_each_evaluation_and_recomputes_only_what_changed(tiny_data):
    only = ["ideal", "ros_gazebo_C0.3"]
    per_condition = len(REFERENCE_RULES) + 1  # the reference rules and the one run
    assert C.run_sweep(tiny_data, eval_episodes=3, jobs=1, progress=False, only=only) == (
        2 * per_condition
    )
    assert C.run_sweep(tiny_data, eval_episodes=3, jobs=1, progress=False, only=only) == 0
    f = tiny_data / "conditions" / "ideal" / "runs" / "dqn" / "seed0" / "eval_2.csv"
    assert len(pd.read_csv(f)) == 3
    rule = tiny_data / "conditions" / "ideal" / "baselines" / "heading_rule" / "seed0"
    assert json.loads((rule / "eval_0.json").read_text())["condition"]["name"] == "ideal"
    # another spec (more cases) makes every cached file stale
    assert C.run_sweep(tiny_data, eval_episodes=4, jobs=1, progress=False, only=only) == (
        2 * per_condition
    )
    table = R.conditions_table(tiny_data)
    assert list(table.columns) == R.COLUMNS and len(table) == 2 * per_condition
    rules = table[table["method"].isin(REFERENCE_RULES)]
    assert len(rules) == 2 * len(REFERENCE_RULES)
    assert (rules["seeds"] == 1).all() and (rules["checkpoint"] == 0).all()
    ideal_rule = rules[(rules["condition"] == "ideal") & (rules["method"] == "heading_rule")]
    assert ideal_rule["success_rate"].item() == 1.0  # the rule solves the ideal task


def test_a_condition_names_its_task_whatever_the_run_was_trained_on():
    from repro.config import TaskConfig

    by_name = {c.name: c for c in C.conditions()}
    trained = TaskConfig(stage=3, profile="ros_gazebo", compute_latency=0.3, lidar_noise=0.02)
    ideal = C.evaluation_task(by_name["ideal"], trained)
    assert (ideal.stage, ideal.profile) == (1, "ideal")
    assert ideal.profile_options() == TaskConfig().profile_options()
    assert ideal.lidar_noise == 0.02  # not a regime field: the run's own value stays
    slow = C.evaluation_task(by_name["ros_gazebo_C0.2"], trained)
    assert (slow.stage, slow.profile_options().compute_latency) == (1, 0.2)
    loop = C.evaluation_task(by_name["ros_gazebo"], trained)
    assert loop.profile_options().compute_latency == 0.15  # the profile's, not the run's 0.3
    assert C.evaluation_task(by_name["ros_gazebo_stage2"], trained).stage == 2


def test_a_spec_written_before_the_task_was_recorded_is_current_only_if_its_task_is(tmp_path):
    # Before the fix a condition replaced only its own fields in the run's training task;
    # such a file stays current where that was the same task, and is recomputed elsewhere.
    tiny = dict(episodes=1, checkpoints=(1,), eval_episodes=1, snapshot_every=1)
    train(make_run_config("dqn", **tiny), [0], tmp_path / "runs", progress=False)
    stage3 = make_run_config("dqn", **tiny, task={"stage": 3, "profile": "ros_gazebo"})
    train(stage3, [0], tmp_path / "ros_gazebo_stage3" / "runs", progress=False)
    only = ["ideal", "ros_gazebo_stage2"]
    per_condition = len(REFERENCE_RULES) + 2  # the reference rules and the two runs
    assert C.run_sweep(tmp_path, eval_episodes=2, jobs=1, progress=False, only=only) == (
        2 * per_condition
    )
    for meta in (tmp_path / "conditions").rglob("eval_*.json"):
        spec = json.loads(meta.read_text())
        meta.write_text(json.dumps({k: v for k, v in spec.items() if k != "task"}))
    # only the stage-3 run under `ideal` had another task (stage 3 of the loop)
    assert C.run_sweep(tmp_path, eval_episodes=2, jobs=1, progress=False, only=only) == 1
    redone = tmp_path / "conditions/ideal/ros_gazebo_stage3/dqn/seed0/eval_1.json"
    task = json.loads(redone.read_text())["task"]
    assert (task["stage"], task["profile"]) == (1, "ideal")


def test_unknown_condition_is_refused(tiny_data):
    with pytest.raises(ValueError, match="unknown condition"):
        C.plan(tiny_data, only=["nope"])


def _eval(path, success, collided):
    n = len(success)
    frame = pd.DataFrame(
        {
            "case": range(n),
            "goal_x": 1.0,
            "goal_y": 0.0,
            "goal_distance_m": 1.0,
            "success": success,
            "collided": collided,
            "time_to_goal_s": [7.0 + i if s else np.nan for i, s in enumerate(success)],
            "steps": 40,
        },
        columns=list(EVAL_COLUMNS),
    )
    atomic_write_csv(path, frame)


def test_report_numbers_against_hand_computation(tmp_path):
    root = tmp_path / "conditions"
    root.mkdir()
    (root / "conditions.json").write_text(
        json.dumps(
            [
                {"name": "a", "description": "first", "task": {}, "random_start": False},
                {"name": "b", "description": "second", "task": {}, "random_start": False},
            ]
        )
    )
    # condition a: two seeds of dqn (success 3/4 and 1/4), the rule at 4/4
    _eval(root / "a/runs/dqn/seed0/eval_30.csv", [1, 1, 1, 0], [0, 0, 0, 1])
    _eval(root / "a/runs/dqn/seed1/eval_30.csv", [1, 0, 0, 0], [0, 1, 1, 0])
    _eval(root / "a/baselines/heading_rule/seed0/eval_0.csv", [1, 1, 1, 1], [0, 0, 0, 0])
    # condition b: the rule fails half the cases
    _eval(root / "b/baselines/heading_rule/seed0/eval_0.csv", [1, 0, 1, 0], [0, 0, 0, 1])
    table = R.conditions_table(tmp_path)
    dqn = table[(table["condition"] == "a") & (table["method"] == "dqn")].iloc[0]
    assert dqn["seeds"] == 2 and dqn["success_rate"] == pytest.approx(0.5)
    # time to goal: seed 0 mean(7, 8, 9) = 8, seed 1: 7 -> 7.5
    assert dqn["time_to_goal_s"] == pytest.approx(7.5)
    assert dqn["collision_rate"] == pytest.approx((0.25 + 0.5) / 2)
    assert dqn["timeout_rate"] == pytest.approx((0.0 + 0.25) / 2)
    assert [tuple(r) for r in table[["condition", "method"]].to_numpy()] == [
        ("a", "heading_rule"),
        ("a", "dqn"),
        ("b", "heading_rule"),
    ]
    md = R.conditions_markdown(tmp_path, table)
    assert "falls below 80% success:** `b`." in md
    refs = R.reference_rows(tmp_path, "b")
    assert refs["success_rate"].tolist() == [0.5]


def test_every_condition_has_a_readable_label():
    from repro.conditions import conditions
    from repro.report.conditions import condition_label

    labels = [condition_label(c.name) for c in conditions()]
    assert len(set(labels)) == len(labels)
    for name, text in zip((c.name for c in conditions()), labels, strict=True):
        assert "_" not in text, (name, text)  # no internal ids
    assert condition_label("ros_gazebo_without_beam_layout") == (
        "paper's loop except Gazebo's beam layout"
    )
    assert condition_label("ros_gazebo_C0.2") == "paper's loop, C = 0.2 s, no jitter"


def test_conditions_figure_has_one_legend_outside_and_intervals(tmp_path):
    import json

    import matplotlib.pyplot as plt
    import pandas as pd

    from repro.report.conditions import COLUMNS, conditions_figure

    (tmp_path / "conditions").mkdir()
    names = ["ideal", "ros_gazebo_without_beam_layout"]
    (tmp_path / "conditions" / "conditions.json").write_text(
        json.dumps([{"name": n, "description": n} for n in names])
    )
    rows = [
        (c, m, 3000, 5, 0.6, 0.4, 0.8, 7.0, 0.1, 0.3)
        for c in names
        for m in ("heading_rule", "dqn", "ros_gazebo_stage3/dqn")
    ]
    fig = conditions_figure(tmp_path, pd.DataFrame(rows, columns=COLUMNS))
    try:
        assert all(ax.get_legend() is None for ax in fig.axes)
        assert len(fig.legends) == 1
        titles = [ax.get_title() for ax in fig.axes]
        assert titles == [
            "trained in the ideal task, stage 1",
            "trained in the paper's loop, stage 3 (obstacles)",
        ]
        assert not any("data/" in t for t in titles)
        ticks = [t.get_text() for t in fig.axes[0].get_yticklabels()]
        assert ticks == ["ideal task", "paper's loop except Gazebo's beam layout"]
        assert "dashed line" in fig.get_suptitle()
        # The interval over seeds is drawn as a bar from the CI's low to its high end.
        segments = [
            seg
            for coll in fig.axes[0].collections
            for seg in getattr(coll, "get_segments", lambda: [])()
        ]
        assert any(np.allclose([seg[0][0], seg[1][0]], [0.4, 0.8]) for seg in segments)
    finally:
        plt.close(fig)


def test_the_without_skipping_family_evaluates_each_checkpoint_of_a_skipping_run_with_skip_1(
    tmp_path,
):
    from repro import load_policy
    from repro.evaluate import evaluate, make_cases

    tiny = dict(episodes=2, checkpoints=(1, 2), eval_episodes=2, snapshot_every=1)
    train(make_run_config("dqn_skip", **tiny), [0], tmp_path / "runs", progress=False)
    train(make_run_config("dqn", **tiny), [0], tmp_path / "runs", progress=False)
    items = C.plan(tmp_path, only=["without_skipping"])
    # the skipping run only, at every checkpoint, greedy at every step
    assert [(i.method, i.checkpoint, i.action_skip) for i in items] == [
        ("dqn_skip", 1, 1),
        ("dqn_skip", 2, 1),
    ]
    assert (
        C.run_sweep(tmp_path, eval_episodes=3, jobs=1, progress=False, only=["without_skipping"])
        == 2
    )
    assert (
        C.run_sweep(tmp_path, eval_episodes=3, jobs=1, progress=False, only=["without_skipping"])
        == 0
    )
    # computing one family keeps the whole fixed list of conditions for the report
    listed = json.loads((tmp_path / "conditions" / "conditions.json").read_text())
    assert [c["name"] for c in listed] == [c.name for c in C.conditions()]
    f = tmp_path / "conditions/without_skipping/runs/dqn_skip/seed0/eval_2.csv"
    spec = json.loads(f.with_suffix(".json").read_text())
    assert spec["action_skip"] == 1 and spec["condition"]["task"] is None
    run = tmp_path / "runs" / "dqn_skip" / "seed0"
    policy = load_policy(run, 2, action_skip=1)
    task = policy.config.task
    assert spec["task"] == json.loads(json.dumps(C.task_dict(task)))  # the run's own task
    cases = make_cases(3, policy.config.eval_seed)
    expected, _ = evaluate(policy, task, cases, policy.config.eval_seed)
    atomic_write_csv(tmp_path / "direct.csv", expected)
    assert f.read_bytes() == (tmp_path / "direct.csv").read_bytes()
