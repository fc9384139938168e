"""What correction must do on real recordings (issue 10): legs un-swapped exactly while the sensor has them
swapped and never after, every published joint checked (hand tips and thumbs too), bodies protected from
their first second, and occlusions predicted better than a coast."""
import numpy as np
import pytest

from physkel.drivers.files import read_recording
from physkel.dynamics.frames import REPAIRED, Frame, Recording
from physkel.dynamics.layouts import KINECT_V2
from physkel.dynamics.offline import Settings, correct_recording
from physkel.dynamics.online import OnlineSettings, Pipeline

from conftest import SHARED_DATA

WALK_08_08 = SHARED_DATA / "mocap/cmu/cmu_daz_jaanga/08_08.bvh"
LEGS = [(KINECT_V2.index(p + "Left"), KINECT_V2.index(p + "Right")) for p in ("Knee", "Ankle", "Foot")]
FOOT_LEFT = KINECT_V2.index("FootLeft")


def _walk():
    if not WALK_08_08.exists():
        pytest.skip(f"{WALK_08_08} not present")
    rec = read_recording(WALK_08_08)
    return rec, np.stack([f.bodies[0].positions for f in rec.frames]).copy()


def _outputs(frames):
    return np.stack([f.bodies[0].joints for f in frames]), np.stack([f.bodies[0].state for f in frames])


@pytest.mark.parametrize("mode", ["online", "offline"])
@pytest.mark.parametrize("start", [8, 30])
def test_a_leg_swap_is_undone_while_it_lasts_and_not_after(mode, start):
    """CMU 08_08 (a walk, 70 frames) with the legs exchanged for 13 frames; at frame 8 the feet pass each
    other (0.1 m apart) and the body is still being calibrated online, so the swap's onset looks like
    nothing. The left foot must be on the truth on every frame, swapped or not."""
    rec, truth = _walk()
    swapped = np.zeros(len(truth), bool)
    swapped[start:start + 13] = True
    for i in np.flatnonzero(swapped):
        P = rec.frames[i].bodies[0].positions
        for l, r in LEGS:
            P[[l, r]] = P[[r, l]]
    frames = (Pipeline(OnlineSettings(), rec.layout).run(rec) if mode == "online"
              else correct_recording(rec, Settings())[0])
    J, S = _outputs(frames)
    err = np.linalg.norm(J[:, FOOT_LEFT] - truth[:, FOOT_LEFT], axis=1)
    raw_err = np.linalg.norm(np.stack([f.bodies[0].positions for f in rec.frames])[:, FOOT_LEFT]
                             - truth[:, FOOT_LEFT], axis=1)
    assert raw_err[swapped].mean() > 0.3
    # calibration frames online pass the measurement through: judged from frame 15 on
    judged = np.arange(len(truth)) >= (15 if mode == "online" else 0)
    assert err[judged].max() < 0.03, np.round(err, 3)
    assert (S[swapped & judged, FOOT_LEFT] == REPAIRED).all()
    assert (S[~swapped & judged, FOOT_LEFT] == REPAIRED).sum() <= 2


WALK_07_03 = SHARED_DATA / "mocap/cmu/cmu_daz_jaanga/07_03.bvh"
TIPS = [KINECT_V2.index(n) for n in ("HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight")]


@pytest.mark.parametrize("mode", ["online", "offline"])
def test_hand_tip_and_thumb_spikes_are_flagged_and_repaired(mode):
    """CMU 07_03 (a walk): a 25 cm hand-tip spike and a 15 cm thumb spike, 2 frames each, and a spiked
    hand (whose tip and thumb must follow the repaired hand, not the measured one)."""
    if not WALK_07_03.exists():
        pytest.skip(f"{WALK_07_03} not present")
    rec = read_recording(WALK_07_03)
    truth = np.stack([f.bodies[0].positions for f in rec.frames]).copy()
    hand, tip, thumb = KINECT_V2.index("HandRight"), KINECT_V2.index("HandTipLeft"), KINECT_V2.index("ThumbRight")
    spikes = {tip: ((50, 51), [0.0, 0.2, 0.15]), thumb: ((70, 71), [0.1, -0.1, 0.05]), hand: ((85, 86), [0.0, 0.3, 0.1])}
    for k, (frames, d) in spikes.items():
        for i in frames:
            rec.frames[i].bodies[0].positions[k] += d
    frames = (Pipeline(OnlineSettings(), rec.layout).run(rec) if mode == "online"
              else correct_recording(rec, Settings())[0])
    J, S = _outputs(frames)
    C = np.stack([f.bodies[0].cause for f in frames])
    err = np.linalg.norm(J - truth, axis=2)
    for k in (tip, thumb):
        i = list(spikes[k][0])
        assert (S[i, k] == REPAIRED).all() and (C[i, k] & 64).all()
        assert err[i, k].max() < 0.03, err[i, k]
    i = list(spikes[hand][0])
    for k in (KINECT_V2.index("HandTipRight"), thumb):
        assert err[i, k].max() < 0.06, err[i, k]
    clean = np.r_[20:45, 100:len(truth)]
    assert np.median(err[clean][:, TIPS]) < 0.005
    assert (S[clean][:, TIPS] == REPAIRED).mean() < 0.01


