"""Build a Recording from the whole-file arrays a reader produced (one body per frame), and check the
tracking states that files carry, so every reader hands over the same well-formed frames."""
from __future__ import annotations

import numpy as np

from physkel.dynamics.frames import NOT_TRACKED, Body, Frame, Recording

# s: the longest step between two frames that a recording may hold. Larger jumps are corrupt timestamps
# (a LabanotationSuite tick count of 1e25 is 1e18 s): replaying them would wait for ever.
MAX_GAP = 3600.0


def invalid_state(raw: np.ndarray) -> int:
    """Flat index of the first tracking state read from a file that is not 0, 1 or 2, else -1."""
    bad = np.flatnonzero((raw != 0) & (raw != 1) & (raw != 2))
    return int(bad[0]) if len(bad) else -1


def recording(layout: str, source: str, t: np.ndarray, positions: np.ndarray, state: np.ndarray,
              body_id: int = 0) -> Recording:
    """Frames of one body: `t` (F,) seconds, `positions` (F, J, 3) metres, `state` (F, J) uint8; positions
    of NOT_TRACKED joints become NaN. Every body gets C-contiguous arrays, as kernels expect."""
    positions = np.array(positions, dtype=np.float64, order="C")
    state = np.ascontiguousarray(state, dtype=np.uint8)
    positions[state == NOT_TRACKED] = np.nan
    frames = [Frame(tk, (Body(body_id, p, s),)) for tk, p, s in zip(t.tolist(), positions, state)]
    return Recording(layout, source, frames, columns=(np.asarray(t, dtype=np.float64), positions, state, body_id))
