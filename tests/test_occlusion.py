"""Occluded limbs (dynamics.occlusion) on a real Kinect v2 recording: an arm frozen on its shoulder,
collapsed into the torso or drifting toward it, injected as benchmarks/corrupt.py does, is detected and
predicted closer to what the sensor really saw than holding it (the raw frozen arm) or letting it
collapse or drift; a recording without occlusions is left alone; a freeze's release is immediate. On a
shared walk (CMU 01_01): a frozen leg or arm flagged within three frames and predicted (frozen on its
carrier, or held in camera space while the body walks on), a drift toward the other leg left as
measured (it is not detectable: docs/accuracy.md), a 15 % drift of an arm toward the torso caught as a
shrink that lasts, a 25 % one flagged within its onset with its hand tip and thumb pushed back out
with the arm, a collapse in the first frames of a body that enters mid-recording caught at once, and no
flag on the clean walk. On a shared walk (CMU 16_15): a frozen leg predicted from the other leg's
mirror image half a gait cycle ago, well under half of the previous prediction's error."""
from pathlib import Path

import numpy as np
import pytest

from physkel.drivers.files import read_recording
from physkel.dynamics.frames import CAUSE_OCCLUDED, REPAIRED, Body, Frame, Recording
from physkel.dynamics.layouts import KINECT_V2
from physkel.dynamics.occlusion import FREEZE_FRAMES, limb_plan
from physkel.dynamics.offline import Settings, correct_recording
from physkel.dynamics.online import OnlineSettings, Pipeline

from conftest import SHARED_DATA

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


# ---------------------------------------------------------------- a shared clip: CMU 01_01, a real walk
CLIP_01_01 = SHARED_DATA / "mocap/cmu/cmu_fairmotion/01_01.bvh"
LEG_R = [KINECT_V2.index(n) for n in ("KneeRight", "AnkleRight", "FootRight")]
LEG_L = [KINECT_V2.index(n) for n in ("KneeLeft", "AnkleLeft", "FootLeft")]
ARM_L = [KINECT_V2.index(n) for n in ("ElbowLeft", "WristLeft", "HandLeft", "HandTipLeft", "ThumbLeft")]
ARM_R = [KINECT_V2.index(n) for n in ("ElbowRight", "WristRight", "HandRight", "HandTipRight", "ThumbRight")]
HIP_R, SHOULDER_L = KINECT_V2.index("HipRight"), KINECT_V2.index("ShoulderLeft")
WALK_STARTS, WALK_LENGTH = (60, 150, 300, 450), 30      # frames (30 Hz): four 1 s occlusions across the walk


@pytest.fixture(scope="module")
def walk():
    """CMU 01_01 (23 s of optical mocap: walking, turning, climbing) 2.5 m from the sensor with 3 mm of
    jitter, as tests/test_jumps.py places it: what the sensor saw, before any occlusion."""
    return _placed(CLIP_01_01)


def _placed(clip):
    """A shared clip's recording, and its joints placed 2.5 m from the sensor with 3 mm of jitter."""
    if not clip.exists():
        pytest.skip(f"{clip} not present")
    rec = read_recording(clip)
    P = np.stack([f.bodies[0].positions for f in rec.frames]).astype(np.float64)
    P += np.array([0.0, 0.0, 2.5]) - np.nanmean(P[:, KINECT_V2.root], axis=0)
    P += np.random.default_rng(0).normal(0.0, 0.003, P.shape)
    return rec, P


def _walk_inject(P, mode, start, limb, other, carrier, length=WALK_LENGTH, share=DRIFT):
    """benchmarks/corrupt.py's occlusions: frozen on the carrier (or held in camera space), drifting `share`
    (25 %) of the way toward the same joints of the other limb ("drift-limb") or toward `carrier`
    ("drift-torso"; 6-frame smoothstep onset), or collapsing 70 % of the way to `carrier`."""
    Q = P.copy()
    span = slice(start, start + length)
    if mode == "freeze":
        Q[span, limb] = Q[span, carrier, None] + (P[start - 1, limb] - P[start - 1, carrier])
        return Q
    if mode == "hold":      # held where it was last seen in the sensor's space, while the body walks on
        Q[span, limb] = P[start - 1, limb]
        return Q
    if mode in ("drift-limb", "drift-torso"):
        x = np.minimum(1.0, np.arange(1, length + 1) / DRIFT_ONSET)
        w = share * x * x * (3.0 - 2.0 * x)
        target = P[span][:, other] if mode == "drift-limb" else P[span, carrier, None]
    else:
        w = 0.7 * np.minimum(1.0, np.arange(1, length + 1) / 3.0)
        target = P[span, carrier, None]
    Q[span, limb] = (1 - w[:, None, None]) * P[span][:, limb] + w[:, None, None] * target
    return Q


