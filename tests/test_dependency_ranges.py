"""The ranges of pyproject.toml, tested at both ends: the built wheel installed into a fresh
venv with the lowest versions the ranges allow, and with the newest a fresh install picks;
each venv reproduces a committed evaluation and makes the Gymnasium env.

Opt-in (``make test-ranges``, or ``REPRO_TEST_RANGES=1 pytest -m ranges``): it installs two
environments from the package index (the newest torch on Linux is the CUDA build, several
GB), which is too much for every CI run. The lowest set is derived from pyproject.toml
itself (each ``>=`` bound pinned exactly), so it follows the ranges when they change.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
opt_in = pytest.mark.skipif(
    os.environ.get("REPRO_TEST_RANGES") != "1",
    reason="installs two fresh environments from the package index: REPRO_TEST_RANGES=1",
)
# The committed evaluation each environment must reproduce byte for byte.
RUN = ROOT / "data/runs/dqn_gru/seed0"
CHECKPOINT = 3000


def lowest_pins(pyproject: Path = ROOT / "pyproject.toml") -> list[str]:
    """``name==lower`` for every dependency of pyproject.toml with a lower bound."""
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    from packaging.requirements import Requirement

    pins = []
    for line in tomllib.loads(pyproject.read_text())["project"]["dependencies"]:
        req = Requirement(line)
        lower = [s.version for s in req.specifier if s.operator == ">="]
        if lower:
            pins.append(f"{req.name}=={lower[0]}")
    return pins


def test_lowest_pins_follow_pyproject():
    pins = lowest_pins()
    assert "torch==2.13" in pins and any(p.startswith("numpy==") for p in pins), pins
    assert all(re.fullmatch(r"[A-Za-z0-9_.\-\[\]]+==[0-9.]+", p) for p in pins), pins


def run(cmd, **kwargs):
    proc = subprocess.run(cmd, capture_output=True, text=True, **kwargs)
    assert proc.returncode == 0, f"{cmd}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    import shutil

    tmp = tmp_path_factory.mktemp("ranges-wheel")
    src = tmp / "src"  # a copy: the build writes build/ and *.egg-info beside the sources
    shutil.copytree(ROOT / "repro", src / "repro", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
         "-q", "-w", str(tmp / "wheels"), str(src)], cwd=tmp)  # fmt: skip
    (built,) = (tmp / "wheels").glob("*.whl")
    return built


@pytest.mark.ranges
@opt_in
@pytest.mark.parametrize("end", ["lowest", "newest"])
def test_the_range_end_reproduces_a_committed_evaluation(end, wheel, tmp_path):
    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", str(venv)])
    python = str(venv / "bin" / "python")
    install = [python, "-m", "pip", "install", "-q", str(wheel)]
    if end == "lowest":
        constraints = tmp_path / "lowest.txt"
        constraints.write_text("\n".join(lowest_pins()) + "\n")
        install += ["-c", str(constraints)]
    run(install, timeout=3600)
    versions = run([python, "-m", "pip", "freeze"]).stdout
    print(f"\n{end}:\n{versions}")

    drop = ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "DISPLAY", "WAYLAND_DISPLAY")
    env = {k: v for k, v in os.environ.items() if k not in drop} | {"HOME": str(tmp_path)}
    out = tmp_path / "eval.csv"
    proc = run([python, "-m", "repro", "evaluate", "--run", str(RUN), "--checkpoint",
                str(CHECKPOINT), "--out", str(out)], cwd=tmp_path, env=env)  # fmt: skip
    print(proc.stdout)
    committed = RUN / f"eval_{CHECKPOINT}.csv"
    assert out.read_bytes() == committed.read_bytes(), (
        f"{end} versions do not reproduce {committed.relative_to(ROOT)} byte for byte"
    )
    code = "import gymnasium, repro; print(gymnasium.make(repro.GYM_IDS[1]).reset(seed=0)[0].shape)"
    assert run([python, "-c", code], cwd=tmp_path, env=env).stdout.strip() == "(26,)"
    # The report's compiled dependencies load beside this numpy (a pandas or matplotlib
    # built for numpy 1 fails here, not at install).
    code = "import repro.report.figures, repro.report.stats, pandas; pandas.DataFrame({'a': [1]})"
    run([python, "-c", code], cwd=tmp_path, env=env)
