"""``python -m repro <command>`` (or ``repro``): train, evaluate, reproduce, figures, smoke,
record, view.

Bad input gets a one-line error and exit status 2 (argparse convention); nothing already
written is touched.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from repro import layout
from repro.config import (
    LEARNERS,
    METHODS,
    SLURM_DEFAULTS,
    ConfigError,
    RunConfig,
    field_docs,
    make_run_config,
)
from repro.schema import ABLATION_METHODS, PAPER_METHODS, REFERENCE_POLICIES

DESCRIPTION = (
    "Train, evaluate and watch DQN, DQN+GRU and DQN+GRU+skip agents for LiDAR navigation, "
    "reproduce the paper's grid and draw its figures. Bad input gets a one-line error and "
    "exit status 2; nothing already written is touched."
)
RUN_DEFAULTS = RunConfig()
DATA = "data"  # the data directory every command reads or writes by default
JOBS = 2  # parallel processes by default: one per core of the 2-core reference machine
RUN_DOCS = field_docs(RunConfig)


class UsageError(Exception):
    pass


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line naming the problem (then exit status 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def parse_seeds(text: str) -> list[int]:
    """'0,1,2' or '0-4' (inclusive) or a mix ('0-2,7'); non-negative, no duplicates."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part[1:]:
                lo, hi = part.split("-", 1)
                lo, hi = int(lo), int(hi)
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"invalid seeds {text!r}: expected non-negative integers like '0,1,2' or '0-4'"
        ) from None
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds) or not seeds:
        raise argparse.ArgumentTypeError(
            f"invalid seeds {text!r}: seeds must be distinct non-negative integers"
        )
    return seeds


def parse_positive_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"invalid list {text!r}: expected positive integers like '500,1000,3000'"
        ) from None
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"invalid list {text!r}: values must be >= 1")
    return values


def _int_at_least(text: str, low: int, expected: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = low - 1
    if value < low:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    return _int_at_least(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    return _int_at_least(text, 0, "an integer >= 0")


def case_count(text: str) -> int:
    """A number of evaluation cases: a positive integer up to config.MAX_EVAL_EPISODES."""
    from repro.config import check_eval_episodes

    value = positive_int(text)
    try:
        check_eval_episodes(value, "the number of cases")
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return value


def parse_methods(text: str) -> list[str]:
    methods = [m.strip() for m in text.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise argparse.ArgumentTypeError(
            f"unknown method(s) {unknown or text!r}; choose from {', '.join(METHODS)}"
        )
    if len(set(methods)) != len(methods):
        raise argparse.ArgumentTypeError(f"invalid methods {text!r}: methods must be distinct")
    return methods


def existing_dir(text: str) -> Path:
    path = Path(text)
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"directory {text!r} does not exist")
    return path


def existing_file(text: str) -> Path:
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"file {text!r} does not exist")
    return path


MAX_CONFIG_BYTES = 1 << 20  # a config file is a few hundred bytes; /dev/zero is endless


def read_config_file(path: str | None) -> dict:
    """The JSON object of run-config overrides in ``path`` ({} without a file)."""
    if not path:
        return {}
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)
        if len(data) > MAX_CONFIG_BYTES:
            raise ValueError(f"more than {MAX_CONFIG_BYTES} bytes, not a config")
        options = json.loads(data.decode("utf-8"))
    except (OSError, ValueError) as e:
        raise UsageError(f"cannot read config file {path!r}: {e}") from None
    except RecursionError:
        raise UsageError(f"cannot read config file {path!r}: nested too deeply") from None
    if not isinstance(options, dict):
        raise UsageError(f"config file {path!r} must hold a JSON object")
    return options


