"""`--source auto`: the first usable live sensor, in order of skeleton quality: OpenNI2 + NiTE2 (the sensor's
own skeleton tracker), then a Kinect v1 through libfreenect with the image tracker (colour + depth), then
a webcam with the image tracker (colour only). The choice and why each earlier one was skipped are
logged; if none can be used, one line says why for each."""
from __future__ import annotations

import logging

log = logging.getLogger("physkel.auto")


def _nite(skipped: list[str]):
    from physkel.drivers import usb

    found = usb.scan()
    cameras = [f for f in found if f.role == "camera"]
    if not any(f.openable for f in cameras):
        seen = "; ".join(f"{f.name}: {'; '.join(f.missing) or f.note}" for f in cameras)
        skipped.append("NiTE2: " + (seen or "no OpenNI2 sensor on the USB bus" + (f" ({found.note})" if found.note else "")))
        return None
    from physkel.drivers.openni2 import NiteSource

    try:
        source = NiteSource()
    except Exception as e:   # noqa: BLE001 - any failure to open means: try the next kind
        skipped.append(f"NiTE2: {e}")
        return None
    if any(f.product == 0x02B0 for f in found):     # a Kinect v1: its accelerometer knows gravity
        source.accelerometer = usb.GravityMonitor(usb.KinectMotor())
    return source


def _freenect(skipped: list[str]):
    from physkel.drivers import freenect

    try:
        devices = freenect.devices()
    except freenect.FreenectError as e:
        skipped.append(f"libfreenect: {e}")
        return None
    if not devices:
        skipped.append("libfreenect: no Kinect v1 found")
        return None
    from physkel.drivers.vision.sources import FreenectSource

    try:
        return FreenectSource(devices[0].index)
    except Exception as e:   # noqa: BLE001
        skipped.append(f"libfreenect + tracker: {e}")
        return None


def _webcam(skipped: list[str]):
    from physkel.drivers.vision.sources import WebcamSource, webcams

    cams = webcams()
    if not cams:
        skipped.append("webcam: no /dev/video* device")
        return None
    for device, _ in cams:
        try:
            return WebcamSource(device)
        except Exception as e:   # noqa: BLE001
            skipped.append(f"webcam {device}: {e}")
    return None


def open_auto():
    """The source auto picks, or ValueError saying why each kind could not be used."""
    skipped: list[str] = []
    for kind, attempt in (("openni2 (NiTE2 skeletons)", _nite), ("freenect (libfreenect + image tracker)", _freenect),
                          ("webcam (image tracker)", _webcam)):
        source = attempt(skipped)
        if source is not None:
            log.info("source auto: chose %s", kind, extra={"event": "source_chosen", "chosen": kind,
                                                             "skipped": skipped})
            return source
    raise ValueError("source auto: no usable live sensor (" + "; ".join(skipped) + "); use --source "
                     "replay:PATH or video:PATH, or `physkel demo` for the bundled sample")
