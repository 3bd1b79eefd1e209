"""Algorithm 1: the skip rule, epsilon, targets, updates against reference torch modules,
batch independence of lockstep seeds, target syncs, config validation."""

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from repro.agents.dqn import DQNAgent
from repro.agents.update import td_targets
from repro.config import METHODS, AgentConfig, ConfigError, make_run_config

OBS = 26


class ScriptedRNG:
    """Stands in for a seed's numpy Generator: scripted uniforms and random actions."""

    def __init__(self, uniforms, actions):
        self.uniforms, self.actions = list(uniforms), list(actions)

    def random(self):
        return self.uniforms.pop(0)

    def integers(self, n):
        return self.actions.pop(0)


def test_skip_rule_follows_algorithm_1_line_8():
    cfg = dataclasses.replace(METHODS["dqn_gru_skip"], epsilon_start=0.5)
    agent = DQNAgent(cfg, [0], OBS, 5)
    agent.begin_episode(0, np.zeros(OBS, np.float32))
    greedy = int(np.argmax(agent.q_values()[0]))
    # u < 0.5 -> random. Steps 0..21: random at t=3 (action 4) and t=10 (action 1).
    uniforms = [0.9] * 22
    uniforms[3], uniforms[10] = 0.1, 0.2
    agent.rngs[0] = ScriptedRNG(uniforms, [4, 1])
    taken = []
    for _ in range(22):
        # the Q-values are constant here because the observation does not change
        a, _ = agent.act()
        taken.append(int(a[0]))
        agent.observe(0, int(a[0]), 0.0, False, np.zeros(OBS, np.float32))
    g = greedy
    # t=0 greedy (first step), t=1,2 repeat, t=3 random 4, t=4..9 repeat 4,
    # t=10 random 1 (a random draw wins over the decision step), t=11..19 repeat 1, t=20 greedy.
    expected = [g, g, g, 4, 4, 4, 4, 4, 4, 4, 1] + [1] * 9 + [g, g]
    assert taken == expected


def test_without_skip_every_non_random_step_is_greedy():
    cfg = dataclasses.replace(METHODS["dqn"], epsilon_start=0.5)
    agent = DQNAgent(cfg, [0], OBS, 5)
    agent.begin_episode(0, np.zeros(OBS, np.float32))
    g = int(np.argmax(agent.q_values()[0]))
    agent.rngs[0] = ScriptedRNG([0.9, 0.1, 0.9, 0.9], [3])
    taken = []
    for _ in range(4):
        a, _ = agent.act()
        taken.append(int(a[0]))
        agent.observe(0, int(a[0]), 0.0, False, np.zeros(OBS, np.float32))
    assert taken == [g, 3, g, g]


def test_epsilon_schedule_per_episode_with_floor():
    agent = DQNAgent(METHODS["dqn"], [0], OBS, 5)
    values = []
    for _ in range(400):
        values.append(agent.epsilon[0])
        agent.end_episode(0)
    assert values[0] == 1.0
    assert values[1] == pytest.approx(0.99)
    assert values[100] == pytest.approx(0.99**100)
    assert values[298] == pytest.approx(0.99**298) and values[298] > 0.05
    assert values[299] == 0.05 and values[399] == 0.05


def test_td_targets_terminal_versus_truncation():
    r = torch.tensor([1.0, 1.0, -100.0])
    terminal = torch.tensor([0.0, 0.0, 1.0])  # a truncation is stored as non-terminal
    next_q = torch.tensor([2.0, -3.0, 50.0])
    y = td_targets(r, terminal, next_q, 0.99)
    assert torch.allclose(y, torch.tensor([1.0 + 0.99 * 2.0, 1.0 - 0.99 * 3.0, -100.0]))


def _fill(agent, n, rng):
    for k in range(len(agent.seeds)):
        agent.begin_episode(k, rng.random(OBS, dtype=np.float32))
    for _ in range(n):
        for k in range(len(agent.seeds)):
            agent.observe(
                k,
                int(rng.integers(5)),
                float(rng.normal()),
                bool(rng.random() < 0.05),
                rng.random(OBS, dtype=np.float32),
            )
            if (
                agent.replays[k].is_transition[(agent.replays[k].rows - 2)]
                and agent.replays[k].terminal[(agent.replays[k].rows - 2)]
            ):
                agent.begin_episode(k, rng.random(OBS, dtype=np.float32))


