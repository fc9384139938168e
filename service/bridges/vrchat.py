"""`physkel bridge vrchat`: VRChat's OSC trackers (docs.vrchat.com, "OSC Trackers"): per sent frame one OSC
bundle to VRChat (port 9000 by default) with

    /tracking/trackers/N/position  x y z      N = 1 hip, 2 chest, 3 left foot, 4 right foot, 5 left knee,
    /tracking/trackers/N/rotation  x y z          6 right knee, 7 left elbow, 8 right elbow
    /tracking/trackers/head/position, /rotation   (for VRChat to align its tracking space with ours)

as VRChat specifies them: Unity's axes (left-handed, +y up), metres, the floor at y = 0, rotations as Unity
Euler angles in degrees (Z, then X, then Y). At most RATE frames a second are sent. A body that vanishes
is simply no longer sent (VRChat lets its trackers time out)."""
from __future__ import annotations

import time

from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.udp_client import UDPClient

from physkel.service.bridges import humanoid
from physkel.service.bridges.follow import parse_target
from physkel.service.bridges.trackers import Placement, floor_option, scale_option
from physkel.service.bridges.vmc import message

DEFAULT_TO = "127.0.0.1:9000"
RATE = 60.0       # Hz, the most VRChat is sent


def tracker_options(p, default_to: str) -> None:
    p.add_argument("--to", default=default_to, metavar="HOST:PORT",
                   help="where the OSC input listens (default %(default)s)")
    p.add_argument("--floor", default="auto", metavar="auto|METRES",
                   help="the sensor's height above the floor (default auto: from the lowest ankle of the first frames)")
    p.add_argument("--scale", default="1.0", metavar="FACTOR",
                   help="scale positions about the floor below the sensor (avatar height / your height; default 1)")


def options(p) -> None:
    tracker_options(p, DEFAULT_TO)


def make(args) -> VRChat:
    return VRChat(parse_target(args.to), floor_option(args.floor), scale_option(args.scale))


class VRChat:
    def __init__(self, target: tuple[str, int], floor: float | None = None, scale: float = 1.0):
        self.target = f"{target[0]}:{target[1]}"
        self.client = UDPClient(*target)
        self.floor, self.scale = floor, scale
        self.placements: dict[str, Placement] = {}
        self.next_at = 0.0
        self.addresses = [str(i + 1) for i in range(8)] + ["head"]

    def send(self, frame, body) -> None:
        now = time.monotonic()
        if now < self.next_at:
            return
        self.next_at = max(self.next_at + 1.0 / RATE, now)
        place = self.placements.get(frame.layout)
        if place is None:
            place = self.placements[frame.layout] = Placement(humanoid.skeleton(frame.layout), self.floor,
                                                              self.scale, head=True)
        pos, rot = place(humanoid.pose(place.sk, body.joints, body.orient))
        euler = humanoid.unity_euler(rot)
        bundle = OscBundleBuilder(IMMEDIATELY)
        for a, p, e in zip(self.addresses, pos.tolist(), euler.tolist()):
            bundle.add_content(message(f"/tracking/trackers/{a}/position", *((v, "f") for v in p)))
            bundle.add_content(message(f"/tracking/trackers/{a}/rotation", *((v, "f") for v in e)))
        self.client.send(bundle.build())

    def lost(self, t: float) -> None:
        """Nothing to say: VRChat's trackers time out when they are no longer sent."""
