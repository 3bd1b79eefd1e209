"""What a result is: the version of what the code computes, not of how its text reads.

A run is a pure function of (config, seed, numerics version) on a given platform. Two
numbers say which computation made a result:

- ``NUMERICS``: what training computes (episodes, checkpoints, replay, evaluations). Every
  new manifest and snapshot records it in ``versions.numerics``; a finished or partial run
  is current when its numerics version, its config and (for a resume) its update path are
  today's. The source hash (``versions.repro_code``) stays beside it as provenance only.
- ``EVALUATION_NUMERICS``: what the evaluation of a saved checkpoint computes (the task and
  the protocol); the conditions sweep's cache is keyed on it. A change here is also a
  change of what training writes (its evaluations), so it bumps ``NUMERICS`` too.

Both are guarded by pinned fingerprints (``repro.fingerprints``, ``tests/fingerprints.json``):
tiny runs of every method in every training regime whose outputs must hash to the pins.
A change that moves a pin is either a bug or a declared bump: raise the number here, rewrite
the pins (``python -m repro fingerprints --write``) and retrain the committed grids (the
committed-results test names every stale run).

Floating-point kernels differ between CPU types and library builds, so pins are keyed by the
platform (``platform_key``), which every new manifest records as well.
"""

from __future__ import annotations

import functools
import platform
import subprocess

NUMERICS = 2
"""1: the first reproduction; 2: the second (every committed grid)."""

EVALUATION_NUMERICS = 1
"""1: the evaluation code of the second reproduction (every committed sweep file)."""

# Manifests and snapshots written before the numerics version existed name only the source
# hash of the training path; these are the hashes whose computation is known.
LEGACY_CODE_NUMERICS = {
    "cb03921e3fe6ff7f": 1,  # the first reproduction (in git history)
    "90f267b63e4395fc": 2,  # the second reproduction: every committed run
}
# Likewise the conditions sweep's specs, which named the evaluation code's source hash.
LEGACY_EVALUATION_CODE_NUMERICS = {"7a12cd1976dab0ff": 1}


def numerics_of(versions: dict | None) -> int | None:
    """The numerics version a manifest's ``versions`` (or a snapshot's state) records; for a
    record older than the field, the one its source hash maps to; None when unknown."""
    if not isinstance(versions, dict):
        return None
    value = versions.get("numerics")
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    code = versions.get("repro_code", versions.get("code"))
    return LEGACY_CODE_NUMERICS.get(code) if isinstance(code, str) else None


def describe(versions: dict | None) -> str:
    """'numerics N' or, when unknown, what the record names instead (for messages)."""
    n = numerics_of(versions)
    if n is not None:
        return f"numerics {n}"
    code = (versions or {}).get("repro_code", (versions or {}).get("code"))
    return f"unknown numerics (code version {code})" if code else "no numerics version"


@functools.cache
def _compiler() -> str:
    """The C++ compiler inductor builds the compiled update with (its first version line)."""
    import os
    import shutil

    for name in (os.environ.get("CXX", "g++"), "g++", "c++", "clang++"):
        if path := shutil.which(name):
            try:
                out = subprocess.run(
                    [path, "--version"], capture_output=True, text=True, timeout=10
                ).stdout
            except (OSError, subprocess.SubprocessError):
                continue
            return out.splitlines()[0].strip() if out else name
    return "none"


def _cpu_vendor() -> str:
    try:
        for line in open("/proc/cpuinfo", encoding="ascii", errors="replace"):
            if line.startswith("vendor_id"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


@functools.cache
def platform_fields() -> dict:
    """What decides the floating-point results on this machine, besides the code: the CPU
    (architecture, vendor, the vector ISA torch dispatches to), the libraries that compute
    (torch, numpy, MuJoCo, the C library) and the compiler of the compiled update path."""
    from importlib.metadata import version

    import numpy as np
    import torch

    return {
        "machine": platform.machine(),
        "cpu_vendor": _cpu_vendor(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "mujoco": version("mujoco"),
        "libc": "-".join(platform.libc_ver()) or "unknown",
        "cxx": _compiler(),
    }


def platform_key() -> str:
    """``platform_fields`` as one string: the key of the pinned fingerprints."""
    return " | ".join(f"{k}={v}" for k, v in platform_fields().items())