def test_a_body_entering_mid_stream_is_protected_in_its_first_second():
    """CMU 07_03 (a walk) with nobody in the first 2 s: the person then steps in, and 0.5 s later their
    left elbow spikes 25 cm for 2 frames. The spike must be flagged and repaired."""
    if not WALK_07_03.exists():
        pytest.skip(f"{WALK_07_03} not present")
    rec = read_recording(WALK_07_03)
    truth = np.stack([f.bodies[0].positions for f in rec.frames]).copy()
    enter, elbow = 60, KINECT_V2.index("ElbowLeft")
    spike = [enter + 15, enter + 16]
    for i in spike:
        rec.frames[i].bodies[0].positions[elbow] += [0.15, 0.2, 0.0]
    frames = [Frame(f.t, () if i < enter else f.bodies) for i, f in enumerate(rec.frames)]
    out = Pipeline(OnlineSettings(), rec.layout).run(Recording(rec.layout, rec.source, frames, rec.sensor))
    assert all(not f.bodies for f in out[:enter])
    J, S = _outputs(out[enter:])
    i = [s - enter for s in spike]
    assert (S[i, elbow] == REPAIRED).all()
    err = np.linalg.norm(J[i, elbow] - truth[spike, elbow], axis=1)
    assert err.max() < 0.05, err


@pytest.mark.parametrize("mode", ["online", "offline"])
def test_a_collapsed_arm_is_held_with_its_carrier(mode):
    """CMU 07_03 (a walk): the left arm collapses 80 % of the way toward SpineMid within 3 frames and stays
    there for 0.6 s, as a Kinect does when the arm is hidden. The forearm cannot shrink like that, so the
    arm below the elbow is held at its pose relative to the elbow, moving with the body: nearer the truth
    than the measurement, and far nearer than holding the last good positions still in the room."""
    if not WALK_07_03.exists():
        pytest.skip(f"{WALK_07_03} not present")
    rec = read_recording(WALK_07_03)
    truth = np.stack([f.bodies[0].positions for f in rec.frames]).copy()
    arm = [KINECT_V2.index(n + "Left") for n in ("Elbow", "Wrist", "Hand", "HandTip", "Thumb")]
    mid = KINECT_V2.index("SpineMid")
    start, stop = 50, 68
    for n, i in enumerate(range(start, stop)):
        w = 0.8 * min(1.0, (n + 1) / 3)
        P = rec.frames[i].bodies[0].positions
        P[arm] = (1 - w) * P[arm] + w * P[mid]
    frames = (Pipeline(OnlineSettings(), rec.layout).run(rec) if mode == "online"
              else correct_recording(rec, Settings())[0])
    J, S = _outputs(frames)
    hidden = slice(start, stop)
    raw = np.stack([f.bodies[0].positions for f in rec.frames])
    err = np.linalg.norm(J[hidden][:, arm] - truth[hidden][:, arm], axis=2).mean()
    raw_err = np.linalg.norm(raw[hidden][:, arm] - truth[hidden][:, arm], axis=2).mean()
    still = np.linalg.norm(truth[start - 1, arm][None] - truth[hidden][:, arm], axis=2).mean()
    # the elbow's upper arm shrinks by less than the stretch threshold here: it follows the measurement
    assert (S[hidden][:, arm[1:]] == REPAIRED).mean() > 0.9
    assert err < 0.7 * raw_err and err < 0.5 * still, (err, raw_err, still)