def _run_options(args) -> dict:
    """Run-config overrides: RunConfig's defaults < --config FILE < the command-line flags.

    Without --episodes, training runs to the last checkpoint.
    """
    options = read_config_file(getattr(args, "config", None))
    if "method" in options:
        raise UsageError(
            f"config file {args.config!r}: 'method' is chosen with --method/--methods, "
            "not in the file"
        )
    for name in ("checkpoints", "eval_episodes", "snapshot_every", "episodes"):
        value = getattr(args, name, None)
        if value is not None:
            options[name] = tuple(value) if name == "checkpoints" else value
    cps = options.get("checkpoints", RUN_DEFAULTS.checkpoints)
    valid = isinstance(cps, (list, tuple)) and cps and all(type(c) is int for c in cps)
    if "episodes" not in options and valid:  # else RunConfig names the bad checkpoints
        options["episodes"] = max(cps)
    if getattr(args, "learner", None) is not None:
        options["learner"] = args.learner
    for name in ("profile", "stage"):  # task options with a flag of their own
        value = getattr(args, name, None)
        if value is not None:
            task = options.setdefault("task", {})
            if not isinstance(task, dict):
                raise UsageError("the config file's 'task' must be a JSON object")
            task[name] = value
    return options


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--episodes",
        type=positive_int,
        help=f"{RUN_DOCS['episodes']} (default: the last checkpoint)",
    )
    p.add_argument(
        "--checkpoints",
        type=parse_positive_list,
        help=f"{RUN_DOCS['checkpoints']} (default {','.join(map(str, RUN_DEFAULTS.checkpoints))})",
    )
    p.add_argument(
        "--eval-episodes",
        type=positive_int,
        help=f"{RUN_DOCS['eval_episodes']} (default {RUN_DEFAULTS.eval_episodes})",
    )
    p.add_argument(
        "--snapshot-every",
        type=positive_int,
        help=f"{RUN_DOCS['snapshot_every']} (default {RUN_DEFAULTS.snapshot_every})",
    )
    p.add_argument(
        "--config",
        help='JSON file of run-config overrides (e.g. {"agent": {"target_update": "per_episode"}})',
    )
    p.add_argument("--stage", type=int, help="the task's stage: 1 walls (default), 2, 3 obstacles")
    p.add_argument("--profile", help="the task profile: ideal (default) or ros_gazebo")
    p.add_argument(
        "--learner",
        choices=list(LEARNERS),
        help="the learning rule: paper (default: Algorithm 1) or robotis (the ROBOTIS "
        "example's training rule, repro.config.LEARNERS; a --config file's fields override it)",
    )
    p.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument(
        "--update",
        # repro.agents.update.BACKENDS, not imported: the CLI starts without torch
        choices=["autograd", "fused", "flat", "auto"],
        default="autograd",
        help="the gradient step: autograd (default, the reference), fused (one compiled "
        "function, ~1.4x for the GRU, 2x for the MLP; rounds differently), flat (opt-in: the "
        "fused step over one flat buffer, one forward for both networks; rounds differently "
        "again) or auto (fused where it compiles; never flat); the grid's workers use it too",
    )
    p.add_argument(
        "--force-restart",
        action="store_true",
        help="a run on disk of another config or numerics version is moved aside "
        "(to seed<k>.old-<timestamp>, never deleted) and trained again",
    )


def check_environment() -> None:
    """The environment variables this package reads, checked before any work: a bad value
    would otherwise fail deep inside an import or a worker, with a traceback."""
    import os

    if "MUJOCO_GL" in os.environ:
        try:
            import mujoco  # noqa: F401  (checks MUJOCO_GL at import)
        except RuntimeError as e:
            raise UsageError(f"MUJOCO_GL={os.environ['MUJOCO_GL']!r}: {e}") from None


