"""The compile cache is keyed on the package source, so no edit runs stale machine code."""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import dtaas


def test_cache_folder_is_the_hash_of_every_source_file():
    package = Path(dtaas.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", "import dtaas, os; "
                          "print(os.environ['NUMBA_CACHE_DIR'])"], env=env,
                         capture_output=True, text=True, check=True).stdout.strip()
    assert Path(out).name == f"numba-{digest.hexdigest()[:16]}"


def test_a_cache_folder_set_by_the_user_is_respected(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", "import dtaas, numba.core.config as c; "
                          "print(c.CACHE_DIR)"], env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == str(tmp_path)


def test_loop_is_compiled_looks_for_the_closed_loop_in_the_cache(tmp_path):
    from dtaas._numba_cache import loop_is_compiled
    assert not loop_is_compiled(tmp_path / "missing")
    assert not loop_is_compiled(tmp_path)
    (tmp_path / "dtaas_abc").mkdir()
    (tmp_path / "dtaas_abc" / "simulate.same_disturbances-36.py311.nbi").write_bytes(b"")
    assert not loop_is_compiled(tmp_path)
    (tmp_path / "dtaas_abc" / "simulate.closed_loop-46.py311.nbi").write_bytes(b"")
    assert loop_is_compiled(tmp_path)
