"""Fuzzing every file reader (drivers/files/* and physkel's own recordings) with hypothesis: arbitrary bytes
and real files mutated (bytes flipped, cut, duplicated, numbers replaced by odd tokens). Every outcome is a
well-formed Recording or one RecordingError line naming the file and the line (frame and byte for physkel
recordings); never another exception. NTU and MSR Action3D files may not be committed (research-only), so
their seeds are files written here in the formats' layout from a real Kinect v2 / v1 skeleton."""
import os
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from physkel.dynamics.frames import Recording
from physkel.dynamics.layouts import LAYOUTS
from physkel.drivers.files import READERS, RecordingError, read_recording
from physkel.service.recording import RecordingFormatError, RecordingWriter, read_physkel_recording, to_input_recording

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "tests/fixtures"
LABAN = FIXTURES / "labanotation/Ges03_drawlines_cut.csv"
NAMES = {"ntu": "S001C001P001R001A001.skeleton", "labanotation": "capture.csv", "precog": "Seq1.csv",
         "msr_action3d": "a01_s01_e01_skeleton3D.txt", "keraal": "G3-Kinect-CTK-P1T1.txt", "bvh": "clip.bvh"}
TOKENS = [b"nan", b"inf", b"1e999", b"-0", b"99999999999999999999999", b"", b"1.2.3", b"\xff", b"-", b"1e-400",
          b"18446744073709551616", b"3", b"0", b"\r", b";", b",", b"\n", b"{", b"}", b"JOINT", b"End Site"]


def _ntu_seed() -> bytes:
    frames = read_recording(LABAN).frames[:3]
    out = [str(len(frames))]
    for k, f in enumerate(frames):
        out += ["2"]
        for body_id in (72057594037931101, 5):
            out += [f"{body_id} 0 1 1 1 1 0 -0.1 0.2 2", "25"]
            for p, s in zip(f.bodies[0].positions + (0.3 if body_id == 5 else 0), f.bodies[0].state):
                p = np.nan_to_num(p)
                out.append(f"{p[0]:.5f} {p[1]:.5f} {p[2]:.5f} 250.1 200.2 900.3 500.4 0.1 0.2 0.3 0.9 {int(s)}")
    return ("\r\n".join(out) + "\r\n").encode()


def _msr_seed() -> bytes:
    rec = read_recording(FIXTURES / "precog/Seq1_1_cut.csv")
    rows = []
    from physkel.drivers.files.msr_action3d import FILE_ORDER
    names = LAYOUTS["kinect_v1"].names
    for f in rec.frames[:3]:
        for name in FILE_ORDER:
            p = np.nan_to_num(f.bodies[0].positions[names.index(name)])
            rows.append(f"{p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {0.5 if name != 'Head' else 0}")
    return ("\n".join(rows) + "\n").encode()


SEEDS = {"ntu": [_ntu_seed()], "labanotation": [LABAN.read_bytes()],
         "precog": [(FIXTURES / "precog/Seq1_1_cut.csv").read_bytes()], "msr_action3d": [_msr_seed()],
         "keraal": [p.read_bytes() for p in sorted(FIXTURES.glob("keraal/*Kinect*.txt"))],
         "bvh": [p.read_bytes() for p in sorted(FIXTURES.glob("cmu/*/*.bvh"))]}


def _physkel_seed() -> bytes:
    from physkel.dynamics.online import Pipeline

    rec = read_recording(LABAN)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.physkel"
        with RecordingWriter(path, rec.layout, "sensor", "test", {"x": 1}) as w:
            for f in Pipeline(layout=rec.layout).run(Recording(rec.layout, "x", rec.frames[:4])):
                w.write(f)
        return path.read_bytes()


@st.composite
def mutated(draw, seeds):
    data = bytearray(draw(st.sampled_from(seeds)))
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "cut", "insert", "dup", "token", "truncate"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "flip" and data:
            data[at] = draw(st.integers(0, 255))
        elif op == "cut":
            del data[at:at + draw(st.integers(1, 400))]
        elif op == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=20))
        elif op == "dup":
            data[at:at] = data[at:at + draw(st.integers(1, 3000))]
        elif op == "token":
            end = at
            while end < len(data) and data[end] not in b" \t\n,;":
                end += 1
            data[at:end] = draw(st.sampled_from(TOKENS))
        else:
            data = data[:at]
    return bytes(data)


def check_outcome(read, path: Path, data: bytes, error=RecordingError, where="line "):
    path.write_bytes(data)
    try:
        rec = read(path)
    except error as e:
        text = str(e)
        assert "\n" not in text and text.startswith(f"{path}: "), text
        assert where in text or "not a physkel recording" in text, text
        return
    frames = rec.frames if isinstance(rec, Recording) else rec[1]
    layout = LAYOUTS[rec.layout if isinstance(rec, Recording) else rec[0]["layout"]]
    t = np.array([f.t for f in frames])
    assert np.isfinite(t).all()
    if isinstance(rec, Recording):
        assert len(frames) > 0 and (np.diff(t) > 0).all()
        for f in frames:
            for b in f.bodies:
                assert b.positions.shape == (layout.n_joints, 3) and b.state.dtype == np.uint8
                assert set(np.unique(b.state)) <= {0, 1, 2}
                assert np.isfinite(b.positions[b.state != 0]).all()


FUZZ = settings(max_examples=int(os.environ.get("PHYSKEL_FUZZ_EXAMPLES", 300)), deadline=None,
                suppress_health_check=list(HealthCheck), database=None)


def _fuzz(fmt):
    @FUZZ
    @given(data=st.one_of(st.binary(max_size=3000), mutated(SEEDS[fmt])))
    def run(data):
        with tempfile.TemporaryDirectory() as d:
            check_outcome(READERS[fmt], Path(d) / NAMES[fmt], data)
    run()


def test_fuzz_ntu():
    _fuzz("ntu")


def test_fuzz_labanotation():
    _fuzz("labanotation")


def test_fuzz_precog():
    _fuzz("precog")


def test_fuzz_msr_action3d():
    _fuzz("msr_action3d")


def test_fuzz_keraal():
    _fuzz("keraal")


def test_fuzz_bvh():
    _fuzz("bvh")


def test_a_file_cut_after_its_first_line_is_refused_or_read():
    """A header with no frame after it (found by the fuzz for PRECOG: it read as a recording of 0 frames)."""
    with tempfile.TemporaryDirectory() as d:
        for fmt, seeds in SEEDS.items():
            for cut in (seeds[0].split(b"\n")[0], seeds[0].split(b"\n")[0] + b"\n\n"):
                check_outcome(READERS[fmt], Path(d) / NAMES[fmt], cut)


def test_seeds_are_valid_recordings():
    """Every reader is fuzzed, and the mutations start from files it accepts."""
    assert set(SEEDS) == set(READERS) == set(NAMES)
    with tempfile.TemporaryDirectory() as d:
        for fmt, seeds in SEEDS.items():
            for seed in seeds:
                path = Path(d) / NAMES[fmt]
                path.write_bytes(seed)
                assert len(READERS[fmt](path).frames) >= 1, fmt


PHYSKEL_SEED = _physkel_seed()


@FUZZ
@given(data=st.one_of(st.binary(max_size=3000), mutated([PHYSKEL_SEED])))
def test_fuzz_physkel_recordings(data):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.physkel"
        check_outcome(read_physkel_recording, path, data, RecordingFormatError, "frame ")
        check_outcome(to_input_recording, path, data, RecordingFormatError, "frame ")
