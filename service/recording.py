"""physkel's own recording files: a protocol-v1 header map, then protocol-v1 frame maps back to back.

A recording is exactly what the daemon published, so replaying it is replaying the wire. The writer
flushes every frame, so a reader sees each frame as soon as it is written and a file cut anywhere (crash,
full disk, copy of a live file) still reads back every complete frame: an incomplete map at the end is a
cut and is dropped silently. Anything else that is not a frame map raises RecordingFormatError naming the
file, the frame index and the byte offset where that frame starts, and so does a time jump of more than an
hour between frames (a corrupt `t`). Replaying or re-processing also needs time that never goes back
(`increasing=True`); a daemon that was restarted mid-recording is the usual cause. `to_input_recording`
turns a recording back into input frames to run the pipeline on it again.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterator, Sequence

import msgpack
import numpy as np

from physkel.drivers.files.assemble import MAX_GAP
from physkel.dynamics.frames import INFERRED, NOT_TRACKED, TRACKED, Body, CorrectedFrame, Frame, Recording
from physkel.service.protocol import (RECORDING_KIND, ProtocolError, decode_frame, describe, encode_frame,
                                      encode_header, parse_frame, parse_header)

# First bytes of a msgpack map: fixmap, map16, map32. A cut frame starts with one of them; garbage need not.
_MAP_STARTS = {*range(0x80, 0x90), 0xDE, 0xDF}

# Sensor tracking state for each stored state VALID, INFERRED_VALID, REPAIRED, HELD (used without `track`).
_TRACKING = np.array([TRACKED, INFERRED, TRACKED, NOT_TRACKED], dtype=np.uint8)


class RecordingFormatError(ValueError):
    """A physkel recording that is not one, or has bytes mid-file that are not a frame map (one line)."""


class RecordingWriteError(OSError):
    """A recording that could not be written on (disk full, file too large, I/O error); the one-line message
    names the file and how many frames it keeps (every frame before the failure)."""


class RecordingWriter:
    """Write a recording: the header now, then one flushed frame map per `write`.

    `write(frame, tracks)` takes the frame as published and, optionally, per body the sensor's own
    tracking state (the input Body.state), stored as the optional `track` key so `to_input_recording`
    gives back the exact input. Frames must be in the recording's layout and from its sensor. Flushing
    hands each frame to the OS (no fsync): other processes see it at once, a power cut may lose a tail.
    A write the OS refuses raises RecordingWriteError; `frames` counts the frames the file keeps.
    """

    def __init__(self, path: str | Path, layout: str, sensor: str, source: str, config: dict[str, Any]):
        self.path, self.layout, self.sensor = Path(path), layout, sensor
        self.frames, self._failed = 0, False
        header = encode_header(layout, sensor, source, config)
        self._file = open(self.path, "wb")
        self._append(header, "the header")
        self.frames = 0

    def _append(self, data: bytes, what: str) -> None:
        try:
            self._file.write(data)
            self._file.flush()
        except OSError as e:
            self._failed = True
            raise RecordingWriteError(f"{self.path}: cannot write {what}: {e.strerror or e}; the file keeps "
                                      f"{self.frames} frames") from None
        self.frames += 1

    def write(self, frame: CorrectedFrame, tracks: Sequence[np.ndarray | None] | None = None,
              validated: bool = False) -> None:
        if (frame.layout, frame.sensor) != (self.layout, self.sensor):
            raise ValueError(f"{self.path}: frame seq {frame.seq} is {frame.layout!r} from {frame.sensor!r}, "
                             f"the recording is {self.layout!r} from {self.sensor!r}")
        self._append(encode_frame(frame, tracks, validated), f"frame {self.frames} (seq {frame.seq})")

    def write_message(self, payload: bytes, frame: CorrectedFrame | None = None) -> CorrectedFrame:
        """Append a protocol-v1 message as received (checked, then stored byte for byte); returns it.
        `frame` is the message already decoded by the caller (protocol.decode_frame), to decode it once."""
        frame = decode_frame(payload) if frame is None else frame
        if (frame.layout, frame.sensor) != (self.layout, self.sensor):
            raise ValueError(f"{self.path}: message seq {frame.seq} is {frame.layout!r} from {frame.sensor!r}, "
                             f"the recording is {self.layout!r} from {self.sensor!r}")
        self._append(payload, f"frame {self.frames} (seq {frame.seq})")
        return frame

    def close(self) -> None:
        try:
            self._file.close()
        except OSError:
            if not self._failed:      # a failure already reported keeps failing at close: said once
                raise

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def is_physkel_recording(path: str | Path) -> bool:
    """Whether `path` starts with a msgpack map whose `kind` is "physkel-recording" (header up to 1 MiB)."""
    with open(path, "rb") as f:
        first = f.read(1)
        if not first or first[0] not in _MAP_STARTS:
            return False
        f.seek(0)
        try:
            header = next(msgpack.Unpacker(f, raw=False, max_buffer_size=1 << 20))
        except (StopIteration, ValueError, msgpack.UnpackException):
            return False
    return isinstance(header, dict) and header.get("kind") == RECORDING_KIND


def read_physkel_recording(path: str | Path, increasing: bool = False) -> tuple[dict, list[CorrectedFrame]]:
    """The header and every complete frame of the recording at `path` (`increasing`: refuse time going back)."""
    records = _records(path, increasing)
    header = next(records)
    return header, [frame for frame, _ in records]


def iter_physkel_recording(path: str | Path) -> Iterator[CorrectedFrame]:
    """The complete frames of the recording at `path`, one at a time (the header is checked, not yielded)."""
    records = _records(path)
    next(records)
    for frame, _ in records:
        yield frame


def to_input_recording(path: str | Path) -> Recording:
    """The recording at `path` as input frames: per body Body(id, raw as float64 with its NaNs, state).

    `state` is the stored `track` when the writer kept it (exact). Otherwise it is derived from the stored
    state: HELD -> NOT_TRACKED, INFERRED_VALID -> INFERRED, VALID or REPAIRED -> TRACKED, and any joint
    whose raw position is NaN -> NOT_TRACKED; a repaired joint the sensor had only inferred comes back as
    TRACKED, which is the information `track` keeps.
    """
    records = _records(path, increasing=True)
    header = next(records)
    frames = [Frame(frame.t, tuple(Body(b.id, b.raw.astype(np.float64), _input_state(b.raw, b.state, track))
                                   for b, track in zip(frame.bodies, tracks)))
              for frame, tracks in records]
    if not frames:
        raise RecordingFormatError(f"{path}: frame 0: the recording ends after its header (no complete frame)")
    return Recording(header["layout"], str(path), frames, sensor=header["sensor"])


def _input_state(raw: np.ndarray, state: np.ndarray, track: np.ndarray | None) -> np.ndarray:
    if track is not None:
        return track.copy()
    tracking = _TRACKING[state]
    tracking[np.isnan(raw).any(axis=1)] = NOT_TRACKED
    return tracking


def _records(path: str | Path, increasing: bool = False) -> Iterator[Any]:
    """Yield the checked header, then (frame, tracks) for each complete frame."""
    with open(path, "rb") as f:
        unpacker = msgpack.Unpacker(f, raw=False)
        try:
            header = parse_header(next(unpacker))
        except StopIteration:
            raise RecordingFormatError(f"{path}: not a physkel recording: no complete header "
                                       f"(empty, or cut inside the header)") from None
        except ProtocolError as e:
            raise RecordingFormatError(f"{path}: not a physkel recording: {e}") from None
        except (ValueError, msgpack.UnpackException) as e:
            raise RecordingFormatError(f"{path}: not a physkel recording: not msgpack ({describe(e)})") from None
        yield header
        index, last_t = 0, None
        while True:
            offset = unpacker.tell()
            try:
                frame, tracks = parse_frame(next(unpacker))
            except StopIteration:
                break
            except ProtocolError as e:
                raise _corrupt(path, index, offset, str(e)) from None
            except (ValueError, msgpack.UnpackException) as e:
                raise _corrupt(path, index, offset, f"not msgpack ({describe(e)})") from None
            if (frame.layout, frame.sensor) != (header["layout"], header["sensor"]):
                raise _corrupt(path, index, offset, f"frame is {frame.layout!r} from {frame.sensor!r}, the "
                                                    f"header says {header['layout']!r} from {header['sensor']!r}")
            if last_t is not None and abs(frame.t - last_t) > MAX_GAP:
                raise _corrupt(path, index, offset, f"t jumps from {last_t:.6g} to {frame.t:.6g} s (more than "
                                                    f"{MAX_GAP:.0f} s)")
            if increasing and last_t is not None and frame.t < last_t:
                raise _corrupt(path, index, offset, f"t goes back from {last_t:.6g} to {frame.t:.6g} s; replay "
                                                    f"and correct need time that never goes back")
            last_t = frame.t
            yield frame, tracks
            index += 1
        if offset < os.fstat(f.fileno()).st_size:
            f.seek(offset)
            first = f.read(1)[0]
            if first not in _MAP_STARTS:
                raise _corrupt(path, index, offset, f"byte 0x{first:02x} cannot start a frame map")


def _corrupt(path: str | Path, index: int, offset: int, reason: str) -> RecordingFormatError:
    return RecordingFormatError(f"{path}: frame {index} at byte {offset}: {reason}")
