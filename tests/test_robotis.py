"""The ROBOTIS learning rule's options (repro.config.LEARNERS, repro.agents.robotis), each
against a hand computation of what turtlebot3_machine_learning 33064da's trainModel and
its loop do."""

import copy

import numpy as np
import pytest
import torch

from repro import env as nav
from repro.agents.dqn import DQNAgent
from repro.agents.robotis import fit_chunks, robotis_step, training_rows
from repro.config import LEARNERS, ConfigError, TaskConfig, make_run_config

OBS, A = nav.OBS_DIM, nav.NUM_ACTIONS


def robotis_agent(method="dqn_gru", **agent):
    cfg = make_run_config(method, learner="robotis", agent=agent)
    return cfg, DQNAgent(cfg.agent, [0], OBS, A)


def minibatch(cfg, terminal_at=(3, 40), seed=0):
    rng = np.random.default_rng(seed)
    b, h = cfg.agent.batch_size, cfg.agent.history
    obs = rng.normal(size=(1, b, h, OBS)).astype(np.float32)
    next_obs = rng.normal(size=(1, b, h, OBS)).astype(np.float32)
    action = rng.integers(A, size=(1, b))
    reward = rng.normal(scale=10, size=(1, b)).astype(np.float32)
    terminal = np.zeros((1, b), np.float32)
    terminal[0, list(terminal_at)] = 1.0
    return obs, action, reward, terminal, next_obs


def keras_reference(agent, batch, use_online: bool):
    """ROBOTIS's trainModel for one seed, written as its loop reads: rows, targets, the
    shuffle (from a copy of the seed's RNG, as robotis_step draws it), then Keras fit's
    batches of 64, each one RMSprop step on mse over all outputs. Returns the parameters."""
    obs, action, reward, terminal, next_obs = (x[0] for x in batch)
    net, target = copy.deepcopy(agent.online), agent.target
    cfg = agent.config
    predict = lambda m, x: m(torch.from_numpy(x[None, None]))[0, 0].detach()  # noqa: E731
    xs, ys = [], []
    for j in range(len(action)):
        q_value = predict(net, obs[j])
        next_target = predict(net if use_online else target, next_obs[j])
        done = bool(terminal[j])
        r = float(reward[j])
        next_q = r if done else r + cfg.gamma * next_target.max().item()
        y = q_value.clone()
        y[action[j]] = next_q
        xs.append(obs[j])
        ys.append(y)
        if done:
            xs.append(next_obs[j])
            ys.append(torch.full((A,), float(reward[j])))
    order = copy.deepcopy(agent.rngs[0]).permutation(len(xs))
    opt = torch.optim.RMSprop(
        net.parameters(), lr=cfg.learning_rate, alpha=cfg.rmsprop_rho, eps=cfg.rmsprop_eps
    )
    for start in range(0, len(xs), cfg.batch_size):
        rows = order[start : start + cfg.batch_size]
        x = torch.from_numpy(np.stack([xs[i] for i in rows]))[None]
        y = torch.stack([ys[i] for i in rows])[None]
        opt.zero_grad()
        ((net(x) - y) ** 2).mean().backward()  # Keras mse: mean over outputs and rows
        opt.step()
    return {n: p.detach() for n, p in net.named_parameters()}


@pytest.mark.parametrize("use_online", [True, False])
@pytest.mark.parametrize("method", ["dqn_gru", "dqn_nodrop"])
def test_one_update_is_two_keras_fit_steps_over_the_rows_trainmodel_builds(method, use_online):
    cfg, agent = robotis_agent(method)
    agent.target.load_model_state(0, {k: v * 0.5 for k, v in agent.online.model_state(0).items()})
    batch = minibatch(cfg)
    expected = keras_reference(agent, batch, use_online)
    robotis_step(agent, *batch, np.array([True]), np.array([use_online]))
    for name, p in agent.online.named_parameters():
        torch.testing.assert_close(p.detach(), expected[name], rtol=1e-5, atol=1e-6)


