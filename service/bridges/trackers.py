"""What the tracker bridges (VRChat, VMT) share: their options (--to, --floor, --scale), a base class
holding the UDP client and one tracker placement per layout, and the placements themselves: hip, chest,
feet, knees and elbows, plus the head, each at a joint with the world rotation of the bone it sits on, in
Unity's axes, lifted so that the floor is y = 0 and scaled about the floor point below the sensor."""
from __future__ import annotations

import logging

import numpy as np
from pythonosc.udp_client import UDPClient

from physkel.service.bridges import humanoid
from physkel.service.bridges.follow import parse_target

log = logging.getLogger("physkel.bridge")

# name, humanoid bone whose end joint is the tracker's position, humanoid bone whose rotation it takes
TRACKERS = [("hip", "Hips", "Hips"), ("chest", "Chest", "Chest"),
            ("left_foot", "LeftLowerLeg", "LeftFoot"), ("right_foot", "RightLowerLeg", "RightFoot"),
            ("left_knee", "LeftUpperLeg", "LeftUpperLeg"), ("right_knee", "RightUpperLeg", "RightUpperLeg"),
            ("left_elbow", "LeftUpperArm", "LeftUpperArm"), ("right_elbow", "RightUpperArm", "RightUpperArm")]
HEAD = ("head", "Head", "Head")
FLOOR_FRAMES = 30     # frames of the followed body whose lowest ankle gives the automatic floor


def tracker_options(p, default_to: str) -> None:
    p.add_argument("--to", default=default_to, metavar="HOST:PORT",
                   help="where the OSC input listens (default %(default)s)")
    p.add_argument("--floor", default="auto", metavar="auto|METRES",
                   help="the sensor's height above the floor (default auto: from the lowest ankle of the first frames)")
    p.add_argument("--scale", default="1.0", metavar="FACTOR",
                   help="scale positions about the floor below the sensor (avatar height / your height; default 1)")


def floor_option(text: str) -> float | None:
    """--floor: `auto` (None) or the sensor's height above the floor in metres."""
    if text == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"--floor {text!r}: expected auto or metres (the sensor's height above the floor)") from None
    if not -10.0 <= value <= 10.0:
        raise ValueError(f"--floor {text!r}: expected within -10..10 m")
    return value


def scale_option(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.1 <= value <= 10.0:
        raise ValueError(f"--scale {text!r}: expected a factor within 0.1-10")
    return value


class Placement:
    """Tracker positions (n, 3) and world rotations (n, 3, 3) from a humanoid pose, for one layout."""

    def __init__(self, sk: humanoid.Skeleton, floor: float | None, scale: float, head: bool):
        self.sk, self.scale, self.fixed = sk, scale, floor
        chosen = TRACKERS + ([HEAD] if head else [])
        self.names = [n for n, _, _ in chosen]
        self.joint = np.array([sk.end[sk.index(sk.present(at))] for _, at, _ in chosen], dtype=np.int64)
        self.bone = np.array([sk.index(sk.present(rot)) for _, _, rot in chosen], dtype=np.int64)
        self.ankles = self.joint[2:4]
        self.lows: list[float] = []
        self.floor = floor if floor is not None else 0.0

    def __call__(self, p: humanoid.Pose) -> tuple[np.ndarray, np.ndarray]:
        if self.fixed is None and len(self.lows) < FLOOR_FRAMES:
            self.lows.append(float(p.joints[self.ankles, 1].min()))
            self.floor = -float(np.median(self.lows))
            if len(self.lows) == FLOOR_FRAMES:
                log.info("floor %.3f m below the sensor (lowest ankle, median of %d frames)", self.floor,
                         FLOOR_FRAMES, extra={"event": "floor", "floor": self.floor})
        pos = p.joints[self.joint] + (0.0, self.floor, 0.0)
        return pos * self.scale, p.world[self.bone]


class TrackerBridge:
    """A bridge sending trackers to `target` over UDP; `head` says whether a head tracker is placed too."""

    head = False

    def __init__(self, target: tuple[str, int], floor: float | None = None, scale: float = 1.0):
        self.target = f"{target[0]}:{target[1]}"
        self.client = UDPClient(*target)
        self.floor, self.scale = floor, scale
        self.placements: dict[str, Placement] = {}

    @classmethod
    def from_args(cls, args) -> TrackerBridge:
        return cls(parse_target(args.to), floor_option(args.floor), scale_option(args.scale))

    def place(self, frame, body) -> tuple[np.ndarray, np.ndarray]:
        """Tracker positions and world rotations of `body` (the layout's placement made on first use)."""
        place = self.placements.get(frame.layout)
        if place is None:
            place = self.placements[frame.layout] = Placement(humanoid.skeleton(frame.layout), self.floor,
                                                              self.scale, self.head)
        return place(humanoid.pose(place.sk, body.joints, body.orient))
