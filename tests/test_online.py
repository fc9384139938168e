"""The online pipeline: causal, the same stepped or run, repairs glitches, survives garbage."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from physkel.drivers.files import read_recording
from physkel.dynamics.frames import REPAIRED, Body, Frame, Recording
from physkel.dynamics.online import MISFIT_LOG_EVERY, OnlineSettings, Pipeline

from conftest import SHARED_DATA

REPO_FIXTURE = "tests/fixtures/labanotation/Ges03_drawlines_cut.csv"
WALK = SHARED_DATA / "mocap/cmu/cmu_daz_jaanga/07_03.bvh"


def arrays(frames, body=0):
    return (np.stack([f.bodies[body].joints for f in frames]), np.stack([f.bodies[body].state for f in frames]),
            np.stack([f.bodies[body].torque for f in frames]))


def copy_recording(rec, n=None):
    frames = [Frame(f.t, tuple(Body(b.id, b.positions.copy(), b.state.copy()) for b in f.bodies))
              for f in rec.frames[:n]]
    return Recording(rec.layout, rec.source, frames, rec.sensor)


def test_online_output_is_causal_and_run_equals_step(shared_data):
    rec = read_recording(shared_data / "kinect_v2/ntu/S017C003P020R002A058.skeleton")   # two people
    full = Pipeline(OnlineSettings(), rec.layout).run(rec)
    for n in (20, 41):
        prefix = Pipeline(OnlineSettings(), rec.layout).run(copy_recording(rec, n))
        for body in (0, 1):
            for a, b in zip(arrays(prefix, body), arrays(full[:n], body)):
                np.testing.assert_array_equal(a, b)
    stepper = Pipeline(OnlineSettings(), rec.layout)
    stepped = [stepper.step(f) for f in rec.frames]
    for a, b in zip(arrays(stepped, 1), arrays(full, 1)):
        np.testing.assert_array_equal(a, b)
    assert sum((f.bodies[0].state == REPAIRED).sum() for f in full) > 0      # it did repair something


def test_a_spike_is_repaired_online():
    if not WALK.exists():
        pytest.skip(f"{WALK} not present")
    rec = read_recording(WALK)
    truth = np.stack([f.bodies[0].positions for f in rec.frames]).copy()
    k = 7   # HandLeft
    for i in (60, 61):
        rec.frames[i].bodies[0].positions[k] += [0.0, 0.3, 0.1]
    out = Pipeline(OnlineSettings(), rec.layout).run(rec)
    J, S, _ = arrays(out)
    raw_err = np.linalg.norm(truth[60:62, k] + [0.0, 0.3, 0.1] - truth[60:62, k], axis=1)
    err = np.linalg.norm(J[60:62, k] - truth[60:62, k], axis=1)
    assert (S[60:62, k] == REPAIRED).all()
    assert err.max() < 0.3 * raw_err.min()
    clean = np.r_[20:55, 70:100]
    assert np.median(np.linalg.norm(J[clean, k] - truth[clean, k], axis=1)) < 0.01


def test_fixture_runs_without_shared_data():
    from pathlib import Path
    rec = read_recording(Path(__file__).resolve().parents[1] / REPO_FIXTURE)
    out = Pipeline(OnlineSettings(), rec.layout).run(rec)
    J, S, T = arrays(out)
    assert len(out) == len(rec.frames) and np.isfinite(J).all() and np.isfinite(T).all()


def test_frames_in_any_array_layout_are_corrected_as_their_c_order_copies():
    """The kernel takes a frame's arrays as they are only if they are float64 (J, 3) and uint8 (J,) in C
    order (the dtypes and dimensions checked in Python, the shape and strides by the kernel, which does
    nothing else then: online_step.MISFIT); any other layout of the same values is converted first, and
    its outputs are those of the C-order arrays, frame by frame, the body's state unharmed in between."""
    from pathlib import Path
    rec = read_recording(Path(__file__).resolve().parents[1] / REPO_FIXTURE)
    J = len(rec.frames[0].bodies[0].state)
    odd = (lambda P, S: (np.asfortranarray(P), S),                          # strides (8, 8 J)
           lambda P, S: (np.repeat(P, 2, axis=1)[:, ::2], S),               # strides (48, 16)
           lambda P, S: (P[::-1].copy()[::-1], S[::-1].copy()[::-1]),       # negative strides
           lambda P, S: (P.reshape(1, J, 3), S.reshape(J, 1)),              # other dimensions
           lambda P, S: (P.ravel(), S.astype(np.int64)),                    # other shape, other dtype
           lambda P, S: (P.astype(">f8"), S.tolist()),                      # byte-swapped, not an array
           lambda P, S: (P, S))
    plain, mixed = Pipeline(OnlineSettings(), rec.layout), Pipeline(OnlineSettings(), rec.layout)
    for i, f in enumerate(rec.frames):
        b = f.bodies[0]
        P, S = odd[i % len(odd)](b.positions.copy(), b.state.copy())
        want, got = plain.step(f).bodies[0], mixed.step(Frame(f.t, (Body(b.id, P, S),))).bodies[0]
        for name in ("joints", "raw", "state", "torque", "threshold", "orient", "cause"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=f"frame {i} {name}")
    assert plain.bodies[b.id]._run is not None      # the kernel ran (past calibration)


coords = st.floats(allow_nan=True, allow_infinity=True, width=32) | st.floats(-3, 3)