def check_device(name: str) -> str:
    """A torch device this machine has, else UsageError (one line)."""
    import torch

    try:
        device = torch.device(name)
    except (RuntimeError, ValueError, TypeError):
        raise UsageError(f"invalid --device {name!r}: expected cpu or cuda") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UsageError(f"--device {name}: no CUDA GPU is available on this machine")
    if device.type not in ("cpu", "cuda"):
        raise UsageError(f"invalid --device {name!r}: expected cpu or cuda")
    return name


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog=_prog(), description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    p = sub.add_parser("train", help="train one method for some seeds (in lockstep)")
    p.add_argument("--method", required=True, choices=list(METHODS), help="the method to train")
    p.add_argument(
        "--seeds", type=parse_seeds, default=[0], help="seeds, e.g. 0,1,2 or 0-4 (default 0)"
    )
    p.add_argument("--out", default="data/runs", help="runs directory (default data/runs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--tensorboard",
        metavar="DIR",
        help="also write TensorBoard logs under DIR/<method>/seed<k>: each episode's scalars "
        "and each evaluation, live while training (a run finished earlier: from its "
        "episodes.csv); needs the optional tensorboard package",
    )
    _add_run_args(p)

    p = sub.add_parser("evaluate", help="evaluate a saved checkpoint on the fixed cases")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--run", type=existing_dir, help="a run directory")
    who.add_argument(
        "--policy",
        choices=list(REFERENCE_POLICIES),
        help="a reference policy that is not learned, instead of --run: heading_rule = "
        "clip(2 - round(phi / (pi/8)), 0, 4) from the heading error phi; clearance_rule = "
        "the heading rule unless a beam shows an obstacle in the path, then a hard turn to "
        "the freer side",
    )
    p.add_argument("--checkpoint", type=positive_int, help="with --run: episodes of the checkpoint")
    p.add_argument("--skip", type=positive_int, help="with --policy: action skip (default 1)")
    p.add_argument(
        "--eval-skip",
        type=positive_int,
        metavar="K",
        help="with --run: hold each greedy decision K steps (default: the run's own skip; "
        "1 = greedy at every step); the file's .json spec records it",
    )
    p.add_argument("--stage", type=int, help="with --policy: the task's stage (default 1)")
    p.add_argument("--profile", help="with --policy: the task profile (default ideal)")
    p.add_argument("--config", help="with --policy: JSON file whose 'task' object sets the task")
    p.add_argument(
        "--learner",
        choices=list(LEARNERS),
        help="with --policy: the task fields of a learning rule (robotis: -200 collisions, "
        "501 decisions), under the --config file's",
    )
    p.add_argument(
        "--episodes",
        type=case_count,
        default=RUN_DEFAULTS.eval_episodes,
        help=f"evaluation cases (default {RUN_DEFAULTS.eval_episodes})",
    )
    p.add_argument(
        "--out",
        help="output CSV (default <run>/evaluations/eval_<ckpt>_<n>.csv; for a run in the "
        "repository's data/, a file under ~/.cache/repro/evaluations/ instead; required "
        "with --policy)",
    )
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")

    p = sub.add_parser("reproduce", help="the whole grid: methods x seeds (resumable)")
    p.add_argument(
        "--methods",
        type=parse_methods,
        default=list(PAPER_METHODS),
        help=f"comma-separated methods (default: the paper's {','.join(PAPER_METHODS)}; "
        f"ablations: {','.join(ABLATION_METHODS)})",
    )
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=parse_seeds, default=None, help="e.g. 0-4 (default)")
    seeds.add_argument("--num-seeds", type=positive_int, help="N means seeds 0..N-1")
    p.add_argument(
        "--jobs", type=positive_int, default=JOBS, help=f"parallel processes (default {JOBS})"
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--data",
        help="the grid's directory (default: its regime's under --data-root: data for the ideal "
        "task's stage 1, data/ros_gazebo, data/ros_gazebo_stage2, data/ideal_stage3, ...)",
    )
    where.add_argument(
        "--data-root",
        default=DATA,
        help=f"the data directory the grid's regime directory is under (default {DATA})",
    )
    p.add_argument(
        "--executor",
        choices=["local", "slurm", "submitit-local"],
        default="local",
        help="where the runs go: local processes (default), SLURM or submitit's local executor",
    )
    p.add_argument("--partition", help="SLURM partition")
    p.add_argument(
        "--time",
        type=positive_int,
        help=f"SLURM time limit, minutes (default {SLURM_DEFAULTS['time']})",
    )
    p.add_argument(
        "--cpus", type=positive_int, help=f"SLURM cpus per task (default {SLURM_DEFAULTS['cpus']})"
    )
    p.add_argument(
        "--group-size",
        type=positive_int,
        default=None,
        help="seeds per lockstep group (default: chosen by the cost model)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_run_args(p)

    p = sub.add_parser("figures", help="Fig. 6/7, success rate, trajectories, Table IV")
    p.add_argument(
        "--data", type=existing_dir, default=DATA, help=f"data directory (default {DATA})"
    )
    p.add_argument("--figures", default="figures", help="figures directory (default figures)")
    p.add_argument(
        "--tables", default="paper_tables", help="tables directory (default paper_tables)"
    )
    p.add_argument(
        "--report",
        type=existing_file,
        action="append",
        help="a markdown file whose GENERATED blocks quote generated files (e.g. README.md); "
        "repeat for several",
    )

    p = sub.add_parser(
        "conditions",
        help="the conditions sweep: every finished run and the heading rule, "
        "evaluated under the fixed list of task conditions (cached; no training)",
    )
    p.add_argument("--data", type=existing_dir, default=DATA, help="data directory")
    p.add_argument(
        "--eval-episodes",
        type=case_count,
        default=RUN_DEFAULTS.eval_episodes,
        help=f"cases per evaluation (default {RUN_DEFAULTS.eval_episodes})",
    )
    p.add_argument(
        "--jobs", type=positive_int, default=JOBS, help=f"parallel processes (default {JOBS})"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--only",
        action="append",
        metavar="NAME",
        help="compute only this condition (repeat for several), e.g. without_skipping: every "
        "skipping run at each checkpoint, evaluated with skip 1 (default: everything)",
    )

    p = sub.add_parser(
        "status", help="where the grids under a data directory stand (safe beside a running grid)"
    )
    p.add_argument("--data", type=existing_dir, default=DATA, help="data directory")

    p = sub.add_parser(
        "export", help="a run's checkpoint as an ONNX model for a robot (needs onnx, onnxruntime)"
    )
    p.add_argument("--run", type=existing_dir, required=True, help="a run directory")
    p.add_argument(
        "--checkpoint", type=positive_int, required=True, help="episodes of the checkpoint"
    )
    p.add_argument("--out", required=True, help="the .onnx file to write")

    p = sub.add_parser(
        "fingerprints",
        help="check (or --write) the pinned fingerprints: tiny runs of every method and regime",
    )
    from repro.fingerprints import add_arguments as add_fingerprint_arguments

    add_fingerprint_arguments(p)

    p = sub.add_parser("smoke", help="the whole pipeline, reduced, into a temp directory")
    p.add_argument("--dir", help="keep the outputs here instead of a temp directory")
    p.add_argument(
        "--jobs", type=positive_int, default=JOBS, help=f"parallel processes (default {JOBS})"
    )
    _add_watch_parsers(sub)
    return parser


def _prog() -> str:
    """'repro' when run as the console script, else 'python -m repro'."""
    return "repro" if Path(sys.argv[0]).name == "repro" else "python -m repro"


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


SPEEDUP_RANGE = (0.01, 1000.0)  # 500 s to 0.2 ms a frame: beyond it a frame time overflows


def speedup(text: str) -> float:
    """--speedup: a positive number within SPEEDUP_RANGE."""
    value = positive_float(text)
    low, high = SPEEDUP_RANGE
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"expected a speedup in [{low:g}, {high:g}], got {text!r}")
    return value


