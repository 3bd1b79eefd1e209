"""What a ROS node needs around a trained policy, without ROS: a LaserScan to the policy's
24 ranges, an odometry pose and a goal to its heading and distance, an action to a Twist.

    from repro.deploy import Observer, twist
    from repro.export import OnnxPolicy            # or repro.load_policy(run, checkpoint)

    policy = OnnxPolicy("policy.onnx")
    observer = Observer.for_policy(policy)          # the beam layout it was trained with
    obs = observer.observation(scan.ranges, scan.angle_min, scan.angle_increment,
                               pose=(x, y, yaw), goal=(gx, gy))
    linear, angular = twist(policy.reset(obs))      # then policy(obs) at every later scan

The mapping follows the ROBOTIS example the paper builds on: a range of inf is 3.5 m (the
LDS-01's maximum), NaN is 0 (``getState``); each of the 24 beams takes the scan sample
nearest its direction; then the trained task's near-range rule applies (``clip``: below
0.12 m reads 0.12 m; ``no_hit``: below 0.12 m reads as no return, 3.5 m, as Gazebo does).
Heading is the goal's bearing less the yaw, wrapped to [-pi, pi]; heading and distance are
rounded to 2 decimals where the policy was trained on ROBOTIS's rounded odometry.
docs/ros2.md shows a minimal rclpy node around it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from repro.env.navigation import (
    ANGULAR_VELOCITIES,
    BEAM_ANGLES,
    LIDAR_MAX_RANGE,
    LIDAR_MIN_RANGE,
    LINEAR_VELOCITY,
)


def twist(action: int) -> tuple[float, float]:
    """(linear m/s, angular rad/s) of an action: 0.15 m/s and Table II's turn rates."""
    if isinstance(action, bool) or not 0 <= int(action) < len(ANGULAR_VELOCITIES):
        raise ValueError(f"action must be in 0..{len(ANGULAR_VELOCITIES) - 1}, got {action!r}")
    return LINEAR_VELOCITY, ANGULAR_VELOCITIES[int(action)]


@dataclass(frozen=True)
class Observer:
    """Builds the policy's 26-value observation from a scan, a pose and a goal.

    ``beam_layout`` ('uniform' or 'gazebo'), ``near_range`` ('clip' or 'no_hit') and
    ``rounded`` (heading and distance to 2 decimals) are the trained task's."""

    beam_layout: str = "uniform"
    near_range: str = "clip"
    rounded: bool = False

    @classmethod
    def for_task(cls, task) -> Observer:
        """The observer of a ``TaskConfig`` (a run's ``config.task``)."""
        options = task.profile_options()
        return cls(
            options.beam_layout,
            options.near_range,
            options.odometry == "ground_truth_30hz",
        )

    @classmethod
    def for_policy(cls, policy) -> Observer:
        """The observer of a policy from ``repro.load_policy`` (its run's task) or an
        ``OnnxPolicy`` (the profile recorded in its metadata)."""
        if hasattr(policy, "config"):
            return cls.for_task(policy.config.task)
        meta = policy.q.metadata
        return cls(meta["beam_layout"], meta["near_range"], bool(meta["goal_terms_rounded"]))

    def ranges(self, ranges, angle_min: float, angle_increment: float) -> np.ndarray:
        """The 24 ranges of the trained layout from a LaserScan's ``ranges`` (any count)."""
        r = np.asarray(ranges, dtype=np.float64)
        if r.ndim != 1 or r.size == 0 or not angle_increment > 0:
            raise ValueError("a scan needs a 1-D ranges array and angle_increment > 0")
        r = np.where(np.isinf(r), LIDAR_MAX_RANGE, np.where(np.isnan(r), 0.0, r))
        angles = np.asarray(BEAM_ANGLES[self.beam_layout])
        index = np.rint(((angles - angle_min) % (2 * math.pi)) / angle_increment).astype(int)
        out = r[index % r.size]
        near = out < LIDAR_MIN_RANGE
        out = np.clip(out, LIDAR_MIN_RANGE, LIDAR_MAX_RANGE)
        if self.near_range == "no_hit":
            out[near] = LIDAR_MAX_RANGE
        return out

    def goal_terms(self, pose, goal) -> tuple[float, float]:
        """(heading, distance) of ``goal`` (x, y) seen from ``pose`` (x, y, yaw)."""
        x, y, yaw = (float(v) for v in pose)
        dx, dy = float(goal[0]) - x, float(goal[1]) - y
        heading = math.atan2(dy, dx) - yaw
        heading = (heading + math.pi) % (2 * math.pi) - math.pi
        distance = math.hypot(dx, dy)
        if self.rounded:
            heading, distance = round(heading, 2), round(distance, 2)
        return heading, distance

    def observation(self, ranges, angle_min, angle_increment, pose, goal) -> np.ndarray:
        """The policy's observation (26,) float32: 24 ranges, heading, distance."""
        heading, distance = self.goal_terms(pose, goal)
        scan = self.ranges(ranges, angle_min, angle_increment)
        return np.concatenate([scan, [heading, distance]]).astype(np.float32)
