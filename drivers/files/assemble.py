"""Build a Recording from the whole-file arrays a reader produced (one body per frame), and check the
tracking states that files carry, so every reader hands over the same well-formed frames.

A body whose tracked joints all sit at one point (within COLLAPSED) is not a skeleton: torques of it are
meaningless and most of its joints would be "repaired". Such bodies are read as not tracked (the pipeline
holds them) with one warning naming the file and the first place; a file where every body is collapsed is
refused."""
from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from physkel.dynamics.frames import NOT_TRACKED, Body, Frame, Recording

from .scan import RecordingError

# s: the longest step between two frames that a recording may hold. Larger jumps are corrupt timestamps
# (a LabanotationSuite tick count of 1e25 is 1e18 s): replaying them would wait for ever.
MAX_GAP = 3600.0
COLLAPSED = 1e-3   # m: tracked joints closer together than this in every axis are one point

log = logging.getLogger("physkel.files")


def invalid_state(raw: np.ndarray) -> int:
    """Flat index of the first tracking state read from a file that is not 0, 1 or 2, else -1."""
    bad = np.flatnonzero((raw != 0) & (raw != 1) & (raw != 2))
    return int(bad[0]) if len(bad) else -1


def collapsed(positions: np.ndarray, state: np.ndarray) -> np.ndarray:
    """(B,) bool for bodies `positions` (B, J, 3), `state` (B, J): at least 3 tracked joints, all at one point."""
    tracked = (state != NOT_TRACKED)[..., None] & np.isfinite(positions)
    high = np.where(tracked, positions, -np.inf).max(axis=1)
    low = np.where(tracked, positions, np.inf).min(axis=1)
    return (tracked[..., 0].sum(axis=1) >= 3) & ((high - low).max(axis=1) < COLLAPSED)


def drop_collapsed(source: str, positions: np.ndarray, state: np.ndarray, where: Callable[[int], str]) -> None:
    """Mark collapsed bodies NOT_TRACKED in place (warning once); RecordingError if all are. `where(k)`
    words where body k is in the file."""
    bad = collapsed(positions, state)
    if not bad.any():
        return
    first = int(np.argmax(bad))
    if bad.all():
        raise RecordingError(f"{source}: {where(first)}: expected a skeleton, found every tracked joint at one "
                             f"point in every frame")
    log.warning("%s: %d of %d bodies have every tracked joint at one point (first at %s); read as not tracked",
                source, int(bad.sum()), len(bad), where(first))
    state[bad] = NOT_TRACKED


def recording(layout: str, source: str, t: np.ndarray, positions: np.ndarray, state: np.ndarray,
              body_id: int = 0, where: Callable[[int], str] | None = None) -> Recording:
    """Frames of one body: `t` (F,) seconds, `positions` (F, J, 3) metres, `state` (F, J) uint8; positions
    of NOT_TRACKED joints become NaN. Every body gets C-contiguous arrays, as kernels expect. `where(k)`
    words where frame k is in the file (default "frame k")."""
    positions = np.array(positions, dtype=np.float64, order="C")
    state = np.array(state, dtype=np.uint8, order="C")
    where = where or (lambda k: f"frame {k}")
    overflow = ~np.isfinite(positions).all(axis=2) & (state != NOT_TRACKED)
    if overflow.any():
        frame, joint = np.argwhere(overflow)[0]
        raise RecordingError(f"{source}: {where(int(frame))}: expected finite joint positions, found joint {joint} "
                             f"at {positions[frame, joint].tolist()}")
    drop_collapsed(source, positions, state, where)
    positions[state == NOT_TRACKED] = np.nan
    frames = [Frame(tk, (Body(body_id, p, s),)) for tk, p, s in zip(t.tolist(), positions, state)]
    return Recording(layout, source, frames, columns=(np.asarray(t, dtype=np.float64), positions, state, body_id))