def _walk_run(rec, Q, method, absent=0):
    """The walk with positions Q corrected by `method`; no body in its first `absent` frames."""
    frames = [Frame(f.t, () if n < absent else (Body(0, q, f.bodies[0].state),))
              for n, (f, q) in enumerate(zip(rec.frames, Q))]
    r = Recording(rec.layout, "01_01 occluded", frames, sensor=rec.sensor)
    out = (Pipeline(OnlineSettings(), r.layout).run(r) if method == "online" else correct_recording(r, Settings())[0])
    J = np.stack([f.bodies[0].joints if f.bodies else np.full((KINECT_V2.n_joints, 3), np.nan) for f in out])
    C = np.stack([f.bodies[0].cause if f.bodies else np.zeros(KINECT_V2.n_joints, np.uint16) for f in out])
    return J, C


def _walk_errors(walk, mode, limb, other, carrier, method):
    """(raw mm, corrected mm, first occluded flag per event (frames after its start; -1 none), share of
    its frames flagged): the limb's modelled joints over the occluded frames, against what the sensor saw."""
    rec, P = walk
    raw = out = 0.0
    first, share = [], []
    for start in WALK_STARTS:
        Q = _walk_inject(P, mode, start, limb, other, carrier)
        J, C = _walk_run(rec, Q, method)
        span, scored = slice(start, start + WALK_LENGTH), limb[:3]
        raw += np.linalg.norm(Q[span][:, scored] - P[span][:, scored], axis=-1).mean() * 1000 / len(WALK_STARTS)
        out += np.linalg.norm(J[span][:, scored] - P[span][:, scored], axis=-1).mean() * 1000 / len(WALK_STARTS)
        hit = ((C[span][:, scored] & CAUSE_OCCLUDED) > 0).any(axis=1)
        first.append(int(np.argmax(hit)) if hit.any() else -1)
        share.append(hit.mean())
    return raw, out, np.array(first), np.array(share)


@pytest.mark.parametrize("method", ["online", "offline"])
@pytest.mark.parametrize("limb", ["leg", "arm"])
def test_walk_frozen_limb_flagged_within_three_frames_and_predicted(walk, method, limb):
    """A leg or an arm frozen on its hip or shoulder for 1 s while the body walks: taken for frozen on the
    freeze's third frame (FREEZE_FRAMES; its first frames are still right as held) and predicted well
    within the frozen limb's error. Measured: online leg 67 vs 156 mm raw, arm 57 vs 149 mm (68 and 62
    before branch occl5 drew the prediction toward the other limb's mirror image); offline 61 and 68 mm;
    every event flagged from its 3rd frame (before branch occl4, whose prediction hands over from the
    last seen pose twice as fast: online 87 and 73 mm, offline 77 and 74)."""
    js, other, carrier = (LEG_R, LEG_L, HIP_R) if limb == "leg" else (ARM_L, ARM_R, SHOULDER_L)
    raw, out, first, share = _walk_errors(walk, "freeze", js, other, carrier, method)
    assert ((first >= 0) & (first <= FREEZE_FRAMES - 1)).all(), first
    assert share.min() > 0.9, share
    assert out < 0.5 * raw, f"{method} {limb}: frozen {out:.0f} mm vs raw {raw:.0f} mm"