def _add_watch_args(p: argparse.ArgumentParser) -> None:
    """The options of record and view: which policy, which evaluation cases, how fast."""
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument(
        "--run", type=existing_dir, metavar="DIR", help="a run directory (with --checkpoint)"
    )
    who.add_argument(
        "--policy",
        choices=list(REFERENCE_POLICIES),
        help="a reference policy instead of a run: heading_rule turns toward the goal, "
        "clearance_rule also turns away from an obstacle in its path",
    )
    p.add_argument(
        "--checkpoint", type=positive_int, metavar="N", help="episodes of the run's checkpoint"
    )
    p.add_argument(
        "--skip",
        metavar="K",
        type=positive_int,
        help="reference policy only: hold each decision this many steps (default 1)",
    )
    p.add_argument(
        "--eval-skip",
        metavar="K",
        type=positive_int,
        help="with --run: hold each greedy decision K steps (default: the run's own skip; "
        "1 = greedy at every step)",
    )
    which = p.add_mutually_exclusive_group()
    which.add_argument(
        "--case",
        metavar="I",
        type=non_negative_int,
        help="the Table IV evaluation case to play (default 0)",
    )
    which.add_argument(
        "--episodes",
        type=positive_int,
        metavar="K",
        help="play evaluation cases 0..K-1 one after another",
    )
    p.add_argument(
        "--stage",
        type=int,
        metavar="S",
        choices=[1, 2, 3],
        help="another stage than the run's (1, 2, 3)",
    )
    p.add_argument(
        "--profile",
        metavar="P",
        help="env profile to evaluate on (default: the run's; 'ideal' is the synchronous env)",
    )
    p.add_argument(
        "--speedup",
        metavar="X",
        type=speedup,
        default=1.0,
        help="play this many times faster than the real 5 Hz (default 1; a GIF's frame time "
        "is rounded to 10 ms, at least 20 ms)",
    )


