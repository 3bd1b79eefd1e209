"""Learning works: after a short training run the greedy policy clearly beats the untrained
network's greedy policy on the same fixed evaluation cases. Broken learning (wrong targets,
signs, optimizer, replay) leaves the trained policy near the untrained one."""

import pandas as pd
import torch

from repro.config import make_run_config
from repro.train import train

torch.set_num_threads(1)


def test_dqn_learns_to_reach_goals(tmp_path):
    cfg = make_run_config(
        "dqn", episodes=80, checkpoints=(1, 80), eval_episodes=20, snapshot_every=1000
    )
    (d,) = train(cfg, [0], tmp_path, progress=False)
    untrained = pd.read_csv(d / "eval_1.csv")["success"].mean()
    trained = pd.read_csv(d / "eval_80.csv")["success"].mean()
    assert trained >= 0.6, (untrained, trained)
    assert trained - untrained >= 0.4, (untrained, trained)
    episodes = pd.read_csv(d / "episodes.csv")
    # and the training curve rises: more goals per episode late than early
    assert episodes["goals_reached"].iloc[-20:].mean() > episodes["goals_reached"].iloc[:20].mean()
