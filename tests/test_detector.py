"""The torque detector and the offline repair on clean mocap with injected Kinect-like glitches: what is
flagged, which sub-tree gets the blame, how close the repair comes to the truth."""
import numpy as np
import pytest

from physkel.drivers.files import read_recording
from physkel.dynamics.offline import Settings, correct_recording
from physkel.dynamics.repair import hermite_fill, runs

from conftest import SHARED_DATA

WALK = SHARED_DATA / "mocap/cmu/cmu_daz_jaanga/07_03.bvh"


def test_runs():
    assert runs(np.array([0, 1, 1, 0, 1, 0, 0, 1], bool)) == [(1, 2), (4, 4), (7, 7)]
    assert runs(np.zeros(3, bool)) == []


def test_hermite_fill_is_exact_on_lines_and_close_on_smooth_curves():
    from physkel import dynamics
    model = dynamics.body_model("nite2", 1.7, 60.0)
    t = np.arange(60) / 30.0
    Q = np.tile(model.neutral(), (60, 1))
    k = model.layout.index("LeftElbow")
    i1, i2 = model.joint_dofs("LeftElbow")
    Q[:, i1 + 1] = 0.3 + 0.5 * t                       # a line
    Q[:, i2 + 1] = np.sin(2 * t)                       # a smooth curve
    truth = Q.copy()
    Q[20:28, [i1 + 1, i2 + 1]] = 9.0                   # garbage in the gap
    repair = np.zeros((60, model.layout.n_joints), bool)
    repair[20:28, k] = True
    out = hermite_fill(model, t, Q, repair)
    np.testing.assert_allclose(out[:, i1 + 1], truth[:, i1 + 1], atol=1e-12)
    assert np.abs(out[:, i2 + 1] - truth[:, i2 + 1]).max() < 0.01
    repair[:] = False
    repair[:5, k] = True                               # no anchor before: held from the first good frame
    out = hermite_fill(model, t, Q, repair)
    assert (out[:5, i1 + 1] == Q[5, i1 + 1]).all()


def glitched_walk(joint, frames, offset):
    if not WALK.exists():
        pytest.skip(f"{WALK} not present")
    rec = read_recording(WALK)
    truth = np.stack([f.bodies[0].positions for f in rec.frames])
    k = rec_layout(rec).index(joint)
    for i in frames:
        rec.frames[i].bodies[0].positions[k] += offset
    return rec, truth, k


def rec_layout(rec):
    from physkel.dynamics.layouts import get_layout
    return get_layout(rec.layout)


@pytest.mark.parametrize("joint,blamed,spared", [
    ("HandLeft", {"HandLeft"}, {"WristLeft", "ElbowLeft", "ShoulderLeft"}),
    ("ElbowLeft", {"ElbowLeft", "WristLeft", "HandLeft"}, {"ShoulderLeft", "SpineShoulder"}),
    ("KneeRight", {"KneeRight", "AnkleRight", "FootRight"}, {"HipRight", "KneeLeft"}),
])
def test_a_glitch_is_blamed_on_its_own_subtree_and_repaired(joint, blamed, spared):
    frames = [50, 51]
    rec, truth, k = glitched_walk(joint, frames, np.array([0.0, 0.25, 0.1]))
    lay = rec_layout(rec)
    frames_out, results, _ = correct_recording(rec, Settings(alpha=3.0, mass=70.0))
    res = results[0]
    repaired = {lay.names[j] for j in np.flatnonzero(res.detection.repair[frames].any(axis=0))}
    assert blamed <= repaired, repaired
    assert not (spared & repaired), repaired
    raw_err = np.linalg.norm(rec.frames[50].bodies[0].positions[k] - truth[50, k])
    fixed_err = np.linalg.norm(res.joints[frames, k] - truth[frames, k], axis=1).max()
    assert raw_err > 0.25 and fixed_err < 0.04
    window = slice(frames[0] - 2, frames[-1] + 3)
    assert res.torque[window, k].max() < res.torque_raw[window, k].max() / 3
    assert (frames_out[50].bodies[0].state[k] == 2)


def test_output_has_constant_bone_lengths_and_no_nan():
    rec, _, _ = glitched_walk("HandRight", [30, 31, 32], np.array([0.2, 0.0, 0.0]))
    lay = rec_layout(rec)
    frames, results, _ = correct_recording(rec, Settings())
    J = np.stack([f.bodies[0].joints for f in frames]).astype(float)
    assert np.isfinite(J).all()
    for k in lay.model_order()[1:]:
        L = np.linalg.norm(J[:, k] - J[:, lay.parents[k]], axis=1)
        assert L.std() < 1e-5 * max(L.mean(), 1e-3), lay.names[k]
