"""Small spikes on the spine, knees and ankles are caught (issue 10: event recall on every joint), and calm
frames are left alone: CMU 01_01 (23 s of real optical mocap: walking, turning, climbing) with 3 mm of
sensor jitter, 2.5 m in front of the sensor, and 5-15 cm spikes of 1-3 frames on those joints, the ones
torque and bone stretch miss (dynamics.jumps)."""
from pathlib import Path

import numpy as np
import pytest

from physkel.drivers.files import read_recording
from physkel.dynamics.frames import CAUSE_ACCEL, REPAIRED, Body, Frame, Recording
from physkel.dynamics.layouts import KINECT_V2
from physkel.dynamics.offline import Settings, correct_recording
from physkel.dynamics.online import OnlineSettings, Pipeline

from conftest import SHARED_DATA

CLIP_01_01 = SHARED_DATA / "mocap/cmu/cmu_fairmotion/01_01.bvh"
SPIKED = [KINECT_V2.index(n) for n in ("SpineMid", "SpineShoulder", "KneeLeft", "KneeRight", "AnkleLeft",
                                       "AnkleRight")]
MODELLED = np.flatnonzero(KINECT_V2.modelled)
SLACK, CALM = 2, 3          # frames: as benchmarks/scoring.py counts event recall and calm frames


def _walk(distance):
    """CMU 01_01 and its joints (F, J, 3) with the pelvis's mean `distance` m in front of the sensor."""
    if not CLIP_01_01.exists():
        pytest.skip(f"{CLIP_01_01} not present")
    rec = read_recording(CLIP_01_01)
    truth = np.stack([f.bodies[0].positions for f in rec.frames]).astype(np.float64)
    truth += np.array([0.0, 0.0, distance]) - np.nanmean(truth[:, KINECT_V2.root], axis=0)
    return rec, truth


def _spiked(rec, P, joints, rng, name):
    """P (F, J, 3) with 5-15 cm spikes of 1-3 frames on `joints` in turn, one every 12 frames, as a
    recording named `name` with rec's times and states; and the events (joint, first, end, size)."""
    events = []
    for n, start in enumerate(range(20, len(P) - 10, 12) if joints else ()):
        k = joints[n % len(joints)]
        length = int(rng.integers(1, 4))
        d = rng.normal(size=3)
        size = rng.uniform(0.05, 0.15)
        P[start:start + length, k] += size * d / np.linalg.norm(d)
        events.append((k, start, start + length, size))
    frames = [Frame(f.t, (Body(f.bodies[0].id, P[i], f.bodies[0].state),)) for i, f in enumerate(rec.frames)]
    return Recording(rec.layout, name, frames, sensor=rec.sensor), events


def _spiked_walk(seed=0, joints=None):
    rec, truth = _walk(2.5)
    rng = np.random.default_rng(seed)
    P = truth + rng.normal(0.0, 0.003, truth.shape)
    return _spiked(rec, P, SPIKED if joints is None else joints, rng, "01_01 spiked")


@pytest.mark.parametrize("mode", ["online", "offline"])
def test_small_spikes_on_spine_knees_and_ankles_are_caught_and_calm_frames_left_alone(mode):
    rec, events = _spiked_walk()
    out = (Pipeline(OnlineSettings(), rec.layout).run(rec) if mode == "online"
           else correct_recording(rec, Settings())[0])
    S = np.stack([f.bodies[0].state for f in out])
    flagged = S == REPAIRED
    hits = [flagged[max(a - SLACK, 0):b + SLACK, k].any() for k, a, b, _ in events]
    near = np.zeros(len(S), bool)
    for _, a, b, _ in events:
        near[max(a - CALM, 0):b + CALM] = True
    calm = ~near
    calm[:8] = False                 # the calibration frames (online)
    false_flags = flagged[calm][:, MODELLED].mean()
    assert len(events) >= 50
    # measured: online 0.93, offline 0.85 (0.82 and 0.78 before the bones' lengthening was evidence; main
    # before dynamics.jumps: 0.42 and 0.46), calm frame-joints flagged at most 0.06 %
    assert np.mean(hits) >= 0.8, [e for e, h in zip(events, hits) if not h]
    assert false_flags <= 0.01, false_flags