@st.composite
def garbage_streams(draw):
    base = read_recording(__import__("pathlib").Path(__file__).resolve().parents[1] / REPO_FIXTURE)
    P0 = np.stack([f.bodies[0].positions for f in base.frames])
    n = draw(st.integers(20, 60))
    t, frames = 0.0, []
    for i in range(n):
        kind = draw(st.sampled_from(["ok", "ok", "ok", "nan", "garbage", "teleport", "frozen_t", "gap",
                                     "swap_ids", "vanish", "extra"]))
        t += {"frozen_t": 0.0, "gap": draw(st.floats(0.5, 5.0))}.get(kind, 1 / 30)
        P = P0[i % len(P0)].copy()
        S = np.full(25, 2, np.uint8)
        if kind == "nan":
            P[draw(st.lists(st.integers(0, 24), max_size=25))] = np.nan
        elif kind == "garbage":
            P[draw(st.integers(0, 24))] = [draw(coords) for _ in range(3)]
        elif kind == "teleport":
            P += draw(st.floats(-20, 20))
        ids = [1]
        if kind == "swap_ids":
            ids = [2]
        elif kind == "vanish":
            ids = []
        elif kind == "extra":
            ids = [1, 3]
        bodies = tuple(Body(b, P.copy(), S.copy()) for b in ids)
        frames.append(Frame(t, bodies))
    return Recording("kinect_v2", "fuzz", frames)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(garbage_streams())
def test_fuzz_never_nan_never_raises_bounded(rec):
    pipe = Pipeline(OnlineSettings(calibration=5), rec.layout)
    for f in rec.frames:
        out = pipe.step(f)
        assert len(out.bodies) == len(f.bodies)
        for b in out.bodies:
            assert np.isfinite(b.joints).all() and np.isfinite(b.torque).all()
            assert np.abs(b.joints).max() < 100.0
            assert set(np.unique(b.state)) <= {0, 1, 2, 3}


def test_a_frame_that_repeats_the_last_time_publishes_the_last_output_whole():
    """A frame no later than the last one (a driver's repeat, a replay's duplicate) changes nothing: the
    body published is the last one, raw positions included, and the next frame steps as if it never came."""
    rec = read_recording(REPO_FIXTURE)
    pipe, ref = Pipeline(layout=rec.layout), Pipeline(layout=rec.layout)
    for f in rec.frames:
        b = f.bodies[0]
        last, want = pipe.step(f).bodies[0], ref.step(f).bodies[0]
        late = Body(b.id, b.positions + 0.05, np.where(b.state == 2, 1, 2).astype(np.uint8))
        again = pipe.step(Frame(f.t, (late,))).bodies[0]
        for name in ("joints", "raw", "state", "track", "torque", "threshold", "cause", "orient"):
            assert np.array_equal(getattr(again, name), getattr(last, name), equal_nan=True), name
            assert np.array_equal(getattr(last, name), getattr(want, name), equal_nan=True), name


def test_a_body_that_is_not_of_the_layout_is_left_out_and_the_others_go_on(caplog):
    """A body with the wrong number of joints (a library caller's mistake) is not published, with one error
    line naming it (no traceback, at most one every MISFIT_LOG_EVERY s); the body beside it is corrected as
    if it were alone."""
    rec = read_recording(REPO_FIXTURE)
    alone, both = Pipeline(layout=rec.layout), Pipeline(layout=rec.layout)
    for n, f in enumerate(rec.frames):
        b = f.bodies[0]
        wrong = Body(7, np.zeros((20, 3)) if n % 2 else np.zeros((25, 2)), np.full(20, 2, np.uint8))
        out, ref = both.step(Frame(f.t, (wrong, b))), alone.step(Frame(f.t, (b,)))
        assert [x.id for x in out.bodies] == [b.id]
        assert np.array_equal(out.bodies[0].joints, ref.bodies[0].joints)
        assert np.array_equal(out.bodies[0].state, ref.bodies[0].state)
    assert rec.frames[-1].t < MISFIT_LOG_EVERY
    assert [r.getMessage() for r in caplog.records] == [
        f"body 7 at t={rec.frames[0].t:.3f} not published: (25, 2) positions and (20,) states for the 25 joints "
        "of kinect_v2"]
    assert not [r for r in caplog.records if r.exc_info]


def test_valid_joints_are_the_measurement_and_repairs_carry_its_offset(shared_data):
    """The model's bone lengths are fixed at calibration, the sensor's are not: a joint published VALID is
    the measurement itself (float32), not forward kinematics at the calibrated lengths; a repaired one keeps
    the last trusted offset from the model, so entering a repair does not jump by the length mismatch."""
    rec = read_recording(shared_data / "kinect_v2/ntu/S017C003P020R002A058.skeleton")
    lay = Pipeline(OnlineSettings(), rec.layout).layout
    out = Pipeline(OnlineSettings(), rec.layout).run(rec)
    J, S, _ = arrays(out)
    P = np.stack([f.bodies[0].positions for f in rec.frames]).astype(np.float32)
    modelled = np.array(lay.modelled)
    valid = (S < REPAIRED) & modelled[None, :]
    valid[:OnlineSettings().calibration] = False
    assert valid.sum() > 0.8 * valid[OnlineSettings().calibration:].size * modelled.mean()
    np.testing.assert_array_equal(J[valid], P[valid])
    # entering a repair moves the joint by no more than the measurement itself moved
    entered = (S[1:] == REPAIRED) & valid[:-1]
    step_out = np.linalg.norm(J[1:] - J[:-1], axis=2)[entered]
    step_in = np.linalg.norm(P[1:] - P[:-1], axis=2)[entered]
    assert entered.sum() > 0 and np.median(step_out) <= np.median(step_in) + 0.01
