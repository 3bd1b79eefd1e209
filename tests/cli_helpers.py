"""Shared by the tests that drive the CLI in a subprocess."""

import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _default_stop_signals():
    # The CLI leaves ignored signals ignored (nohup, a background job's SIGINT), and a child
    # inherits what its test runner ignores: give it the default handlers the tests assume.
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


def _cli(*args):
    """``python -m repro ARGS`` in the repository, as a running subprocess."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-m", "repro", *args],
        env=env,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=_default_stop_signals,
    )
