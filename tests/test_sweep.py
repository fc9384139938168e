"""The accuracy sweep (benchmarks/sweep.py): the wide corruption families do what they say (drift slides by
its share with a smooth onset and snaps back, spikes land on any joint, honesty sets the tracking state, a
late body carries no events), the tune / held-out split is disjoint and complete, cases are reproducible,
and the in-process runs equal `physkel correct` on a real clip (CMU mocap from ../shared/data)."""
from __future__ import annotations

import numpy as np
import pytest

from benchmarks.corrupt import OCCLUSION, SPIKE, Mix, corrupt
from benchmarks.sweep import (CLIPS_HELDOUT, CLIPS_TUNE, FAMILIES, Truths, aggregate, check_cli, compare,
                              evaluate_case, half_of, make_sweep_case, report, runners)
from physkel.dynamics.frames import INFERRED, TRACKED
from physkel.dynamics.layouts import KINECT_V2
from tests.test_filters import synthetic_walk

NONE = dict(spike_rate=0.0, occlusion_rate=0.0, swap_rate=0.0)


def test_split_is_disjoint_and_each_half_sees_every_pair():
    assert not set(CLIPS_TUNE) & set(CLIPS_HELDOUT)
    pairs = {f.pair for f in FAMILIES}
    for pair in pairs:
        halves = sorted(half_of(f) for f in FAMILIES if f.pair == pair)
        assert halves == ["heldout", "tune"], pair
    assert sum(half_of(f) == "tune" for f in FAMILIES) == len(FAMILIES) // 2


def test_drift_slides_by_its_share_with_a_smooth_onset_and_snaps_back():
    P, t = synthetic_walk()
    mix = Mix(**NONE | {"occlusion_rate": 0.5}, modes=(("drift-torso", 1.0), ("drift-limb", 1.0)),
              occlusion_s=(0.5, 1.0))
    seen = set()
    for seed in range(4):
        c = corrupt(np.random.default_rng(seed), P, t, KINECT_V2, mix)
        for ev in c.events:
            assert ev.kind == OCCLUSION and ev.mode in ("drift-torso", "drift-limb")
            seen.add(ev.mode)
            joints = list(ev.joints)
            side = "Left" if ev.limbs[0].endswith("Left") else "Right"
            if ev.mode == "drift-torso":
                target = c.noisy[ev.start:ev.stop, KINECT_V2.index(("SpineMid" if ev.limbs[0].startswith("arm")
                                                                     else "SpineBase")), None]
            else:
                other = "Right" if side == "Left" else "Left"
                target = c.noisy[ev.start:ev.stop][:, [KINECT_V2.index(KINECT_V2.names[k].replace(side, other))
                                                       for k in joints]]
            noisy = c.noisy[ev.start:ev.stop, joints]
            share = (np.linalg.norm(c.positions[ev.start:ev.stop, joints] - noisy, axis=2)
                     / np.linalg.norm(target - noisy, axis=2)).mean(axis=1)
            assert 0.15 <= share[-1] <= 0.35                           # the full slide, 15-35 %
            assert share[0] < 0.5 * share[-1]                           # a smooth onset, not a jump
            assert np.all(np.diff(share[:4]) > 0)
            after = min(ev.stop, len(t) - 1)
            np.testing.assert_array_equal(c.positions[after, joints], c.noisy[after, joints])   # snaps back
    assert seen == {"drift-torso", "drift-limb"}


def test_spikes_reach_every_joint_and_honesty_sets_the_state():
    P, t = synthetic_walk(1200)
    spiked = set()
    for honesty, state in ((0.0, TRACKED), (1.0, INFERRED)):
        mix = Mix(**NONE | {"spike_rate": 3.0}, spike_joints=KINECT_V2.names, spike_m=(0.05, 0.6),
                  honesty=honesty, inferred_clean=0.0, first=100)
        for seed in range(3):
            c = corrupt(np.random.default_rng(seed), P, t, KINECT_V2, mix)
            for ev in c.events:
                assert ev.kind == SPIKE and ev.start >= 100            # nothing before the body appears
                assert (c.state[ev.start:ev.stop, list(ev.joints)] == state).all()
                size = np.linalg.norm(c.positions[ev.start, ev.joints[0]] - c.noisy[ev.start, ev.joints[0]])
                assert 0.05 <= size <= 0.60
                spiked.add(KINECT_V2.names[ev.joints[0]])
            assert (c.kind[:100] == 0).all() and (c.state[c.kind == 0] == TRACKED).all()
    assert {"HandTipLeft", "HandTipRight", "ThumbLeft", "ThumbRight", "SpineBase"} <= spiked