EXTREMITIES = [KINECT_V2.index(n) for n in ("AnkleLeft", "AnkleRight", "FootLeft", "FootRight", "HandLeft",
                                            "HandRight", "ElbowLeft", "ElbowRight")]


def _recall_and_calm_flags(rec, events, mode):
    out = (Pipeline(OnlineSettings(), rec.layout).run(rec) if mode == "online"
           else correct_recording(rec, Settings())[0])
    flagged = np.stack([f.bodies[0].state for f in out]) == REPAIRED
    hits = [flagged[max(a - SLACK, 0):b + SLACK, k].any() for k, a, b, _ in events]
    near = np.zeros(len(flagged), bool)
    for _, a, b, _ in events:
        near[max(a - CALM, 0):b + CALM] = True
    return float(np.mean(hits)) if events else float("nan"), float(flagged[~near][:, MODELLED].mean())


@pytest.mark.parametrize("mode", ["online", "offline"])
def test_small_spikes_on_ankles_feet_hands_and_elbows_are_caught(mode):
    """The extremities: a foot or a hand hangs on one bone (its departure across the bone is its turn,
    real motion; along the bone, only noise or a jump), an ankle or an elbow between a long and a short
    one. 5-15 cm spikes of 1-3 frames on them, the same walk as above."""
    rec, events = _spiked_walk(seed=0, joints=EXTREMITIES)
    recall, false_flags = _recall_and_calm_flags(rec, events, mode)
    assert len(events) >= 50
    # measured: online 0.87, offline 0.85 (main before branch recall2: 0.85 and 0.84: on this near, low-noise
    # clip the sweep, not this test, measures the gain); calm frame-joints flagged 0.04 % and 0.06 %
    assert recall >= 0.8, recall
    assert false_flags <= 0.01, false_flags


def test_the_clean_walk_is_left_alone():
    rec, _ = _spiked_walk(seed=0, joints=[])
    for mode in ("online", "offline"):
        _, false_flags = _recall_and_calm_flags(rec, [], mode)
        # measured: online 0.04 %, offline 0.36 % (the whole-recording torque detector's own flags)
        assert false_flags <= 0.01, (mode, false_flags)


def _entry_walk(distance):
    """CMU 01_01 and its positions (T, J, 3) with the root's mean `distance` m in front of the sensor (skips
    when the clip is absent): the walk that short takes of a person just stepping in are cut from."""
    if not CLIP_01_01.exists():
        pytest.skip(f"{CLIP_01_01} not present")
    rec = read_recording(CLIP_01_01)
    truth = np.stack([f.bodies[0].positions for f in rec.frames]).astype(np.float64)
    return rec, truth + np.array([0.0, 0.0, distance]) - np.nanmean(truth[:, KINECT_V2.root], axis=0)


def _run_take(rec, start, P):
    """The online pipeline's frames over a take: the positions P (n, J, 3) as one new body, at the times
    and with the tracking states of rec's frames from `start` on."""
    frames = [Frame(rec.frames[start + f].t, (Body(1, P[f], rec.frames[start].bodies[0].state),))
              for f in range(len(P))]
    return Pipeline(OnlineSettings(), rec.layout).run(Recording(rec.layout, "entry", frames, sensor=rec.sensor))


