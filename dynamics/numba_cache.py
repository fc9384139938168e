"""Where numba keeps compiled kernels: beside the source when that is writable, else a per-user cache
directory, else a private temp directory, so that importing never fails on a read-only install; in a
folder named for the kernels' sources, so that code compiled from other sources is never loaded.

numba stamps a cached function with its own module's source only, while a kernel holds the code of the
helpers it links from other modules too: after an edit or an upgrade that changed a helper's module and
not its caller's, the cached caller would go on running the old helper. The folder's name is a hash of
every module of dynamics/ and drivers/ (where the kernels and their helpers live), so any change of them
starts a fresh cache."""
import functools
import hashlib
import os
import tempfile
from pathlib import Path

import types

import numba
from numba.core import targetconfig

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


def python_twin(kernel, name: str):
    """A second dispatcher of a CALLEE_ONLY kernel's Python function, with the wrappers the kernel was built
    without, for its Python callers. It is renamed: numba names a function's cache files by its qualname
    and keys their entries by signature only, so a twin of the same name would load the kernel's
    wrapperless entry for a signature both were compiled for, and crash."""
    f = kernel.py_func
    twin = types.FunctionType(f.__code__, f.__globals__, name, f.__defaults__, f.__closure__)
    twin.__qualname__ = name
    return numba.njit(cache=True)(twin)


def _quick_flags() -> None:
    """numba's compile options (`TargetConfig`, its `Flags`) hashed and compared the same, faster. numba looks
    an overload's implementation up in a cache keyed by them on every typing of a call or operator (some
    75,000 times over the online kernels' first compile), and each hash and comparison built a dict of all 50
    options through their properties: about 1 s of the first start's CPU. The hash is numba's own, which
    depends on the option names only (it sorts the dict's keys), so it is computed once per class; two
    configs compare equal when their values, defaults filled in, are equal, as numba's comparison says.
    Left as numba has it if that no longer holds (another numba version)."""
    config = targetconfig.TargetConfig
    if getattr(config, "_physkel_quick", False):
        return
    numba_hash, numba_eq = config.__hash__, config.__eq__
    hashes, defaults = {}, {}

    def quick_hash(self):
        cls = type(self)
        h = hashes.get(cls)
        if h is None:
            h = hashes[cls] = numba_hash(self)
        return h

    def quick_eq(self, other):
        cls = type(self)
        if type(other) is not cls:
            return numba_eq(self, other)
        if self._values == other._values:
            return True
        d = defaults.get(cls)
        if d is None:
            d = defaults[cls] = {k: o.default for k, o in cls.options.items()}
        return {**d, **self._values} == {**d, **other._values}

    from numba.core.compiler import Flags

    a, b = Flags(), Flags()
    b.no_cpython_wrapper = True
    a_values = a.values()     # numba's hash ignores the values, its equality does not, unset options are defaults
    if (numba_hash(a) == numba_hash(b) and numba_eq(a, b) is False and sorted(a_values) == sorted(a.options)
            and a_values == {k: o.default for k, o in a.options.items()}):
        config.__hash__, config.__eq__, config._physkel_quick = quick_hash, quick_eq, True


_quick_flags()


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".physkel-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def source_stamp() -> str:
    """A short hash of every module of dynamics/ and drivers/, by path and content (a millisecond)."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for folder in ("dynamics", "drivers"):
        for path in sorted((root / folder).rglob("*.py")):
            digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


@functools.cache
def configure() -> str:
    """Pick the cache directory once (NUMBA_CACHE_DIR wins if set and writable), set it as numba's, and
    return it: the first writable of those bases with the sources' stamp below it."""
    stamp = f"physkel-{source_stamp()}"
    bases = [Path(numba.config.CACHE_DIR)] if numba.config.CACHE_DIR else []
    bases.append(Path(__file__).resolve().parent / "__pycache__")
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    bases += [Path(xdg) / "physkel" / "numba", Path(tempfile.gettempdir()) / f"physkel-numba-{os.getuid()}"]
    for base in bases:
        if _writable(base / stamp):
            numba.config.CACHE_DIR = str(base / stamp)
            return numba.config.CACHE_DIR
    raise RuntimeError("no writable directory for numba's cache: set NUMBA_CACHE_DIR")
