"""A trained agent outside the simulator: the ONNX export (repro.export) against the torch
policy, on every observation of the committed evaluation cases."""

import io
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnxruntime", reason="the optional onnx extra is not installed")

from repro import load_policy  # noqa: E402
from repro.config import METHODS  # noqa: E402
from repro.evaluate import evaluate, make_cases  # noqa: E402
from repro.export import METADATA_KEYS, OnnxPolicy, export_onnx  # noqa: E402
from repro.runs import load_run_checkpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "data" / "runs"
CHECKPOINT = 3000


class Both(OnnxPolicy):
    """The ONNX policy, checking the torch policy's Q-values at every decision."""

    def __init__(self, path, torch_policy):
        super().__init__(path)
        self.torch_policy, self.max_diff, self.decisions = torch_policy, 0.0, 0

    def reset(self, obs):
        self.torch_policy.reset(obs)
        return super().reset(obs)

    def __call__(self, obs):
        self.torch_policy(obs)  # keeps its window; its own skip rule is not consulted
        return super().__call__(obs)

    def _decide(self):
        q_onnx = self.q_values()
        q_torch = self.torch_policy.q_values()
        # relative to the largest |Q| of the decision: Q reaches ~2000, where one float32 ulp
        # is 1.2e-4, so an absolute bound of 1e-5 is below float32's resolution
        scale = float(np.abs(q_torch).max())
        self.max_diff = max(self.max_diff, float(np.abs(q_onnx - q_torch).max()) / scale)
        assert np.argmax(q_onnx) == np.argmax(q_torch)
        self.decisions += 1
        return int(np.argmax(q_onnx))


def _csv(frame) -> bytes:
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format="%.10g", lineterminator="\n")
    return buf.getvalue().encode()


@pytest.mark.parametrize("method", list(METHODS))
def test_the_onnx_policy_reproduces_the_committed_evaluation(method, tmp_path):
    run = RUNS / method / "seed0"
    if not (run / f"checkpoint_{CHECKPOINT}.pt").exists():
        pytest.skip(f"no committed {run}")
    info = export_onnx(run, CHECKPOINT, tmp_path / "policy.onnx")
    assert set(info) == set(METADATA_KEYS) and json.loads(info["method"]) == method
    config, _, _ = load_run_checkpoint(run, CHECKPOINT)
    policy = Both(tmp_path / "policy.onnx", load_policy(run, CHECKPOINT))
    assert policy.action_skip == config.agent.action_skip
    cases = make_cases(config.eval_episodes, config.eval_seed)
    results, _ = evaluate(policy, config.task, cases, config.eval_seed)
    # every decision of every case was compared: ceil(steps / skip) per case
    skip = config.agent.action_skip
    assert policy.decisions == int(sum(-(-results["steps"] // skip)))
    assert policy.max_diff <= 1e-6  # about 8 float32 ulps
    assert _csv(results) == (run / f"eval_{CHECKPOINT}.csv").read_bytes()


def test_the_model_takes_a_batch_of_windows_and_names_what_it_needs(tmp_path):
    run = RUNS / "dqn_gru_skip" / "seed0"
    if not (run / f"checkpoint_{CHECKPOINT}.pt").exists():
        pytest.skip(f"no committed {run}")
    export_onnx(run, CHECKPOINT, tmp_path / "p.onnx")
    policy = OnnxPolicy(tmp_path / "p.onnx")
    meta = policy.q.metadata
    assert (meta["history"], meta["action_skip"], meta["beam_layout"]) == (4, 10, "uniform")
    assert meta["angular_velocities"] == [1.5, 0.75, 0.0, -0.75, -1.5]
    assert len(meta["beam_angles"]) == 24 and meta["observation"][-2:] == ["heading", "distance"]
    windows = np.random.default_rng(0).normal(size=(7, 4, 26)).astype(np.float32)
    assert policy.q(windows).shape == (7, 5)


def test_repro_export_writes_the_model_and_says_how_to_drive_it(tmp_path, capsys):
    from repro.__main__ import main

    run = RUNS / "dqn" / "seed0"
    if not (run / f"checkpoint_{CHECKPOINT}.pt").exists():
        pytest.skip(f"no committed {run}")
    out = tmp_path / "dqn.onnx"
    main(["export", "--run", str(run), "--checkpoint", str(CHECKPOINT), "--out", str(out)])
    assert "OnnxPolicy" in capsys.readouterr().out
    assert OnnxPolicy(out).q.metadata["method"] == "dqn"