def test_cases_are_reproducible_and_the_cli_computes_the_same(shared_data):
    truths = Truths()
    family = next(f for f in FAMILIES if f.name == "mixed-entering")
    a, b = make_sweep_case(truths, family, 3), make_sweep_case(truths, family, 3)
    np.testing.assert_array_equal(a.corruption.positions, b.corruption.positions)
    assert a.clip in (CLIPS_TUNE if half_of(family) == "tune" else CLIPS_HELDOUT)
    assert a.mix.first > 0 and all(not f.bodies for f in a.recording().frames[:a.mix.first])
    assert all(len(f.bodies) == 1 for f in a.recording().frames[a.mix.first:])
    assert 1.2 <= a.distance <= 4.5 + 1.0 and 2.0 <= a.mix.jitter_mm <= 10.0
    run = runners({}, {}, ("online", "offline"))
    result = evaluate_case(a, run)
    raw = result.metrics["raw"]
    assert raw["all"] == pytest.approx(1.0) and raw["clean_mm"] == 0.0
    assert np.isfinite(result.metrics["online"]["all"]) and np.isfinite(result.metrics["offline"]["all"])
    assert result.metrics["oracle"]["clean_mm"] == pytest.approx(0.0, abs=1e-9)
    assert check_cli(a, run) == {"online": 0.0, "offline": 0.0}
    methods = ("online", "offline")
    agg = aggregate([result], methods)
    fam = agg[a.half]["families"]["mixed-entering"]
    assert fam["cases"] == 1 and fam["online"]["all"]["median"] == result.metrics["online"]["all"]
    assert agg[a.half]["median_over_families"]["online"]["all"] == result.metrics["online"]["all"]
    assert any("worst mixed-entering" in line for line in report(agg, methods))
    changes = [line for line in compare(agg, agg, methods)[2:] if not line.startswith(a.half + ",")]
    assert changes and all(set(line[21:].split()) <= {"+0.00", "-0.00", "-"} for line in changes)


def test_an_arm_collapsing_as_the_kernel_starts_is_never_worse_than_measured():
    """Sweep case mixed-entering#1 of seed 7 (CMU 60_10, a salsa at 4.4 m, the body entering at 1.6 s):
    the left arm collapses toward the torso from the last calibration frame, so the kernel's first frame
    blames a shrunk forearm with no earlier frame to hold it from. It was held at the model's rest pose
    (the hand 35-50 cm off for 15 frames, 2.6 x the measurement's error); it must stay within 5 cm of
    the measurement's error on every frame of the collapse, and within 1 cm of it on average."""
    truths = Truths()
    if not truths.paths:
        pytest.skip("no shared CMU clips")
    family = next(f for f in FAMILIES if f.name == "mixed-entering")
    case = make_sweep_case(truths, family, 1, seed=7)
    collapse = next(ev for ev in case.corruption.events if ev.kind == OCCLUSION)
    assert collapse.start == case.mix.first + 7 and collapse.mode == "collapse"    # the case as described
    frames = runners({}, {}, ("online",)).run(case)["online"][0]
    span, arm = slice(collapse.start, collapse.stop), list(collapse.joints)
    err = np.linalg.norm(frames[span][:, arm] - case.truth[span][:, arm], axis=2).mean(axis=1)
    raw = np.linalg.norm(case.corruption.positions[span][:, arm] - case.truth[span][:, arm], axis=2).mean(axis=1)
    assert (err <= raw + 0.05).all() and err.mean() <= raw.mean() + 0.01, np.round(np.c_[err, raw], 3).tolist()
