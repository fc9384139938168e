"""Checked entry points: validate shapes, dtypes and values, name the bad argument in a ValueError, then
run the kernel on the Data buffers. RNEA and ABA check inside the kernel's own compiled call (float64
vectors pass straight in; anything else is converted first, or refused), so checking costs next to
nothing; the `*_unchecked` twins are for callers that already own well-formed arrays."""
from __future__ import annotations

import numpy as np

from . import kernels as K
from .model import Data, Model, body_model

QUAT_TOL = 1e-5
_F64 = np.dtype(np.float64)


def _coerce(name: str, x, n: int) -> np.ndarray:
    """Slow path: accept array-likes of real numbers, reject the rest with a message naming `name`."""
    arr = np.asarray(x)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected an array of floats, got dtype {arr.dtype}")
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.float64).copy()


def _vec(name: str, x, n: int) -> np.ndarray:
    if type(x) is np.ndarray and x.dtype is _F64 and x.shape == (n,) and x.flags.c_contiguous \
            and x.flags.writeable:
        return x
    return _coerce(name, x, n)


def _arrays(model: Model, data: Data, q, x1, n1: str, x2, n2: str, g):
    if data.model is not model:
        raise ValueError("data: this Data was made for another Model")
    return (_vec("q", q, model.nq), _vec(n1, x1, model.nv), _vec(n2, x2, model.nv) if n2 else None,
            _vec("gravity", g, 3))


def _raise(code: int, q, x1, n1: str, x2, n2: str, g, model: Model | None = None):
    arg, index = divmod(code, 1_000_000)
    if arg == 5:   # a compiled entry point found a vector of the wrong length
        x, name = (q, x1, x2, g)[index], ("q", n1, n2, "gravity")[index]
        n = 3 if index == 3 else model.nq if index == 0 else model.nv
        raise ValueError(f"{name}: expected shape ({n},), got {x.shape}")
    if arg == 4:
        norm = float(np.sqrt(np.sum(q[3:7] ** 2)))
        raise ValueError(f"q: root quaternion q[3:7] (x, y, z, w) must have unit norm, has {norm:.6g}")
    raise ValueError(f"{('q', n1, n2, 'gravity')[arg]}: non-finite value {(q, x1, x2, g)[arg][index]} "
                     f"at index {index}")


_NO_GRAVITY = np.zeros(3)   # stands in for gravity where a kernel does not use it (validated like one)


def _check_config(model: Model, data: Data, q) -> np.ndarray:
    """q alone, for the kernels that take nothing else (CRBA, forward kinematics)."""
    if data.model is not model:
        raise ValueError("data: this Data was made for another Model")
    q = _vec("q", q, model.nq)
    code = K.first_invalid(q, q, q, _NO_GRAVITY, QUAT_TOL)
    if code >= 0:
        _raise(code, q, q, "q", q, "q", _NO_GRAVITY)
    return q


def _check(model: Model, data: Data, q, x1, n1: str, x2, n2: str, g):
    q, x1, x2, g = _arrays(model, data, q, x1, n1, x2, n2, g)
    code = K.first_invalid(q, x1, x1 if x2 is None else x2, g, QUAT_TOL)
    if code >= 0:
        _raise(code, q, x1, n1, x2, n2, g)
    return q, x1, x2, g


_strict = False


def _make_strict() -> None:
    """Compile (or load from the cache) the checked kernels for their one signature, then refuse others."""
    global _strict
    for kernel, sig in ((K.rnea_checked, K.RNEA_CHECKED_SIG), (K.aba_checked, K.ABA_CHECKED_SIG)):
        kernel.compile(sig)
        kernel.disable_compile()
    _strict = True


def rnea(model: Model, data: Data, q, v, a, gravity) -> np.ndarray:
    """Joint torques tau (nv,) that produce acceleration a at state (q, v) under gravity (3,). The
    result is data.tau, overwritten by the next call: copy it to keep it."""
    if data.model is not model:
        raise ValueError("data: this Data was made for another Model")
    if not _strict:
        _make_strict()
    try:   # float64 vectors go straight in: shapes and values are checked in the same compiled call
        code = K.rnea_checked(*data.rnea_model_args, q, v, a, gravity, *data.rnea_args, QUAT_TOL)
    except TypeError:   # anything else is converted, or refused with its name
        q, v, a, gravity = _arrays(model, data, q, v, "v", a, "a", gravity)
        code = K.rnea_checked(*data.rnea_model_args, q, v, a, gravity, *data.rnea_args, QUAT_TOL)
    if code >= 0:
        _raise(code, q, v, "v", a, "a", gravity, model)
    return data.tau


def rnea_unchecked(model: Model, data: Data, q, v, a, g) -> np.ndarray:
    return K.rnea_py(*data.rnea_model_args, q, v, a, g, *data.rnea_args)


def aba(model: Model, data: Data, q, v, tau, gravity) -> np.ndarray:
    """Accelerations (nv,) produced by torques tau at state (q, v) under gravity (3,); data.qdd."""
    if data.model is not model:
        raise ValueError("data: this Data was made for another Model")
    if not _strict:
        _make_strict()
    try:
        code = K.aba_checked(*data.model_args, q, v, tau, gravity, *data.aba_args, QUAT_TOL)
    except TypeError:
        q, v, tau, gravity = _arrays(model, data, q, v, "v", tau, "tau", gravity)
        code = K.aba_checked(*data.model_args, q, v, tau, gravity, *data.aba_args, QUAT_TOL)
    if code >= 0:
        _raise(code, q, v, "v", tau, "tau", gravity, model)
    return data.qdd