def test_mlp_update_matches_a_reference_torch_model():
    cfg = dataclasses.replace(METHODS["dqn"], dropout=0.0)
    agent = DQNAgent(cfg, [0], OBS, 5)
    _fill(agent, 100, np.random.default_rng(0))
    p = agent.online.model_state(0)
    ref = nn.Sequential(
        nn.Linear(OBS, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 5)
    )
    with torch.no_grad():
        for i, n in ((0, "1"), (2, "2"), (4, "3")):
            ref[i].weight.copy_(p["w" + n].T)
            ref[i].bias.copy_(p["b" + n][0])
    target = nn.Sequential(*[m for m in ref])  # target == online at the first update
    target = __import__("copy").deepcopy(ref)
    opt = torch.optim.RMSprop(
        ref.parameters(), lr=cfg.learning_rate, alpha=cfg.rmsprop_rho, eps=cfg.rmsprop_eps
    )
    # Draw the same minibatch the agent will draw.
    rng_copy = np.random.default_rng()
    rng_copy.bit_generator.state = agent.rngs[0].bit_generator.state
    o, a, r, term, o2 = agent.replays[0].sample(cfg.batch_size, rng_copy)
    loss = agent.learn()[0]
    x, x2 = torch.from_numpy(o[:, -1]), torch.from_numpy(o2[:, -1])
    y = (
        torch.from_numpy(r)
        + cfg.gamma * (1 - torch.from_numpy(term).float()) * target(x2).max(1).values.detach()
    )
    q = ref(x).gather(1, torch.from_numpy(a)[:, None])[:, 0]
    ref_loss = ((q - y) ** 2).mean()
    opt.zero_grad()
    ref_loss.backward()
    opt.step()
    assert loss == pytest.approx(ref_loss.item(), rel=1e-5)
    p = agent.online.model_state(0)
    assert torch.allclose(ref[0].weight, p["w1"].T, atol=1e-6)
    assert torch.allclose(ref[4].bias, p["b3"][0], atol=1e-6)


def test_gru_network_matches_torch_gru():
    agent = DQNAgent(METHODS["dqn_gru"], [0], OBS, 5)
    p = agent.online.model_state(0)
    h = 64
    dense, gru = nn.Linear(OBS, h), nn.GRU(h, h, batch_first=True)
    head1, head2 = nn.Linear(h, h), nn.Linear(h, 5)
    with torch.no_grad():
        dense.weight.copy_(p["w_in"].T)
        dense.bias.copy_(p["b_in"][0])
        gru.weight_ih_l0.copy_(p["w_ih"].T)
        gru.bias_ih_l0.copy_(p["b_ih"][0])
        gru.weight_hh_l0.copy_(p["w_hh"].T)
        gru.bias_hh_l0.copy_(p["b_hh"][0] + 0.1)  # non-zero biases exercise the reset gate
        head1.weight.copy_(p["w1"].T)
        head2.weight.copy_(p["w2"].T)
        head1.bias.zero_()
        head2.bias.zero_()
        agent.online.b_hh[0] += 0.1
    x = torch.randn(7, 4, OBS)
    _, hn = gru(torch.relu(dense(x)))
    expected = head2(torch.relu(head1(hn[0])))
    got = agent.online(x[None])[0]
    assert torch.allclose(got, expected, atol=1e-5)


@pytest.mark.parametrize("method", list(METHODS))
def test_seed_result_does_not_depend_on_its_batch(method):
    def run(seeds, watch=2):
        cfg = METHODS[method]
        agent = DQNAgent(cfg, seeds, OBS, 5)
        rngs = {s: np.random.default_rng(100 + s) for s in seeds}
        for k, s in enumerate(seeds):
            agent.begin_episode(k, rngs[s].random(OBS, dtype=np.float32))
        trace = []
        for i in range(150):
            a, mq = agent.act()
            for k, s in enumerate(seeds):
                end = (i + s) % 29 == 28
                agent.observe(
                    k,
                    int(a[k]),
                    float(rngs[s].random()),
                    end,
                    rngs[s].random(OBS, dtype=np.float32),
                )
                if end:
                    agent.end_episode(k)
                    agent.begin_episode(k, rngs[s].random(OBS, dtype=np.float32))
            loss = agent.learn()
            j = seeds.index(watch)
            trace.append((a[j], mq[j], loss[j]))
        return np.array(trace, dtype=np.float64), agent.online.model_state(seeds.index(watch))

    alone, p1 = run([2])
    batched, p5 = run([0, 1, 2, 3, 4])
    assert np.array_equal(alone, batched, equal_nan=True)
    assert all(torch.equal(p1[n], p5[n]) for n in p1)


