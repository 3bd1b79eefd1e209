"""The network kind is looked up once: every kind is registered everywhere, another fails."""

import pytest
import torch

from repro import grid, schema
from repro.agents import update
from repro.agents.networks import ARCHITECTURES, StackedQNetwork, architecture
from repro.config import AgentConfig, ConfigError


def test_every_kind_is_registered_once_everywhere():
    assert tuple(ARCHITECTURES) == schema.NETWORKS
    assert set(grid.FIXED_MS) == set(grid.PER_SEED_MS) == set(schema.NETWORKS)


def test_an_unregistered_kind_fails_loudly():
    with pytest.raises(ValueError, match="network must be one of"):
        architecture("lstm")
    with pytest.raises(ValueError, match="network must be one of"):
        StackedQNetwork("lstm", 26, 5, 64, 0.0, [torch.Generator()])
    with pytest.raises(ValueError, match="network must be one of"):
        update._step_function("fused", "lstm")  # never another kind's step
    with pytest.raises(ConfigError, match="network must be one of"):
        AgentConfig(network="lstm")
