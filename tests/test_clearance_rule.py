"""The clearance rule: the LiDAR reference policy (repro.agents.policy.ClearanceRule)."""

import math

import numpy as np
import pytest

from repro import env as nav
from repro.agents.policy import ClearanceRule, HeadingRule, clearance_constants
from repro.config import TaskConfig
from repro.evaluate import evaluate, make_cases, reference_policy

UNIFORM = nav.BEAM_ANGLES["uniform"]


def observation(ranges=None, heading=0.3, distance=1.0):
    r = np.full(nav.NUM_BEAMS, 3.5) if ranges is None else np.asarray(ranges, float)
    return np.concatenate([r, [heading, distance]]).astype(np.float32)


def with_hit(beam, distance, ranges=None):
    r = np.full(nav.NUM_BEAMS, 3.5) if ranges is None else np.array(ranges, float)
    r[beam] = distance
    return r


def test_its_constants_come_from_the_robot_and_the_collision_rule():
    c = clearance_constants()
    # the collision range 0.13 m + the hard turn's radius 0.15 / 1.5 + 2 steps of 0.03 m
    assert c["half_width"] == 0.13 and c["clearance"] == pytest.approx(0.13 + 0.10 + 0.06)


def test_with_a_free_path_it_is_the_heading_rule():
    for heading in (-2.0, -0.5, 0.0, 0.4, 2.5):
        obs = observation(with_hit(6, 0.2), heading=heading)  # 90 deg left: not in the path
        assert ClearanceRule(UNIFORM).reset(obs) == HeadingRule().reset(obs)


def test_an_obstacle_in_the_path_turns_hard_toward_the_freer_side():
    ranges = np.full(nav.NUM_BEAMS, 3.5)
    ranges[[1, 2, 3]] = 0.5  # the left is cluttered (15-45 deg)
    obs = observation(with_hit(0, 0.25, ranges), heading=0.5)  # wall ahead at 0.25 m
    assert ClearanceRule(UNIFORM).reset(obs) == 4  # right, although the goal is to the left
    obs = observation(with_hit(0, 0.25, ranges[::-1].copy()), heading=-0.5)
    assert ClearanceRule(UNIFORM).reset(obs) == 0
    # Beyond the clearance it heads for the goal; off the strip ahead but within the
    # clearance on the goal's side, it goes straight rather than turn into the obstacle.
    far = observation(with_hit(0, 0.30), heading=0.5)
    wide = observation(with_hit(3, 0.2), heading=0.5)  # 45 deg: |y| = 0.14 > 0.13
    assert ClearanceRule(UNIFORM).reset(far) == 1 and ClearanceRule(UNIFORM).reset(wide) == 2
    other_side = observation(with_hit(21, 0.2), heading=0.5)  # -45 deg: the turn is away
    assert ClearanceRule(UNIFORM).reset(other_side) == 1


def test_it_reads_the_gazebo_layout_where_the_task_has_it():
    task = TaskConfig(profile="ros_gazebo")
    rule = reference_policy("clearance_rule", task)
    assert np.allclose(np.arctan2(rule._sin, rule._cos)[[0, 23]], 0.0, atol=1e-4)
    assert reference_policy("heading_rule", task).action_skip == 1
    with pytest.raises(ValueError, match="unknown reference policy"):
        reference_policy("wall_follower", task)
    assert math.isclose(rule.clearance, 0.29)


def test_it_avoids_a_cylinder_the_heading_rule_hits():
    # Stage 2, the first cases: the rule is evaluated by the Table IV protocol like any policy.
    task = TaskConfig(stage=2, profile="ros_gazebo")
    cases = make_cases(10, 20_240_001)
    heading, _ = evaluate(HeadingRule(), task, cases, 20_240_001)
    clearance, _ = evaluate(reference_policy("clearance_rule", task), task, cases, 20_240_001)
    assert heading["collided"].sum() > 0  # otherwise this test checks nothing
    assert clearance["collided"].sum() < heading["collided"].sum()


def test_record_and_view_take_it_in_the_task_they_are_given():
    from repro.record import policy_source

    source = policy_source(policy="clearance_rule", skip=10, stage=2, profile="ros_gazebo")
    assert isinstance(source.policy, ClearanceRule) and source.policy.action_skip == 10
    assert (source.task.stage, source.task.profile) == (2, "ros_gazebo")
    gazebo = reference_policy("clearance_rule", TaskConfig(profile="ros_gazebo"))
    assert np.array_equal(source.policy._cos, gazebo._cos)  # the loop's beam layout
    assert source.label == "clearance rule, skip 10, stage 2, profile ros_gazebo"
    with pytest.raises(ValueError, match="heading_rule or clearance_rule"):
        policy_source(policy="wall_follower")
