"""Wire protocol v1: one msgpack map per corrected sensor frame, and the header of a recording file.

The daemon publishes every CorrectedFrame as one message and recordings store the same maps back to back,
so this module is the single definition of the bytes (docs/protocol.md is its prose twice). Per-joint
arrays travel as little-endian `bin` blobs in layout order, which any language reads with a cast instead
of a per-number parse. Encoding refuses what must never reach a subscriber (NaN or inf in corrected joints,
torques or time); decoding checks every field a producer in another language could get wrong and names it
in a one-line ProtocolError. Keys not defined here are ignored, so optional keys can be added within v1
(`track`, `threshold`, `orient`, `q` and `wall` are such keys).
"""
from __future__ import annotations

import math
import sys
import time
from typing import Any, Sequence

import msgpack
import numpy as np

from physkel.dynamics.frames import HELD, TRACKED, CorrectedBody, CorrectedFrame
from physkel.dynamics.layouts import LAYOUTS

VERSION = 1
RECORDING_KIND = "physkel-recording"
UINT64_MAX = 2**64 - 1
_BIG_ENDIAN = sys.byteorder != "little"


class ProtocolError(ValueError):
    """A message or header that does not follow protocol v1; the text names the field, on one line."""


def encode_frame(frame: CorrectedFrame, tracks: Sequence[np.ndarray | None] | None = None,
                 validated: bool = False, wall: float | None = None) -> bytes:
    """One protocol-v1 message for `frame`. `tracks`, if given, holds per body the sensor's own tracking
    state (J,) uint8 (NOT_TRACKED / INFERRED / TRACKED) or None, sent as the optional `track` key so a
    recording can be re-processed exactly (service.recording.to_input_recording). `validated` skips the
    per-array value checks (finite joints and torques, state codes) for callers that checked whole
    recordings at once; shapes are always checked. `wall`, if given, is sent as the optional `wall` key:
    the Unix time at which the sensor frame reached the daemon (for latency measurement by clients)."""
    n = _n_joints(frame.layout, "layout")
    _check_finite_time(frame.t)
    if not 0 <= int(frame.seq) <= UINT64_MAX:
        raise ProtocolError(f"seq: {int(frame.seq)} does not fit uint64")
    if tracks is not None and len(tracks) != len(frame.bodies):
        raise ProtocolError(f"tracks: expected one per body ({len(frame.bodies)}), got {len(tracks)}")
    bodies = []
    for i, b in enumerate(frame.bodies):
        where, body_id = f"bodies[{i}]", int(b.id)
        if not 0 <= body_id <= UINT64_MAX:
            raise ProtocolError(f"{where}.id: {body_id} does not fit uint64")
        check = not validated
        body = _packed_body(b, n, frame.layout, check, tracks, i, where, body_id)
        if body is not None:
            bodies.append(body)
            continue
        body = {"id": body_id,
                "joints": _blob(b.joints, "<f4", (n, 3), f"{where}.joints", finite=check, body_id=body_id),
                "raw": _blob(b.raw, "<f4", (n, 3), f"{where}.raw"),
                "state": _blob(b.state, "u1", (n,), f"{where}.state", top=HELD if check else None),
                "torque": _blob(b.torque, "<f4", (n,), f"{where}.torque", finite=check, body_id=body_id)}
        track = b.track if tracks is None else tracks[i]
        if track is not None:
            body["track"] = _blob(track, "u1", (n,), f"{where}.track", top=TRACKED if check else None)
        if b.threshold is not None:
            body["threshold"] = _blob(b.threshold, "<f4", (n,), f"{where}.threshold", finite=check,
                                      body_id=body_id)
        if b.orient is not None:
            body["orient"] = _blob(b.orient, "<f4", (n, 4), f"{where}.orient", finite=check, body_id=body_id)
            if check:
                _check_unit(b.orient, f"{where}.orient")
        if b.cause is not None:
            body["cause"] = _blob(b.cause, "u1", (n,), f"{where}.cause")
        if b.q is not None:
            body["q"] = _blob(b.q, "<f4", (model_nq(frame.layout),), f"{where}.q", finite=check, body_id=body_id)
            if check:
                _check_unit(np.asarray(b.q, dtype=np.float32)[3:7].reshape(1, 4), f"{where}.q[3:7]")
        bodies.append(body)
    message = {"v": VERSION, "sensor": frame.sensor, "seq": int(frame.seq), "t": float(frame.t),
               "layout": frame.layout, "bodies": bodies}
    if wall is not None:
        message["wall"] = float(wall)
    return msgpack.packb(message, use_bin_type=True)


