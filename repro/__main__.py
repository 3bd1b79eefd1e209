"""``python -m repro <command>``: train, evaluate, reproduce, figures, smoke.

Bad input gets a one-line error and exit status 2 (argparse convention); nothing already
written is touched.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from repro.config import METHODS, ConfigError, RunConfig, field_docs, make_run_config

RUN_DEFAULTS = RunConfig()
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


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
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


def read_config_file(path: str | None) -> dict:
    """The JSON object of run-config overrides in ``path`` ({} without a file)."""
    if not path:
        return {}
    try:
        options = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise UsageError(f"cannot read config file {path!r}: {e}") from None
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
    p.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument(
        "--force-restart",
        action="store_true",
        help="a run on disk of another config or code version is moved aside "
        "(to seed<k>.old-<timestamp>, never deleted) and trained again",
    )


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
    parser = OneLineParser(prog="python -m repro", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    p = sub.add_parser("train", help="train one method for some seeds (in lockstep)")
    p.add_argument("--method", required=True, choices=list(METHODS))
    p.add_argument("--seeds", type=parse_seeds, default=[0])
    p.add_argument("--out", default="data/runs", help="runs directory (default data/runs)")
    p.add_argument("--no-progress", action="store_true")
    _add_run_args(p)

    p = sub.add_parser("evaluate", help="evaluate a saved checkpoint on the fixed cases")
    p.add_argument("--run", type=existing_dir, required=True, help="a run directory")
    p.add_argument("--checkpoint", type=positive_int, required=True)
    p.add_argument("--episodes", type=positive_int, default=100)
    p.add_argument("--out", help="output CSV (default <run>/evaluations/eval_<ckpt>_<n>.csv)")
    p.add_argument("--device", default="cpu")

    p = sub.add_parser("reproduce", help="the whole grid: methods x seeds (resumable)")
    p.add_argument("--methods", type=parse_methods, default=list(METHODS))
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=parse_seeds, default=None, help="e.g. 0-4 (default)")
    seeds.add_argument("--num-seeds", type=positive_int, help="N means seeds 0..N-1")
    p.add_argument("--jobs", type=positive_int, default=2, help="parallel processes")
    p.add_argument("--data", default="data")
    p.add_argument("--executor", choices=["local", "slurm", "submitit-local"], default="local")
    p.add_argument("--partition", help="SLURM partition")
    p.add_argument("--time", type=positive_int, default=240, help="SLURM time limit, minutes")
    p.add_argument("--cpus", type=positive_int, default=1, help="SLURM cpus per task")
    p.add_argument(
        "--group-size",
        type=positive_int,
        default=None,
        help="seeds per lockstep group (default: chosen by the cost model)",
    )
    p.add_argument("--no-progress", action="store_true")
    _add_run_args(p)

    p = sub.add_parser("figures", help="Fig. 6/7, success rate, trajectories, Table IV")
    p.add_argument("--data", type=existing_dir, default="data")
    p.add_argument("--figures", default="figures")
    p.add_argument("--tables", default="paper_tables")
    p.add_argument(
        "--report",
        type=existing_file,
        help="a markdown report whose GENERATED blocks quote the tables (e.g. REPRODUCTION.md)",
    )

    p = sub.add_parser("smoke", help="the whole pipeline, reduced, into a temp directory")
    p.add_argument("--dir", help="keep the outputs here instead of a temp directory")
    p.add_argument("--jobs", type=positive_int, default=2, help="parallel processes (default 2)")
    return parser


def main(argv: list[str] | None = None) -> int:
    from repro import lifecycle

    previous = lifecycle.install()  # SIGINT, SIGTERM, SIGHUP: one line, exit 130, 143, 129
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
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
    import torch

    from repro.train import train

    torch.set_num_threads(1)
    dirs = train(
        config,
        args.seeds,
        args.out,
        device=check_device(args.device),
        progress=not args.no_progress,
        force_restart=args.force_restart,
    )
    for d in dirs:
        print(d)
    return 0


def cmd_evaluate(args) -> int:
    import torch

    from repro import artifacts
    from repro.evaluate import evaluate_model, make_cases, summarize
    from repro.runs import load_run_checkpoint

    torch.set_num_threads(1)
    device = check_device(args.device)
    path = args.run / f"checkpoint_{args.checkpoint}.pt"
    if not path.exists():
        available = sorted(p.name for p in args.run.glob("checkpoint_*.pt"))
        raise UsageError(f"no checkpoint {path}; available: {', '.join(available) or 'none'}")
    config, net, meta = load_run_checkpoint(args.run, args.checkpoint, device=device)
    cases = make_cases(config.task, args.episodes, config.eval_seed)
    results, _paths = evaluate_model(net, config, cases)
    out = (
        Path(args.out)
        if args.out
        else (args.run / "evaluations" / f"eval_{args.checkpoint}_{args.episodes}.csv")
    )
    artifacts.atomic_write_csv(out, results)
    s = summarize(results)
    print(
        f"{config.method} seed {meta['seed']} checkpoint {args.checkpoint}: "
        f"success rate {s['success_rate']:.2f}, "
        f"time to goal {s['time_to_goal_s']:.2f} s, collisions {s['collision_rate']:.2f} "
        f"over {args.episodes} cases -> {out}"
    )
    recorded = args.run / f"eval_{args.checkpoint}.csv"
    if recorded.exists() and args.episodes == config.eval_episodes:
        same = recorded.read_bytes() == out.read_bytes()
        print(f"recorded evaluation {recorded}: {'identical' if same else 'DIFFERENT'}")
    return 0


def cmd_reproduce(args) -> int:
    options = _run_options(args)
    configs = [make_run_config(m, **options) for m in args.methods]
    from repro.grid import check_grid, run_grid, write_spec

    check_device(args.device)
    if args.seeds is None:
        args.seeds = list(range(args.num_seeds or 5))
    data = Path(args.data)
    check_grid(configs, args.seeds, data / "runs", force_restart=args.force_restart)
    write_spec(data, configs, args.seeds)
    failures = run_grid(
        configs,
        args.seeds,
        data / "runs",
        jobs=args.jobs,
        executor=args.executor,
        device=args.device,
        group_size=args.group_size,
        slurm={"partition": args.partition, "time": args.time, "cpus": args.cpus},
        progress=not args.no_progress,
    )
    if failures:
        print(f"{len(failures)} run group(s) failed:", file=sys.stderr)
        for f in failures:
            print("  " + f.splitlines()[0], file=sys.stderr)
        return 1
    return 0


def cmd_figures(args) -> int:
    from repro.report import make_all

    make_all(args.data, args.figures, args.tables)
    if args.report:
        from repro.report.embed import refresh

        # Block names are paths relative to the report's directory (the repository root).
        for name in refresh(args.report, Path(args.report).resolve().parent):
            print(f"{args.report}: refreshed the quote of {name}")
    return 0


def cmd_smoke(args) -> int:
    from repro.smoke import run_smoke

    return run_smoke(args.dir, jobs=args.jobs)


COMMANDS = {
    "train": cmd_train,
    "evaluate": cmd_evaluate,
    "reproduce": cmd_reproduce,
    "figures": cmd_figures,
    "smoke": cmd_smoke,
}

if __name__ == "__main__":
    sys.exit(main())
