"""Agents: Q-networks, the replay memory and Algorithm 1 (``dqn.DQNAgent``)."""