def test_the_extra_row_of_a_terminal_transition_targets_its_reward_on_every_output():
    cfg, agent = robotis_agent("dqn")
    obs, action, reward, terminal, next_obs = map(torch.from_numpy, minibatch(cfg))
    q = torch.randn(1, cfg.agent.batch_size, A)
    y_taken = torch.randn(1, cfg.agent.batch_size)
    source, from_next, y, w, valid = training_rows(
        q, action, reward, terminal, y_taken, "all", terminal_rows=True
    )
    b = cfg.agent.batch_size
    # trainModel's order: row j, then its extra row when j is terminal (here 3 and 40).
    assert valid[0].sum() == b + 2 and valid[0, : b + 2].all()
    assert source[0, :6].tolist() == [0, 1, 2, 3, 3, 4] and source[0, 42].item() == 40
    assert from_next[0].nonzero().flatten().tolist() == [4, 42]
    torch.testing.assert_close(y[0, 4], reward[0, 3].expand(A))
    torch.testing.assert_close(w[0, 4], torch.full((A,), 1 / A))
    # The sampled rows: the untaken outputs target the net's own prediction, the taken its y.
    j = 7  # row 8: transition 7, after transition 3's extra row
    expected = q[0, j].clone()
    expected[action[0, j]] = y_taken[0, j]
    torch.testing.assert_close(y[0, j + 1], expected)
    _, _, _, w_taken, _ = training_rows(
        q, action, reward, terminal, y_taken, "taken", terminal_rows=False
    )
    assert w_taken[0, j].tolist() == [float(a == action[0, j]) for a in range(A)]


def test_keras_fit_takes_two_steps_only_when_there_are_extra_rows():
    rng = [np.random.default_rng(0), np.random.default_rng(1)]
    valid = np.zeros((2, 128), bool)
    valid[:, :64] = True
    valid[0, 64:66] = True  # seed 0: two terminal rows; seed 1: none
    chunks = fit_chunks(valid, 64, "keras_fit", rng, np.array([True, True]))
    assert len(chunks) == 2
    (i1, m1), (i2, m2) = chunks
    assert m1.sum(axis=1).tolist() == [64, 64] and m2.sum(axis=1).tolist() == [2, 0]
    assert sorted(np.concatenate([i1[0], i2[0, :2]]).tolist()) == list(range(66))
    none = valid.copy()
    none[0, 64:] = False
    assert len(fit_chunks(none, 64, "keras_fit", rng, np.array([True, True]))) == 1
    ((index, mask),) = fit_chunks(valid, 64, "one", rng, np.array([True, True]))
    assert mask.sum(axis=1).tolist() == [66, 64]


def test_targets_switch_to_the_target_net_after_robotis_global_step_2000():
    # ROBOTIS's loop trains with the online net while global_step <= target_update, and
    # counts global_step after training, only on steps that do not end the episode.
    cfg, agent = robotis_agent("dqn", online_targets_steps=5)
    agent.begin_episode(0, np.zeros(OBS, np.float32))
    global_step, seen = 0, []
    for episode_length in (3, 2, 4):
        for t in range(episode_length):
            agent.observe(0, 0, 0.0, False, np.zeros(OBS, np.float32))
            assert agent.online_targets()[0] == (global_step <= 5), (global_step, seen)
            seen.append(bool(agent.online_targets()[0]))
            last = t == episode_length - 1
            if last:
                agent.end_episode(0)
                agent.begin_episode(0, np.zeros(OBS, np.float32))
            else:
                global_step += 1
    # global_step per step: 0 1 2 | 2 3 | 3 4 5 6 (the last steps of episodes not counted)
    assert seen == [True] * 8 + [False]
    assert not DQNAgent(make_run_config("dqn").agent, [0], OBS, A).online_targets().any()


def test_the_decision_limit_truncates_after_that_many_steps_not_as_a_terminal():
    env = nav.load(1, seed=0, decision_limit=3)
    env.reset()
    steps = [env.step(2) for _ in range(3)]
    assert [ts.last() for ts in steps] == [False, False, True] and steps[-1].discount == 1.0
    task = TaskConfig(decision_limit=501)
    assert task.env_options()["decision_limit"] == 501
    with pytest.raises(ConfigError, match="decision_limit"):
        TaskConfig(decision_limit=0)


def test_the_robotis_preset_switches_every_element_on_and_each_can_be_switched_off():
    cfg = make_run_config("dqn_gru_skip", learner="robotis")
    a, t = cfg.agent, cfg.task
    assert (a.online_targets_steps, a.target_update, a.terminal_rows) == (2000, "per_episode", True)
    assert (a.loss_outputs, a.fit_steps) == ("all", "keras_fit")
    assert (t.collision_penalty, t.decision_limit) == (-200.0, 501)
    assert (a.network, a.history, a.action_skip) == ("gru", 4, 10)  # the method stays
    off = make_run_config("dqn", learner="robotis", agent={"terminal_rows": False})
    assert not off.agent.terminal_rows and off.agent.loss_outputs == "all"
    assert set(LEARNERS) == {"paper", "robotis"}
    with pytest.raises(ConfigError, match="unknown learner"):
        make_run_config("dqn", learner="keras")
    with pytest.raises(ConfigError, match="terminal_rows must be true or false"):
        make_run_config("dqn", agent={"terminal_rows": 1})