def test_a_spike_in_a_body_s_first_frames_is_caught_and_kept_out_of_its_calibration():
    """A person who just stepped in: spikes on the frames the body is calibrated from (the 6th to the 8th)
    and the first ones after (online), each on its own short take cut from the walk."""
    rec, truth = _entry_walk(2.5)
    rng = np.random.default_rng(3)
    caught, better, n = 0, 0, 0
    for i, start in enumerate(range(0, len(truth) - 60, 60)):
        P = truth[start:start + 40] + rng.normal(0.0, 0.003, (40,) + truth.shape[1:])
        k = [*EXTREMITIES, *SPIKED][i % (len(EXTREMITIES) + len(SPIKED))]
        at = 5 + i % 6
        d = rng.normal(size=3)
        P[at, k] += rng.uniform(0.08, 0.15) * d / np.linalg.norm(d)
        out = _run_take(rec, start, P)
        b = out[at].bodies[0]
        caught += b.state[k] == REPAIRED
        better += np.linalg.norm(b.joints[k] - truth[start + at, k]) < np.linalg.norm(P[at, k] - truth[start + at, k])
        n += 1
    assert n >= 10
    # measured: 9 of 11 caught, 10 published nearer the truth than the spike (main before branch recall2: 1)
    assert caught >= 0.75 * n, (caught, n)
    assert better >= caught - 1, (better, caught)


FEET_ANKLES = [KINECT_V2.index(n) for n in ("AnkleLeft", "AnkleRight", "FootLeft", "FootRight")]


def _far_walk(seed, joints, distance=3.5, jitter=0.006):
    """The walk of CMU 01_01 `distance` m from the sensor with a depth sensor's noise: AR(1) jitter
    (coefficient 0.5 per frame) of `jitter` m per axis at 2.5 m, growing across the ray as z / 2.5 m and
    along it as (z / 2.5 m)^2 (Khoshelham and Elberink 2012), and 5-15 cm spikes of 1-3 frames on
    `joints`, one every 12 frames."""
    rec, truth = _walk(distance)
    rng = np.random.default_rng(seed)
    noise = np.empty_like(truth)
    noise[0] = rng.normal(size=truth.shape[1:])
    for i in range(1, len(truth)):
        noise[i] = 0.5 * noise[i - 1] + np.sqrt(0.75) * rng.normal(size=truth.shape[1:])
    z = truth[:, :, 2:3] / 2.5
    P = truth + jitter * noise * np.concatenate([z, z, z * z], axis=2)
    return _spiked(rec, P, joints, rng, "01_01 far")


@pytest.mark.parametrize("mode", ["online", "offline"])
def test_small_spikes_on_the_feet_and_ankles_of_a_far_noisy_body_are_caught(mode):
    """Feet and ankles 3.5 m from the sensor, where their noise is largest: a foot hangs on one bone (the
    ankle its only neighbour), an ankle between the shin and the foot; 5-15 cm spikes are a few noise
    scales of theirs there. The jump test's prediction of each joint is a filter over its accepted
    frames, not the line through the last two (whose departure has the noise of three frames)."""
    rec, events = _far_walk(1, FEET_ANKLES)
    recall, false_flags = _recall_and_calm_flags(rec, events, mode)
    assert len(events) >= 50
    # measured: online 0.65, offline 0.71 (main before the filter: 0.55 and 0.67); calm frame-joints
    # flagged online 0.06 % (main 0.10 %), offline 1.3 % (main 1.3 %: the whole-recording torque
    # detector's flags on a far, noisy body, not the jump test's)
    assert recall >= 0.6, recall
    assert false_flags <= (0.01 if mode == "online" else 0.02), false_flags


def test_the_far_noisy_walk_is_left_alone_online():
    rec, _ = _far_walk(1, [])
    _, false_flags = _recall_and_calm_flags(rec, [], "online")
    # measured: 0.08 % of the frame-joints (main 0.15 %); offline flags 2.5 % here (main 2.5 %), its
    # whole-recording torque detector's, which the jump test does not change
    assert false_flags <= 0.01, false_flags


HANDS_FEET = [KINECT_V2.index(n) for n in ("HandLeft", "HandRight", "FootLeft", "FootRight")]


