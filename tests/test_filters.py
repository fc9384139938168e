"""The comparison filters of benchmarks/accuracy.py on small hand-computed sequences (Holt as Microsoft's
KinectJointFilter, the 1-euro filter as Casiez et al. 2012), and the Kinect-like corruption generator's
labels on a synthetic trajectory (no shared data needed)."""
from __future__ import annotations

import numpy as np
import pytest

from benchmarks.corrupt import (GAP, OCCLUSION, SPIKE, SWAP, ar1_jitter, breathe, corrupt, limbs)
from benchmarks.filters import HOLT_PRESETS, HoltParams, holt, one_euro, smoothing_factor
from physkel.dynamics.frames import INFERRED, TRACKED
from physkel.dynamics.layouts import KINECT_V2


def along_x(values, joints: int = 1) -> np.ndarray:
    """(F, joints, 3) positions moving along x only."""
    out = np.zeros((len(values), joints, 3))
    out[:, :, 0] = np.asarray(values, float)[:, None]
    return out


def tracked(frames: int, joints: int = 1) -> np.ndarray:
    return np.full((frames, joints), TRACKED, np.uint8)


# ---------------------------------------------------------------- Holt (KinectJointFilter)

def test_holt_first_frame_passes_and_second_averages():
    raw = along_x([1.0, 3.0])
    out = holt(raw, tracked(2), HoltParams(0.5, 0.5, 0.0, 0.05, 10.0))
    assert out[0, 0, 0] == 1.0
    assert out[1, 0, 0] == pytest.approx(2.0)
    # with prediction: filtered 2, trend C * (2 - 1) = 0.5, output 2 + P * 0.5
    out = holt(raw, tracked(2), HoltParams(0.5, 0.5, 0.5, 0.05, 10.0))
    assert out[1, 0, 0] == pytest.approx(2.25)


def test_holt_jitter_step_blends_toward_the_previous_filtered_position():
    params = HoltParams(0.0, 0.5, 0.0, 0.05, 10.0)          # S = 0: the Holt update keeps the jitter step
    out = holt(along_x([0.0, 0.0, 0.02, 0.2]), tracked(4), params)
    assert out[2, 0, 0] == pytest.approx(0.4 * 0.02)        # d = 0.02 within J = 0.05: 0.02 * 0.02 / 0.05
    assert out[3, 0, 0] == pytest.approx(0.2)               # d > J: the raw position
    state = tracked(4)
    state[2] = INFERRED                                     # doubled radius: 0.02 * 0.02 / 0.1
    assert holt(along_x([0.0, 0.0, 0.02, 0.2]), state, params)[2, 0, 0] == pytest.approx(0.2 * 0.02)


def test_holt_jitter_distance_is_the_3d_norm():
    raw = np.zeros((3, 1, 3))
    raw[2, 0] = [0.012, 0.0, 0.016]                         # 2 cm away
    out = holt(raw, tracked(3), HoltParams(0.0, 0.5, 0.0, 0.05, 10.0))
    np.testing.assert_allclose(out[2, 0], 0.4 * raw[2, 0])


def test_holt_prediction_is_clamped_to_the_max_deviation_radius():
    params = HoltParams(0.5, 0.5, 1.0, 0.001, 0.04)
    out = holt(along_x([0.0, 1.0, 2.0]), tracked(3), params)
    # frame 1: filtered 0.5, trend 0.25, prediction 0.75 is 0.25 from raw 1: pulled to 0.04 from it
    assert out[1, 0, 0] == pytest.approx(0.96)
    # frame 2: filtered 0.5 * 2 + 0.5 * (0.5 + 0.25) = 1.375, trend 0.5 * 0.875 + 0.5 * 0.25 = 0.5625,
    # prediction 1.9375 is 0.0625 from raw 2
    assert out[2, 0, 0] == pytest.approx(1.96)
    state = tracked(3)
    state[1] = INFERRED                                     # doubled max deviation
    assert holt(along_x([0.0, 1.0, 2.0]), state, params)[1, 0, 0] == pytest.approx(0.92)
    unclamped = holt(along_x([0.0, 1.0, 2.0]), tracked(3), HoltParams(0.5, 0.5, 1.0, 0.001, 1.0))
    assert unclamped[2, 0, 0] == pytest.approx(1.9375)


