"""Point numba's on-disk cache at a folder keyed by a hash of this package's source.

Numba checks only the timestamp of the file that defines a cached function, so a compiled
``closed_loop`` would keep running an old law after an edit of ``control/pid.py`` or of a
layout constant (numba PR #8396, unmerged). Keying the folder on every source file makes any
edit start a fresh cache. A ``NUMBA_CACHE_DIR`` set by the user is respected. Runs before
any dtaas kernel is decorated; if numba was imported earlier, its configuration is reloaded.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path


def loop_is_compiled(cache_dir: str | os.PathLike | None = None) -> bool:
    """Whether the compile cache (default: ``NUMBA_CACHE_DIR``) holds the closed loop, so
    that a first run will not spend its 20-30 s compiling it."""
    folder = Path(cache_dir or os.environ.get("NUMBA_CACHE_DIR", ""))
    return folder.is_dir() and any(folder.rglob("simulate.closed_loop-*.nbi"))


def configure() -> None:
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    package = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dtaas"
    os.environ["NUMBA_CACHE_DIR"] = str(base / f"numba-{digest.hexdigest()[:16]}")
    if "numba" in sys.modules:
        from numba.core import config
        config.reload_config()
