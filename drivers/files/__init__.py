"""Drivers for files: read real recordings (NTU RGB+D, LabanotationSuite, PRECOG, MSR Action3D, KERAAL,
BVH) into Recordings of frames. `read_recording` picks the reader by extension, or for .csv and other .txt
by the first line; a file that does not hold what its format promises raises RecordingError (a
ValueError) naming the place."""
from __future__ import annotations

from pathlib import Path

from physkel.dynamics.frames import Recording

from .bvh import read_bvh
from .keraal import FIELDS, VICON_TARGETS, numbers_on_first_line, read_keraal, read_keraal_vicon
from .labanotation import read_labanotation
from .msr_action3d import read_msr_action3d
from .ntu import read_ntu
from .precog import read_precog
from .scan import RecordingError

READERS = {"ntu": read_ntu, "labanotation": read_labanotation, "precog": read_precog,
           "msr_action3d": read_msr_action3d, "keraal": read_keraal, "bvh": read_bvh}
SENSOR_LAYOUTS = {"ntu": "kinect_v2", "labanotation": "kinect_v2", "precog": "kinect_v1",
                  "msr_action3d": "kinect_v1", "keraal": "kinect_v2"}

__all__ = ["READERS", "RecordingError", "detect_format", "read_recording", "read_bvh", "read_labanotation",
           "read_keraal", "read_keraal_vicon", "read_msr_action3d", "read_ntu", "read_precog"]


def detect_format(path: str | Path) -> str:
    """The READERS key for `path`: by extension, and for .csv by its first line (PRECOG names its joints,
    a LabanotationSuite capture starts with a timestamp and commas), for other .txt by its first line's
    count of numbers (KERAAL Kinect: 25 joints x 7)."""
    path = Path(path)
    name = path.name.lower()
    if name.endswith(".skeleton"):
        return "ntu"
    if name.endswith(".bvh"):
        return "bvh"
    if name.endswith("_skeleton3d.txt"):
        return "msr_action3d"
    if name.endswith(".csv"):
        with path.open("rb") as f:
            first = f.readline(4096)
        if b"HipCenter" in first and b";" in first:
            return "precog"
        if first[:1].isdigit() and first.count(b",") >= 100:
            return "labanotation"
    if name.endswith(".txt"):
        count = numbers_on_first_line(path)
        if count == 25 * FIELDS:
            return "keraal"
        if count == len(VICON_TARGETS) * FIELDS:
            raise ValueError(f"{path}: a KERAAL Vicon file ({len(VICON_TARGETS)} optical targets, not a "
                             f"skeleton): it is ground truth for benchmarks/paired.py, not a recording to correct")
    raise ValueError(f"{path}: unknown recording format: expected .skeleton (NTU RGB+D), .bvh, "
                     f"*_skeleton3D.txt (MSR Action3D), a KERAAL Kinect .txt or a LabanotationSuite or PRECOG .csv")


def read_recording(path: str | Path, *, layout: str | None = None, fmt: str | None = None) -> Recording:
    """Read `path` with the reader for `fmt` (a READERS key; detected when None). `layout` asks for a joint
    layout: BVH maps onto kinect_v2 (default) or kinect_v1; the sensor formats have their own and refuse
    any other."""
    fmt = fmt or detect_format(path)
    if fmt not in READERS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {sorted(READERS)}")
    if fmt == "bvh":
        return read_bvh(path, layout=layout or "kinect_v2")
    if layout is not None and layout != SENSOR_LAYOUTS[fmt]:
        raise ValueError(f"{path}: a {fmt} file is in layout {SENSOR_LAYOUTS[fmt]!r}, not {layout!r}")
    return READERS[fmt](path)
