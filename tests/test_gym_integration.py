"""Gymnasium integration: the ids exist after `import repro` alone, and the env passes
Gymnasium's own checker, advertising only what works."""

import subprocess
import sys
import warnings


def test_import_repro_registers_the_ids_without_loading_the_simulator():
    code = (
        "import sys, gymnasium, repro; "
        "env = gymnasium.make('repro/NavStage2-v0', profile='ros_gazebo'); "
        "print(env.unwrapped.spec.id if env.unwrapped.spec else env.spec.id)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "repro/NavStage2-v0"
    lean = "import sys, repro; print('mujoco' in sys.modules, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", lean], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_the_env_passes_gymnasiums_checker_and_advertises_what_works():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    import repro  # noqa: F401

    env = gymnasium.make("repro/NavStage1-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "the env is wrapped": the flat wrapper is the env
        check_env(env)
    assert env.metadata["render_modes"] == ["rgb_array"] and env.metadata["render_fps"] == 5