def test_holt_runs_joints_independently_and_restarts_after_a_gap():
    rng = np.random.default_rng(1)
    raw = rng.normal(size=(30, 4, 3)) * 0.03
    together = holt(raw, tracked(30, 4), HOLT_PRESETS["default"])
    for k in range(4):
        alone = holt(raw[:, k:k + 1], tracked(30), HOLT_PRESETS["default"])
        np.testing.assert_allclose(together[:, k:k + 1], alone, atol=1e-15)
    raw[10, 2] = np.nan
    out = holt(raw, tracked(30, 4), HOLT_PRESETS["default"])
    assert np.isnan(out[10, 2]).all() and np.isfinite(np.delete(out, 10, axis=0)).all()
    np.testing.assert_array_equal(out[11, 2], raw[11, 2])   # a fresh first frame


# ---------------------------------------------------------------- 1-euro

T = np.arange(200) / 30.0


def test_one_euro_passes_a_constant_unchanged():
    raw = np.tile([[0.3, -0.8, 2.5], [0.1, 0.2, 3.0]], (len(T), 1, 1))
    np.testing.assert_allclose(one_euro(raw, T, 1.0, 0.5), raw, rtol=0, atol=1e-15)


def test_one_euro_step_converges_without_overshoot_and_beta_cuts_the_lag():
    raw = along_x(np.where(np.arange(len(T)) < 10, 0.0, 1.0))
    slow = one_euro(raw, T, 1.0, 0.0)[:, 0, 0]
    fast = one_euro(raw, T, 1.0, 5.0)[:, 0, 0]
    for out in (slow, fast):
        assert (np.diff(out) >= 0).all() and out.max() <= 1.0
        assert out[-1] == pytest.approx(1.0, abs=1e-6)
    assert (fast[11:40] > slow[11:40]).all()


def test_one_euro_with_beta_zero_is_a_first_order_low_pass():
    raw = along_x(np.where(np.arange(len(T)) < 10, 0.0, 1.0))
    out = one_euro(raw, T, 2.0, 0.0)[:, 0, 0]
    a = 1.0 / (1.0 + 30.0 / (2 * np.pi * 2.0))              # 1 / (1 + tau / dt), tau = 1 / (2 pi fc)
    assert smoothing_factor(2.0, 1 / 30.0) == pytest.approx(a)
    n = np.arange(len(T) - 10) + 1
    np.testing.assert_allclose(out[10:], 1.0 - (1.0 - a) ** n, atol=1e-12)
    # finely sampled, it reaches 1 - 1/e one time constant after the step
    t = np.arange(2000) / 1000.0
    out = one_euro(along_x(t >= 0.5), t, 1.0, 0.0)[:, 0, 0]
    assert out[500 + round(1000 / (2 * np.pi))] == pytest.approx(1 - np.exp(-1), abs=2e-3)


# ---------------------------------------------------------------- corruption

