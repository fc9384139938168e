"""The smoothing filters physkel is compared against, vectorised over joints (one numpy step per frame).

- `holt`: the Kinect SDK's joint smoothing, Holt double exponential smoothing exactly as Microsoft's
  KinectJointFilter (FilterDoubleExponential) does it, per joint: the first frame passes through, the
  second is the mean of the two raw positions, later frames go through a jitter step and the Holt update;
  the output is the prediction `filtered + P * trend`, pulled back to within the max deviation radius of
  the raw position. Inferred joints use twice the jitter radius and twice the max deviation radius. A
  missing joint (NaN) gives NaN, and its filter starts again at its next valid frame.
- `one_euro`: the 1-euro filter (Casiez, Roussel, Vogel, CHI 2012) as in the paper's pseudo-code: a
  first-order low-pass with cutoff `mincutoff + beta * |dx|`, where dx is the derivative estimated
  from the previous filtered value and low-passed at `dcutoff`. For 3-D joints |dx| is the norm of the
  joint's velocity (one cutoff per joint, the same for its three coordinates).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physkel.dynamics.frames import INFERRED


@dataclass(frozen=True)
class HoltParams:
    """KinectJointFilter's TRANSFORM_SMOOTH_PARAMETERS; radii in metres."""
    smoothing: float
    correction: float
    prediction: float
    jitter_radius: float
    max_deviation_radius: float


HOLT_PRESETS = {
    "default": HoltParams(0.5, 0.5, 0.5, 0.05, 0.04),
    "somewhat latent": HoltParams(0.5, 0.1, 0.5, 0.1, 0.1),
    "very smooth": HoltParams(0.7, 0.3, 1.0, 1.0, 1.0),
    "v2 sample": HoltParams(0.25, 0.25, 0.25, 0.03, 0.05),
}


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt((v * v).sum(axis=-1, keepdims=True))


def holt(positions: np.ndarray, state: np.ndarray, params: HoltParams) -> np.ndarray:
    """Filter `positions` (F, J, 3) with tracking `state` (F, J); returns (F, J, 3), NaN where the input is."""
    S, C, P = params.smoothing, params.correction, params.prediction
    out = np.full(positions.shape, np.nan)
    J = positions.shape[1]
    count = np.zeros((J, 1), np.int64)      # frames the joint has been valid in a row
    prev_raw = np.zeros((J, 3))
    prev_filt = np.zeros((J, 3))
    prev_trend = np.zeros((J, 3))
    for i, raw in enumerate(positions):
        doubled = np.where(state[i] == INFERRED, 2.0, 1.0)[:, None]
        jitter, max_dev = params.jitter_radius * doubled, params.max_deviation_radius * doubled
        valid = np.isfinite(raw).all(axis=1, keepdims=True)
        raw = np.where(valid, raw, 0.0)

        d = _norm(raw - prev_filt)
        share = np.minimum(d / jitter, 1.0)                     # 1 (raw unchanged) beyond the radius
        dejittered = share * raw + (1.0 - share) * prev_filt
        filt = np.where(count == 0, raw,
                        np.where(count == 1, 0.5 * (raw + prev_raw),
                                 (1.0 - S) * dejittered + S * (prev_filt + prev_trend)))
        trend = np.where(count == 0, 0.0, C * (filt - prev_filt) + (1.0 - C) * prev_trend)

        predicted = filt + P * trend
        dev = _norm(predicted - raw)
        pull = np.where(dev > max_dev, max_dev / np.where(dev > 0, dev, 1.0), 1.0)
        predicted = pull * predicted + (1.0 - pull) * raw

        out[i] = np.where(valid, predicted, np.nan)
        prev_raw, prev_filt, prev_trend = raw, filt, trend
        count = np.where(valid, count + 1, 0)
    return out


def smoothing_factor(cutoff: np.ndarray | float, dt: float) -> np.ndarray | float:
    """The exponential smoothing factor of a first-order low-pass at `cutoff` Hz sampled every `dt` s."""
    tau = 1.0 / (2.0 * np.pi * cutoff)
    return 1.0 / (1.0 + tau / dt)


def one_euro(positions: np.ndarray, t: np.ndarray, mincutoff: float, beta: float,
             dcutoff: float = 1.0) -> np.ndarray:
    """Filter `positions` (F, J, 3) sampled at times `t` (F,) seconds; NaN (missing) restarts a joint."""
    out = np.full(positions.shape, np.nan)
    J = positions.shape[1]
    fresh = np.ones((J, 1), bool)           # the next valid sample starts the joint's filter
    x_hat = np.zeros((J, 3))
    dx_hat = np.zeros((J, 3))
    for i, x in enumerate(positions):
        valid = np.isfinite(x).all(axis=1, keepdims=True)
        x = np.where(valid, x, 0.0)
        dt = t[i] - t[i - 1] if i else 1.0       # unused on a joint's first sample
        a_d = smoothing_factor(dcutoff, dt)
        dx_hat = np.where(fresh, 0.0, a_d * (x - x_hat) / dt + (1.0 - a_d) * dx_hat)
        a = smoothing_factor(mincutoff + beta * _norm(dx_hat), dt)
        x_hat = np.where(fresh, x, a * x + (1.0 - a) * x_hat)
        out[i] = np.where(valid, x_hat, np.nan)
        fresh = ~valid
    return out
