"""Bridges from physkel's corrected frames to other ecosystems, one module per protocol, each a Zenoh
subscriber of physkel/<sensor>/frames. A module has `options(parser)` (its command-line options) and
either its own `run(config, args)` (a bridge that carries every body, such as ros2) or, for bridges that
follow one body, `make(args)` run by `follow.run`.

`physkel bridge KIND` has one sub-command per entry of BRIDGES; a new bridge is one more entry."""
from __future__ import annotations

import importlib

BRIDGES = {
    "ros2": ("physkel.service.bridges.ros2", "ROS 2 MarkerArray and TF over zenoh-bridge-ros2dds (RViz)"),
    "vmc": ("physkel.service.bridges.vmc", "VMC protocol performer (VSeeFace, Warudo, EVMC4U, Godot VMC)"),
    "vrchat": ("physkel.service.bridges.vrchat", "VRChat OSC trackers (hip, chest, feet, knees, elbows, head)"),
    "vmt": ("physkel.service.bridges.vmt", "SteamVR trackers through Virtual Motion Tracker's OSC input"),
}


def module(kind: str):
    return importlib.import_module(BRIDGES[kind][0])


def runner(kind: str):
    """What runs bridge `kind`: its module's own `run`, else the one-body follower's."""
    mod = module(kind)
    return getattr(mod, "run", None) or importlib.import_module("physkel.service.bridges.follow").run


def add_parsers(kinds, run, common) -> None:
    """One sub-parser per bridge under `kinds` (an argparse sub-parsers object), with the `common`
    options (a function adding them) and the bridge's own; each runs `run`."""
    for kind, (_, text) in BRIDGES.items():
        p = kinds.add_parser(kind, help=text, description=text)
        common(p)
        mod = module(kind)
        if not hasattr(mod, "run"):
            p.add_argument("--body", default="nearest", metavar="nearest|ID",
                           help="which body to follow: the one nearest the sensor, or a body id (default %(default)s)")
        mod.options(p)
        p.set_defaults(run=run, bridge=kind)
