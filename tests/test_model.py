"""Layouts and the body model: topology, proportions, measured bone lengths, singularity placement."""
import numpy as np
import pytest

from physkel import dynamics
from physkel.dynamics import anthropometry as anthro
from physkel.dynamics.layouts import LAYOUTS


def test_layout_sizes_and_sdk_order():
    assert {n: l.n_joints for n, l in LAYOUTS.items()} == {"kinect_v2": 25, "kinect_v1": 20, "nite2": 15}
    v2 = LAYOUTS["kinect_v2"]
    assert v2.names[0] == "SpineBase" and v2.names[20] == "SpineShoulder" and v2.names[24] == "ThumbRight"
    assert v2.parents[v2.index("Neck")] == 20
    assert sum(v2.modelled) == 21     # hand tips and thumbs dropped, as in the paper
    nite = LAYOUTS["nite2"]
    assert nite.root == nite.index("Torso") == 8


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_every_body_parent_precedes_it(layout):
    model = dynamics.body_model(layout, 1.75, 70.0)
    assert model.parent[0] == -1
    assert all(0 <= model.parent[i] < i for i in range(1, model.nb))
    order = model.layout.model_order()
    assert all(model.layout.parents[k] in order[:n] for n, k in enumerate(order) if n > 0)
    assert model.nq == 7 + 2 * (len(order) - 1) and model.nv == model.nq - 1


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_neutral_pose_reproduces_the_scaled_template(layout):
    height = 1.82
    model = dynamics.body_model(layout, height, 80.0)
    joints = dynamics.forward_kinematics(model, dynamics.Data(model), model.neutral())
    lay = model.layout
    template = np.array([anthro.TEMPLATES[layout][n] for n in lay.names]) * height
    for k in range(lay.n_joints):
        if lay.modelled[k]:
            np.testing.assert_allclose(joints[k], template[k] - template[lay.root], atol=1e-12)


def test_measured_bone_lengths_are_a_robust_median():
    lay = LAYOUTS["kinect_v2"]
    model = dynamics.body_model(lay, 1.75, 70.0)
    rest = dynamics.forward_kinematics(model, dynamics.Data(model), model.neutral()).copy()
    rest[~np.array(lay.modelled)] = 0.0
    rng = np.random.default_rng(1)
    frames = rest[None] + rng.normal(0, 0.003, (120, lay.n_joints, 3))
    frames[::10, lay.index("KneeLeft")] += 0.4            # 10 % gross outliers on one joint
    frames[5:40, lay.index("HandLeft")] = np.nan          # missing joint
    lengths = dynamics.measured_bone_lengths(lay, frames)
    knee = lay.index("KneeLeft")
    assert lengths[knee] == pytest.approx(model.bone_length[knee], abs=0.005)
    assert np.isnan(lengths[lay.root])
    scaled = dynamics.body_model(lay, 1.75, 70.0, bone_lengths=lengths * 1.1)
    assert scaled.bone_length[knee] == pytest.approx(1.1 * lengths[knee])
    # thigh inertia follows the new length: about the CoM it scales with length squared
    i = scaled.joint_body[knee]
    ratio = scaled.I[i, 3, 3] / model.I[i, 3, 3]
    assert ratio == pytest.approx(scaled.body_mass[i] / model.body_mass[i])


def _rot(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _sweep(kind, d0, steps=13):
    ranges = anthro.RANGE_OF_MOTION[kind]
    grids = np.meshgrid(*[np.linspace(lo, hi, steps) for _, lo, hi in ranges], indexing="ij")
    for angles in zip(*(g.ravel() for g in grids)):
        R = np.eye(3)
        for (axis, _, _), ang in zip(ranges, angles):
            R = R @ _rot(axis, ang)
        yield R @ d0


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_no_gimbal_singularity_inside_the_documented_ranges(layout):
    model = dynamics.body_model(layout, 1.75, 70.0)
    lay = model.layout
    mirror = np.array([1.0, 1.0, -1.0])
    for k in lay.model_order()[1:]:
        name = lay.names[k]
        kind = anthro.BONE_KIND[layout][name]
        i1 = model.joint_body[k] - 1
        a1 = model.axis[i1]
        d0 = model.rest_direction[k]
        right = "Right" in name
        d0_left = d0 * mirror if right else d0
        worst = 90.0
        for d in _sweep(kind, d0_left):
            d = d * mirror if right else d
            angle = np.degrees(np.arccos(min(1.0, abs(float(d @ a1)))))
            worst = min(worst, angle)
        assert worst >= anthro.MIN_SINGULAR_MARGIN, (name, kind, worst)


def test_bad_model_arguments_are_named():
    with pytest.raises(ValueError, match="height_m"):
        dynamics.body_model("kinect_v2", float("nan"), 70)
    with pytest.raises(ValueError, match="mass_kg"):
        dynamics.body_model("kinect_v2", 1.7, -3)
    with pytest.raises(ValueError, match="unknown layout"):
        dynamics.body_model("kinect_v3", 1.7, 70)
    with pytest.raises(ValueError, match="bone_lengths"):
        dynamics.body_model("kinect_v2", 1.7, 70, bone_lengths=np.ones(3))
