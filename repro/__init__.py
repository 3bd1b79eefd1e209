"""Reproduction of Kim, Nengroo, Har: "Reinforcement Learning for Navigation of Mobile Robot
with LiDAR" (DQN, DQN+GRU, DQN+GRU+action skipping) in dm-control/MuJoCo with PyTorch.

Data flows one way: ``env`` (the task) -> ``agents`` (Algorithm 1) -> ``train``/``evaluate``
(one run) -> ``grid`` (many runs) -> ``data/`` -> ``report`` (figures and Table IV).

Use a trained agent::

    import repro
    policy = repro.load_policy("data/runs/dqn_gru/seed0", checkpoint=3000)
    action = policy.reset(first_observation)   # then: action = policy(observation)
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["load_policy"]


def load_policy(run_dir, checkpoint: int, device: str = "cpu"):
    """The greedy ``Policy`` of one run's checkpoint (its window and skip rule, dropout off).

    The checkpoint is verified against the run's manifest and directory first
    (``repro.runs.load_run_checkpoint``). Acts exactly as the Table IV evaluation does
    (``repro evaluate``); see
    ``repro.agents.policy`` for ``reset``, ``__call__``, ``predict`` and ``q_values``.
    """
    from pathlib import Path

    from repro.agents.policy import GreedyPolicy
    from repro.runs import load_run_checkpoint

    path = Path(run_dir) / f"checkpoint_{checkpoint}.pt"
    if not path.exists():
        available = sorted(p.name for p in Path(run_dir).glob("checkpoint_*.pt"))
        raise FileNotFoundError(f"no {path}; available: {', '.join(available) or 'none'}")
    config, net, _meta = load_run_checkpoint(run_dir, checkpoint, device=device)
    policy = GreedyPolicy(net.eval(), config.agent.history, config.agent.action_skip)
    policy.config = config
    return policy
