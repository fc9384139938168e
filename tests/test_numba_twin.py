"""A callee-only kernel (numba_cache.CALLEE_ONLY: no Python wrapper) and its Python twin
(numba_cache.python_twin) share numba's cache folder: the twin must never load the kernel's wrapperless
entry, which would crash the process that calls it (a segmentation fault, seen with the occlusion stage's
limb_step). Two processes on one cache: the first compiles the kernel for plain arrays as a callee, the
second calls the twin with the same arrays."""
import os
import subprocess
import sys
import textwrap

MODULE = textwrap.dedent("""
    import numba
    import numpy as np
    from physkel.dynamics.numba_cache import CALLEE_ONLY, python_twin

    @numba.njit(cache=True, **CALLEE_ONLY)
    def total(a):
        s = 0.0
        for x in a:
            s += x
        return s

    @numba.njit(cache=True)
    def caller(a):
        return total(a)

    total_py = python_twin(total, "total_py")
""")


def _run(tmp_path, code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(tmp_path)}
    return subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)


def test_the_python_twin_of_a_callee_only_kernel_has_its_own_cache(tmp_path):
    (tmp_path / "twinmod.py").write_text(MODULE)
    first = _run(tmp_path, "import numpy as np, twinmod; print(twinmod.caller(np.arange(5.0)))")
    assert first.returncode == 0 and first.stdout.strip() == "10.0", first.stderr
    second = _run(tmp_path, "import numpy as np, twinmod; print(twinmod.total_py(np.arange(5.0)))")
    assert second.returncode == 0 and second.stdout.strip() == "10.0", (second.returncode, second.stderr[-500:])
    names = sorted(p.name.split(".")[1].split("-")[0] for p in (tmp_path / "cache").rglob("*.nbi"))
    assert "total" in names and "total_py" in names
