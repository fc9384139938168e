"""Velocity and acceleration estimates from q histories with real (uneven, duplicated) timestamps."""
import numpy as np

from physkel import dynamics
from physkel.dynamics.derivatives import estimate


def rot(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def trajectory(model, t):
    """Root spinning at 1.3 rad/s about a fixed axis, accelerating uniformly; angles sinusoidal."""
    axis = np.array([0.3, 0.9, 0.1]) / np.linalg.norm([0.3, 0.9, 0.1])
    Q = np.zeros((len(t), model.nq))
    Q[:, 0:3] = np.array([0.1, 0.2, 0.3]) * t[:, None] ** 2
    Q[:, 3:6] = np.sin(1.3 * t / 2)[:, None] * axis
    Q[:, 6] = np.cos(1.3 * t / 2)
    omega = np.linspace(0.5, 2.0, model.nq - 7)
    Q[:, 7:] = np.sin(np.outer(t, omega))
    return Q, axis, omega


def test_root_on_the_manifold_is_exact_and_angles_second_order():
    model = dynamics.body_model("nite2", 1.7, 65.0)
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.02, 0.045, 200))     # uneven steps, 22-50 Hz
    Q, axis, omega = trajectory(model, t)
    V, A = estimate(t, Q)
    for i in range(1, len(t) - 1):
        R = rot(Q[i, 3:7])
        w = 1.3 * axis                               # body frame = world frame along the spin axis
        v_lin = R.T @ (2 * np.array([0.1, 0.2, 0.3]) * t[i])
        a_lin = R.T @ (2 * np.array([0.1, 0.2, 0.3])) - np.cross(w, v_lin)
        np.testing.assert_allclose(V[i, :3], v_lin, atol=1e-12)
        np.testing.assert_allclose(V[i, 3:6], w, atol=1e-12)
        np.testing.assert_allclose(A[i, :3], a_lin, atol=1e-9)
        np.testing.assert_allclose(A[i, 3:6], 0.0, atol=1e-9)
    inner = slice(1, -1)
    assert np.abs(V[inner, 6:] - omega * np.cos(np.outer(t, omega))[inner]).max() < 3e-3
    # uneven steps make the second difference first order: 0.1 is 2.5 % of the largest acceleration (4)
    assert np.abs(A[inner, 6:] + omega ** 2 * np.sin(np.outer(t, omega))[inner]).max() < 0.1


def test_duplicated_timestamps_and_dropped_frames_stay_finite():
    model = dynamics.body_model("nite2", 1.7, 65.0)
    t = np.arange(100) / 30.0
    t[40] = t[39]                                    # a duplicated timestamp
    t[60:] += 1.5                                    # 1.5 s of dropped frames
    Q, _, _ = trajectory(model, t)
    Q[40] = Q[39]
    for online in (False, True):
        V, A = estimate(t, Q, online=online)
        assert np.isfinite(V).all() and np.isfinite(A).all()
        assert np.abs(V[38:43, 6:]).max() < 3.0      # no 1/0 blow-up at the duplicate


def test_causal_estimate_never_looks_ahead():
    model = dynamics.body_model("nite2", 1.7, 65.0)
    t = np.cumsum(np.full(80, 1 / 30))
    Q, _, _ = trajectory(model, t)
    V_full, A_full = estimate(t, Q, online=True)
    for n in (2, 3, 17, 50):
        V, A = estimate(t[:n], Q[:n], online=True)
        np.testing.assert_array_equal(V, V_full[:n])
        np.testing.assert_array_equal(A, A_full[:n])


def test_torques_from_estimated_derivatives_approach_the_exact_ones():
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    data = dynamics.Data(model)
    t = np.arange(120) / 30.0
    Q, axis, omega = trajectory(model, t)
    V, A = estimate(t, Q)
    g = np.array([0.0, -9.81, 0.0])
    i = 60
    v_exact, a_exact = V[i].copy(), A[i].copy()
    v_exact[6:] = omega * np.cos(omega * t[i])
    a_exact[6:] = -omega ** 2 * np.sin(omega * t[i])
    tau = dynamics.rnea(model, data, Q[i], V[i], A[i], g).copy()
    ref = dynamics.rnea(model, data, Q[i], v_exact, a_exact, g)
    assert np.linalg.norm(tau - ref) / np.linalg.norm(ref) < 0.01
