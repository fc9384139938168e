"""`physkel bridge vmt`: SteamVR virtual trackers through Virtual Motion Tracker's OSC input (VMT, port
39570 by default). Per frame one OSC bundle with, for each tracker (index 0 hip, 1 chest, 2 left foot,
3 right foot, 4 left knee, 5 right knee, 6 left elbow, 7 right elbow),

    /VMT/Room/Unity  index enable timeoffset  x y z  qx qy qz qw

(int, int 1 = tracker, float 0, floats): VMT's room space in Unity's axes, metres, the floor at y = 0.
When the followed body vanishes every tracker is sent once with enable 0 (disabled)."""
from __future__ import annotations

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder

from physkel.service.bridges import humanoid
from physkel.service.bridges.trackers import TRACKERS, TrackerBridge, tracker_options
from physkel.service.bridges.vmc import message

DEFAULT_TO = "127.0.0.1:39570"
ENABLE_TRACKER, DISABLE = 1, 0


def options(p) -> None:
    tracker_options(p, DEFAULT_TO)


def make(args) -> VMT:
    return VMT.from_args(args)


class VMT(TrackerBridge):
    def __init__(self, target: tuple[str, int], floor: float | None = None, scale: float = 1.0):
        super().__init__(target, floor, scale)
        self.continuity = humanoid.Continuity(len(TRACKERS))
        self.enabled = False

    def send(self, frame, body) -> None:
        pos, rot = self.place(frame, body)
        values = np.concatenate([pos, self.continuity(humanoid.quaternions(rot))], axis=1).tolist()
        bundle = OscBundleBuilder(IMMEDIATELY)
        for index, v in enumerate(values):
            bundle.add_content(message("/VMT/Room/Unity", (index, "i"), (ENABLE_TRACKER, "i"), (0.0, "f"),
                                       *((x, "f") for x in v)))
        self.client.send(bundle.build())
        self.enabled = True

    def lost(self, t: float) -> None:
        if not self.enabled:
            return
        self.continuity.reset()
        bundle = OscBundleBuilder(IMMEDIATELY)
        for index in range(len(TRACKERS)):
            bundle.add_content(message("/VMT/Room/Unity", (index, "i"), (DISABLE, "i"), (0.0, "f"),
                                       *((x, "f") for x in (0, 0, 0, 0, 0, 0, 1.0))))
        self.client.send(bundle.build())
        self.enabled = False
