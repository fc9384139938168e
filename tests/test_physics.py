"""Physics sanity without any oracle: free motion conserves energy and momentum; the mass distribution
matches de Leva's table and the published whole-body centre of mass."""
import numpy as np
import pytest

from physkel import dynamics
from physkel.dynamics import anthropometry as anthro

from conftest import BODY_SIZES

ZERO_G = np.zeros(3)


def quat_rate(quat, w):
    """d/dt of an xyzw quaternion rotating with body-frame angular velocity w: 0.5 q (x) (w, 0)."""
    x, y, z, s = quat
    return 0.5 * np.array([s * w[0] + y * w[2] - z * w[1],
                           s * w[1] + z * w[0] - x * w[2],
                           s * w[2] + x * w[1] - y * w[0],
                           -(x * w[0] + y * w[1] + z * w[2])])


def rotation(quat):
    x, y, z, w = quat / np.linalg.norm(quat)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def derivative(model, data, q, v):
    qd = np.empty(model.nq)
    qd[:3] = rotation(q[3:7]) @ v[:3]
    qd[3:7] = quat_rate(q[3:7], v[3:6])
    qd[7:] = v[6:]
    return qd, dynamics.aba(model, data, q, v, np.zeros(model.nv), ZERO_G).copy()


def rk4(model, data, q, v, dt):
    def normalised(x):
        x = x.copy()
        x[3:7] /= np.linalg.norm(x[3:7])
        return x
    k1q, k1v = derivative(model, data, q, v)
    k2q, k2v = derivative(model, data, normalised(q + dt / 2 * k1q), v + dt / 2 * k1v)
    k3q, k3v = derivative(model, data, normalised(q + dt / 2 * k2q), v + dt / 2 * k2v)
    k4q, k4v = derivative(model, data, normalised(q + dt * k3q), v + dt * k3v)
    return (normalised(q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)),
            v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))


@pytest.mark.parametrize("height,mass", BODY_SIZES)
def test_free_motion_conserves_energy_and_momentum(height, mass):
    model = dynamics.body_model("kinect_v2", height, mass)
    data = dynamics.Data(model)
    rng = np.random.default_rng(5)
    q = model.neutral()
    q[7:] = rng.uniform(-0.8, 0.8, model.nq - 7)
    v = rng.normal(0, 1.0, model.nv)
    h0, com0, e0 = dynamics.momentum(model, data, q, v)
    h0 = h0.copy()
    dt = 1e-3
    worst_e = worst_h = 0.0
    for _ in range(2000):   # 2 s
        q, v = rk4(model, data, q, v, dt)
        h, _, e = dynamics.momentum(model, data, q, v)
        worst_e = max(worst_e, abs(e - e0) / e0)
        worst_h = max(worst_h, np.linalg.norm(h - h0) / np.linalg.norm(h0))
    assert e0 > 1.0   # a real motion, not a body at rest
    assert worst_e < 1e-6
    assert worst_h < 1e-6
    # and the motion was not trivial: the joints moved
    assert np.abs(q[7:]).max() > 1.0 or np.linalg.norm(v) > 0.5


@pytest.mark.parametrize("layout", ["kinect_v2", "kinect_v1", "nite2"])
@pytest.mark.parametrize("sex", ["male", "female"])
def test_total_mass_and_segment_masses_follow_de_leva(layout, sex):
    model = dynamics.body_model(layout, 1.75, 70.0, sex=sex)
    table = anthro.DE_LEVA[sex]
    expected_total = 70.0 * sum(table[s].mass * (2 if s in ("upper_arm", "forearm", "hand", "thigh", "shank",
                                                             "foot") else 1) for s in table)
    assert model.body_mass.sum() == pytest.approx(expected_total, rel=1e-12)
    assert model.body_mass.sum() == pytest.approx(70.0, rel=2e-4)   # the table sums to 100 %
    lay = model.layout
    thigh = "LeftKnee" if layout == "nite2" else "KneeLeft"
    assert model.body_mass[model.joint_body[lay.index(thigh)]] == pytest.approx(70.0 * table["thigh"].mass)


def test_whole_body_com_matches_the_table_and_the_literature():
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    data = dynamics.Data(model)
    _, com, _ = dynamics.momentum(model, data, model.neutral(), np.zeros(model.nv))
    # Independent of the model builder: de Leva CoMs placed on the template's landmarks by hand.
    P = {n: np.array(p) * 1.75 for n, p in anthro.TEMPLATES["kinect_v2"].items()}
    t = anthro.DE_LEVA["male"]
    trunk_bottom, trunk_top = P["SpineBase"], P["Neck"]           # the trunk line is straight at rest

    def on_trunk(s):
        return trunk_bottom + s * (trunk_top - trunk_bottom)
    vertex = P["Head"] + (P["Head"] - P["Neck"]) * (1.0 - 0.925) / (0.925 - 0.845)
    parts = [(t["head"], vertex, P["Neck"]),
             (t["upper_trunk"], on_trunk(1.0), on_trunk(anthro.TRUNK_XYPH)),
             (t["middle_trunk"], on_trunk(anthro.TRUNK_XYPH), on_trunk(anthro.TRUNK_OMPH)),
             (t["lower_trunk"], on_trunk(anthro.TRUNK_OMPH), on_trunk(0.0))]
    for s in ("Left", "Right"):
        parts += [(t["upper_arm"], P[f"Shoulder{s}"], P[f"Elbow{s}"]), (t["forearm"], P[f"Elbow{s}"], P[f"Wrist{s}"]),
                  (t["hand"], P[f"Wrist{s}"], P[f"Hand{s}"]), (t["thigh"], P[f"Hip{s}"], P[f"Knee{s}"]),
                  (t["shank"], P[f"Knee{s}"], P[f"Ankle{s}"]), (t["foot"], P[f"Ankle{s}"], P[f"Foot{s}"])]
    expected = sum(seg.mass * (a + seg.com * (b - a)) for seg, a, b in parts) / sum(seg.mass for seg, _, _ in parts)
    np.testing.assert_allclose(com, expected - P["SpineBase"], atol=1e-9)   # q0 puts the root at 0
    # Standing CoM height is about 55-57 % of stature (Winter 2009, ch. 4; Drillis & Contini 1966).
    assert 0.53 < expected[1] / 1.75 < 0.59
    assert abs(com[2]) < 1e-9   # left-right symmetric


def test_gravity_only_loads_the_root_with_body_weight():
    model = dynamics.body_model("kinect_v2", 1.80, 82.0)
    data = dynamics.Data(model)
    tau = dynamics.rnea(model, data, model.neutral(), np.zeros(model.nv), np.zeros(model.nv), [0, -9.81, 0])
    np.testing.assert_allclose(tau[:3], [0, 82.0 * 9.81, 0], rtol=1e-4)   # de Leva sums to 100.00 %
