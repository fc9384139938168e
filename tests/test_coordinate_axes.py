"""Model.axis_index and RNEA's coordinate-axis placement (kernels._coordinate_placement_at) and inertia
product (kernels._I_times_axes): the joints and inertias it marks, and the same torques and placements, bit
for bit, as the general placement and product of the same model."""
import dataclasses

import numpy as np
import pytest

from physkel import dynamics
from physkel.dynamics.model import coordinate_axes

GRAVITY = np.array([0.0, -9.81, 0.0])


def test_the_coordinate_axes_of_each_layout_are_marked_and_no_other():
    for layout in ("kinect_v2", "kinect_v1", "nite2"):
        model = dynamics.body_model(layout, 1.75, 70.0)
        k = model.axis_index[:, 0]
        assert k[0] == -1 and k.dtype == np.int64 and model.axis_index.shape == (model.nb, 2)
        for i in range(1, model.nb):
            unit = np.zeros(3)
            if k[i] >= 0:
                unit[k[i]] = 1.0
                assert np.array_equal(np.abs(model.axis[i]), unit)
            else:
                assert np.count_nonzero(model.axis[i]) > 1
        assert (k >= 0).sum() > model.nb // 2      # Kinect v2: 32 of its 40 revolutes
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    assert (model.axis_index[:, 0] >= 0).sum() == 32
    # a joint frame that is not the parent's: the general placement
    E_tree = model.E_tree.copy()
    i = int(np.flatnonzero(model.axis_index[:, 0] >= 0)[0])
    E_tree[i] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    table = coordinate_axes(model.axis, E_tree, model.I)
    assert table[i, 0] == -1
    assert np.array_equal(np.delete(table, i, axis=0), np.delete(model.axis_index, i, axis=0))
    assert np.array_equal(table[:, 1], model.axis_index[:, 1])


def test_the_inertias_of_a_mass_on_a_coordinate_axis_are_marked_and_no_other():
    # the entries of a mass on e_1 (y) with principal axes along the body's: 10 of 36
    on_y = np.eye(6, dtype=bool)
    on_y[0, 5] = on_y[5, 0] = on_y[2, 3] = on_y[3, 2] = True
    for layout in ("kinect_v2", "kinect_v1", "nite2"):
        model = dynamics.body_model(layout, 1.75, 70.0)
        k = model.axis_index[:, 1]
        massive = model.I[:, 3, 3] != 0.0
        assert np.all(k[~massive] == -1) and k[0] == 1       # the pelvis: its centre of mass above the root
        for i in np.flatnonzero(k == 1):
            assert not np.any(model.I[i][~on_y] != 0.0)
        for i in np.flatnonzero(massive & (k == -1)):
            assert np.any(model.I[i][~on_y] != 0.0)
        assert (k == 1).sum() >= massive.sum() // 2          # Kinect v2: 10 of its 16 bodies with mass
    assert (dynamics.body_model("kinect_v2", 1.75, 70.0).axis_index[:, 1] == 1).sum() == 10
    # one entry off the pattern: the general product
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    I = model.I.copy()
    I[2, 0, 1] = I[2, 1, 0] = 1e-3
    assert coordinate_axes(model.axis, model.E_tree, I)[2, 1] == -1
    # a model made from another with those inertias cannot keep a table that skips their new entries
    with pytest.raises(ValueError, match="axis_index does not hold"):
        dataclasses.replace(model, I=I)
    assert dataclasses.replace(model, I=I, axis_index=coordinate_axes(model.axis, model.E_tree, I)).I is I


def test_rnea_on_coordinate_axes_gives_the_general_placement_bits():
    model = dynamics.body_model("kinect_v2", 1.62, 58.0, sex="female")
    general = dataclasses.replace(model, axis_index=np.full((model.nb, 2), -1, dtype=np.int64))
    data, data_g = dynamics.Data(model), dynamics.Data(general)
    rng = np.random.default_rng(3)
    for n in range(300):
        q = model.neutral()
        q[:3] = rng.uniform(-3, 3, 3)
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        # whole and signed-zero angles too: where sin is exactly +-0
        q[7:] = rng.uniform(-np.pi, np.pi, model.nq - 7) if n % 3 else rng.choice([0.0, -0.0, np.pi], model.nq - 7)
        v, a = rng.normal(0, 2, model.nv), rng.normal(0, 5, model.nv)
        tau = dynamics.rnea(model, data, q, v, a, GRAVITY).copy()
        tau_g = dynamics.rnea(general, data_g, q, v, a, GRAVITY)
        assert np.array_equal(tau, tau_g)
        assert np.array_equal(data.E, data_g.E) and np.array_equal(data.r, data_g.r)
        assert np.array_equal(data.f, data_g.f)     # the body forces, from I a + v x* I v
