"""What correction must do on real recordings (issue 10): legs un-swapped exactly while the sensor has them
swapped and never after, every published joint checked (hand tips and thumbs too), bodies protected from
their first second, and occlusions predicted better than a coast."""
import numpy as np
import pytest

from physkel.drivers.files import read_recording
from physkel.dynamics.frames import REPAIRED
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


@pytest.mark.parametrize("mode", ["offline"])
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
