"""Numba's cache is keyed by every chuteflow source file: a kernel built from another module's
function is compiled afresh when that module changes (Numba alone checks only the kernel's
own file)."""

import os
import subprocess
import sys
from pathlib import Path

import numba

import chuteflow
from chuteflow._numba_cache import source_hash


def test_the_cache_folder_changes_with_any_source_file(tmp_path):
    src = Path(chuteflow.__file__).parent
    copy = tmp_path / "chuteflow"
    for p in src.rglob("*.py"):
        (copy / p.relative_to(src)).parent.mkdir(parents=True, exist_ok=True)
        (copy / p.relative_to(src)).write_bytes(p.read_bytes())
    before = source_hash(copy)
    assert before == source_hash(src)
    deposits = copy / "measure" / "deposits.py"
    deposits.write_text(deposits.read_text() + "\n# a change\n")
    assert source_hash(copy) != before
    if not os.environ.get("NUMBA_CACHE_DIR"):
        assert numba.config.CACHE_DIR.endswith(f"numba-{before}")


def test_a_numba_cache_dir_set_by_the_user_is_left_alone(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "mine")}
    out = subprocess.run([sys.executable, "-c", "import chuteflow, numba; "
                          "print(numba.config.CACHE_DIR)"], env=env, capture_output=True,
                         text=True, check=True)  # fmt: skip
    assert out.stdout.strip() == str(tmp_path / "mine")
    # And without it, a home that cannot be written leaves Numba's own default.
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = "/proc/no-such-place"
    out = subprocess.run([sys.executable, "-c", "import chuteflow, numba; "
                          "print(repr(numba.config.CACHE_DIR))"], env=env, capture_output=True,
                         text=True, check=True)  # fmt: skip
    assert out.stdout.strip() == "''"
