"""The kernel cache must work from a read-only install: importing never fails, compiled code lands in a
per-user cache directory instead. Runs real subprocesses on a copy of the package whose __pycache__
cannot be created (a plain file stands in its place, which defeats root too, unlike file modes)."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROBE = ("import numpy as np, dynamics.kernels as K, numba; "
         "print(K.first_invalid(np.zeros(8), np.zeros(2), np.zeros(2), np.zeros(3), 1e-5)); "
         "print(numba.config.CACHE_DIR or 'in-tree')")


def run_unwritable_install(tmp_path, **env_extra):
    site = tmp_path / "site"
    shutil.copytree(REPO / "dynamics", site / "dynamics", ignore=shutil.ignore_patterns("__pycache__"))
    (site / "dynamics" / "__pycache__").write_text("not a directory")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(site), XDG_CACHE_HOME=str(tmp_path / "cache"), HOME=str(tmp_path))
    env.update(env_extra)
    proc = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    code, cache_dir = proc.stdout.split()
    assert code == "4000000"    # the all-zero quaternion is reported: the kernel really ran
    cache_dir = Path(cache_dir)
    assert cache_dir.name.startswith("physkel-")    # the sources' stamp below the base
    return cache_dir.parent


def test_unwritable_install_falls_back_to_the_user_cache(tmp_path):
    cache_dir = run_unwritable_install(tmp_path)
    assert cache_dir == tmp_path / "cache" / "physkel" / "numba"
    assert list(cache_dir.rglob("*.nbi")), "no kernel index written to the fallback cache"


def test_unwritable_numba_cache_dir_setting_is_replaced(tmp_path):
    cache_dir = run_unwritable_install(tmp_path, NUMBA_CACHE_DIR="/dev/null/numba")
    assert cache_dir == tmp_path / "cache" / "physkel" / "numba"


def test_no_user_cache_either_uses_a_private_temp_dir(tmp_path):
    (tmp_path / "t").mkdir()
    cache_dir = run_unwritable_install(tmp_path, XDG_CACHE_HOME="/dev/null/cache", TMPDIR=str(tmp_path / "t"))
    assert cache_dir == tmp_path / "t" / f"physkel-numba-{os.getuid()}"


def test_an_edit_of_any_kernel_module_starts_a_fresh_cache(tmp_path):
    """numba stamps a cached kernel with its own module only: a caller cached before an edit of a helper's
    module would run the old helper. The cache folder is named for all the kernels' sources: after an edit
    of another module than the kernel's, the kernel compiles into a new folder (and the old one is left)."""
    site = tmp_path / "site"
    shutil.copytree(REPO / "dynamics", site / "dynamics", ignore=shutil.ignore_patterns("__pycache__"))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(site))

    def cache_dir():
        proc = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                              timeout=120, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        return Path(proc.stdout.split()[1])

    before = cache_dir()
    assert before.parent == site / "dynamics" / "__pycache__" and list(before.rglob("kernels.first_invalid*.nbi"))
    assert cache_dir() == before                              # unchanged sources: the same cache
    with open(site / "dynamics" / "rotations.py", "a") as f:    # not the module of first_invalid
        f.write("\n# an edit\n")
    after = cache_dir()
    assert after != before and after.parent == before.parent
    assert list(after.rglob("kernels.first_invalid*.nbi"))
