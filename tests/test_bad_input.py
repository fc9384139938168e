"""Bad input to the checked entry points: a ValueError naming the argument, never a crash or a NaN."""
import numpy as np
import pytest

from physkel import dynamics

G = np.array([0.0, -9.81, 0.0])


@pytest.fixture(scope="module")
def body():
    model = dynamics.body_model("kinect_v2", 1.75, 70.0)
    return model, dynamics.Data(model)


def state(model):
    return model.neutral(), np.zeros(model.nv), np.zeros(model.nv)


@pytest.mark.parametrize("arg,index", [("q", 0), ("q", 10), ("v", 3), ("a", 45)])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_are_named(body, arg, index, bad):
    model, data = body
    q, v, a = state(model)
    {"q": q, "v": v, "a": a}[arg][index] = bad
    with pytest.raises(ValueError, match=rf"^{arg}: non-finite value .* at index {index}$"):
        dynamics.rnea(model, data, q, v, a, G)
    if arg != "a":
        with pytest.raises(ValueError, match=rf"^{arg}: non-finite"):
            dynamics.aba(model, data, q, v, a, G)
    tau = a.copy()
    if arg == "a":
        with pytest.raises(ValueError, match=r"^tau: non-finite"):
            dynamics.aba(model, data, q, v, tau, G)


def test_non_unit_quaternion_and_bad_gravity(body):
    model, data = body
    q, v, a = state(model)
    q[6] = 1.1
    for call in (dynamics.rnea, dynamics.aba):
        with pytest.raises(ValueError, match=r"^q: root quaternion .* unit norm, has 1.1$"):
            call(model, data, q, v, a, G)
    with pytest.raises(ValueError, match=r"^q: root quaternion"):
        dynamics.crba(model, data, q)
    with pytest.raises(ValueError, match=r"^gravity: non-finite"):
        dynamics.rnea(model, data, model.neutral(), v, a, [0, np.nan, 0])
    with pytest.raises(ValueError, match=r"^gravity: expected shape \(3,\)"):
        dynamics.rnea(model, data, model.neutral(), v, a, [0, -9.81])


def test_wrong_shapes_and_dtypes(body):
    model, data = body
    q, v, a = state(model)
    with pytest.raises(ValueError, match=r"^q: expected shape \(47,\), got \(46,\)"):
        dynamics.rnea(model, data, q[:-1], v, a, G)
    with pytest.raises(ValueError, match=r"^v: expected shape \(46,\), got \(2, 46\)"):
        dynamics.rnea(model, data, q, np.zeros((2, 46)), a, G)
    with pytest.raises(ValueError, match=r"^a: expected an array of floats, got dtype <U"):
        dynamics.rnea(model, data, q, v, ["x"] * 46, G)
    with pytest.raises(ValueError, match=r"^a: expected an array of floats, got dtype object"):
        dynamics.rnea(model, data, q, v, np.array([None] * 46), G)
    with pytest.raises(ValueError, match=r"^tau: expected an array of floats, got dtype complex"):
        dynamics.aba(model, data, q, v, np.zeros(46, complex), G)
    # well-formed but not float64/contiguous/writable arrays are accepted (copied) and give the same answer
    ref = dynamics.rnea(model, data, q, v, a, G).copy()
    ro = a.copy()
    ro.flags.writeable = False
    np.testing.assert_array_equal(dynamics.rnea(model, data, q.astype(np.float32).astype(np.float64),
                                                np.zeros(92)[::2], ro, G), ref)
    assert dynamics.rnea(model, data, list(q), [0] * 46, np.zeros(46, np.int64), (0, -9.81, 0)).shape == (46,)


def test_data_of_another_model_is_refused(body):
    model, _ = body
    other = dynamics.Data(dynamics.body_model("kinect_v2", 1.6, 50.0))
    with pytest.raises(ValueError, match=r"^data: this Data was made for another Model"):
        dynamics.rnea(model, other, *state(model), G)


def test_batch_errors_name_the_frame(body):
    model, data = body
    Q = np.tile(model.neutral(), (5, 1))
    V = np.zeros((5, model.nv))
    V[3, 7] = np.nan
    with pytest.raises(ValueError, match=r"^v: non-finite value at frame 3, index 7$"):
        dynamics.rnea_batch(model, data, Q, V, np.zeros_like(V), G)
    Q[2, 3:7] = [0, 0, 0, 2.0]
    with pytest.raises(ValueError, match=r"^q: root quaternion at frame 2"):
        dynamics.aba_batch(model, data, Q, np.zeros_like(V), np.zeros_like(V), G)
    with pytest.raises(ValueError, match=r"^a: expected shape \(5, 46\)"):
        dynamics.rnea_batch(model, data, np.tile(model.neutral(), (5, 1)), np.zeros_like(V), np.zeros((4, 46)), G)
