"""Where numba keeps compiled kernels: beside the source when that is writable, else a per-user cache
directory, else a private temp directory, so that importing never fails on a read-only install."""
import os
import tempfile
from pathlib import Path

import numba

# njit options of a kernel only ever called from other compiled code: numba then builds no Python-callable
# and no C-callable wrapper for it (a tenth of such a kernel's first compile). Never call one from Python:
# a version loaded from the cache has no wrapper to check the arguments, and the call crashes the process
# (seen: a segmentation fault calling ik.ik_frame)
CALLEE_ONLY = dict(no_cpython_wrapper=True, no_cfunc_wrapper=True)

# njit options of a small helper that LLVM inlines into each caller: compiled once, where numba's
# inline="always" copies the helper's IR and types it again at every call site (a third of hybrid ABA's
# compile). Only for helpers whose array arguments are the caller's own arrays: an array view made at the
# call (`E[i]`) is reference-counted around a call, even one LLVM inlines (an atomic increment and
# decrement per call that numba's pruning leaves: ABA 40 % slower), so helpers called that way stay
# inline="always". Callee-only: never call one from Python (see CALLEE_ONLY).
INLINED = dict(forceinline=True, **CALLEE_ONLY)


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".physkel-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def configure() -> str:
    """Pick the cache directory once (NUMBA_CACHE_DIR wins if set and writable) and return it."""
    preferred = numba.config.CACHE_DIR
    if preferred and _writable(Path(preferred)):
        return preferred
    in_tree = Path(__file__).resolve().parent / "__pycache__"
    if not preferred and _writable(in_tree):
        return str(in_tree)
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    for candidate in (Path(xdg) / "physkel" / "numba",
                      Path(tempfile.gettempdir()) / f"physkel-numba-{os.getuid()}"):
        if _writable(candidate):
            numba.config.CACHE_DIR = str(candidate)
            return str(candidate)
    raise RuntimeError("no writable directory for numba's cache: set NUMBA_CACHE_DIR")