def _add_watch_parsers(sub) -> None:
    p = sub.add_parser(
        "record",
        help="a GIF or MP4 of evaluation cases: top view, LiDAR rays, goal, path, text",
    )
    _add_watch_args(p)
    p.add_argument("--out", required=True, metavar="FILE", help="output file, .gif or .mp4")
    p = sub.add_parser("view", help="play evaluation cases in MuJoCo's interactive viewer")
    _add_watch_args(p)


def _watch_source(args):
    from repro.record import policy_source

    if args.run is not None and args.checkpoint is None:
        raise UsageError("--run needs --checkpoint N")
    if args.run is None and args.checkpoint is not None:
        raise UsageError("--checkpoint goes with --run")
    if args.run is not None and args.skip is not None:
        raise UsageError("--skip is for --policy; a run holds its own skip "
                         "(or --eval-skip K)")  # fmt: skip
    if args.run is None and args.eval_skip is not None:
        raise UsageError("--eval-skip goes with --run; a reference policy takes --skip K")
    cases = list(range(args.episodes)) if args.episodes else [args.case or 0]
    source = policy_source(
        run=args.run,
        checkpoint=args.checkpoint,
        policy=args.policy,
        skip=1 if args.skip is None else args.skip,
        eval_skip=args.eval_skip,
        stage=args.stage,
        profile=args.profile,
    )
    return source, cases


def _describe(frame) -> str:
    from repro import schema

    return (
        f"case {frame.case}: {frame.outcome} after {frame.step} steps "
        f"({frame.step * schema.CONTROL_TIMESTEP:.1f} s)"
    )


def cmd_record(args) -> int:
    suffix = Path(args.out).suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise UsageError(f"--out must end in .gif or .mp4, got {args.out!r}")
    import torch

    from repro.record import BAND, VIEW, record

    torch.set_num_threads(1)
    source, cases = _watch_source(args)
    try:
        finals = record(source, cases, args.out, speedup=args.speedup)
    except RuntimeError as e:
        raise UsageError(str(e)) from None
    frames = sum(f.step + 1 for f in finals)
    print(
        f"{args.out}: {source.label}, {frames} frames {VIEW}x{VIEW + BAND} at "
        f"{5 * args.speedup:g} frames/s; " + "; ".join(_describe(f) for f in finals)
    )
    return 0


def cmd_view(args) -> int:
    from repro.env import has_display

    if not has_display():
        print(
            f"{_prog()} view: no display (neither DISPLAY nor WAYLAND_DISPLAY is set); "
            f"write a video instead: {_prog()} record ... --out case.gif",
            file=sys.stderr,
        )
        return 2
    import torch

    from repro.record import view

    torch.set_num_threads(1)
    source, cases = _watch_source(args)
    for frame in view(source, cases, speedup=args.speedup):
        print(_describe(frame))
    return 0


