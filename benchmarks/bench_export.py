"""One decision of an exported agent on a robot: single-thread onnxruntime inference of the
committed GRU-DQN (4-observation window) and DQN, p50 and p99 over many decisions.

Run: .venv/bin/python -m pytest benchmarks/bench_export.py --benchmark-enable -s
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks.conftest import NOTES

pytest.importorskip("onnxruntime", reason="the optional onnx extra is not installed")

RUNS = Path(__file__).resolve().parents[1] / "data" / "runs"
DECISIONS = 2000


@pytest.mark.parametrize("method", ["dqn", "dqn_gru"])
def test_onnx_decision_latency(method, tmp_path):
    from repro.export import OnnxQ, export_onnx

    run = RUNS / method / "seed0"
    if not (run / "checkpoint_3000.pt").exists():
        pytest.skip(f"no committed {run}")
    export_onnx(run, 3000, tmp_path / "p.onnx")
    q = OnnxQ(tmp_path / "p.onnx", threads=1)
    windows = np.random.default_rng(0).normal(size=(DECISIONS, 1, q.metadata["history"], 26))
    windows = windows.astype(np.float32)
    for w in windows[:100]:  # warm-up
        q(w)
    times = []
    for w in windows:
        start = time.perf_counter()
        q(w)
        times.append(time.perf_counter() - start)
    p50, p99 = np.percentile(np.array(times) * 1e6, [50, 99])
    line = f"onnx decision ({method}, 1 thread): p50 {p50:.0f} us, p99 {p99:.0f} us"
    NOTES.append(line)
    print(line)