@pytest.mark.parametrize("mode", ["online", "offline"])
def test_small_spikes_on_the_hands_and_feet_of_a_far_noisy_body_are_caught(mode):
    """Hands and feet 3 m from the sensor with 8 mm of depth-growing jitter: each hangs on one bone from a
    joint as noisy as itself, so its departure from its parent's motion carries both joints' noise, and
    across its bone it is judged at LEAF times its threshold (its turn: real motion's heavy tail). 5-15 cm
    spikes there are a few noise scales: about half are caught. This guards what main does; branch recall5
    raised it to 0.69 / 0.80 by judging the least-noise residual, but that put a clean walk's foot 5 cm
    off at its toe-off (test_corrections' swap walk, docs/accuracy.md)."""
    rec, events = _far_walk(3, HANDS_FEET, distance=3.0, jitter=0.008)
    recall, false_flags = _recall_and_calm_flags(rec, events, mode)
    assert len(events) >= 50
    # measured on main d151457: online 0.49, offline 0.64; calm frame-joints flagged online 0.12 %,
    # offline 4.5 % (its whole-recording torque detector's on a far, noisy body, not the jump test's)
    assert recall >= (0.45 if mode == "online" else 0.58), recall
    assert false_flags <= (0.01 if mode == "online" else 0.05), false_flags


TIPS = [KINECT_V2.index(n) for n in ("HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight")]


def test_a_hand_tip_or_thumb_spike_in_a_body_s_first_frames_is_caught():
    """A person who just stepped in, 3 m from the sensor: a hand tip or a thumb spikes on a frame the body
    is calibrated from (the 6th to the 8th: dynamics.extremities.calibration_rejects) or on the first
    ones the kernel judges (the 9th and 10th: it starts from the last accepted calibration offset), each
    on its own short take cut from the walk; the same takes unspiked have no tip or thumb repaired."""
    rec, truth = _entry_walk(3.0)
    rng = np.random.default_rng(5)
    caught, better, calm, n = 0, 0, 0, 0
    for i, start in enumerate(range(0, len(truth) - 30, 30)):
        clean = truth[start:start + 20] + rng.normal(0.0, 0.004, (20,) + truth.shape[1:])
        k, at = TIPS[i % len(TIPS)], 5 + i % 5
        P = clean.copy()
        d = rng.normal(size=3)
        P[at, k] += rng.uniform(0.10, 0.30) * d / np.linalg.norm(d)
        for X, spiked in ((P, True), (clean, False)):
            out = _run_take(rec, start, X)
            S = np.stack([f.bodies[0].state for f in out])[:, TIPS]
            if spiked:
                b = out[at].bodies[0]
                caught += b.state[k] == REPAIRED
                better += (np.linalg.norm(b.joints[k] - truth[start + at, k])
                           < np.linalg.norm(P[at, k] - truth[start + at, k]))
            else:
                calm += int((S == REPAIRED).sum())
        n += 1
    assert n >= 20
    # measured: 22 of 22 caught, 22 published nearer the truth than the spike, no calm take flagged (main
    # 01b4df0: 8 caught: the calibration frames and the kernel's first were not judged)
    assert caught >= 0.85 * n, (caught, n)
    assert better >= caught - 1, (better, caught)
    assert calm == 0, calm


