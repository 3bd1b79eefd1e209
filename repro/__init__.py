"""Reproduction of Kim, Nengroo, Har: "Reinforcement Learning for Navigation of Mobile Robot
with LiDAR" (DQN, DQN+GRU, DQN+GRU+action skipping) in dm-control/MuJoCo with PyTorch.

Data flows one way: ``env`` (the task) -> ``agents`` (Algorithm 1) -> ``train``/``evaluate``
(one run) -> ``grid`` (many runs) -> ``data/`` -> ``report`` (figures and Table IV).

Use a trained agent::

    import repro
    policy = repro.load_policy("data/runs/dqn_gru/seed0", checkpoint=3000)
    action = policy.reset(first_observation)   # then: action = policy(observation)

``import repro`` registers the Gymnasium ids ``repro/NavStage1-v0`` .. ``repro/NavStage3-v0``
(``GYM_IDS``; the env module loads only when one is made).
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["GYM_IDS", "load_policy"]

GYM_IDS = {stage: f"repro/NavStage{stage}-v0" for stage in (1, 2, 3)}
"""Gymnasium ids: ``gymnasium.make(repro.GYM_IDS[1], profile="ros_gazebo")``."""


def _register_gym_ids() -> None:
    # By entry-point string, so that registering imports neither MuJoCo nor torch.
    import gymnasium

    for stage, gym_id in GYM_IDS.items():
        if gym_id not in gymnasium.registry:  # importlib.reload must not warn
            gymnasium.register(id=gym_id, entry_point="repro.env:make_gym", kwargs={"stage": stage})


_register_gym_ids()


def load_policy(run_dir, checkpoint: int, device: str = "cpu", action_skip: int | None = None):
    """The greedy ``Policy`` of one run's checkpoint (its window and skip rule, dropout off).

    ``action_skip``: how many steps each decision is held at evaluation; None (the default)
    is the run's own skip (Algorithm 1 puts the skip rule in training; the paper does not say
    how its evaluation acted, so ``action_skip=1``, greedy at every step, is the other choice).

    The checkpoint is verified against the run's manifest and directory first
    (``repro.runs.load_run_checkpoint``). Acts exactly as the Table IV evaluation does
    (``repro evaluate``); see
    ``repro.agents.policy`` for ``reset``, ``__call__``, ``predict`` and ``q_values``.
    """
    import numbers

    import torch

    from repro.agents.policy import GreedyPolicy
    from repro.runs import load_run_checkpoint, require_checkpoint

    if not isinstance(checkpoint, numbers.Integral) or isinstance(checkpoint, bool):
        raise TypeError(f"checkpoint must be an int (episodes), got {checkpoint!r}")
    checkpoint = int(checkpoint)
    if action_skip is not None and (
        not isinstance(action_skip, numbers.Integral)
        or isinstance(action_skip, bool)
        or action_skip < 1
    ):
        raise ValueError(f"action_skip must be None or an int >= 1, got {action_skip!r}")
    if torch.device(device).type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device {device!r}: no CUDA GPU is available on this machine")
    require_checkpoint(run_dir, checkpoint)
    config, net, _meta = load_run_checkpoint(run_dir, checkpoint, device=device)
    skip = config.agent.action_skip if action_skip is None else int(action_skip)
    policy = GreedyPolicy(net.eval(), config.agent.history, skip)
    policy.config = config
    return policy