def main(argv: list[str] | None = None) -> int:
    from repro import lifecycle

    parser = build_parser()
    previous = lifecycle.install()  # SIGINT, SIGTERM, SIGHUP: one line, exit 130, 143, 129
    try:
        args = parser.parse_args(argv)
        check_environment()
        return COMMANDS[args.command](args)
    except (ConfigError, UsageError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    except (lifecycle.Interrupted, KeyboardInterrupt) as e:
        code = e.exit_code if isinstance(e, lifecycle.Interrupted) else 130
        where = f" at {e.where}" if getattr(e, "where", "") else ""
        sys.stderr.write(f"python -m repro: interrupted{where}; rerun the same command to resume\n")
        sys.exit(code)
    except Exception as e:
        from repro.artifacts import CorruptFileError

        if isinstance(e, (CorruptFileError, FileNotFoundError)):
            parser.exit(2, f"{parser.prog}: error: {e}\n")
        if isinstance(e, OSError):
            names = " -> ".join(str(n) for n in (e.filename, e.filename2) if n is not None)
            parser.exit(1, f"{parser.prog}: error: {names or 'I/O'}: {e.strerror or e}\n")
        if isinstance(e, FloatingPointError):  # NonFiniteError: failed.json has the details
            parser.exit(1, f"{parser.prog}: error: {e}\n")
        raise
    finally:
        lifecycle.restore(previous)


def cmd_train(args) -> int:
    config = make_run_config(args.method, **_run_options(args))  # validate before heavy imports
    if args.tensorboard:
        from repro.tensorboard_log import check_available

        try:
            check_available()
        except RuntimeError as e:
            raise UsageError(str(e)) from None
    import torch

    from repro import runs
    from repro.train import train

    torch.set_num_threads(1)
    dirs = train(
        config,
        args.seeds,
        args.out,
        device=check_device(args.device),
        update=args.update,
        progress=not args.no_progress,
        force_restart=args.force_restart,
        tensorboard=args.tensorboard,
    )
    for d in dirs:
        print(d)
    for d in dirs:
        print(runs.training_summary(d))
    if args.tensorboard:
        from repro.tensorboard_log import export_run, run_log_dir

        for d in dirs:  # a run that finished before this command wrote no live logs
            logs = run_log_dir(args.tensorboard, d)
            print(f"TensorBoard logs: {logs if logs.exists() else export_run(d, args.tensorboard)}")
    return 0


def cmd_evaluate(args) -> int:
    if args.policy:
        return _evaluate_reference_policy(args)
    given = [f"--{n}" for n in ("stage", "profile", "learner", "config") if getattr(args, n)]
    if given:  # never evaluate in a task other than the one asked for without a word
        raise UsageError(
            f"{', '.join(given)} with --run: a run evaluates in its own task (for other "
            "tasks: repro conditions, or repro record --profile/--stage)"
        )
    if args.checkpoint is None:
        raise UsageError("--run needs --checkpoint N")
    if args.skip is not None:
        raise UsageError("--skip is for --policy; a run holds its own skip (or --eval-skip K)")
    import torch

    from repro import artifacts, numerics
    from repro.evaluate import evaluate_model, make_cases
    from repro.runs import load_run_checkpoint, require_checkpoint, verify_recorded
    from repro.schema import summarize_evaluation

    torch.set_num_threads(1)
    device = check_device(args.device)
    try:
        path = require_checkpoint(args.run, args.checkpoint)
    except FileNotFoundError as e:
        raise UsageError(str(e)) from None
    config, net, meta = load_run_checkpoint(args.run, args.checkpoint, device=device)
    cases = make_cases(args.episodes, config.eval_seed)
    own_skip = config.agent.action_skip
    skip = own_skip if args.eval_skip is None else args.eval_skip
    results, _paths = evaluate_model(net, config, cases, action_skip=skip)
    out = Path(args.out) if args.out else default_evaluation_path(args, skip != own_skip)
    spec = {
        "run": str(args.run),
        "method": config.method,
        "seed": int(meta["seed"]),
        "checkpoint": args.checkpoint,
        "checkpoint_sha256": artifacts.sha256_file(path),
        "eval_episodes": args.episodes,
        "action_skip": skip,  # what this evaluation held each decision for
        "run_action_skip": own_skip,
        "evaluation_numerics": numerics.EVALUATION_NUMERICS,
        "csv_sha256": artifacts.atomic_write_csv(out, results),
    }
    artifacts.atomic_write_json(out.with_suffix(".json"), spec)
    s = summarize_evaluation(results)
    held = f"skip {skip}" + ("" if skip == own_skip else f", not its own {own_skip}")
    print(
        f"{config.method} seed {meta['seed']} checkpoint {args.checkpoint} ({held}): "
        f"success rate {s['success_rate']:.2f}, "
        f"time to goal {format_time_to_goal(s['time_to_goal_s'])}, "
        f"collisions {s['collision_rate']:.2f} over {args.episodes} cases -> {out}"
    )
    recorded = layout.eval_path(args.run, args.checkpoint)
    if recorded.exists() and args.episodes == config.eval_episodes and skip == own_skip:
        verify_recorded(args.run, recorded.name)
        same = recorded.read_bytes() == out.read_bytes()
        print(f"recorded evaluation {recorded}: {'identical' if same else 'DIFFERENT'}")
    return 0


def format_time_to_goal(seconds: float) -> str:
    """'12.34 s', or 'n/a (no success)' when no case succeeded (the mean is NaN)."""
    return "n/a (no success)" if seconds != seconds else f"{seconds:.2f} s"


def _repository_data() -> Path | None:
    """The data/ directory of the repository this package runs from (None when installed)."""
    root = Path(__file__).resolve().parent.parent
    data = root / "data"
    return data if (root / "pyproject.toml").is_file() and data.is_dir() else None


def default_evaluation_path(args, other_skip: bool = False) -> Path:
    """<run>/evaluations/eval_<ckpt>_<n>.csv (``_skip<k>`` before ``.csv`` when evaluated with
    another skip than the run's own); for a run in the repository's committed data/, the
    same path under ~/.cache/repro/evaluations/ so that trying it changes no data."""
    skip = f"_skip{args.eval_skip}" if other_skip else ""
    name = f"eval_{args.checkpoint}_{args.episodes}{skip}.csv"
    data = _repository_data()
    run = Path(args.run).resolve()
    if data is not None and run.is_relative_to(data):
        return layout.cache_dir() / "evaluations" / run.relative_to(data.parent) / name
    return Path(args.run) / "evaluations" / name


def _evaluate_reference_policy(args) -> int:
    """``evaluate --policy NAME``: the Table IV protocol for a rule, not a run."""
    from repro.config import EVAL_SEED, TaskConfig, derive_task

    task_options = read_config_file(args.config).get("task", {})
    if not isinstance(task_options, dict):
        raise UsageError(f"config file {args.config!r}: 'task' must be a JSON object")
    if args.learner:  # the learner's task fields (e.g. ROBOTIS's), under the file's
        task_options = {**LEARNERS[args.learner].get("task", {}), **task_options}
    for name in ("stage", "profile"):
        if getattr(args, name) is not None:
            task_options[name] = getattr(args, name)
    task = derive_task(TaskConfig(), task_options)
    if not args.out:
        raise UsageError("--policy needs --out FILE (where to write the evaluation CSV)")
    from repro import artifacts
    from repro.evaluate import evaluate, make_cases, reference_policy
    from repro.schema import summarize_evaluation

    if args.eval_skip is not None:
        raise UsageError("--eval-skip goes with --run; a reference policy takes --skip K")
    args.skip = 1 if args.skip is None else args.skip
    cases = make_cases(args.episodes, EVAL_SEED)
    policy = reference_policy(args.policy, task, args.skip)
    results, _paths = evaluate(policy, task, cases, EVAL_SEED)
    artifacts.atomic_write_csv(Path(args.out), results)
    s = summarize_evaluation(results)
    time_to_goal = format_time_to_goal(s["time_to_goal_s"])
    print(
        f"{args.policy} (skip {args.skip}, not learned): success rate {s['success_rate']:.2f}, "
        f"time to goal {time_to_goal}, collisions {s['collision_rate']:.2f} "
        f"over {args.episodes} cases -> {args.out}"
    )
    return 0


def cmd_conditions(args) -> int:
    from repro.conditions import condition_names, run_sweep

    unknown = sorted(set(args.only or ()) - set(condition_names()))
    if unknown:
        raise UsageError(f"--only: unknown condition(s) {unknown}; known: {condition_names()}")
    n = run_sweep(
        args.data, args.eval_episodes, args.jobs, progress=not args.no_progress, only=args.only
    )
    print(f"conditions: {n} evaluation(s) computed, the rest were cached in {args.data}")
    return 0


def cmd_reproduce(args) -> int:
    options = _run_options(args)
    configs = [make_run_config(m, **options) for m in args.methods]
    from repro.grid import check_grid, run_grid, write_spec

    check_device(args.device)
    if args.seeds is None:
        args.seeds = list(range(args.num_seeds or 5))
    task = configs[0].task  # every method of a grid trains in one task (the options' task)
    data = Path(args.data or layout.regime_dir(args.data_root, task.profile, task.stage))
    finished = check_grid(configs, args.seeds, data / layout.RUNS, force_restart=args.force_restart)
    total = len(configs) * len(args.seeds)
    print(f"{data}: {finished} of {total} runs already finished", flush=True)
    write_spec(data, configs, args.seeds)
    failures = run_grid(
        configs,
        args.seeds,
        data / layout.RUNS,
        jobs=args.jobs,
        executor=args.executor,
        device=args.device,
        group_size=args.group_size,
        slurm={
            k: v
            for k, v in (("partition", args.partition), ("time", args.time), ("cpus", args.cpus))
            if v is not None
        },
        progress=not args.no_progress,
        update=args.update,
    )
    if failures:
        print(f"{len(failures)} run group(s) failed:", file=sys.stderr)
        for f in failures:
            print("  " + f.splitlines()[0], file=sys.stderr)
        return 1
    return 0


def cmd_figures(args) -> int:
    from repro.report import make_all
    from repro.report.embed import refresh

    warnings = make_all(args.data, args.figures, args.tables)
    counts = {
        d: sum(1 for p in Path(d).rglob("*") if p.is_file() and not p.name.startswith("."))
        for d in dict.fromkeys((args.figures, args.tables))
    }
    print(
        "figures: "
        + ", ".join(f"{n} files in {d}" for d, n in counts.items())
        + f" from {args.data}"
        + (f"; {len(warnings)} warning(s) above" if warnings else "")
    )
    for report in args.report or []:
        # Block names are paths relative to the report's directory (the repository root).
        for name in refresh(report, Path(report).resolve().parent):
            print(f"{report}: refreshed the quote of {name}")
    return 0


def cmd_status(args) -> int:
    from repro.status import status_text

    print(status_text(Path(args.data)))
    return 0


def cmd_export(args) -> int:
    from repro.export import export_onnx

    try:
        info = export_onnx(args.run, args.checkpoint, args.out)
    except ImportError as e:
        raise UsageError(str(e)) from None
    print(
        f"{json.loads(info['method'])} seed {info['seed']} checkpoint {args.checkpoint} -> "
        f"{args.out} (window {info['history']}, skip {info['action_skip']}; drive it with "
        "repro.export.OnnxPolicy)"
    )
    return 0


def cmd_fingerprints(args) -> int:
    from repro import fingerprints

    return fingerprints.run(args)


def cmd_smoke(args) -> int:
    from repro.smoke import run_smoke

    return run_smoke(args.dir, jobs=args.jobs)


COMMANDS = {
    "train": cmd_train,
    "evaluate": cmd_evaluate,
    "reproduce": cmd_reproduce,
    "figures": cmd_figures,
    "conditions": cmd_conditions,
    "smoke": cmd_smoke,
    "status": cmd_status,
    "fingerprints": cmd_fingerprints,
    "export": cmd_export,
}
COMMANDS.update(record=cmd_record, view=cmd_view)

if __name__ == "__main__":
    sys.exit(main())
