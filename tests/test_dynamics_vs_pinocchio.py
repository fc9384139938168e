"""RNEA, ABA and CRBA against Pinocchio loading our own URDF export (an independent implementation)."""
import numpy as np
import pinocchio as pin
import pytest

from physkel import dynamics
from physkel.dynamics.urdf import to_urdf

from conftest import BODY_SIZES

N_STATES = 200
GRAVITY = np.array([0.0, -9.81, 0.0])


def pinocchio_model(model, tmp_path):
    path = tmp_path / "body.urdf"
    path.write_text(to_urdf(model))
    pm = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    pm.gravity.linear = GRAVITY
    return pm, pm.createData()


def random_states(model, rng, n):
    for _ in range(n):
        q = np.empty(model.nq)
        q[:3] = rng.uniform(-3, 3, 3)
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        q[7:] = rng.uniform(-np.pi, np.pi, model.nq - 7)
        yield q, rng.normal(0, 2, model.nv), rng.normal(0, 5, model.nv)


def rel(x, ref):
    return np.linalg.norm(x - ref) / max(np.linalg.norm(ref), 1e-300)


def test_joint_order_masses_and_inertias_survive_the_urdf(tmp_path):
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    pm, _ = pinocchio_model(model, tmp_path)
    assert (pm.nq, pm.nv) == (model.nq, model.nv) == (47, 46)
    # Pinocchio joint 1 is the free-flyer; joint i + 1 is our body i.
    names = [pm.names[i] for i in range(2, pm.njoints)]
    assert names == [f"j{i:02d}_{model.body_name(i)}" for i in range(1, model.nb)]
    assert [pm.parents[i + 1] - 1 for i in range(1, model.nb)] == list(model.parent[1:])
    for i in range(model.nb):
        assert pm.inertias[i + 1].mass == pytest.approx(model.body_mass[i], abs=1e-12)
        np.testing.assert_allclose(pm.inertias[i + 1].matrix()[[3, 4, 5, 0, 1, 2]][:, [3, 4, 5, 0, 1, 2]],
                                   model.I[i], atol=1e-12)
    assert sum(pm.inertias[i].mass for i in range(pm.njoints)) == pytest.approx(70.0, rel=1e-12)


@pytest.mark.parametrize("height,mass", BODY_SIZES)
def test_rnea_aba_crba_match_pinocchio(height, mass, tmp_path):
    model = dynamics.body_model("kinect_v2", height, mass)
    data = dynamics.Data(model)
    pm, pd = pinocchio_model(model, tmp_path)
    rng = np.random.default_rng(int(height * 100))
    worst = dict(rnea=0.0, aba=0.0, crba=0.0, roundtrip=0.0)
    for q, v, a in random_states(model, rng, N_STATES):
        tau_ref = pin.rnea(pm, pd, q, v, a).copy()
        tau = dynamics.rnea(model, data, q, v, a, GRAVITY).copy()
        worst["rnea"] = max(worst["rnea"], rel(tau, tau_ref))
        qdd_ref = pin.aba(pm, pd, q, v, tau_ref).copy()
        qdd = dynamics.aba(model, data, q, v, tau_ref, GRAVITY).copy()
        worst["aba"] = max(worst["aba"], rel(qdd, qdd_ref))
        M_ref = pin.crba(pm, pd, q)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        worst["crba"] = max(worst["crba"], rel(dynamics.crba(model, data, q), M_ref))
        back = dynamics.rnea(model, data, q, v, qdd, GRAVITY)
        worst["roundtrip"] = max(worst["roundtrip"], rel(back, tau_ref))
    assert worst["rnea"] < 1e-9, worst
    assert worst["aba"] < 1e-8, worst
    assert worst["crba"] < 1e-10, worst
    assert worst["roundtrip"] < 1e-9, worst


