"""fakenect dumps made from numbers, for the tests and benchmarks/tracker.py (not part of the driver):
fakenect, the drop-in libfreenect.so that Debian's libfreenect0.5 ships, replays a folder of records that
fakenect-record would write (INDEX.txt listing r-/d-/a- files; `README.fakenect` in its docs), and the
dynamic linker picks it by LD_LIBRARY_PATH (`fakenect_env`)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from physkel.drivers.freenect import DISPARITY_A, DISPARITY_B, HEIGHT, RAW_NO_VALUE, WIDTH, _TiltState

FAKENECT_DIR = "/usr/lib/x86_64-linux-gnu/fakenect"
PHOTO = "COCO_val2014_000000000564.jpg"      # ../shared/data/images/coco: a tennis player running at the camera
DEPTH_M = 3.0                                 # the synthetic scene: everything 3 m from the depth camera
ACCEL = (0, 809, 128)                         # counts: a Kinect tilted up by ~9 degrees


def fakenect_env(dump: Path) -> dict:
    """Environment that makes a child process load fakenect replaying `dump`."""
    return {"LD_LIBRARY_PATH": f"{FAKENECT_DIR}:{os.environ.get('LD_LIBRARY_PATH', '')}", "FAKENECT_PATH": str(dump)}


def raw_from_mm(depth_mm: np.ndarray) -> np.ndarray:
    """The raw 11-bit disparity a Kinect v1 reports for depths in mm (the inverse of the driver's
    DISPARITY_A/B; 0 mm -> RAW_NO_VALUE): what a dump made by fakenect-record holds."""
    z = np.asarray(depth_mm, dtype=np.float64) / 1000.0
    with np.errstate(divide="ignore"):
        raw = np.where(z > 0, (1.0 / np.where(z > 0, z, 1.0) - DISPARITY_B) / DISPARITY_A, RAW_NO_VALUE)
    return np.clip(np.rint(raw), 0, RAW_NO_VALUE).astype(np.uint16)


def write_fakenect_frame(folder: str | os.PathLike, t: float, rgb: np.ndarray | None = None,
                         depth_raw: np.ndarray | None = None, accel_counts: tuple[int, int, int] | None = None,
                         timestamp: int = 0) -> None:
    """Append records to a fakenect dump: a file per record named TYPE-SECONDS-TIMESTAMP-suffix, listed in
    INDEX.txt; r- a binary PPM (one header line, then 640x480x3 bytes), d- a binary PGM (one header line,
    then 640x480 little-endian uint16 raw 11-bit depth, see raw_from_mm), a- a freenect_raw_tilt_state."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lines = []
    if accel_counts is not None:
        name = f"a-{t:.6f}-{timestamp}.dump"
        (folder / name).write_bytes(bytes(_TiltState(*accel_counts, 0, 0)))
        lines.append(name)
    if depth_raw is not None:
        depth_raw = np.ascontiguousarray(depth_raw, dtype="<u2")
        if depth_raw.shape != (HEIGHT, WIDTH):
            raise ValueError(f"fakenect depth: expected ({HEIGHT}, {WIDTH}), got {depth_raw.shape}")
        name = f"d-{t:.6f}-{timestamp}.pgm"
        (folder / name).write_bytes(f"P5 {WIDTH} {HEIGHT} 2047\n".encode() + depth_raw.tobytes())
        lines.append(name)
    if rgb is not None:
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        if rgb.shape != (HEIGHT, WIDTH, 3):
            raise ValueError(f"fakenect colour: expected ({HEIGHT}, {WIDTH}, 3), got {rgb.shape}")
        name = f"r-{t:.6f}-{timestamp}.ppm"
        (folder / name).write_bytes(f"P6 {WIDTH} {HEIGHT} 255\n".encode() + rgb.tobytes())
        lines.append(name)
    with open(folder / "INDEX.txt", "a") as index:
        index.writelines(line + "\n" for line in lines)


def colour_image(shared_data: Path) -> np.ndarray | None:
    """The shared photograph PHOTO letterboxed into 640x480 RGB, or None when ../shared does not have it."""
    import cv2

    bgr = cv2.imread(str(shared_data / "images" / "coco" / PHOTO))
    if bgr is None:
        return None
    scale = min(WIDTH / bgr.shape[1], HEIGHT / bgr.shape[0])
    small = cv2.resize(bgr, (int(bgr.shape[1] * scale), int(bgr.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    out = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    y0, x0 = (HEIGHT - small.shape[0]) // 2, (WIDTH - small.shape[1]) // 2
    out[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = cv2.cvtColor(small, cv2.COLOR_BGR2RGB)
    return out


def make_dump(folder: Path, rgb: np.ndarray, seconds: float) -> np.ndarray:
    """A fakenect dump of `seconds` at 30 Hz: one colour and one depth file (the scene DEPTH_M away, 10 %
    holes), each record a hard link to them under its own timestamped name (fakenect paces by the names),
    accelerometer records ACCEL every tenth frame. Returns the raw depth written."""
    rng = np.random.default_rng(0)
    depth_mm = np.full((HEIGHT, WIDTH), int(DEPTH_M * 1000), np.uint16)
    depth_mm[rng.random(depth_mm.shape) < 0.1] = 0
    raw = raw_from_mm(depth_mm)
    write_fakenect_frame(folder, 1000.0, rgb=rgb, depth_raw=raw, accel_counts=ACCEL)
    first = (folder / "INDEX.txt").read_text().split()
    by_kind = {name[0]: folder / name for name in first}
    lines = list(first)
    for k in range(1, int(seconds * 30)):
        t = 1000.0 + k / 30
        for kind in ("d", "r") + (("a",) if k % 10 == 0 else ()):
            name = f"{kind}-{t:.6f}-{k}{by_kind[kind].suffix}"
            os.link(by_kind[kind], folder / name)
            lines.append(name)
    (folder / "INDEX.txt").write_text("\n".join(lines) + "\n")
    return raw
