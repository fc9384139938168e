"""Inverse kinematics: exact round trips, continuity, missing joints, and real CMU mocap."""
import numpy as np
import pytest
from numba import njit

from physkel import dynamics
from physkel.dynamics import anthropometry as anthro
from physkel.dynamics.ik import IK, SINGULAR_SIN, _nearest, plan, solve_bone
from physkel.dynamics.layouts import LAYOUTS

from conftest import SHARED_DATA


def smooth_motion(model, T=240, amplitude=0.7, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 30.0
    Q = np.tile(model.neutral(), (T, 1))
    for j in range(7, model.nq):
        Q[:, j] = amplitude * np.sin(2 * np.pi * rng.uniform(0.2, 1.2) * t + rng.uniform(0, 2 * np.pi))
    for name in model.layout.names:           # a rigid pelvis, as people have
        if anthro.BONE_KIND[model.layout.name].get(name) == "pelvis":
            i1, i2 = model.joint_dofs(name)
            Q[:, [i1 + 1, i2 + 1]] = 0.0
    Q[:, 0], Q[:, 2] = 0.3 * np.sin(t), 2.5 + 0.2 * np.cos(0.5 * t)
    yaw = np.pi + 0.6 * np.sin(0.4 * t)          # facing the sensor, turning
    Q[:, 3:7] = np.stack([np.zeros(T), np.sin(yaw / 2), np.zeros(T), np.cos(yaw / 2)], axis=1)
    return t, Q


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_fk_of_ik_reproduces_positions_exactly(layout):
    model = dynamics.body_model(layout, 1.75, 70.0)
    data = dynamics.Data(model)
    _, Q = smooth_motion(model)
    P = dynamics.forward_kinematics_batch(model, data, Q)
    Q2, held = IK(model).solve(P)
    assert not held.any()
    P2 = dynamics.forward_kinematics_batch(model, data, Q2)
    modelled = np.array(model.layout.modelled)
    assert np.abs(P2[:, modelled] - P[:, modelled]).max() < 1e-9
    # continuity: no angle moves more between frames than the motion itself allows
    assert np.abs(np.diff(Q2[:, 7:], axis=0)).max() < 0.5


def test_missing_joints_are_held_never_nan():
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    data = dynamics.Data(model)
    _, Q = smooth_motion(model, T=120)
    P = dynamics.forward_kinematics_batch(model, data, Q)
    lay = model.layout
    elbow, hand = lay.index("ElbowLeft"), lay.index("HandLeft")
    P[30:60, elbow] = np.nan                   # occluded elbow
    P[50:55] = np.nan                          # the whole body lost for 5 frames
    P[0:10, hand] = np.nan                     # missing from the very start
    Q2, held = IK(model).solve(P)
    assert np.isfinite(Q2).all()
    assert held[30:60, elbow].all() and not held[60:, elbow].any()
    assert held[50:55, np.array(lay.modelled)].all()
    assert held[0:10, hand].all()
    P2 = dynamics.forward_kinematics_batch(model, data, Q2)
    assert np.isfinite(P2[:, np.array(lay.modelled)]).all()
    # a child of a missing joint is still placed where it was measured (its bone takes up the slack)
    wrist = lay.index("WristLeft")
    ok = np.isfinite(P[:, wrist, 0]) & ~np.isnan(P[:, elbow, 0])
    assert np.abs(P2[ok][:, wrist] - P[ok][:, wrist]).max() < 1e-9


def test_passing_through_a_singular_direction_does_not_flip():
    """Swing the left upper arm through its first axis (the singular direction) and back."""
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    data = dynamics.Data(model)
    i1, i2 = model.joint_dofs("ElbowLeft")
    T = 90
    Q = np.tile(model.neutral(), (T, 1))
    Q[:, 7 + i2 - 6] = np.linspace(0.0, np.pi / 2, T) ** 1.0   # t2 sweeps to +90 deg: d -> a1
    Q[:, 7 + i1 - 6] = 0.4 * np.sin(np.linspace(0, 3, T))
    P = dynamics.forward_kinematics_batch(model, data, Q)
    Q2, _ = IK(model).solve(P)
    assert np.abs(np.diff(Q2[:, 7:], axis=0)).max() < 0.2
    P2 = dynamics.forward_kinematics_batch(model, data, Q2)
    lay = model.layout
    elbow = lay.index("ElbowLeft")
    # held first angle near the singularity: within 2 degrees of the bone (0.29 m) the error is < 1 cm
    assert np.abs(P2[:, elbow] - P[:, elbow]).max() < 0.01


CMU = sorted(SHARED_DATA.glob("mocap/cmu/*/*.bvh"))
ORDINARY = {"05_01", "07_03", "07_06", "08_08", "16_15", "16_31", "10_02", "01_01"}   # walks, kick, jumps


@pytest.mark.parametrize("path", CMU, ids=[f"{p.parent.name}/{p.name}" for p in CMU])
def test_cmu_mocap_round_trip_and_continuity(path):
    from physkel.drivers.files import read_recording
    from physkel.dynamics.offline import Settings, calibrate, tracks, usable

    rec = read_recording(path)
    track = tracks(rec)[0]
    model = calibrate(dynamics.get_layout(rec.layout), track, Settings())
    data = dynamics.Data(model)
    Q, held = IK(model).solve(track.positions, usable(track))
    assert np.isfinite(Q).all() and not held[:, np.array(model.layout.modelled)].any()
    P = dynamics.forward_kinematics_batch(model, data, Q)
    X = track.positions
    lay = model.layout
    order = lay.model_order()
    # Each bone's direction is reproduced exactly; what remains is the data's own bone-length changes.
    for k in order[1:]:
        p = lay.parents[k]
        a, b = P[:, k] - P[:, p], X[:, k] - P[:, p]
        cos = np.sum(a * b, axis=1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        arc = np.arccos(np.clip(cos, -1, 1)) * model.bone_length[k]
        assert np.sqrt(np.mean(arc ** 2)) < 1e-3, lay.names[k]   # held near singular directions
    rms = np.sqrt(np.mean(np.sum((P[:, order] - X[:, order]) ** 2, axis=2)))
    sd = max(np.std(np.linalg.norm(X[:, k] - X[:, lay.parents[k]], axis=1)) for k in order[1:])
    if sd < 3e-3:                     # mapped bones rigid to 3 mm: FK(IK(x)) within 2 mm RMS
        assert rms < 2e-3
    if path.stem in ORDINARY:
        assert np.abs(np.diff(Q[:, 7:], axis=0)).max() < 0.5


@njit
def _both_solutions(u, a1, d0, arc, t1p, t2p):
    """The two-solution choice of ik.solve_bone as it was before it skipped the far solution: both solved,
    the one of least cost kept (the first on a tie)."""
    c = a1[0] * u[0] + a1[1] * u[1] + a1[2] * u[2]
    dp = u - c * a1
    cdel = min(1.0, max(-1.0, c / arc[3]))
    sdel = np.sqrt(1.0 - cdel * cdel)
    delta = np.arccos(cdel)
    best, out = np.inf, (t1p, t2p, 1.0, 0.0, 1.0, 0.0)
    for sign in (1.0, -1.0):
        ct, st = arc[4] * cdel - sign * arc[5] * sdel, arc[5] * cdel + sign * arc[4] * sdel
        w = ct * d0 + st * arc[:3]
        wp = w - (a1[0] * w[0] + a1[1] * w[1] + a1[2] * w[2]) * a1
        x0, x1, x2 = wp[1] * dp[2] - wp[2] * dp[1], wp[2] * dp[0] - wp[0] * dp[2], wp[0] * dp[1] - wp[1] * dp[0]
        y, x = a1[0] * x0 + a1[1] * x1 + a1[2] * x2, wp[0] * dp[0] + wp[1] * dp[1] + wp[2] * dp[2]
        t1 = _nearest(np.arctan2(y, x), t1p)
        t2 = _nearest(arc[6] + sign * delta, t2p)
        cost = (t1 - t1p) ** 2 + (t2 - t2p) ** 2
        if cost < best:
            n = np.sqrt(x * x + y * y)
            best, out = cost, (t1, t2, x / n, y / n, ct, st)
    return out


@njit
def _solve(u, a1, d0, arc, t1p, t2p):
    return solve_bone(False, u[0], u[1], u[2], a1[0], a1[1], a1[2], d0[0], d0[1], d0[2], arc[0], arc[1], arc[2],
                      arc[3], arc[4], arc[5], arc[6], t1p, t2p)


def test_solve_bone_skipping_the_far_solution_chooses_as_solving_both():
    """solve_bone solves the solution whose second angle is nearer first and the other only if it could
    still win: over random directions and previous angles (near either solution, between them, far off by
    turns) every bone of a model gets the same bits as solving both."""
    p = plan(dynamics.body_model("kinect_v2", 1.75, 70.0))
    rng = np.random.default_rng(3)
    skipped = 0
    for n in range(len(p.bone_joint)):
        a1, d0, arc = p.a1[n], p.d0[n], p.arc[n]
        for _ in range(400):
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            c = a1 @ u
            if np.linalg.norm(u - c * a1) < SINGULAR_SIN:
                continue
            t1p, t2p = rng.uniform(-7, 7, 2)
            if rng.random() < 0.5:          # the previous frame at one solution, moved a little
                t1p, t2p = np.array(_both_solutions(u, a1, d0, arc, t1p, t2p)[:2]) + rng.normal(0, 0.05, 2)
            want, got = _both_solutions(u, a1, d0, arc, t1p, t2p), _solve(u, a1, d0, arc, t1p, t2p)
            assert np.array_equal(np.array(got), np.array(want)), (n, u, t1p, t2p, got, want)
            skipped += abs(got[1] - t2p) < 0.5
    assert skipped > 1000     # the near-previous case, where the far solution is skipped, was exercised


def _general(model):
    """An IK of the model that solves and places every bone by solve_bone's general path (no bone marked
    as turning first about the z axis)."""
    ik = IK(model)
    arc = ik.plan.arc.copy()
    arc[:, 7] = 0.0
    arc.flags.writeable = False
    ik._args = (*ik._args[:6], arc, *ik._args[7:])
    return ik


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_the_z_axis_bones_get_the_general_path_bits(layout):
    model = dynamics.body_model(layout, 1.75, 70.0)
    assert IK(model).plan.arc[:, 7].sum() >= 4        # Kinect v2: 12 of its 20 bones
    data = dynamics.Data(model)
    rng = np.random.default_rng(7)
    _, Q = smooth_motion(model, T=120, amplitude=1.2)
    # whole and signed-zero angles, where sines and cosines are exactly 0 or +-1, and the rest pose
    special = np.tile(model.neutral(), (60, 1))
    special[:, 7:] = rng.choice([0.0, -0.0, np.pi, -np.pi, np.pi / 2], (60, model.nq - 7))
    special[:20, 7:] = 0.0
    special[10:20, 3:7] = [0.0, 1.0, 0.0, 0.0]
    P = dynamics.forward_kinematics_batch(model, data, np.concatenate([Q, special]))
    P = np.concatenate([P, P[:120] + rng.normal(0, 0.02, P[:120].shape),
                        rng.normal(0, 0.5, (60,) + P.shape[1:])])
    P[rng.random(P.shape[:2]) < 0.05] = np.nan          # missing joints: their angles held
    for q0 in (None, rng.uniform(-4, 4, model.nq)):
        if q0 is not None:
            q0[3:7] /= np.linalg.norm(q0[3:7])
        Q1, held1 = IK(model).solve(P, q0=q0)
        Q2, held2 = _general(model).solve(P, q0=q0)
        assert np.array_equal(Q1.view(np.int64), Q2.view(np.int64))     # bit for bit, signs of zero too
        assert np.array_equal(held1, held2)
    # the bones' frames (which the children read) and the joints too, frame by frame, on poses made of whole
    # angles, rounded and with signed zeros in the positions: where a zero's sign differs, if anywhere
    a, b, rng = IK(model), _general(model), np.random.default_rng(7)
    for _ in range(400):
        q = model.neutral()
        q[7:] = rng.choice([0.0, -0.0, np.pi, -np.pi, np.pi / 2, -np.pi / 2], model.nq - 7) * (
            rng.random(model.nq - 7) < 0.5)
        q[:3] = rng.choice([0.0, -0.0, 1.0], 3)
        p = np.round(dynamics.forward_kinematics_batch(model, data, q[None]), rng.integers(0, 4))
        p[(p == 0.0) & (rng.random(p.shape) < 0.5)] = -0.0
        q0 = model.neutral()
        q0[7:] = rng.choice([0.0, -0.0, 1.0, -1.0, 3.0], model.nq - 7)
        Qa, _ = a.solve(p, q0=q0)
        Qb, _ = b.solve(p, q0=q0)
        for x, y in ((Qa, Qb), (a.Rb, b.Rb), (a.jp, b.jp)):
            assert np.array_equal(x.view(np.int64), y.view(np.int64))
