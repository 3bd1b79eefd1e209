"""A trained agent outside the simulator: its Q-network as ONNX, and the loop that drives it.

    python -m repro export --run data/runs/dqn_gru/seed0 --checkpoint 3000 --out policy.onnx

The ONNX model maps a batch of observation windows ``window`` (N, H, 26) float32, oldest
observation first (H = 4 for the GRU methods, 1 for the MLP ones), to ``q_values`` (N, 5);
dropout is off. What the network does not know lives in the model's metadata (``metadata``:
method, window, skip, the action table, the observation layout and the beam directions) and
in ``OnnxPolicy``, which keeps the window and the skip rule exactly as the evaluation does
(``repro.agents.policy``): a new greedy action when t mod skip == 0, else the previous one.

Needs the optional ``onnx`` and ``onnxruntime`` packages (``pip install repro-lidar-nav[onnx]``).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from repro.agents.policy import History, Policy

METADATA_KEYS = (
    "method",
    "history",
    "action_skip",
    "linear_velocity",
    "angular_velocities",
    "observation",
    "beam_layout",
    "beam_angles",
    "near_range",
    "goal_terms_rounded",
    "seed",
    "checkpoint",
    "checkpoint_sha256",
    "numerics",
)


def _require(name: str):
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError:
        raise ImportError(
            f"{name} is not installed: pip install onnx onnxruntime (or the package's [onnx] extra)"
        ) from None


class _WindowQ:
    """The one-model ``StackedQNetwork`` as a plain (N, H, D) -> (N, A) function."""

    def __init__(self, net):
        import torch

        class Wrapped(torch.nn.Module):
            def __init__(self, inner):
                super().__init__()
                self.inner = inner

            def forward(self, window):
                return self.inner(window[None])[0]

        self.module = Wrapped(net).eval()


def metadata(run_dir: str | Path, checkpoint: int, config, meta: dict) -> dict[str, str]:
    """The model's metadata: everything a robot-side loop needs besides the weights."""
    from repro import artifacts, numerics
    from repro import env as nav
    from repro.layout import checkpoint_path

    options = config.task.profile_options()
    layout = options.beam_layout
    observation = [f"range_{k}" for k in range(nav.NUM_BEAMS)] + ["heading", "distance"]
    values = {
        "method": config.method,
        "history": config.agent.history,
        "action_skip": config.agent.action_skip,
        "linear_velocity": nav.LINEAR_VELOCITY,
        "angular_velocities": list(nav.ANGULAR_VELOCITIES),
        "observation": observation,
        "beam_layout": layout,
        "beam_angles": list(nav.BEAM_ANGLES[layout]),
        "near_range": options.near_range,  # below 0.12 m: 'clip' to it, or 'no_hit' (3.5)
        "goal_terms_rounded": options.odometry == "ground_truth_30hz",  # to 2 decimals
        "seed": meta["seed"],
        "checkpoint": checkpoint,
        "checkpoint_sha256": artifacts.sha256_file(checkpoint_path(run_dir, checkpoint)),
        "numerics": numerics.numerics_of(json.loads(meta["versions"])),
    }
    return {k: json.dumps(values[k]) for k in METADATA_KEYS}


def export_onnx(run_dir: str | Path, checkpoint: int, out: str | Path) -> dict[str, str]:
    """Write the run's checkpoint as an ONNX model at ``out``; returns its metadata."""
    import io

    import torch

    from repro import artifacts
    from repro.runs import load_run_checkpoint

    onnx = _require("onnx")
    config, net, meta = load_run_checkpoint(run_dir, checkpoint)
    wrapped = _WindowQ(net.eval()).module
    example = torch.zeros(1, config.agent.history, net.obs_dim)
    buf = io.BytesIO()
    with warnings.catch_warnings():  # the trace's static shape check is meant to be static
        warnings.simplefilter("ignore")
        _export(torch, wrapped, example, buf)
    model = onnx.load_from_string(buf.getvalue())
    info = metadata(run_dir, checkpoint, config, meta)
    for key, value in info.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    model.producer_name = "repro-lidar-nav"
    onnx.checker.check_model(model)
    artifacts.atomic_write_bytes(out, model.SerializeToString())
    return info


def _export(torch, module, example, buf) -> None:
    torch.onnx.export(
        module,
        (example,),
        buf,
        input_names=["window"],
        output_names=["q_values"],
        dynamic_axes={"window": {0: "batch"}, "q_values": {0: "batch"}},
        opset_version=17,
        dynamo=False,  # the TorchScript exporter: no onnxscript needed
    )


class OnnxQ:
    """An exported model under onnxruntime: ``q(windows (N, H, D)) -> (N, A)``, one thread
    by default (a robot's control loop is one decision at a time)."""

    def __init__(self, path: str | Path, threads: int = 1):
        ort = _require("onnxruntime")
        options = ort.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = threads
        self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        raw = self.session.get_modelmeta().custom_metadata_map
        self.metadata = {k: json.loads(v) for k, v in raw.items()}

    def __call__(self, windows: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(windows, dtype=np.float32)
        return self.session.run(["q_values"], {"window": x})[0]


class OnnxPolicy(Policy):
    """A ``Policy`` driven by an exported model: the method's window and skip rule from the
    model's metadata, greedy over its Q-values (what ``repro.load_policy`` does with torch).

        policy = OnnxPolicy("policy.onnx")
        action = policy.reset(first_observation)   # then: action = policy(observation)
    """

    def __init__(self, path: str | Path, threads: int = 1):
        self.q = OnnxQ(path, threads)
        self.action_skip = int(self.q.metadata["action_skip"])
        self.history = History(int(self.q.metadata["history"]), len(self.q.metadata["observation"]))

    def _start(self, obs):
        self.history.reset(obs)

    def _push(self, obs):
        self.history.push(obs)

    def _new_episode_state(self) -> None:
        self.history = History(self.history.window.shape[0], self.history.window.shape[1])

    def q_values(self) -> np.ndarray:
        return self.q(self.history.window[None])[0]

    def _decide(self) -> int:
        return int(np.argmax(self.q_values()))