@pytest.mark.parametrize("method", ["online", "offline"])
@pytest.mark.parametrize("limb", ["leg", "arm"])
def test_walk_limb_held_in_camera_space_flagged_and_predicted(walk, method, limb):
    """A tracker that loses a limb may hold its last positions in its own (camera) space while the body
    walks on, rather than on the body as the sweep's freeze does: the same evidence (zero motion, here of
    the joints themselves, while the carrier moves), so flagged on the hold's third frame and predicted
    on the body. Measured: online leg 101 mm vs 443 mm raw, arm 99 vs 436 mm (flagged from the 3rd or 5th
    frame: the jump test puts a joint back on the hold's first frames); offline 82 and 66 mm."""
    js, other, carrier = (LEG_R, LEG_L, HIP_R) if limb == "leg" else (ARM_L, ARM_R, SHOULDER_L)
    raw, out, first, share = _walk_errors(walk, "hold", js, other, carrier, method)
    assert ((first >= 0) & (first <= FREEZE_FRAMES + 1)).all(), first
    assert share.min() > 0.85, share
    assert out < 0.3 * raw, f"{method} {limb}: held {out:.0f} mm vs raw {raw:.0f} mm"


@pytest.mark.parametrize("method", ["online", "offline"])
def test_walk_drift_toward_the_other_limb_is_left_as_measured(walk, method):
    """A leg drifting 25 % of the way toward the other leg (the sweep's drift-limb): its bones keep their
    lengths to within about one standard deviation of their own noise, and its motion is one a leg makes
    (a common slide toward the other limb is as frequent on clean walking frames as during such an onset:
    docs/accuracy.md), so it is not taken for an occlusion: published as measured, no worse than raw
    (measured: 56.4 mm raw, 56.5 online and 56.6 offline)."""
    raw, out, first, share = _walk_errors(walk, "drift-limb", LEG_R, LEG_L, HIP_R, method)
    assert (first == -1).all(), first
    assert out < raw + 2.0, f"{method}: drifting leg {out:.0f} mm vs raw {raw:.0f} mm"


@pytest.mark.parametrize("method", ["online", "offline"])
def test_walk_small_drift_toward_the_torso_is_caught_by_lasting(walk, method):
    """An arm sliding 15 % of the way to SpineMid (6-frame smooth onset) for 1 s at four places of the
    walk: within one frame's bar (max(10 %, 4 sigma) of the combined shrink), but a shortening that lasts
    (the shrink's short running mean against its own spread): flagged by the 12th frame of each, pushed
    back out. Measured: online 19 mm against 52 mm raw, offline 16, flagged from its 11th frame (main:
    never flagged, 52 mm)."""
    rec, P = walk
    raw = out = 0.0
    for start in WALK_STARTS:
        span = slice(start, start + WALK_LENGTH)
        Q = _walk_inject(P, "drift-torso", start, ARM_L, ARM_R, SPINE_MID, share=0.15)
        J, C = _walk_run(rec, Q, method)
        scored = ARM_L[:3]
        hit = ((C[span][:, scored] & CAUSE_OCCLUDED) > 0).any(axis=1)
        assert hit[:12].any(), f"{method}: drift at frame {start} not flagged by its 12th frame"
        raw += np.linalg.norm(Q[span][:, scored] - P[span][:, scored], axis=-1).mean() * 1000 / len(WALK_STARTS)
        out += np.linalg.norm(J[span][:, scored] - P[span][:, scored], axis=-1).mean() * 1000 / len(WALK_STARTS)
    assert out < 0.6 * raw, f"{method}: drifting arm {out:.0f} mm vs raw {raw:.0f} mm"


@pytest.mark.parametrize("method", ["online", "offline"])
def test_walk_drift_toward_the_torso_tips_and_thumb_pushed_back_too(walk, method):
    """An arm sliding 25 % of the way to SpineMid (6-frame smooth onset) for 1 s at four places of the
    walk: flagged within its onset and pushed back out, and its hand tip and thumb, which the sensor
    pulled by the same share but the dynamic model leaves out, pushed back with it (their constraint on
    the hand, dynamics.extremities, would otherwise take the pushed hand plus their pulled offset for a
    measurement, or hold their last offset). Measured, against what the sensor saw: elbow, wrist, hand
    online 12 mm vs 87 mm raw, offline 11; tip and thumb online 14 vs 98 mm raw, offline 12
    (main b6f4573: online 79, offline 36)."""
    rec, P = walk
    raw = out = 0.0
    for start in WALK_STARTS:
        span = slice(start, start + WALK_LENGTH)
        Q = _walk_inject(P, "drift-torso", start, ARM_L, ARM_R, SPINE_MID)
        J, C = _walk_run(rec, Q, method)
        hit = ((C[span][:, ARM_L[:3]] & CAUSE_OCCLUDED) > 0).any(axis=1)
        assert hit[:DRIFT_ONSET].any() and hit.mean() > 0.8, f"{method}: drift at frame {start}: {hit}"
        tips = ARM_L[3:]
        raw += np.linalg.norm(Q[span][:, tips] - P[span][:, tips], axis=-1).mean() * 1000 / len(WALK_STARTS)
        out += np.linalg.norm(J[span][:, tips] - P[span][:, tips], axis=-1).mean() * 1000 / len(WALK_STARTS)
    assert out < 0.3 * raw, f"{method}: drifting arm's tip and thumb {out:.0f} mm vs raw {raw:.0f} mm"