def test_sideways_spikes_on_the_hand_tips_and_thumbs_of_a_far_noisy_body_are_caught():
    """Hand tips and thumbs 4 m from the sensor (8 mm of jitter at 2.5 m), whose noise there is mostly along the ray: 8-15 cm spikes
    across the ray (1-3 frames, one every 12 frames) are several times the noise there, though under the
    axial noise's tolerance; the constraint on the hand judges the residual along and across the ray,
    each against the running residual grown with the depth as the sensor's noise (dynamics.extremities).
    The same walk unspiked: its tips and thumbs left alone."""
    rec, _ = _far_walk(2, [], distance=4.0, jitter=0.008)
    P0 = np.stack([f.bodies[0].positions for f in rec.frames]).astype(np.float64)
    rng = np.random.default_rng(7)
    events, P = [], P0.copy()
    for n, start in enumerate(range(20, len(P) - 10, 12)):
        k, length = TIPS[n % len(TIPS)], int(rng.integers(1, 4))
        ray = P[start, k] / np.linalg.norm(P[start, k])
        d = rng.normal(size=3)
        d -= (d @ ray) * ray
        P[start:start + length, k] += rng.uniform(0.08, 0.15) * d / np.linalg.norm(d)
        events.append((k, start, start + length))
    found, calm = [], 0.0
    for X, spiked in ((P, True), (P0, False)):
        frames = [Frame(f.t, (Body(f.bodies[0].id, X[i], f.bodies[0].state),)) for i, f in enumerate(rec.frames)]
        out = Pipeline(OnlineSettings(), rec.layout).run(Recording(rec.layout, "tips", frames, sensor=rec.sensor))
        flagged = np.stack([f.bodies[0].state for f in out]) == REPAIRED
        if spiked:
            found = [flagged[max(a - SLACK, 0):b + SLACK, k].any() for k, a, b in events]
        else:
            calm = float(flagged[:, TIPS].mean())
    assert len(events) >= 50
    # measured: 0.73 of the 55 (main 01b4df0, isotropic: 0.58); the unspiked tips and thumbs flagged on 0.18 %
    # of their frames (main 0.18 %)
    assert np.mean(found) >= 0.68, np.mean(found)
    assert calm <= 0.01, calm


def test_a_spike_on_an_unjudged_first_frame_does_not_lead_the_calibration_offset():
    """A hand tip or thumb spiking on the 4th or 5th frame of a person who just stepped in (frames the
    calibration does not judge yet): the frames after it are judged against the median of the offsets
    before them, so their true offsets are not put back onto the spiked one (a running average weighing the
    spike at 0.7 rejected frames 6-8 and published them about 10 cm off)."""
    rec, truth = _entry_walk(3.0)
    rng = np.random.default_rng(11)
    wrong, worst, n = 0, 0.0, 0
    for i, start in enumerate(range(0, len(truth) - 30, 30)):
        P = truth[start:start + 20] + rng.normal(0.0, 0.004, (20,) + truth.shape[1:])
        k, at = TIPS[i % len(TIPS)], 3 + i % 2
        d = rng.normal(size=3)
        P[at, k] += 0.15 * d / np.linalg.norm(d)
        out = _run_take(rec, start, P)
        for f in range(at + 1, 12):
            b = out[f].bodies[0]
            wrong += b.state[k] == REPAIRED
            worst = max(worst, float(np.linalg.norm(b.joints[k] - truth[start + f, k])))
        n += 1
    assert n >= 20
    # measured: 0 of the 22 takes' later frames repaired, the worst 12.7 mm from the truth (the running
    # average: 52 repaired)
    assert wrong <= 1, wrong
    assert worst < 0.05, worst


WAVE = Path(__file__).resolve().parents[1] / "service/samples/Ges01_wavehand.csv"


def _wave_repairs():
    """The clean real wave (Kinect v2, nothing injected) online: [(frame, joint, raw's and the output's
    distance from the midpoint of the measurements of the frames either side, m, and the cause bits)] for
    every repaired frame-joint with a frame on both sides."""
    rec = read_recording(WAVE)
    P = np.stack([f.bodies[0].positions for f in rec.frames]).astype(np.float64)
    out = Pipeline(OnlineSettings(), rec.layout).run(rec)
    O = np.stack([f.bodies[0].joints for f in out]).astype(np.float64)
    repaired = np.stack([f.bodies[0].state for f in out]) == REPAIRED
    cause = np.stack([f.bodies[0].cause for f in out])
    mid = np.full_like(P, np.nan)
    mid[1:-1] = 0.5 * (P[:-2] + P[2:])
    repaired[[0, -1]] = False
    return [(t, k, float(np.linalg.norm(P[t, k] - mid[t, k])), float(np.linalg.norm(O[t, k] - mid[t, k])),
             int(cause[t, k])) for t, k in zip(*np.nonzero(repaired))]