def aba_unchecked(model: Model, data: Data, q, v, tau, g) -> np.ndarray:
    return K.aba(*data.model_args, q, v, tau, g, *data.aba_args)


def crba(model: Model, data: Data, q) -> np.ndarray:
    """Joint-space mass matrix M(q) (nv, nv); data.M."""
    q = _check_config(model, data, q)
    return K.crba(*data.model_args, q, data.E, data.r, data.IA, data.T, data.h, data.M)


def forward_kinematics(model: Model, data: Data, q) -> np.ndarray:
    """World positions (J, 3) of the layout's joints at q (NaN for joints outside the model); body
    placements are left in data.oR / data.op. Returns data.joints."""
    q = _check_config(model, data, q)
    return K.forward_kinematics(model.parent, model.axis, model.E_tree, model.r_tree, model.joint_body,
                                model.joint_offset, q, data.E, data.r, data.oR, data.op, data.joints)


def momentum(model: Model, data: Data, q, v) -> tuple[np.ndarray, np.ndarray, float]:
    """(spatial momentum [angular about the world origin; linear] (6,), centre of mass (3,), kinetic
    energy), all in the world frame."""
    q, v, _, _ = _check(model, data, q, v, "v", None, "", _NO_GRAVITY)
    out = np.empty(9)
    energy = K.momentum(model.parent, model.axis, model.E_tree, model.r_tree, model.I, model.body_mass,
                        model.body_com, q, v, data.E, data.r, data.oR, data.op, data.v, data.h, out)
    return out[:6], out[6:], float(energy)


def _frames(name: str, X, T: int | None, n: int) -> np.ndarray:
    X = np.asarray(X)
    if X.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected an array of floats, got dtype {X.dtype}")
    if X.ndim != 2 or X.shape[1] != n or (T is not None and X.shape[0] != T):
        raise ValueError(f"{name}: expected shape ({'T' if T is None else T}, {n}), got {X.shape}")
    X = np.ascontiguousarray(X, dtype=np.float64)
    if not np.isfinite(X).all():
        t, k = np.argwhere(~np.isfinite(X))[0]
        raise ValueError(f"{name}: non-finite value at frame {t}, index {k}")
    return X


def _config_frames(model: Model, data: Data, Q) -> np.ndarray:
    if data.model is not model:
        raise ValueError("data: this Data was made for another Model")
    Q = _frames("q", Q, None, model.nq)
    norms = np.sqrt((Q[:, 3:7] ** 2).sum(axis=1))
    bad = np.flatnonzero(np.abs(norms - 1.0) > QUAT_TOL)
    if bad.size:
        raise ValueError(f"q: root quaternion at frame {bad[0]} must have unit norm, has {norms[bad[0]]:.6g}")
    return Q


def _out(name: str, out, shape: tuple) -> np.ndarray:
    if out is None:
        return np.empty(shape)
    if not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.shape == shape
            and out.flags.c_contiguous and out.flags.writeable):
        raise ValueError(f"{name}: expected a writable C-contiguous float64 array of shape {shape}")
    return out


def rnea_batch(model: Model, data: Data, Q, V, A, gravity, out: np.ndarray | None = None) -> np.ndarray:
    """RNEA over T frames: (T, nq), (T, nv), (T, nv) -> torques (T, nv)."""
    Q = _config_frames(model, data, Q)
    V, A = _frames("v", V, len(Q), model.nv), _frames("a", A, len(Q), model.nv)
    g = _frames("gravity", np.reshape(gravity, (1, 3)), 1, 3)[0]
    out = _out("out", out, (len(Q), model.nv))
    return K.rnea_batch(*data.rnea_model_args, Q, V, A, g, *data.rnea_args[:-1], out)


def aba_batch(model: Model, data: Data, Q, V, TAU, gravity, out: np.ndarray | None = None) -> np.ndarray:
    """ABA over T frames: (T, nq), (T, nv), (T, nv) -> accelerations (T, nv)."""
    Q = _config_frames(model, data, Q)
    V, TAU = _frames("v", V, len(Q), model.nv), _frames("tau", TAU, len(Q), model.nv)
    g = _frames("gravity", np.reshape(gravity, (1, 3)), 1, 3)[0]
    out = _out("out", out, (len(Q), model.nv))
    return K.aba_batch(*data.model_args, Q, V, TAU, g, *data.aba_args[:-1], out)


def forward_kinematics_batch(model: Model, data: Data, Q, out: np.ndarray | None = None) -> np.ndarray:
    """Joint positions over T frames: (T, nq) -> (T, J, 3)."""
    Q = _config_frames(model, data, Q)
    out = _out("out", out, (len(Q), model.layout.n_joints, 3))
    return K.forward_kinematics_batch(model.parent, model.axis, model.E_tree, model.r_tree, model.joint_body,
                                      model.joint_offset, Q, data.E, data.r, data.oR, data.op, out)


def warm_up() -> None:
    """Call every kernel once so numba compiles (first run) or loads (cached) them now, not mid-stream."""
    model = body_model("nite2", 1.7, 70.0)
    data = Data(model)
    q, z, g = model.neutral(), np.zeros(model.nv), np.array([0.0, -9.81, 0.0])
    tau = rnea(model, data, q, z, z, g).copy()
    aba(model, data, q, z, tau, g)
    crba(model, data, q)
    forward_kinematics(model, data, q)
    momentum(model, data, q, z)
    rnea_unchecked(model, data, q, z, z, g)
    aba_unchecked(model, data, q, z, tau, g)
    Q, Z = q[None], z[None]
    rnea_batch(model, data, Q, Z, Z, g)
    aba_batch(model, data, Q, Z, Z, g)
    forward_kinematics_batch(model, data, Q)
