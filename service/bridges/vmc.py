"""`physkel bridge vmc`: a VMC protocol Performer. Per frame, one OSC bundle to the Marionette (VSeeFace,
Warudo, EVMC4U in Unity, Godot's VMC tracker; port 39539 by default):

    /VMC/Ext/Root/Pos  "root" 0 0 0  0 0 0 1           (the avatar's root stays where the app put it)
    /VMC/Ext/Bone/Pos  name px py pz qx qy qz qw       per Unity HumanBodyBones bone the layout has
    /VMC/Ext/OK        1 3 0 1                          loaded, calibrated, normal mode, tracking
    /VMC/Ext/T         t                                the sensor frame's time, seconds

Bone rotations are local to the parent bone, relative to the T-pose with identity rest rotations (a VRM's
normalised bones), in Unity's axes (service/bridges/humanoid.py); positions are the bone's origin in its
parent's frame, the hips' in the world (the sensor's origin, Unity axes). When the followed body vanishes
the bundle is `/VMC/Ext/OK 0 0 0 0` and `/VMC/Ext/T` alone: no model pose is being sent.
"""
from __future__ import annotations

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.udp_client import UDPClient

from physkel.service.bridges import humanoid
from physkel.service.bridges.follow import parse_target

DEFAULT_TO = "127.0.0.1:39539"


def options(p) -> None:
    p.add_argument("--to", default=DEFAULT_TO, metavar="HOST:PORT",
                   help="the Marionette's OSC address (default %(default)s)")
    p.add_argument("--mirror", action="store_true", help="move the avatar as a mirror image (left and right "
                                                         "exchanged)")


def make(args) -> VMC:
    return VMC(parse_target(args.to), args.mirror)


def message(address: str, *args: tuple[object, str]):
    m = OscMessageBuilder(address)
    for value, kind in args:
        m.add_arg(value, kind)
    return m.build()


class VMC:
    def __init__(self, target: tuple[str, int], mirror: bool = False):
        self.target = f"{target[0]}:{target[1]}"
        self.client = UDPClient(*target)
        self.mirror = mirror
        self.skeletons: dict[str, humanoid.Skeleton] = {}
        self.continuity: dict[str, humanoid.Continuity] = {}
        self.root = message("/VMC/Ext/Root/Pos", ("root", "s"), *((v, "f") for v in (0, 0, 0, 0, 0, 0, 1.0)))

    def send(self, frame, body) -> None:
        sk = self.skeletons.get(frame.layout)
        if sk is None:
            sk = self.skeletons[frame.layout] = humanoid.skeleton(frame.layout)
            self.continuity[frame.layout] = humanoid.Continuity(len(sk.names))
        p = humanoid.pose(sk, body.joints, body.orient, self.mirror)
        q = self.continuity[frame.layout](humanoid.quaternions(p.local))
        values = np.concatenate([humanoid.local_positions(sk, p), q], axis=1).tolist()
        bundle = OscBundleBuilder(IMMEDIATELY)
        bundle.add_content(self.root)
        for name, v in zip(sk.names, values):
            bundle.add_content(message("/VMC/Ext/Bone/Pos", (name, "s"), *((x, "f") for x in v)))
        bundle.add_content(message("/VMC/Ext/OK", (1, "i"), (3, "i"), (0, "i"), (1, "i")))
        bundle.add_content(message("/VMC/Ext/T", (float(frame.t), "f")))
        self.client.send(bundle.build())

    def lost(self, t: float) -> None:
        for c in self.continuity.values():
            c.reset()
        bundle = OscBundleBuilder(IMMEDIATELY)
        bundle.add_content(message("/VMC/Ext/OK", (0, "i"), (0, "i"), (0, "i"), (0, "i")))
        bundle.add_content(message("/VMC/Ext/T", (float(t), "f")))
        self.client.send(bundle.build())
