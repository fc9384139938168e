"""Model.axis_index and RNEA's coordinate-axis placement (kernels._coordinate_placement_at): the joints it
marks, and the same torques and placements, bit for bit, as the general placement of the same model."""
import dataclasses

import numpy as np

from physkel import dynamics
from physkel.dynamics.model import coordinate_axes

GRAVITY = np.array([0.0, -9.81, 0.0])


def test_the_coordinate_axes_of_each_layout_are_marked_and_no_other():
    for layout in ("kinect_v2", "kinect_v1", "nite2"):
        model = dynamics.body_model(layout, 1.75, 70.0)
        k = model.axis_index
        assert k[0] == -1 and k.dtype == np.int64 and k.shape == (model.nb,)
        for i in range(1, model.nb):
            unit = np.zeros(3)
            if k[i] >= 0:
                unit[k[i]] = 1.0
                assert np.array_equal(np.abs(model.axis[i]), unit)
            else:
                assert np.count_nonzero(model.axis[i]) > 1
        assert (k >= 0).sum() > model.nb // 2      # Kinect v2: 32 of its 40 revolutes
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    assert (model.axis_index >= 0).sum() == 32
    # a joint frame that is not the parent's: the general placement
    E_tree = model.E_tree.copy()
    i = int(np.flatnonzero(model.axis_index >= 0)[0])
    E_tree[i] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    assert coordinate_axes(model.axis, E_tree)[i] == -1
    assert np.array_equal(np.delete(coordinate_axes(model.axis, E_tree), i), np.delete(model.axis_index, i))


def test_rnea_on_coordinate_axes_gives_the_general_placement_bits():
    model = dynamics.body_model("kinect_v2", 1.62, 58.0, sex="female")
    general = dataclasses.replace(model, axis_index=np.full(model.nb, -1, dtype=np.int64))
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