def test_seed_that_is_not_ready_sits_out_without_side_effects():
    cfg = METHODS["dqn"]
    agent = DQNAgent(cfg, [0, 1], OBS, 5)
    rng = np.random.default_rng(0)
    agent.begin_episode(0, rng.random(OBS, dtype=np.float32))
    agent.begin_episode(1, rng.random(OBS, dtype=np.float32))
    for _ in range(70):  # seed 0 has 70 transitions, seed 1 none
        agent.observe(0, 1, 0.0, False, rng.random(OBS, dtype=np.float32))
    before = agent.online.model_state(1)
    losses = agent.learn()
    assert np.isfinite(losses[0]) and np.isnan(losses[1])
    after = agent.online.model_state(1)
    assert all(torch.equal(before[n], after[n]) for n in before)
    assert torch.count_nonzero(agent.optimizer.square_avg[0][1]) == 0


def test_target_network_syncs_every_2000_steps():
    agent = DQNAgent(METHODS["dqn"], [0], OBS, 5)
    rng = np.random.default_rng(0)
    agent.begin_episode(0, rng.random(OBS, dtype=np.float32))
    synced_at = []
    for step in range(1, 4101):
        agent.observe(0, 0, 1.0, False, rng.random(OBS, dtype=np.float32))
        if torch.equal(agent.online.w1, agent.target.w1) and step > 100:
            synced_at.append(step)
        agent.learn()  # the online net moves away from the target after every step
    assert synced_at == [2000, 4000]


def test_per_episode_target_update_option():
    cfg = dataclasses.replace(METHODS["dqn"], target_update="per_episode")
    agent = DQNAgent(cfg, [0], OBS, 5)
    _fill(agent, 80, np.random.default_rng(1))
    agent.learn()
    assert not torch.equal(agent.online.w1, agent.target.w1)
    agent.end_episode(0)
    assert torch.equal(agent.online.w1, agent.target.w1)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"epsilon_start": 1.5}, "epsilon_start"),
        ({"epsilon_min": -0.1}, "epsilon_min"),
        ({"action_skip": 0}, "action_skip"),
        ({"history": 0}, "history"),
        ({"batch_size": 128, "replay_capacity": 64}, "batch_size"),
        ({"network": "lstm"}, "network"),
        ({"target_update": "sometimes"}, "target_update"),
        ({"learning_rate": -1.0}, "learning_rate"),
    ],
)
def test_invalid_agent_values_are_clear_errors(change, message):
    base = dataclasses.asdict(METHODS["dqn_gru"])
    base.update(change)
    with pytest.raises(ConfigError, match=message):
        AgentConfig(**base)


def test_run_config_validation():
    with pytest.raises(ConfigError, match="unknown method"):
        make_run_config("ppo")
    with pytest.raises(ConfigError, match="strictly increasing"):
        make_run_config("dqn", episodes=30, checkpoints=(20, 10))
    with pytest.raises(ConfigError, match="exceed"):
        make_run_config("dqn", episodes=10, checkpoints=(5, 20))
    with pytest.raises(ConfigError, match="unknown agent option"):
        make_run_config("dqn", agent={"lr": 0.1})


def test_methods_differ_only_in_network_history_and_skip():
    a, b, c = (dataclasses.asdict(METHODS[m]) for m in ("dqn", "dqn_gru", "dqn_gru_skip"))
    differing = {k for k in a if not (a[k] == b[k] == c[k])}
    assert differing == {"network", "history", "action_skip"}
    assert (a["history"], b["history"], c["history"]) == (1, 4, 4)
    assert (a["action_skip"], b["action_skip"], c["action_skip"]) == (1, 1, 10)


def test_a_seed_that_is_not_ready_draws_no_dropout_masks():
    agent = DQNAgent(METHODS["dqn"], [0, 1], OBS, 5)
    rng = np.random.default_rng(0)
    agent.begin_episode(0, rng.random(OBS, dtype=np.float32))
    agent.begin_episode(1, rng.random(OBS, dtype=np.float32))
    for _ in range(70):
        agent.observe(0, 1, 0.0, False, rng.random(OBS, dtype=np.float32))
    before = [g.get_state().clone() for g in agent.torch_gens]
    agent.learn()
    assert torch.equal(agent.torch_gens[1].get_state(), before[1])  # seed 1: not ready
    assert not torch.equal(agent.torch_gens[0].get_state(), before[0])  # seed 0 drew masks