def synthetic_walk(frames: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """A random rigid Kinect v2 tree whose root walks and sways: (positions (F, J, 3), t (F,))."""
    rng = np.random.default_rng(7)
    t = np.arange(frames) / 30.0
    offsets = rng.normal(size=(KINECT_V2.n_joints, 3)) * 0.1
    P = np.zeros((frames, KINECT_V2.n_joints, 3))
    P[:, KINECT_V2.root] = np.stack([0.3 * np.sin(t), 0.1 * np.sin(4 * t), 4.0 - 0.1 * t], axis=1)
    for k in KINECT_V2.subtree(KINECT_V2.root)[1:]:
        sway = 0.05 * np.sin(2 * t + k)[:, None] * np.array([1.0, 0.0, 0.5])
        P[:, k] = P[:, KINECT_V2.parents[k]] + offsets[k] + sway
    return P, t


def test_jitter_and_breathing_statistics():
    rng = np.random.default_rng(3)
    std = np.array([0.003, 0.008])
    noise = ar1_jitter(rng, 20000, std, phi=0.5)
    np.testing.assert_allclose(noise.std(axis=(0, 2)), std, rtol=0.05)
    lag1 = (noise[1:] * noise[:-1]).mean(axis=(0, 2)) / noise.var(axis=(0, 2))
    np.testing.assert_allclose(lag1, 0.5, atol=0.03)
    P, t = synthetic_walk()
    out = breathe(rng, P, t)
    for k in range(KINECT_V2.n_joints):
        p = KINECT_V2.parents[k]
        if p >= 0:
            ratio = np.linalg.norm(out[:, k] - out[:, p], axis=1) / np.linalg.norm(P[:, k] - P[:, p], axis=1)
            assert 0.0 < ratio.max() - 1 <= 0.03 and 0.0 < 1 - ratio.min() <= 0.03


def test_corruption_labels_match_what_was_done():
    P, t = synthetic_walk()
    limb = limbs()
    names = {k: KINECT_V2.names[k] for k in range(KINECT_V2.n_joints)}
    modes, clean_inferred = set(), []
    for seed in range(6):
        c = corrupt(np.random.default_rng(seed), P, t)
        again = corrupt(np.random.default_rng(seed), P, t)
        np.testing.assert_array_equal(c.positions, again.positions)
        assert {ev.kind for ev in c.events} == {SPIKE, OCCLUSION, SWAP}
        expected_kind = np.zeros_like(c.kind)
        busy = {name: [] for name in limb}
        for i, ev in enumerate(c.events):
            span = slice(ev.start, ev.stop)
            n = ev.stop - ev.start
            assert (c.kind[span, list(ev.joints)] == ev.kind).all() and (c.event[span, list(ev.joints)] == i).all()
            expected_kind[span, list(ev.joints)] = ev.kind
            assert set(c.state[span, list(ev.joints)].ravel()) == {INFERRED if ev.inferred else TRACKED}
            for name in ev.limbs:
                busy[name].append((ev.start, ev.stop))
            moved = c.positions[span, list(ev.joints)] - c.noisy[span, list(ev.joints)]
            if ev.kind == SPIKE:
                assert 1 <= n <= 3 and len(ev.joints) == 1
                size = np.linalg.norm(moved, axis=-1)
                assert ((size >= 0.10) & (size <= 0.40)).all() and np.ptp(size) < 1e-12
            elif ev.kind == OCCLUSION:
                assert 9 <= n <= 45
                side = ev.limbs[0][3:]
                if ev.limbs[0].startswith("arm"):
                    assert [names[k] for k in ev.joints] == [j + side for j in
                                                             ("Elbow", "Wrist", "Hand", "HandTip", "Thumb")]
                else:
                    assert [names[k] for k in ev.joints] == [j + side for j in ("Knee", "Ankle", "Foot")]
                modes.add(ev.mode)
                if ev.mode == "freeze":
                    anchor = KINECT_V2.index(("Shoulder" if ev.limbs[0].startswith("arm") else "Hip") + side)
                    rel = c.positions[span, list(ev.joints)] - c.positions[span, anchor, None]
                    np.testing.assert_allclose(rel, np.broadcast_to(rel[0], rel.shape), atol=1e-12)
            else:
                assert 6 <= n <= 30 and ev.limbs == ("legLeft", "legRight")
                left, right = list(limb["legLeft"]), list(limb["legRight"])
                np.testing.assert_array_equal(c.positions[span, left], c.noisy[span, right])
                np.testing.assert_array_equal(c.positions[span, right], c.noisy[span, left])
                assert [names[k] for k in left] == ["KneeLeft", "AnkleLeft", "FootLeft"]
        np.testing.assert_array_equal(c.kind, expected_kind)
        clean = c.kind == 0
        np.testing.assert_array_equal(c.positions[clean], c.noisy[clean])
        assert (c.event[clean] == -1).all()
        clean_inferred.append((c.state[clean] == INFERRED).mean())
        for spans in busy.values():                     # events on one limb keep GAP frames apart
            spans.sort()
            assert all(b0 >= a1 + GAP for (_, a1), (b0, _) in zip(spans, spans[1:]))
    assert modes == {"freeze", "collapse"}
    assert 0.02 < np.mean(clean_inferred) < 0.04