def test_a_config_without_the_options_reads_exactly_as_before_they_existed():
    d = make_run_config("dqn").to_dict()
    for name in ("online_targets_steps", "terminal_rows", "loss_outputs", "fit_steps"):
        assert name not in d["agent"]
    assert "decision_limit" not in d["task"]
    assert "decision_limit" in make_run_config("dqn", learner="robotis").to_dict()["task"]


def test_the_robotis_learner_runs_on_autograd_and_refuses_the_fused_step():
    cfg = make_run_config("dqn", learner="robotis")
    with pytest.raises(ConfigError, match="autograd update only"):
        DQNAgent(cfg.agent, [0], OBS, A, update_backend="fused")
    agent = DQNAgent(cfg.agent, [0], OBS, A, update_backend="auto")
    assert agent.update.info.startswith("autograd") and "ROBOTIS learner" in agent.update.info


def test_the_screen_predictions_are_judged_as_fixed():
    import pandas as pd

    from repro.report import robotis

    def table(at500, at1000):
        rows = [
            {"method": m, "episodes": e, "seeds": 3, "success_rate": v, "time_to_goal_s": 9.0}
            for e, values in ((500, at500), (1000, at1000))
            for m, v in zip(("dqn", "dqn_gru", "dqn_gru_skip"), values, strict=True)
        ]
        return pd.DataFrame(rows)

    paper_like = robotis.predictions(table((0.26, 0.3, 0.48), (0.32, 0.49, 0.65)), {"dqn": -1.0})
    assert [p["holds"] for p in paper_like] == [True, True, True]
    assert "confirmatory grid" in robotis.verdict(paper_like)
    ours = robotis.predictions(table((0.9, 1.0, 0.55), (1.0, 1.0, 1.0)), {"dqn": 40.0})
    assert [p["holds"] for p in ours] == [False, False, False]  # one in band; ties do not order
    assert "does not explain" in robotis.verdict(ours)
    unfinished = robotis.predictions(table((0.3, 0.3, 0.3), (0.5, float("nan"), 0.6)), {})
    assert [p["holds"] for p in unfinished] == [True, None, None]
    assert unfinished[2]["numbers"] == "60% vs not finished vs 50%"
    assert "incomplete" in robotis.verdict(unfinished)
    nan = float("nan")
    # P1 is decided once two methods are out of the band, whatever the third does
    early = robotis.predictions(table((0.99, nan, 1.0), (1.0, nan, 1.0)), {"dqn": 40.0})
    assert [p["holds"] for p in early] == [False, False, False]  # P3: skip 100% = dqn 100%
    assert "does not explain" in robotis.verdict(early)
    # P3 is decided once two finished methods are out of its order, not before
    p3 = lambda at1000: robotis.predictions(table((0.3,) * 3, at1000), {})[2]["holds"]  # noqa: E731
    assert p3((0.5, nan, 0.9)) is None
    assert p3((0.5, 0.7, nan)) is None
    assert p3((0.6, 0.5, nan)) is False
    assert p3((nan, 0.8, 0.8)) is False
    assert p3((0.5, 0.7, 0.9)) is True
    assert robotis.predictions(table((0.99, nan, nan), (nan,) * 3), {})[0]["holds"] is None
    # a method counts only with every seed of the screen: one seed's 30% decides nothing
    partial = table((0.3, 0.3, 0.9), (0.5,) * 3)
    partial.loc[partial["method"] == "dqn_gru", "seeds"] = 1
    assert robotis.predictions(partial, {})[0]["holds"] is None
    assert robotis.predictions(partial, {})[0]["numbers"] == (
        "dqn 30%, dqn_gru not finished, dqn_gru_skip 90%"
    )


def test_the_screen_summary_counts_a_method_only_with_every_seed(tmp_path):
    from test_report import write_run

    from repro.report import robotis

    screen = robotis.screen_dir(tmp_path)
    for method, seeds in (("dqn", (200, 201, 202)), ("dqn_gru", (200,))):
        for seed in seeds:
            write_run(screen / "runs" / method / f"seed{seed}", method, seed, 500, (500, 1000))
    table, max_q = robotis.summary(tmp_path)
    assert set(max_q) == {"dqn"}  # the GRU has 1 of 3 seeds: no mean max-Q yet
    p1, _, p3 = robotis.predictions(table, max_q)
    assert "dqn_gru not finished" in p1["numbers"] and p3["holds"] is None
