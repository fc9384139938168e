"""Occluded limbs (dynamics.occlusion) on a real Kinect v2 recording: an arm frozen on its shoulder,
collapsed into the torso or drifting toward it, injected as benchmarks/corrupt.py does, is detected and
predicted closer to what the sensor really saw than holding it (the raw frozen arm) or letting it
collapse or drift; a recording without occlusions is left alone; a freeze's release is immediate."""
from pathlib import Path

import numpy as np
import pytest

from physkel.drivers.files import read_recording
from physkel.dynamics.frames import CAUSE_OCCLUDED, REPAIRED, Body, Frame, Recording
from physkel.dynamics.layouts import KINECT_V2
from physkel.dynamics.occlusion import limb_plan
from physkel.dynamics.offline import Settings, correct_recording
from physkel.dynamics.online import OnlineSettings, Pipeline

WAVE = Path(__file__).resolve().parents[1] / "service" / "samples" / "Ges01_wavehand.csv"   # in the repository
ARM = [KINECT_V2.index(n) for n in ("ElbowRight", "WristRight", "HandRight", "HandTipRight", "ThumbRight")]
SCORED = ARM[:3]
SHOULDER, SPINE_MID = KINECT_V2.index("ShoulderRight"), KINECT_V2.index("SpineMid")
STARTS, LENGTH = (40, 65, 90), 30       # frames: three 1 s occlusions across the wave
DRIFT, DRIFT_ONSET = 0.25, 6            # a drift toward the torso: its share and onset frames


@pytest.fixture(scope="module")
def wave():
    if not WAVE.exists():
        pytest.skip(f"{WAVE} absent")
    t, P, S, bid = read_recording(WAVE).single_body_columns()
    return t, P, S, bid


def _inject(P, start, mode):
    Q = P.copy()
    span = slice(start, start + LENGTH)
    if mode == "freeze":       # the arm keeps its offset from the shoulder (benchmarks/corrupt.py)
        Q[span, ARM] = Q[span, SHOULDER, None] + (P[start - 1, ARM] - P[start - 1, SHOULDER])
        return Q
    if mode == "collapse":     # 70 % of the way to SpineMid within 3 frames
        w = 0.7 * np.minimum(1.0, np.arange(1, LENGTH + 1) / 3.0)
    else:                      # drift: 25 % of the way, a smoothstep onset over DRIFT_ONSET frames
        x = np.minimum(1.0, np.arange(1, LENGTH + 1) / DRIFT_ONSET)
        w = DRIFT * x * x * (3.0 - 2.0 * x)
    Q[span, ARM] = (1 - w[:, None, None]) * P[span][:, ARM] + w[:, None, None] * P[span, SPINE_MID, None]
    return Q


def _run(t, Q, S, bid, mode):
    rec = Recording("kinect_v2", "occluded", [Frame(float(tk), (Body(bid, q, s),)) for tk, q, s in zip(t, Q, S)])
    frames = (Pipeline(OnlineSettings(), rec.layout).run(rec) if mode == "online"
              else correct_recording(rec, Settings())[0])
    return (np.stack([f.bodies[0].joints for f in frames]), np.stack([f.bodies[0].state for f in frames]),
            np.stack([f.bodies[0].cause for f in frames]))


def _errors(wave, mode, method):
    """(raw, corrected) mean error in mm of the scored arm joints over the occluded frames of all
    injections, against the recording as the sensor gave it, and the occluded frames flagged."""
    t, P, S, bid = wave
    raw = out = 0.0
    flagged = []
    for start in STARTS:
        Q = _inject(P, start, mode)
        J, state, cause = _run(t, Q, S, bid, method)
        span = slice(start, start + LENGTH)
        raw += np.linalg.norm(Q[span][:, SCORED] - P[span][:, SCORED], axis=-1).mean() * 1000 / len(STARTS)
        out += np.linalg.norm(J[span][:, SCORED] - P[span][:, SCORED], axis=-1).mean() * 1000 / len(STARTS)
        flagged.append(((cause[span][:, SCORED] & CAUSE_OCCLUDED) > 0).mean())
    return raw, out, np.array(flagged)


@pytest.mark.parametrize("method", ["online", "offline"])
def test_collapsed_arm_is_predicted_far_closer_than_measured(wave, method):
    raw, out, flagged = _errors(wave, "collapse", method)
    assert flagged.min() > 0.9, flagged
    # pushed back out from SpineMid by the share its bones shrank (the forward prediction alone: 0.68 / 0.51)
    assert out < 0.3 * raw, f"{method}: collapsed arm {out:.0f} mm vs raw {raw:.0f} mm"


@pytest.mark.parametrize("method", ["online", "offline"])
def test_frozen_arm_is_predicted_closer_than_holding_it(wave, method):
    raw, out, flagged = _errors(wave, "freeze", method)
    # a freeze is taken after FREEZE_FRAMES frames of it: the first frames are right as held
    assert flagged.min() > 0.8, flagged
    assert out < 0.97 * raw, f"{method}: frozen arm {out:.0f} mm vs holding it {raw:.0f} mm"


@pytest.mark.parametrize("method,share", [("online", 0.7), ("offline", 0.4)])
def test_drifting_arm_is_caught_early_and_pushed_back_out(wave, method, share):
    """An arm sliding 25 % of the way to SpineMid with a 6-frame smooth onset (benchmarks/corrupt.py's
    drift toward the torso): flagged by the time the onset is over, and published far closer to what
    the sensor saw than the drifted arm (the shrink of its bones gives the share to push it back out)."""
    t, P, S, bid = wave
    raw, out, flagged = _errors(wave, "drift", method)
    for start in STARTS:
        _, _, cause = _run(t, _inject(P, start, "drift"), S, bid, method)
        hit = ((cause[start:start + LENGTH][:, SCORED] & CAUSE_OCCLUDED) > 0).any(axis=1)
        assert hit[:DRIFT_ONSET + 1].any(), f"{method}: drift at frame {start} not flagged within its onset"
    assert flagged.min() > 0.6, flagged
    assert out < share * raw, f"{method}: drifting arm {out:.0f} mm vs raw {raw:.0f} mm"


def test_no_occlusion_no_prediction_and_release_at_once(wave):
    t, P, S, bid = wave
    _, _, cause = _run(t, P, S, bid, "online")
    assert ((cause & CAUSE_OCCLUDED) > 0).sum() == 0
    start = STARTS[0]
    J, state, cause = _run(t, _inject(P, start, "freeze"), S, bid, "online")
    after = start + LENGTH          # the arm is measured again from this frame: published as measured
    assert not (cause[after + 1:, SCORED] & CAUSE_OCCLUDED).any()
    valid = state[after + 1:, SCORED] != REPAIRED       # (the jump detector may still repair real motion)
    # measured: 0.948 (13 of 249 frame-joints put back, 5 more than on main: since branch recall2 a bone of
    # this real Kinect's waving arm lengthened beyond 4 of its noise scales in a frame is a jump)
    assert valid.mean() > 0.93
    np.testing.assert_allclose(J[after + 1:, SCORED][valid], P[after + 1:, SCORED][valid], atol=1e-5)


def test_limb_plan_every_layout():
    from physkel.dynamics.layouts import LAYOUTS
    for layout in LAYOUTS.values():
        carrier, joints = limb_plan(layout)
        assert len(set(carrier)) == 4
        for c, js in zip(carrier, joints):
            below = [k for k in js if k >= 0]
            assert len(below) >= 2 and all(layout.modelled[k] for k in below)
