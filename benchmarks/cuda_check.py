"""The prepared check of the CUDA path, for a session that is lent a GPU machine.

Two parts, each on ``--device``:
1. a short real training run (``repro.train.train``) of every method with 2 seeds in
   lockstep on each update path, which must finish with finite losses;
2. the update benchmark: one gradient step of 5 (and 10) seeds on autograd, fused and flat,
   timed with the device synchronised, against the same on the CPU in the same process.

It prints one line per figure and writes them to ``--out``/cuda_check.json. It runs on a
CPU too (``--device cpu``: then the GPU columns are the CPU's), which is how it is checked
where no GPU is lent. On the lent machines the image has PyTorch but not MuJoCo or
dm-control: carry them as wheels (docs/speed.md, "The CUDA check").

Run: python benchmarks/cuda_check.py --device cuda --out "$OUT"
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from anywhere

from benchmarks.bench_update import _setup  # noqa: E402
from repro.agents.update import DQNUpdate, backend_info  # noqa: E402
from repro.config import make_run_config  # noqa: E402
from repro.schema import ABLATION_METHODS, PAPER_METHODS  # noqa: E402
from repro.train import train  # noqa: E402

PATHS = ("autograd", "fused", "flat")


def training_runs(device: str, episodes: int) -> list[dict]:
    """Every method, 2 seeds in lockstep, on every update path: steps, losses, wall time."""
    rows = []
    for method in (*PAPER_METHODS, *ABLATION_METHODS):
        for path in PATHS:
            cfg = make_run_config(
                method, episodes=episodes, checkpoints=(episodes,), eval_episodes=2
            )
            with tempfile.TemporaryDirectory() as out:
                start = time.perf_counter()
                dirs = train(cfg, [0, 1], out, device=device, progress=False, update=path)
                wall = time.perf_counter() - start
                logs = [pd.read_csv(d / "episodes.csv") for d in dirs]
                manifest = json.loads((dirs[0] / "manifest.json").read_text())
            losses = np.concatenate([log["mean_loss"].dropna().to_numpy() for log in logs])
            rows.append(
                {
                    "method": method,
                    "update": manifest["versions"]["update"],
                    "env_steps": int(sum(log["env_steps"].iloc[-1] for log in logs)),
                    "losses_finite": bool(len(losses) > 0 and np.isfinite(losses).all()),
                    "wall_s": round(wall, 2),
                }
            )
            print(f"train {method:<13} {path:<8} {rows[-1]}", flush=True)
    return rows


def _update_ms(method: str, path: str, seeds: int, device: str, calls: int) -> float:
    """Median ms of one gradient step (the device synchronised around each call)."""
    cfg, (online, target, opt), batch, active, masks = _setup(method, seeds)
    online, target = online.to(device), target.to(device)
    opt = type(opt)(online.parameters(), opt.lr, opt.rho, opt.eps)
    masks = None if masks is None else masks.to(device)
    update = DQNUpdate(online, target, opt, cfg.gamma, path)
    sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else (lambda: None)
    for _ in range(3):  # compile and warm up
        update(*batch, active, masks)
    sync()
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        update(*batch, active, masks)
        sync()
        times.append((time.perf_counter() - start) * 1e3)
    return float(np.median(times))


def update_benchmark(device: str, calls: int) -> list[dict]:
    rows = []
    for method in ("dqn_gru", "dqn"):
        for seeds in (5, 10):
            for path in PATHS:
                row = {"method": method, "seeds": seeds, "update": backend_info(path, device)}
                row["ms"] = round(_update_ms(method, path, seeds, device, calls), 3)
                row["cpu_ms"] = round(_update_ms(method, path, seeds, "cpu", calls), 3)
                rows.append(row)
                print(f"update {row}", flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--out", default=".")
    parser.add_argument("--episodes", type=int, default=3, help="per training run")
    parser.add_argument("--calls", type=int, default=50, help="timed updates per figure")
    args = parser.parse_args(argv)
    if torch.device(args.device).type == "cuda" and not torch.cuda.is_available():
        print(f"cuda_check: --device {args.device}: no CUDA GPU here", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    result = {
        "device": args.device,
        "gpu": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
        "torch": torch.__version__,
        "training": training_runs(args.device, args.episodes),
        "update": update_benchmark(args.device, args.calls),
    }
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "cuda_check.json").write_text(json.dumps(result, indent=1))
    bad = [r for r in result["training"] if not r["losses_finite"]]
    print(f"cuda_check: {len(result['training'])} training runs, {len(bad)} with bad losses")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
