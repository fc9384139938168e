"""physkel recordings: written frames read back exactly, a file cut at any byte reads back its complete
frames, garbage mid-file is a one-line error naming file, frame and offset, frames are flushed as written,
and a recording turns back into the input frames it came from."""
from itertools import islice

import msgpack
import numpy as np
import pytest

from physkel.dynamics.frames import INFERRED, NOT_TRACKED, TRACKED, CorrectedBody, CorrectedFrame
from physkel.service.recording import (RecordingFormatError, RecordingWriter, is_physkel_recording, iter_physkel_recording,
                               read_physkel_recording, to_input_recording)
from physkel.service.protocol import encode_frame, encode_header
from test_protocol import assert_same, make_frame

CONFIG = {"alpha": 3.0, "model": {"height": 1.75, "mass": 70.0}}
SOURCE = "ntu/S001C001P001R001A001.skeleton"


def frames(n=3, layout="kinect_v2", n_bodies=2):
    return [make_frame(layout, n_bodies, seed=k, seq=k, t=k / 30) for k in range(n)]


def write(path, frames, layout="kinect_v2"):
    with RecordingWriter(path, layout, "kinect0", SOURCE, CONFIG) as w:
        for f in frames:
            w.write(f)
    return path


def boundaries(layout="kinect_v2", frames=()):
    """Byte offset where each frame starts, and the end of the file, as the writer lays them out."""
    offsets = [len(encode_header(layout, "kinect0", SOURCE, CONFIG, created=0.0))]
    for f in frames:
        offsets.append(offsets[-1] + len(encode_frame(f)))
    return offsets


@pytest.mark.parametrize("layout", ["kinect_v2", "kinect_v1", "nite2"])
def test_write_then_read(tmp_path, layout):
    written = frames(4, layout)
    path = write(tmp_path / "r.physkel", written, layout)
    header, read = read_physkel_recording(path)
    assert header["kind"] == "physkel-recording" and header["v"] == 1
    assert (header["layout"], header["sensor"], header["config"]) == (layout, "kinect0", CONFIG)
    assert header["source"] == SOURCE and isinstance(header["created"], float)
    assert len(read) == 4
    for a, b in zip(written, read):
        assert_same(a, b)
    for a, b in zip(written, iter_physkel_recording(path)):
        assert_same(a, b)
    assert is_physkel_recording(path)


def test_empty_recording_and_sniffing(tmp_path):
    path = write(tmp_path / "empty.physkel", [])
    assert read_physkel_recording(path)[1] == []
    (tmp_path / "text.skeleton").write_bytes(b"103\n1\n72057594037932437 0 1 1")
    (tmp_path / "other.msgpack").write_bytes(msgpack.packb({"kind": "something-else", "v": 1}))
    (tmp_path / "list.msgpack").write_bytes(msgpack.packb([1, 2, 3]))
    (tmp_path / "nothing").write_bytes(b"")
    (tmp_path / "cut").write_bytes(path.read_bytes()[:10])
    for name in ("text.skeleton", "other.msgpack", "list.msgpack", "nothing", "cut"):
        assert not is_physkel_recording(tmp_path / name), name


def test_not_a_recording(tmp_path):
    for name, data, reason in [
        ("nothing", b"", "no complete header (empty, or cut inside the header)"),
        ("other", msgpack.packb({"kind": "x", "v": 1}), "header.kind: expected 'physkel-recording', got 'x'"),
        ("bad", b"\xc1\x00", "not msgpack (FormatError)"),
    ]:
        (tmp_path / name).write_bytes(data)
        with pytest.raises(RecordingFormatError) as e:
            read_physkel_recording(tmp_path / name)
        assert str(e.value) == f"{tmp_path / name}: not a physkel recording: {reason}"


def test_cut_at_every_byte_reads_back_the_complete_frames(tmp_path):
    written = frames(3, "nite2", n_bodies=1)
    data = write(tmp_path / "full.physkel", written, "nite2").read_bytes()
    offsets = boundaries("nite2", written)
    assert offsets[-1] == len(data)
    cut = tmp_path / "cut.physkel"
    for size in range(len(data) + 1):
        cut.write_bytes(data[:size])
        if size < offsets[0]:
            with pytest.raises(RecordingFormatError, match="no complete header"):
                read_physkel_recording(cut)
            continue
        complete = sum(end <= size for end in offsets[1:])
        read = read_physkel_recording(cut)[1]
        assert len(read) == complete, size
        for a, b in zip(written, read):
            assert_same(a, b)


def test_cut_at_sampled_bytes_of_a_bigger_file(tmp_path):
    written = frames(40, "kinect_v2", n_bodies=6)
    data = write(tmp_path / "full.physkel", written).read_bytes()
    offsets = boundaries("kinect_v2", written)
    cut = tmp_path / "cut.physkel"
    rng = np.random.default_rng(1)
    for size in [*offsets, *(o - 1 for o in offsets[1:]), *rng.integers(offsets[0], len(data), 100)]:
        cut.write_bytes(data[:size])
        assert len(read_physkel_recording(cut)[1]) == sum(end <= size for end in offsets[1:]), size


