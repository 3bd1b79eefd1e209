"""Speed of the navigation env against the bare MuJoCo floor of the same model.

Run: .venv/bin/python -m pytest benchmarks/bench_env.py --benchmark-enable -s

Every figure is in control steps (0.2 s of simulated time) per second on one core:
- env.step: the full dm_control step (validation, 20 substeps, 24 rays once, odometry,
  reward, observation, TimeStep), auto-resetting after collisions and timeouts;
- stock step: the same env with dm_control's stock Physics.step (sensors every substep);
- bare mj_step: mujoco.mj_step(model, data, 20) with random wheel commands and the
  sensors enabled as compiled: the physics floor for the same simulated time;
- bare mj_step, sensors off: the same with mjDSBL_SENSOR, the floor without any rays.
"""

import numpy as np
import pytest

# repro.env first: it picks the headless GL backend before mujoco/dm_control are imported.
import repro.env as E
from benchmarks.conftest import NOTES
from benchmarks.conftest import RESULTS as _RESULTS
from repro.env import navigation as nav

mujoco = nav.mujoco
dm_mujoco = nav.dm_mujoco

BLOCK = 200  # control steps per benchmark call: keeps timer overhead out of the figure


def _actions(n=BLOCK, seed=0):
    return [int(a) for a in np.random.RandomState(seed).randint(E.NUM_ACTIONS, size=n)]


def _record(benchmark, key):
    stats = getattr(benchmark, "stats", None)
    if stats is not None and getattr(stats, "stats", None) is not None:
        _RESULTS[key] = BLOCK / stats.stats.min


def _env_block(env, actions):
    step = env.step
    for a in actions:
        step(a)


@pytest.mark.parametrize("stage", [1, 2])
def test_env_step(benchmark, stage):
    env = E.load(stage=stage, seed=0)
    env.reset()
    actions = _actions()
    benchmark.pedantic(_env_block, args=(env, actions), rounds=30, warmup_rounds=2)
    _record(benchmark, f"env.step stage {stage}")


class _StockPhysics(nav.Physics):
    step = dm_mujoco.Physics.step  # sensors at every substep, as dm_control does


def test_env_step_stock_physics_step(benchmark):
    env = E.load(stage=1, seed=0)
    env._physics = _StockPhysics.from_xml_string(E.get_model_xml(1))
    env.reset()
    benchmark.pedantic(_env_block, args=(env, _actions()), rounds=30, warmup_rounds=2)
    _record(benchmark, "env.step stage 1, stock step")


def _bare_block(model, data, qpos0, commands, nsub, sensors=True, cylinders=()):
    if not sensors:
        model.opt.disableflags |= nav._SENSOR_BIT
    for left, right in commands:
        data.ctrl[0] = left
        data.ctrl[1] = right
        mujoco.mj_step(model, data, nsub)
        # Keep it in open space like the env, which resets before touching anything.
        x, y = data.qpos[0], data.qpos[1]
        near = any((x - cx) ** 2 + (y - cy) ** 2 < 0.16 for cx, cy in cylinders)
        if near or abs(x) > 1.6 or abs(y) > 1.6:
            mujoco.mj_resetData(model, data)
            data.qpos[:] = qpos0
    model.opt.disableflags &= ~nav._SENSOR_BIT


@pytest.mark.parametrize("sensors", [True, False], ids=["sensors", "no_sensors"])
@pytest.mark.parametrize("stage", [1, 2])
def test_bare_mj_step(benchmark, stage, sensors):
    env = E.load(stage=stage, seed=0)
    model = env.physics.model.ptr
    data = mujoco.MjData(model)
    nsub = round(E.CONTROL_TIMESTEP / model.opt.timestep)
    commands = [nav._WHEEL_SPEEDS[a] for a in _actions()]
    cylinders = nav.OBSTACLE_POSITIONS if stage >= 2 else ()
    benchmark.pedantic(
        _bare_block,
        args=(model, data, model.qpos0.copy(), commands, nsub, sensors, cylinders),
        rounds=30,
        warmup_rounds=2,
    )
    suffix = "" if sensors else ", sensors off"
    _record(benchmark, f"bare mj_step stage {stage}{suffix}")


def test_report():
    if not _RESULTS:
        pytest.skip("benchmarks disabled (run with --benchmark-enable)")
    print("\ncontrol steps/s (0.2 s simulated each), best round:")
    for key, value in _RESULTS.items():
        print(f"  {key:36s} {value:9.0f}")
    for stage in (1, 2):
        env_key = f"env.step stage {stage}"
        for bare_key in (f"bare mj_step stage {stage}", f"bare mj_step stage {stage}, sensors off"):
            if env_key in _RESULTS and bare_key in _RESULTS:
                ratio = _RESULTS[env_key] / _RESULTS[bare_key]
                print(f"  {env_key} / {bare_key}: {ratio:.0%}")
                NOTES.append(f"{env_key} / {bare_key}: {ratio:.0%}")
