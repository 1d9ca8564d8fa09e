"""``cold_start_s`` and ``warm_start_s``: ``dtaas compare step --out DIR`` in a fresh process."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .common import Settings

COMMAND = "dtaas compare step --out DIR"


def dtaas_command() -> list[str]:
    """The ``dtaas`` executable beside this Python, else on PATH, else through ``-c``."""
    exe = Path(sys.executable).with_name("dtaas")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("dtaas")
    return [found] if found else [sys.executable, "-c", "from dtaas.cli import main; main()"]


def _start_times(repeat: int) -> dict:
    """Wall time [s] with an empty compile cache (NUMBA_CACHE_DIR pointed to a new folder),
    then ``repeat`` times with the same cache filled."""
    cmd = dtaas_command()
    with tempfile.TemporaryDirectory(prefix="dtaas-bench-") as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "cache"))
        env.pop("NUMBA_DISABLE_JIT", None)

        def once(tag: str) -> float:
            w0 = time.perf_counter()
            subprocess.run(cmd + ["compare", "step", "--out", str(Path(tmp) / tag)], env=env,
                           check=True, capture_output=True, text=True)
            return time.perf_counter() - w0

        cold = once("cold")
        warm = [once(f"warm{i}") for i in range(repeat)]
    return {"command": COMMAND, "cold_s": cold, "warm_s": float(np.median(warm)),
            "warm_runs_s": warm}


def measure(settings: Settings) -> dict:
    """One cold start, then the median of 3 warm ones (1 with ``quick``) [s]."""
    st = _start_times(1 if settings.quick else 3)
    return {"results": {"cold_start_s": st["cold_s"], "warm_start_s": st["warm_s"],
                        "start_command": st["command"]},
            "details": {"start": st}}