@pytest.mark.parametrize("garbage,reason", [
    (b"\xc1", "not msgpack (FormatError)"),                      # a byte msgpack never uses
    (b"\x01", "message: expected a map, got int"),                # valid msgpack, not a map
    (msgpack.packb({"v": 1}), "layout: missing"),                 # a map, not a frame
    (b"\xdb\xff\xff\xff\xff", "byte 0xdb cannot start a frame map"),  # a 4 GiB string that swallows the rest
])
def test_garbage_mid_file_names_file_frame_and_offset(tmp_path, garbage, reason):
    written = frames(4, "kinect_v1")
    data = write(tmp_path / "full.physkel", written, "kinect_v1").read_bytes()
    at = boundaries("kinect_v1", written)[2]
    path = tmp_path / "bad.physkel"
    path.write_bytes(data[:at] + garbage + data[at:])
    with pytest.raises(RecordingFormatError) as e:
        read_physkel_recording(path)
    assert str(e.value) == f"{path}: frame 2 at byte {at}: {reason}"
    assert isinstance(e.value, ValueError)
    assert len(list(islice(iter_physkel_recording(path), 2))) == 2  # the frames before it still stream


def test_corrupted_frame_mid_file(tmp_path):
    written = frames(3, "nite2")
    data = write(tmp_path / "full.physkel", written, "nite2").read_bytes()
    start = boundaries("nite2", written)[1]
    assert data[start:start + 4] == b"\x86\xa1v\x01"   # frame 1 begins {"v": 1, ...
    path = tmp_path / "bad.physkel"
    path.write_bytes(data[:start + 3] + b"\x02" + data[start + 4:])
    with pytest.raises(RecordingFormatError, match=rf"^.*bad\.physkel: frame 1 at byte {start}: v: expected 1, got 2$"):
        read_physkel_recording(path)


def test_frames_are_flushed_as_written(tmp_path):
    path = tmp_path / "live.physkel"
    written = frames(3)
    with RecordingWriter(path, "kinect_v2", "kinect0", "live", CONFIG) as w:
        assert read_physkel_recording(path)[1] == []
        for k, f in enumerate(written):
            w.write(f)
            read = read_physkel_recording(path)[1]
            assert len(read) == k + 1
            assert_same(f, read[-1])


def test_writer_refuses_other_layouts_and_sensors(tmp_path):
    with RecordingWriter(tmp_path / "r.physkel", "kinect_v2", "kinect0", "live", CONFIG) as w:
        with pytest.raises(ValueError, match=r"frame seq 0 is 'nite2' from 'kinect0', the recording is 'kinect_v2'"):
            w.write(make_frame("nite2", 1, seq=0))
        with pytest.raises(ValueError, match=r"frame seq 0 is 'kinect_v2' from 'k1', the recording is"):
            w.write(make_frame("kinect_v2", 1, seq=0, sensor="k1"))
    assert read_physkel_recording(tmp_path / "r.physkel")[1] == []


def test_to_input_recording_derives_tracking_state(tmp_path):
    n = 15
    state = np.array([0, 1, 2, 3] * 3 + [2, 2, 0], np.uint8)
    raw = np.arange(n * 3, dtype=np.float32).reshape(n, 3) / 10
    raw[[12, 14]] = np.nan                        # repaired from nothing, and measured-but-NaN: not tracked
    body = CorrectedBody(5, np.zeros((n, 3), np.float32), raw, state, np.zeros(n, np.float32))
    path = write(tmp_path / "r.physkel", [CorrectedFrame(0, 0.5, "nite2", "kinect0", (body,))], "nite2")
    rec = to_input_recording(path)
    assert (rec.layout, rec.sensor, rec.source, len(rec.frames)) == ("nite2", "kinect0", str(path), 1)
    frame = rec.frames[0]
    assert frame.t == 0.5 and [b.id for b in frame.bodies] == [5]
    b = frame.bodies[0]
    assert b.positions.dtype == np.float64
    np.testing.assert_array_equal(b.positions, raw.astype(np.float64))
    T, I, N = TRACKED, INFERRED, NOT_TRACKED
    np.testing.assert_array_equal(b.state, [T, I, T, N] * 3 + [N, T, N])


def test_to_input_recording_uses_stored_track(tmp_path):
    frame = make_frame("kinect_v2", 2)
    track = np.array([TRACKED, INFERRED, NOT_TRACKED, TRACKED, INFERRED] * 5, np.uint8)
    path = tmp_path / "r.physkel"
    with RecordingWriter(path, "kinect_v2", "kinect0", "live", CONFIG) as w:
        w.write(frame, [track, None])
    bodies = to_input_recording(path).frames[0].bodies
    np.testing.assert_array_equal(bodies[0].state, track)
    expected = np.array([TRACKED, INFERRED, TRACKED, NOT_TRACKED])[frame.bodies[1].state]
    expected[np.isnan(frame.bodies[1].raw).any(axis=1)] = NOT_TRACKED
    np.testing.assert_array_equal(bodies[1].state, expected)
    assert_same(frame, read_physkel_recording(path)[1][0])