def test_a_joint_that_keeps_its_course_beside_a_waving_arm_is_not_moved_by_the_arm():
    """The real wave: the shoulder beside the waving elbow and hand did what its own prediction said; a
    put-back where its neighbours' motion takes it (P - e) added the arm's motion to it (2 mm off the
    midpoint of the frames either side became 31 mm). A put-back weighs its own prediction and its
    neighbours' by how well each has followed it on clean frames (dynamics.jumps)."""
    reps = _wave_repairs()
    shoulder = KINECT_V2.index("ShoulderRight")
    worse = [(t, KINECT_V2.names[k], round(1000 * r), round(1000 * o)) for t, k, r, o, _ in reps if o > r + 0.001]
    # measured: 18 repairs (main b740130: 31), 9 end farther than raw from the midpoint (main 19), at
    # most 59 mm from it (main 61); the shoulder's at most 10 mm (main 10.5: it is flagged by its bone's
    # stretch there, twice, not put back by the jump test: a put-back by less than the jump floor is not
    # made). What stays: first blamed frames of a real burst (docs/accuracy.md, branch clean6), a thumb
    assert len(reps) <= 20, len(reps)
    assert len(worse) <= 10, worse
    assert max(o for _, _, _, o, _ in reps) <= 0.062
    assert max(o for _, k, _, o, _ in reps if k == shoulder) <= 0.015


def test_a_put_back_ends_on_the_real_wave_when_the_measurement_goes_on_from_where_it_was_measured():
    """The real wave: the head steps 5 cm in frame 63 (the neck beside it does not) and moves on from
    there (18 mm, then 7); the ankle, a knee and the head elsewhere make a step that a frame later is
    taken back. A put-back held its offset for 2-3 frames, 18-55 mm off the midpoint of the frames either
    side where raw was 1-6 mm: it entered the history, so the clean measurement that followed looked like
    a held spike. A repeated put-back now holds only while the measurement keeps the last frame's shift
    (dynamics.jumps): the run ends at its second frame."""
    reps = _wave_repairs()
    jump = {(t, k): (r, o) for t, k, r, o, c in reps if c & CAUSE_ACCEL}
    held = {(t, k): v for (t, k), v in jump.items() if (t - 1, k) in jump}
    head = KINECT_V2.index("Head")
    assert (63, head) in jump and (64, head) not in jump and (65, head) not in jump
    # measured: 1 repeated put-back (the wrist at 63, beside the waving hand: its own noise is 2 cm
    # there), main b740130: 8, 7 of them farther than raw from the midpoint (the worst 60.6 mm, raw 28)
    assert len(held) <= 1, held
    worse_by = [o - r for r, o in held.values()]
    assert max(worse_by, default=0.0) <= 0.045, held


def test_spikes_on_the_walk_are_still_put_back_near_the_truth():
    """The spiked walk of the first test (5-15 cm spikes of 1-3 frames on the spine, knees and ankles):
    every caught spike frame is published near the truth, and nearer it than the spike."""
    rec, events = _spiked_walk()
    _, truth = _walk(2.5)
    P = np.stack([f.bodies[0].positions for f in rec.frames]).astype(np.float64)
    out = Pipeline(OnlineSettings(), rec.layout).run(rec)
    O = np.stack([f.bodies[0].joints for f in out]).astype(np.float64)
    repaired = np.stack([f.bodies[0].state for f in out]) == REPAIRED
    err, raw = [], []
    for k, a, b, _ in events:
        for t in range(a, b):
            if repaired[t, k]:
                err.append(np.linalg.norm(O[t, k] - truth[t, k]))
                raw.append(np.linalg.norm(P[t, k] - truth[t, k]))
    err, raw = np.array(err), np.array(raw)
    assert len(err) >= 60
    # measured: 97 caught spike frames put back 9.1 mm from the truth (median; 90th percentile 20.6 mm,
    # worst 31.0: a repeated put-back holds the last frame's shift), all nearer than the spike (raw 114
    # mm); main b740130: 11.5 / 25.6 / 40.2 mm
    assert np.median(err) <= 0.011, np.median(err)
    assert err.max() <= 0.035, err.max()
    assert np.all(err < raw)
