"""The first start's compile per unit of dynamics.warm.UNITS: CPU seconds of each unit compiled in order in
one process with an empty numba cache (a fresh NUMBA_CACHE_DIR), after a trivial kernel (numba's own set-up),
and with --functions each compiled function's own seconds (numba's `numba:compile` events, less the
callees compiled inside it). The figure to compare a change by: alternate runs of two checkouts (CPU
seconds; wall seconds follow the machine's load).

    python benchmarks/compile_units.py [--units limb_step,jumps] [--functions]
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="physkel-compile-units-")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", help="only these units (comma-separated names), in UNITS order")
    ap.add_argument("--functions", action="store_true", help="also each compiled function's own CPU seconds")
    args = ap.parse_args()

    import numba
    from numba.core import event

    from physkel.dynamics import warm

    @numba.njit
    def _first(x):
        return x + 1
    _first(1)

    own, stack = {}, []

    class _Own(event.Listener):
        def on_start(self, ev):
            stack.append([ev.data["dispatcher"].py_func.__qualname__, time.process_time(), 0.0])

        def on_end(self, ev):
            name, t0, inner = stack.pop()
            took = time.process_time() - t0
            own[name] = own.get(name, 0.0) + took - inner
            if stack:
                stack[-1][2] += took

    if args.functions:
        event.register("numba:compile", _Own())
    wanted = set(args.units.split(",")) if args.units else None
    units, t0 = {}, time.process_time()
    for u in warm.UNITS:
        if wanted is None or u.name in wanted:
            t = time.process_time()
            u.compile("kinect_v2")
            units[u.name] = round(time.process_time() - t, 2)
    out = {"units": units, "total": round(time.process_time() - t0, 2), "load": round(os.getloadavg()[0], 1)}
    if args.functions:
        out["functions"] = {k: round(v, 3) for k, v in sorted(own.items(), key=lambda kv: -kv[1]) if v >= 0.05}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
