"""The ablations differ from their parent method in exactly the fields they isolate."""

import dataclasses

import pytest
import torch

from repro.config import METHODS, make_run_config
from repro.runs import make_network
from repro.schema import ABLATION_METHODS, ABLATION_PARENTS


@pytest.mark.parametrize("method", ABLATION_METHODS)
def test_each_ablation_differs_from_its_parent_only_in_the_isolated_fields(method):
    parent, fields = ABLATION_PARENTS[method]
    a, b = dataclasses.asdict(METHODS[method]), dataclasses.asdict(METHODS[parent])
    assert {k for k in a if a[k] != b[k]} == fields


def test_the_ablation_table_of_issue_12():
    m = METHODS
    assert (m["dqn_nodrop"].network, m["dqn_nodrop"].dropout) == ("mlp", 0.0)
    assert (m["dqn_stack"].history, m["dqn_stack"].dropout) == (4, 0.0)
    assert (m["dqn_skip"].action_skip, m["dqn_skip"].dropout) == (10, 0.2)


def test_the_stacked_mlp_sees_all_four_observations():
    net = make_network(make_run_config("dqn_stack"), 1)
    assert net.w1.shape == (1, 104, 64)
    windows = torch.zeros(1, 1, 4, 26)
    base = net(windows)
    for slot in range(4):  # every observation of the window changes the output
        w = windows.clone()
        w[0, 0, slot] = 1.0
        assert not torch.equal(net(w), base), slot
    with pytest.raises(ValueError, match="windows of 4"):
        net(torch.zeros(1, 1, 1, 26))
