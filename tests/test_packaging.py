"""The wheel works outside the repository: built from a copy of the sources, installed into
a fresh venv offline, imported from a directory outside the repository.

The fresh venv reuses the packages of the venv running the tests (requirements.lock) through
a .pth line naming its site-packages: a plain path line, so that venv's own .pth files (its
editable install of this repository among them) are not processed and ``import repro`` can
only find the installed wheel.
"""

import importlib.util
import os
import shutil
import site
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.packaging


def run(cmd, **kwargs):
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, **kwargs)
    assert proc.returncode == 0, f"{cmd}\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    # A copy of what a clean clone holds for the package: the build writes build/ and
    # *.egg-info next to the sources, which must not land in the work tree.
    src = tmp / "src"
    shutil.copytree(ROOT / "repro", src / "repro", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    wheels = tmp / "wheels"
    run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
        + ["--no-index", "-q", "-w", str(wheels), str(src)]
    )
    (wheel,) = wheels.glob("*.whl")

    venv = tmp / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / "bin" / "python"
    purelib = run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"])
    lock_site = [p for p in site.getsitepackages() if Path(p).is_dir()]
    (Path(purelib.stdout.strip()) / "lock_packages.pth").write_text("\n".join(lock_site) + "\n")
    run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "-q"]
        + ["--no-deps", "--no-index", str(wheel)]
    )
    return wheel, venv, tmp


def test_the_wheel_holds_the_package_and_its_model(installed):
    wheel, _, _ = installed
    assert wheel.name.startswith("repro_lidar_nav-0.1.0-")
    names = zipfile.ZipFile(wheel).namelist()
    assert "repro/env/turtlebot3.xml" in names and "repro/record.py" in names
    assert not any(n.startswith(("tests/", "data/")) for n in names)


def test_installed_package_loads_a_policy_and_records_outside_the_repository(installed):
    _, venv, tmp = installed
    work = tmp / "elsewhere"
    work.mkdir()
    script = textwrap.dedent(
        f"""
        from importlib.metadata import version
        from pathlib import Path
        import repro, repro.env
        from repro.record import policy_source, record

        assert not Path(repro.__file__).resolve().is_relative_to({str(ROOT)!r}), repro.__file__
        assert version("repro-lidar-nav") == repro.__version__
        env = repro.env.load()
        assert env.reset().observation["lidar"].shape == (24,)
        policy = repro.load_policy({str(ROOT / "data/runs/dqn/seed0")!r}, 3000)
        assert 0 <= policy.reset(repro.env.flatten_observation(env.reset().observation)) < 5
        finals = record(policy_source(policy="heading_rule", skip=5), [7], "rule.gif")
        assert finals[0].outcome == "success"
        print(repro.__file__)
        """
    )
    drop = ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "DISPLAY", "WAYLAND_DISPLAY")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env["HOME"] = str(tmp)
    proc = run([str(venv / "bin" / "python"), "-c", script], cwd=work, env=env)
    assert str(venv) in proc.stdout
    assert (work / "rule.gif").stat().st_size > 10_000
    # The console script.
    proc = run([str(venv / "bin" / "repro"), "--help"], cwd=work, env=env)
    assert proc.stdout.startswith("usage: repro ") and "record" in proc.stdout
    proc = subprocess.run(
        [str(venv / "bin" / "repro"), "view", "--policy", "heading_rule"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "repro record" in proc.stderr


def test_installed_package_evaluates_exports_and_makes_the_gym_env(installed):
    _, venv, tmp = installed
    work = tmp / "robot"
    work.mkdir()
    drop = ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "DISPLAY", "WAYLAND_DISPLAY")
    env = {k: v for k, v in os.environ.items() if k not in drop} | {"HOME": str(tmp)}
    run_dir = str(ROOT / "data/runs/dqn/seed0")
    cli = str(venv / "bin" / "repro")
    proc = run([cli, "evaluate", "--run", run_dir, "--checkpoint", "3000", "--episodes", "2",
                "--out", "e.csv"], cwd=work, env=env)  # fmt: skip
    assert "success rate" in proc.stdout and (work / "e.csv").exists()
    if importlib.util.find_spec("onnxruntime") is not None:
        run([cli, "export", "--run", run_dir, "--checkpoint", "3000", "--out", "p.onnx"],
            cwd=work, env=env)  # fmt: skip
        assert (work / "p.onnx").stat().st_size > 1000
    code = "import gymnasium, repro; print(gymnasium.make(repro.GYM_IDS[1]).reset(seed=0)[0].shape)"
    proc = run([str(venv / "bin" / "python"), "-c", code], cwd=work, env=env)
    assert proc.stdout.strip() == "(26,)"


def test_the_lock_satisfies_the_compatible_ranges():
    """pyproject.toml's ranges admit every exact pin of requirements.lock."""
    import re

    from packaging.requirements import Requirement

    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

    def norm(name):
        return re.sub(r"[-_.]+", "-", name).lower()

    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if "==" in line and not line.startswith("#"):
            name, pinned = line.split("==", 1)
            pins[norm(name)] = pinned.strip()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["name"] == "repro-lidar-nav"
    assert project["scripts"] == {"repro": "repro.__main__:main"}
    for text in project["dependencies"] + project["optional-dependencies"]["mp4"]:
        req = Requirement(text)
        assert "==" not in str(req.specifier), f"{text}: exact pins belong in the lock"
        assert norm(req.name) in pins, f"{req.name} is not pinned in requirements.lock"
        assert req.specifier.contains(pins[norm(req.name)]), (text, pins[norm(req.name)])


def test_the_slurm_executor_without_submitit_is_one_line(monkeypatch, tmp_path):
    from repro import grid
    from repro.config import ConfigError

    monkeypatch.setitem(sys.modules, "submitit", None)  # as if not installed
    with pytest.raises(ConfigError, match=r"needs submitit: pip install submitit"):
        grid._run_submitit([], tmp_path, "cpu", "autograd", "slurm", {})


def test_the_metadata_names_the_license_the_oses_and_ships_py_typed():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert (
        project["license"] == "MIT"
        and "Operating System :: POSIX :: Linux" in (project["classifiers"])
    )
    assert "submitit" not in " ".join(project["dependencies"])  # an extra: [slurm]
    assert (ROOT / "repro" / "py.typed").exists()
