"""`physkel bridge vrchat`: VRChat's OSC trackers (docs.vrchat.com, "OSC Trackers"): per sent frame one OSC
bundle to VRChat (port 9000 by default) with

    /tracking/trackers/N/position  x y z      N = 1 hip, 2 chest, 3 left foot, 4 right foot, 5 left knee,
    /tracking/trackers/N/rotation  x y z          6 right knee, 7 left elbow, 8 right elbow
    /tracking/trackers/head/position, /rotation   (for VRChat to align its tracking space with ours)

as VRChat specifies them: Unity's axes (left-handed, +y up), metres, the floor at y = 0, rotations as Unity
Euler angles in degrees (Z, then X, then Y). At most RATE frames a second of the sensor's time are sent
(a frame less than 1/RATE after the last one sent is left out; counted on the frames' `t`, so what is sent
does not depend on how Zenoh happened to bunch the frames; a replay at speed S > 1 is sent S times as
fast). A body that vanishes is simply no longer sent (VRChat lets its trackers time out)."""
from __future__ import annotations

from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder

from physkel.service.bridges import humanoid
from physkel.service.bridges.trackers import TrackerBridge, tracker_options
from physkel.service.bridges.vmc import message

DEFAULT_TO = "127.0.0.1:9000"
RATE = 60.0       # Hz, the most VRChat is sent
SLACK = 1e-4      # s: frame times are float32 on the wire; a 60 Hz source's frames are all sent


def options(p) -> None:
    tracker_options(p, DEFAULT_TO)


def make(args) -> VRChat:
    return VRChat.from_args(args)


class VRChat(TrackerBridge):
    head = True

    def __init__(self, target: tuple[str, int], floor: float | None = None, scale: float = 1.0):
        super().__init__(target, floor, scale)
        self.last_t: float | None = None
        self.addresses = [str(i + 1) for i in range(8)] + ["head"]

    def send(self, frame, body) -> None:
        t = float(frame.t)
        if self.last_t is not None and self.last_t <= t < self.last_t + 1.0 / RATE - SLACK:
            return                     # too soon after the last frame sent (time going back: a new source)
        self.last_t = t
        pos, rot = self.place(frame, body)
        euler = humanoid.unity_euler(rot)
        bundle = OscBundleBuilder(IMMEDIATELY)
        for a, p, e in zip(self.addresses, pos.tolist(), euler.tolist()):
            bundle.add_content(message(f"/tracking/trackers/{a}/position", *((v, "f") for v in p)))
            bundle.add_content(message(f"/tracking/trackers/{a}/rotation", *((v, "f") for v in e)))
        self.client.send(bundle.build())

    def lost(self, t: float) -> None:
        """Nothing to say: VRChat's trackers time out when they are no longer sent."""