@pytest.mark.parametrize("method", ["online", "offline"])
def test_walk_collapse_at_a_body_entry_is_caught_at_once(walk, method):
    """A body that enters the view 1 s into the recording and whose arm collapses into the torso on its
    12th frame (4 frames after its calibration, long before the limb's own length spread is known):
    judged from its first trusted frame, beyond SHRINK_ALONE where the push-out model explains it, so
    flagged by its third frame (SHRINK_FRAMES after the ramp's first frame) and pushed back out. Measured:
    online 55 mm vs 271 mm raw (flagged from its 3rd frame), offline 5 mm (from its 2nd)."""
    rec, P = walk
    absent, start = 30, 42
    Q = _walk_inject(P, "collapse", start, ARM_L, ARM_R, SPINE_MID)
    J, C = _walk_run(rec, Q, method, absent=absent)
    span, scored = slice(start, start + WALK_LENGTH), ARM_L[:3]
    hit = ((C[span][:, scored] & CAUSE_OCCLUDED) > 0).any(axis=1)
    raw = np.linalg.norm(Q[span][:, scored] - P[span][:, scored], axis=-1).mean() * 1000
    out = np.linalg.norm(J[span][:, scored] - P[span][:, scored], axis=-1).mean() * 1000
    assert hit[:3].any() and hit.mean() > 0.9, hit
    assert out < 0.3 * raw, f"{method}: collapse at entry {out:.0f} mm vs raw {raw:.0f} mm"


@pytest.mark.parametrize("method", ["online", "offline"])
def test_walk_clean_no_occlusion(walk, method):
    rec, P = walk
    _, C = _walk_run(rec, P, method)
    assert ((C & CAUSE_OCCLUDED) > 0).sum() == 0


# ------------------------------------------- a shared walk (CMU 16_15): the other leg tells where one is
CLIP_16_15 = SHARED_DATA / "mocap/cmu/cmu_daz_jaanga/16_15.bvh"


@pytest.fixture(scope="module")
def walk_16_15():
    """CMU 16_15 (3.9 s of a walk) placed 2.5 m from the sensor with 3 mm of jitter, as `walk` is."""
    return _placed(CLIP_16_15)


@pytest.mark.parametrize("start", [70, 80])
def test_walk_frozen_leg_follows_the_other_leg(walk_16_15, start):
    """A leg frozen on its hip for 1 s in the middle of a walk, after 2.3 s of it: gait is anti-phase, so
    the other leg's mirror image half a cycle ago tells where this one is; the lag and how much that
    says are judged on the frames before the freeze (occlusion._twin_fit). Online, against what the
    sensor saw: 46 mm vs 298 mm raw (the hold) at frame 70, 42 vs 207 mm at 80; main e230baa, whose
    prediction reverts to the leg's recent mean plus a same-time regression on the other leg: 96 and
    83 mm (0.32 and 0.40 of raw)."""
    rec, P = walk_16_15
    Q = _walk_inject(P, "freeze", start, LEG_R, LEG_L, HIP_R)
    J, C = _walk_run(rec, Q, "online")
    span, scored = slice(start, start + WALK_LENGTH), LEG_R[:3]
    raw = np.linalg.norm(Q[span][:, scored] - P[span][:, scored], axis=-1).mean() * 1000
    out = np.linalg.norm(J[span][:, scored] - P[span][:, scored], axis=-1).mean() * 1000
    assert ((C[span][:, scored] & CAUSE_OCCLUDED) > 0).any(axis=1).mean() > 0.9
    assert out < 0.25 * raw, f"frozen leg at {start}: {out:.0f} mm vs raw {raw:.0f} mm"