@pytest.mark.parametrize("layout", ["kinect_v1", "nite2"])
@pytest.mark.parametrize("inertia", ["de_leva", "cylinder"])
def test_other_layouts_and_cylinder_inertia_match_pinocchio(layout, inertia, tmp_path):
    model = dynamics.body_model(layout, 1.68, 61.0, inertia=inertia, sex="female")
    data = dynamics.Data(model)
    pm, pd = pinocchio_model(model, tmp_path)
    for q, v, a in random_states(model, np.random.default_rng(7), 50):
        tau_ref = pin.rnea(pm, pd, q, v, a)
        assert rel(dynamics.rnea(model, data, q, v, a, GRAVITY), tau_ref) < 1e-9
        assert rel(dynamics.aba(model, data, q, v, tau_ref, GRAVITY), pin.aba(pm, pd, q, v, tau_ref)) < 1e-8


def test_batch_forms_equal_single_calls(tmp_path):
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    data = dynamics.Data(model)
    states = list(random_states(model, np.random.default_rng(3), 64))
    Q, V, A = (np.array([s[k] for s in states]) for k in range(3))
    TAU = dynamics.rnea_batch(model, data, Q, V, A, GRAVITY)
    QDD = dynamics.aba_batch(model, data, Q, V, TAU, GRAVITY)
    P = dynamics.forward_kinematics_batch(model, data, Q)
    for t in range(len(Q)):
        np.testing.assert_array_equal(TAU[t], dynamics.rnea(model, data, Q[t], V[t], A[t], GRAVITY))
        np.testing.assert_allclose(QDD[t], A[t], rtol=0, atol=1e-8 * np.abs(A[t]).max())
        np.testing.assert_array_equal(P[t], dynamics.forward_kinematics(model, data, Q[t]))


def test_forward_kinematics_matches_pinocchio_frames(tmp_path):
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    data = dynamics.Data(model)
    pm, pd = pinocchio_model(model, tmp_path)
    lay = model.layout
    for q, _, _ in random_states(model, np.random.default_rng(11), 20):
        joints = dynamics.forward_kinematics(model, data, q)
        pin.forwardKinematics(pm, pd, q)
        for k in range(lay.n_joints):
            b = int(model.joint_body[k])
            if b < 0:
                assert np.isnan(joints[k]).all()
                continue
            ref = pd.oMi[b + 1].act(model.joint_offset[k])
            np.testing.assert_allclose(joints[k], ref, atol=1e-12)


def test_hybrid_aba_solves_the_simulated_subtrees_and_keeps_the_prescribed(tmp_path):
    """aba_hybrid: prescribed DOFs keep their accelerations, simulated sub-trees get the accelerations whose
    inverse dynamics (Pinocchio's RNEA) gives back their torques."""
    from physkel.dynamics import kernels
    from physkel.dynamics.numba_cache import python_twin

    aba_hybrid = python_twin(kernels.aba_hybrid, "_aba_hybrid_test")    # the kernel has no Python wrapper
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    data = dynamics.Data(model)
    pm, pd = pinocchio_model(model, tmp_path)
    lay = model.layout
    # simulate both arms below the shoulder and the left leg below the hip: whole sub-trees
    sim = np.zeros(model.nb, dtype=np.bool_)
    for joint in ("ElbowLeft", "ElbowRight", "KneeLeft"):
        first = int(model.joint_body[lay.index(joint)]) - 1
        sub = {first}
        for i in range(first + 1, model.nb):
            if int(model.parent[i]) in sub:
                sub.add(i)
        sim[sorted(sub)] = True
    dof = np.zeros(model.nv, dtype=bool)
    dof[5 + np.flatnonzero(sim)] = True
    qdd = np.empty(model.nv)
    rng = np.random.default_rng(5)
    for q, v, a in random_states(model, rng, 50):
        tau = rng.normal(0, 20, model.nv)
        aba_hybrid(*data.model_args, q, v, a, tau, sim, GRAVITY, data.E, data.r, data.v, data.c, data.IA,
                   data.pA, data.U, data.d, data.u, data.a, data.T, data.h, qdd)
        np.testing.assert_array_equal(qdd[~dof], a[~dof])
        back = pin.rnea(pm, pd, q, v, qdd)
        assert rel(back[dof], tau[dof]) < 1e-10


