"""Reproduction of Kim, Nengroo, Har: "Reinforcement Learning for Navigation of Mobile Robot
with LiDAR" (DQN, DQN+GRU, DQN+GRU+action skipping) in dm-control/MuJoCo with PyTorch.

Data flows one way: ``env`` (the task) -> ``agents`` (Algorithm 1) -> ``train``/``evaluate``
(one run) -> ``grid`` (many runs) -> ``data/`` -> ``report`` (figures and Table IV).
"""

__version__ = "0.1.0"