def _packed_body(b: CorrectedBody, n: int, layout: str, check: bool, tracks, i: int, where: str,
                 body_id: int) -> dict | None:
    """encode_frame's map of a packed body (CorrectedBody.blocks: the online pipeline's), from its bytes as
    they are: checked at once (one finiteness test over every float but `raw`, one range test of the
    states) instead of array by array. None if the body is not packed or fails a check (then encode_frame's
    array by array path says where), or on a big-endian machine (the blobs are little-endian)."""
    packed = b.blocks()
    if packed is None or _BIG_ENDIAN:
        return None
    data, lay = packed
    if lay.J != n or lay.nq != model_nq(layout):
        return None
    parts = lay.parts
    if check:
        start = parts["joints"][2]
        if not np.isfinite(np.ndarray(((lay.floats * 4 - start) // 4,), np.float32, data, start)).all() or \
                max(data[slice(*lay.spans["state"])]) > HELD:
            return None
        try:
            _check_unit(np.ndarray((n, 4), np.float32, data, parts["orient"][2]), f"{where}.orient")
            _check_unit(np.ndarray((1, 4), np.float32, data, parts["q"][2] + 12), f"{where}.q[3:7]")
        except ProtocolError:
            return None
    blob = {name: data[a:z] for name, (a, z) in lay.spans.items()}
    body = {"id": body_id, "joints": blob["joints"], "raw": blob["raw"], "state": blob["state"],
            "torque": blob["torque"]}
    track = b.track if tracks is None else tracks[i]
    if track is not None:
        body["track"] = _blob(track, "u1", (n,), f"{where}.track", top=TRACKED if check else None)
    body["threshold"], body["orient"], body["cause"], body["q"] = blob["threshold"], blob["orient"], \
        blob["cause"], blob["q"]
    return body


def decode_frame(payload: bytes) -> CorrectedFrame:
    """The CorrectedFrame in one message. Its arrays are read-only (they share the decoded bytes; copy to
    modify)."""
    return parse_frame(_unpack(payload))[0]


def parse_frame(m: Any) -> tuple[CorrectedFrame, tuple[np.ndarray | None, ...]]:
    """Check an already unpacked message; return the frame and each body's optional `track` (or None)."""
    m = _map(m, "message")
    _check_version(m, "")
    layout = _field(m, "layout", str)
    n = _n_joints(layout, "layout")
    t = float(_field(m, "t", (float, int)))
    _check_finite_time(t)
    bodies, tracks = [], []
    for i, b in enumerate(_field(m, "bodies", list)):
        where = f"bodies[{i}]"
        b = _map(b, where)
        body_id = _field(b, "id", int, where)
        if not 0 <= body_id <= UINT64_MAX:
            raise ProtocolError(f"{where}.id: {body_id} does not fit uint64")
        bodies.append(CorrectedBody(
            body_id,
            joints=_array(b, "joints", "<f4", (n, 3), where, finite=True),
            raw=_array(b, "raw", "<f4", (n, 3), where),
            state=_array(b, "state", "u1", (n,), where, top=HELD),
            torque=_array(b, "torque", "<f4", (n,), where, finite=True),
            threshold=_array(b, "threshold", "<f4", (n,), where, finite=True) if "threshold" in b else None,
            orient=_array(b, "orient", "<f4", (n, 4), where, finite=True) if "orient" in b else None,
            cause=_array(b, "cause", "u1", (n,), where) if "cause" in b else None,
            q=_array(b, "q", "<f4", (model_nq(layout),), where, finite=True) if "q" in b else None))
        tracks.append(_array(b, "track", "u1", (n,), where, top=TRACKED) if "track" in b else None)
    seq = _field(m, "seq", int)
    if not 0 <= seq <= UINT64_MAX:
        raise ProtocolError(f"seq: {seq} does not fit uint64")
    frame = CorrectedFrame(seq=seq, t=t, layout=layout, sensor=_field(m, "sensor", str), bodies=tuple(bodies))
    return frame, tuple(tracks)


def encode_header(layout: str, sensor: str, source: str, config: dict, created: float | None = None) -> bytes:
    """The header map that starts a recording; `created` is Unix time in seconds (float), now by default."""
    _n_joints(layout, "header.layout")
    header = {"v": VERSION, "kind": RECORDING_KIND, "layout": layout, "sensor": sensor,
              "created": time.time() if created is None else float(created), "source": source, "config": config}
    for key, types in (("sensor", str), ("source", str), ("config", dict)):
        _field(header, key, types, "header")
    return msgpack.packb(header, use_bin_type=True)


def decode_header(payload: bytes) -> dict:
    """The header dict of a recording, checked (see parse_header)."""
    return parse_header(_unpack(payload))


def parse_header(m: Any) -> dict:
    """Check an already unpacked recording header and return it (unknown keys are kept, not checked)."""
    m = _map(m, "header")
    _check_version(m, "header")
    kind = _field(m, "kind", str, "header")
    if kind != RECORDING_KIND:
        raise ProtocolError(f"header.kind: expected {RECORDING_KIND!r}, got {kind!r}")
    _n_joints(_field(m, "layout", str, "header"), "header.layout")
    for key, types in (("sensor", str), ("created", (float, int)), ("source", str), ("config", dict)):
        _field(m, key, types, "header")
    return m


def model_nq(layout: str) -> int:
    """Length of a body's `q` in a layout: the free-flyer root's 7 (position, quaternion x y z w), then two
    revolute angles per bone of the modelled joints (dynamics.model: the URDF of `physkel model`)."""
    return 7 + 2 * (sum(LAYOUTS[layout].modelled) - 1)


def _unpack(payload: bytes) -> Any:
    try:
        return msgpack.unpackb(payload, raw=False)
    except (ValueError, msgpack.UnpackException) as e:
        raise ProtocolError(f"payload: not one msgpack object ({describe(e)})") from None


def describe(e: Exception) -> str:
    """An exception as one line of text, its type name when it has no message (msgpack's often have none)."""
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _map(m: Any, where: str) -> dict:
    if not isinstance(m, dict):
        raise ProtocolError(f"{where}: expected a map, got {type(m).__name__}")
    return m


def _field(m: dict, key: str, types: type | tuple[type, ...], where: str = "") -> Any:
    name = f"{where}.{key}" if where else key
    if key not in m:
        raise ProtocolError(f"{name}: missing")
    value = m[key]
    if not isinstance(value, types) or isinstance(value, bool):
        expected = " or ".join(t.__name__ for t in (types if isinstance(types, tuple) else (types,)))
        raise ProtocolError(f"{name}: expected {expected}, got {type(value).__name__}")
    return value


def _check_version(m: dict, where: str) -> None:
    v = _field(m, "v", int, where)
    if v != VERSION:
        raise ProtocolError(f"{where + '.' if where else ''}v: expected {VERSION}, got {v}")


def _check_finite_time(t: float) -> None:
    if not math.isfinite(t):
        raise ProtocolError(f"t: expected a finite time, got {t}")


def _n_joints(layout: str, name: str) -> int:
    if layout not in LAYOUTS:
        raise ProtocolError(f"{name}: unknown layout {layout!r}; expected one of {sorted(LAYOUTS)}")
    return LAYOUTS[layout].n_joints


def _blob(arr: np.ndarray, dtype: str, shape: tuple[int, ...], name: str, finite: bool = False,
          top: int | None = None, body_id: int | None = None) -> bytes:
    a = np.asarray(arr).astype(dtype, copy=False)
    if a.shape != shape:
        raise ProtocolError(f"{name}: expected shape {shape}, got {a.shape}")
    if finite or top is not None:
        _check_values(a, name, finite, top, f" (body id {body_id}); nothing NaN is ever published")
    return a.tobytes()


def _array(b: dict, key: str, dtype: str, shape: tuple[int, ...], where: str, finite: bool = False,
           top: int | None = None) -> np.ndarray:
    name = f"{where}.{key}"
    blob = _field(b, key, bytes, where)
    size = math.prod(shape) * np.dtype(dtype).itemsize
    if len(blob) != size:
        dims = " x ".join(map(str, shape))
        raise ProtocolError(f"{name}: expected {size} bytes ({dims} {np.dtype(dtype).name}), got {len(blob)}")
    a = np.frombuffer(blob, dtype).reshape(shape)
    _check_values(a, name, finite, top, "")
    return a


def _check_unit(q: np.ndarray, name: str) -> None:
    """Refuse quaternions whose norm is off 1 by more than float32 rounding allows; name the joint."""
    off = np.abs(np.linalg.norm(np.asarray(q, dtype=np.float64), axis=1) - 1.0)
    if off.max() > 1e-4:
        raise ProtocolError(f"{name}: joint {int(off.argmax())} is not a unit quaternion (norm off by "
                            f"{off.max():.3g})")


def _check_values(a: np.ndarray, name: str, finite: bool, top: int | None, note: str) -> None:
    """Refuse NaN/inf when `finite`, and values above `top` (codes 0..top) when given; name the joint."""
    if finite and not np.isfinite(a).all():
        joint = int(np.flatnonzero(~np.isfinite(a.reshape(len(a), -1)).all(axis=1))[0])
        raise ProtocolError(f"{name}: NaN or inf at joint {joint}{note}")
    if top is not None and a.max() > top:
        joint = int(np.flatnonzero(a > top)[0])
        raise ProtocolError(f"{name}: joint {joint} has code {a[joint]}, expected 0..{top}")