def test_dof_offsets_are_pinocchios_idx_q_and_idx_v(tmp_path):
    from physkel.dynamics.dofs import idx_q, idx_v
    model = dynamics.body_model("nite2", 1.75, 70.0)
    pm, _ = pinocchio_model(model, tmp_path)
    assert (pm.nq, pm.nv) == (model.nq, model.nv)
    for i in range(1, model.nb):   # Pinocchio's joint 1 is the free-flyer, joint i + 1 our body i
        assert (pm.joints[i + 1].idx_q, pm.joints[i + 1].idx_v) == (idx_q(i), idx_v(i))


def test_one_quaternion_helper_matches_pinocchio():
    from numba import njit
    from physkel.dynamics.rotations import axis_angle_to_rot, quat_to_matrix

    @njit
    def both(quat, k, theta, Rq, Rk):
        quat_to_matrix(quat, Rq)
        Rk[0, 0], Rk[0, 1], Rk[0, 2], Rk[1, 0], Rk[1, 1], Rk[1, 2], Rk[2, 0], Rk[2, 1], Rk[2, 2] = \
            axis_angle_to_rot(k, np.cos(theta), np.sin(theta))

    rng = np.random.default_rng(2)
    Rq, Rk = np.empty((3, 3)), np.empty((3, 3))
    for _ in range(20):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        k = rng.normal(size=3)
        k /= np.linalg.norm(k)
        theta = rng.uniform(-np.pi, np.pi)
        both(quat, k, theta, Rq, Rk)
        np.testing.assert_allclose(Rq, pin.Quaternion(quat[3], *quat[:3]).matrix(), atol=1e-15)
        np.testing.assert_allclose(Rk, pin.AngleAxis(theta, k).matrix(), atol=1e-15)


@pytest.mark.parametrize("layout", ["kinect_v2", "kinect_v1", "nite2"])
def test_the_urdf_visuals_draw_each_bone_from_joint_to_joint(layout):
    """Pinocchio's visual geometry of the URDF (what RViz draws): per bone a cylinder from the joint it
    turns at to a sphere at the joint it ends at, as long as the model's bone, where the next bones start."""
    model = dynamics.body_model(layout, 1.62, 60.0)
    text = to_urdf(model)
    pm = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    geom = pin.buildGeomFromUrdfString(pm, text, pin.GeometryType.VISUAL)
    by_joint = {}
    for o in geom.geometryObjects:
        by_joint.setdefault(o.parentJoint, []).append(o)
    assert len(geom.geometryObjects) == 1 + 2 * ((model.nb - 1) // 2)    # the root sphere, two per bone
    for j in range(2, pm.njoints):
        if pm.names[j].endswith("_1"):
            assert j not in by_joint                    # the bone's first, massless link draws nothing
            continue
        cylinder, sphere = sorted(by_joint[j], key=lambda o: type(o.geometry).__name__)
        assert (type(cylinder.geometry).__name__, type(sphere.geometry).__name__) == ("Cylinder", "Sphere")
        end = sphere.placement.translation
        k = model.layout.index(pm.names[j].split("_", 1)[1].rsplit("_", 1)[0])
        assert np.linalg.norm(end) == pytest.approx(model.bone_length[k], rel=1e-12)
        axis = cylinder.placement.rotation[:, 2] * cylinder.geometry.halfLength
        np.testing.assert_allclose(cylinder.placement.translation - axis, 0.0, atol=1e-12)
        np.testing.assert_allclose(cylinder.placement.translation + axis, end, atol=1e-12)
        for child in range(j + 1, pm.njoints):          # the bones hanging from this one start at its end
            if pm.parents[child] == j:
                np.testing.assert_allclose(pm.jointPlacements[child].translation, end, atol=1e-12)
