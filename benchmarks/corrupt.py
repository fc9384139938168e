"""Corrupt clean Kinect v2 trajectories the way a Kinect fails, with labels of what was corrupted.

Two kinds of change are the sensor's normal noise and do not count as corruption (a frame-joint that has
only these is "clean"):
- jitter on every joint, correlated in time: a stationary AR(1) process per joint and axis with
  coefficient JITTER_PHI and a per-axis standard deviation of 3-8 mm, largest for feet, ankles and hands
  (Otte et al. 2016 found feet and ankles the noisiest);
- breathing bone lengths: every bone's length is scaled by 1 + a sin(2 pi f t + phase), a few percent at
  a fraction of a hertz, drawn per bone; joints below a bone move with it.

Three kinds of event are corruption, each labelled per frame-joint and listed as an Event:
- spike: one joint (head or a limb joint) jumps 10-40 cm in a random direction for 1-3 frames;
- occlusion: an arm (elbow, wrist, hand, hand tip, thumb) or a leg (knee, ankle, foot) either freezes at
  its last pose relative to its shoulder or hip, or collapses toward the body (arm toward SpineMid, leg
  toward SpineBase, reaching 50-90 % of the way within 3 frames), for 0.3-1.5 s;
- swap: the knee, ankle and foot positions of the two legs are exchanged for 0.2-1.0 s.
Events are placed at random, at least GAP frames apart on any one limb (a swap takes both legs), and at
least MARGIN frames from either end of the clip. Their number per kind is Poisson with the kind's rate
per 10 s, at least one. Noise is applied first and events act on the noisy positions, so a frozen limb
repeats a noisy pose exactly and a swap exchanges the legs' noisy positions exactly.

Tracking state: each event's joints are all INFERRED or all TRACKED (a coin flip per event: the sensor's
own flag cannot be trusted), and INFERRED_CLEAN of the clean frame-joints are INFERRED too.

All of this is the default `Mix` (LEGACY, what benchmarks/accuracy.py scores without --sweep); a Mix also
holds what the wide families of benchmarks/sweep.py vary: event rates and sizes, spikes on any joint,
drift occlusions (a limb sliding part of the way toward the torso or the other limb with a smooth onset),
the probability that an event is reported INFERRED (the sensor's honesty), jitter size, noise growing with
distance, and a body that appears only from some frame on.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physkel.dynamics.frames import INFERRED, TRACKED
from physkel.dynamics.layouts import KINECT_V2, Layout

CLEAN, SPIKE, OCCLUSION, SWAP = 0, 1, 2, 3
KIND_NAMES = {SPIKE: "spike", OCCLUSION: "occlusion", SWAP: "swap"}

FPS = 30.0
JITTER_PHI = 0.5                   # AR(1) coefficient per frame at 30 Hz (correlation time ~50 ms)
# Per-axis jitter std in mm, by the first of these parts a joint's name contains (HandTip: "Hand").
JITTER_MM = {"Spine": 3.0, "Neck": 3.0, "Head": 3.0, "Shoulder": 4.0, "Hip": 4.0, "Elbow": 5.0,
             "Knee": 5.0, "Wrist": 6.0, "Hand": 8.0, "Thumb": 8.0, "Ankle": 8.0, "Foot": 8.0}
BREATHING = (0.01, 0.03)           # amplitude range, fraction of the bone length
BREATHING_HZ = (0.1, 0.5)
RATE_PER_10S = {SPIKE: 3.0, OCCLUSION: 2.0, SWAP: 1.0}
SPIKE_M = (0.10, 0.40)
SPIKE_FRAMES = (1, 3)
OCCLUSION_S = (0.3, 1.5)
SWAP_S = (0.2, 1.0)
COLLAPSE = (0.5, 0.9)              # share of the way to the body a collapsed limb goes
COLLAPSE_RAMP = 3                  # frames to get there
INFERRED_CLEAN = 0.03
GAP = 5                            # frames between two events on one limb
MARGIN = 5                         # frames kept clean at either end of a clip
TRIES = 100                        # placement attempts per event before giving up on it


@dataclass(frozen=True)
class Event:
    """One failure: `kind` SPIKE/OCCLUSION/SWAP over frames start..stop-1 of `joints` (layout indices);
    `limbs` it occupies; `mode` "freeze" or "collapse" for an occlusion, else ""; `inferred` whether the
    sensor flagged its joints INFERRED."""
    kind: int
    start: int
    stop: int
    joints: tuple[int, ...]
    limbs: tuple[str, ...]
    mode: str
    inferred: bool


@dataclass
class Corruption:
    """What the simulated sensor reports and what was done to it. `noisy` is the truth with jitter and
    breathing only; `positions` adds the events. `kind` (F, J) is CLEAN or the event kind, `event` (F, J)
    the index into `events` (-1 where clean)."""
    positions: np.ndarray
    state: np.ndarray
    noisy: np.ndarray
    kind: np.ndarray
    event: np.ndarray
    events: list[Event]


def _joints(layout: Layout, *parts: str, side: str = "") -> tuple[int, ...]:
    return tuple(layout.index(p + side) for p in parts)


def limbs(layout: Layout = KINECT_V2) -> dict[str, tuple[int, ...]]:
    """The limbs events occupy: the joints an occlusion of each arm or leg moves, and the axial rest."""
    out = {}
    for side in ("Left", "Right"):
        out["arm" + side] = _joints(layout, "Elbow", "Wrist", "Hand", "HandTip", "Thumb", side=side)
        out["leg" + side] = _joints(layout, "Knee", "Ankle", "Foot", side=side)
    taken = {k for js in out.values() for k in js}
    out["axial"] = tuple(k for k in range(layout.n_joints) if k not in taken)
    return out


def jitter_std(layout: Layout = KINECT_V2) -> np.ndarray:
    """(J,) per-axis jitter standard deviation in metres, by joint name."""
    return np.array([next(mm for part, mm in JITTER_MM.items() if part in name) / 1000.0
                     for name in layout.names])


def ar1_jitter(rng: np.random.Generator, n_frames: int, std: np.ndarray, phi: float = JITTER_PHI) -> np.ndarray:
    """(F, J, 3) stationary AR(1) noise, per-axis standard deviation `std` (J,), started in equilibrium."""
    shocks = rng.standard_normal((n_frames, len(std), 3))
    out = np.empty_like(shocks)
    out[0] = shocks[0]
    scale = np.sqrt(1.0 - phi ** 2)
    for i in range(1, n_frames):
        out[i] = phi * out[i - 1] + scale * shocks[i]
    return out * std[None, :, None]


def breathe(rng: np.random.Generator, positions: np.ndarray, t: np.ndarray, layout: Layout = KINECT_V2) -> np.ndarray:
    """Positions with every bone's length scaled by its own slow sinusoid, rebuilt from the root down."""
    J = layout.n_joints
    amp = rng.uniform(*BREATHING, J)
    freq = rng.uniform(*BREATHING_HZ, J)
    phase = rng.uniform(0.0, 2 * np.pi, J)
    scale = 1.0 + amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None] + phase[None])   # (F, J)
    out = positions.copy()
    for k in layout.subtree(layout.root)[1:]:          # parents before children
        p = layout.parents[k]
        out[:, k] = out[:, p] + scale[:, k, None] * (positions[:, k] - positions[:, p])
    return out


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


class _Placer:
    """Random non-overlapping placement of events on limbs."""

    def __init__(self, rng: np.random.Generator, n_frames: int, limb_names, first: int = 0):
        self.rng, self.n, self.first = rng, n_frames, first
        self.busy = {name: np.zeros(n_frames, bool) for name in limb_names}

    def place(self, length: int, limb_options: list[tuple[str, ...]]) -> tuple[int, tuple[str, ...]] | None:
        """A start frame and the limbs (one of `limb_options`) free for `length` frames, or None."""
        last = self.n - MARGIN - length
        if last < self.first + MARGIN:
            return None
        for _ in range(TRIES):
            start = int(self.rng.integers(self.first + MARGIN, last + 1))
            chosen = limb_options[int(self.rng.integers(len(limb_options)))]
            lo, hi = max(start - GAP, 0), min(start + length + GAP, self.n)
            if not any(self.busy[name][lo:hi].any() for name in chosen):
                for name in chosen:
                    self.busy[name][start:start + length] = True
                return start, chosen
        return None


@dataclass(frozen=True)
class Mix:
    """The parameters of one corruption: rates per second of each event kind (0: none; otherwise at least
    one event is tried), their sizes and durations, how honest the tracking state is, and the noise. The
    defaults are the fixed mix of the module docstring; benchmarks/sweep.py draws a Mix per case from wide
    families (drift occlusions, spikes on any joint, depth-dependent noise, late-appearing bodies)."""
    spike_rate: float = RATE_PER_10S[SPIKE] / 10.0
    spike_m: tuple[float, float] = SPIKE_M
    spike_frames: tuple[int, int] = SPIKE_FRAMES
    spike_joints: tuple[str, ...] = ("Head",) + tuple(part + side for side in ("Left", "Right") for part in (
        "Elbow", "Wrist", "Hand", "Knee", "Ankle", "Foot"))
    occlusion_rate: float = RATE_PER_10S[OCCLUSION] / 10.0
    occlusion_s: tuple[float, float] = OCCLUSION_S
    modes: tuple[tuple[str, float], ...] = (("freeze", 0.5), ("collapse", 0.5))   # (mode, probability)
    collapse: tuple[float, float] = COLLAPSE
    drift: tuple[float, float] = (0.15, 0.35)      # share of the way to the target a drifting limb slides
    drift_onset: tuple[int, int] = (4, 10)         # frames of its smooth onset
    swap_rate: float = RATE_PER_10S[SWAP] / 10.0
    swap_s: tuple[float, float] = SWAP_S
    honesty: float = 0.5           # probability that an event's joints are reported INFERRED
    inferred_clean: float = INFERRED_CLEAN
    jitter_mm: float | None = None  # None: JITTER_MM per joint; else the largest joint's std, others scaled
    depth_noise: bool = False      # noise grows with the body's distance (lateral ~ z, axial ~ z^2)
    first: int = 0                 # the body appears at this frame (nothing is reported before)


LEGACY = Mix()
DEPTH_REF = 2.5    # m: the distance at which the depth-dependent noise has its nominal size
# Occlusion modes: freeze / collapse as above; "drift-torso" slides the limb toward SpineMid (arm) or
# SpineBase (leg), "drift-limb" each of its joints toward the same joint of the other side; both ramp in
# with a smoothstep over the onset frames and snap back at the end (the sensor finds the limb again).
MODES = ("freeze", "collapse", "drift-torso", "drift-limb")


def _noise_scale(mix: Mix, truth: np.ndarray, layout: Layout) -> np.ndarray:
    """(F, J, 3) multipliers of the unit-std AR(1) jitter: per-joint std, optionally depth-dependent."""
    std = jitter_std(layout)
    if mix.jitter_mm is not None:
        std = std / std.max() * mix.jitter_mm / 1000.0
    scale = np.broadcast_to(std[None, :, None], truth.shape).copy()
    if mix.depth_noise:
        z = np.nanmean(truth[:, :, 2], axis=1) / DEPTH_REF          # (F,) body depth / reference
        scale[:, :, :2] *= z[:, None, None]
        scale[:, :, 2] *= (z * z)[:, None]
    return scale


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def corrupt(rng: np.random.Generator, truth: np.ndarray, t: np.ndarray, layout: Layout = KINECT_V2,
            mix: Mix = LEGACY) -> Corruption:
    """Corrupt `truth` (F, J, 3) metres at times `t` (F,) seconds with `mix`; see the module docstring.
    Frames before `mix.first` carry no events (the body is not there yet)."""
    F, J = truth.shape[:2]
    noisy = breathe(rng, truth, t, layout) + ar1_jitter(rng, F, np.ones(J)) * _noise_scale(mix, truth, layout)
    out = noisy.copy()
    kind = np.zeros((F, J), np.int8)
    event = np.full((F, J), -1, np.int32)
    state = np.full((F, J), TRACKED, np.uint8)
    limb = limbs(layout)
    placer = _Placer(rng, F, limb, mix.first)
    duration = (F - mix.first) / FPS
    events: list[Event] = []

    def frames(seconds: tuple[float, float]) -> int:
        return max(1, int(round(rng.uniform(*seconds) * FPS)))

    def record(ev: Event) -> None:
        span = slice(ev.start, ev.stop)
        kind[span, list(ev.joints)] = ev.kind
        event[span, list(ev.joints)] = len(events)
        state[span, list(ev.joints)] = INFERRED if ev.inferred else TRACKED
        events.append(ev)

    def honest() -> bool:
        return bool(rng.random() < mix.honesty)

    left_leg, right_leg = limb["legLeft"], limb["legRight"]
    for _ in range(_count(rng, mix.swap_rate, duration)):
        length = frames(mix.swap_s)
        where = placer.place(length, [("legLeft", "legRight")])
        if where is None:
            continue
        start, chosen = where
        span = slice(start, start + length)
        out[span, list(left_leg)] = noisy[span, list(right_leg)]
        out[span, list(right_leg)] = noisy[span, list(left_leg)]
        record(Event(SWAP, start, start + length, left_leg + right_leg, chosen, "", honest()))

    anchors = {"arm": ("Shoulder", "SpineMid"), "leg": ("Hip", "SpineBase")}
    names, weights = zip(*mix.modes)
    cumulative = np.cumsum(weights) / np.sum(weights)
    for _ in range(_count(rng, mix.occlusion_rate, duration)):
        length = frames(mix.occlusion_s)
        where = placer.place(length, [(name,) for name in limb if name != "axial"])
        if where is None:
            continue
        start, (name,) = where
        part, side = name[:3], name[3:]
        joints = list(limb[name])
        mode = names[min(int(np.searchsorted(cumulative, rng.random(), side="right")), len(names) - 1)]
        span = slice(start, start + length)
        if mode == "freeze":
            root = layout.index(anchors[part][0] + side)
            out[span, joints] = noisy[span, root, None] + (noisy[start - 1, joints] - noisy[start - 1, root])
        elif mode == "collapse":
            target = noisy[span, layout.index(anchors[part][1]), None]
            w = rng.uniform(*mix.collapse) * np.minimum(1.0, np.arange(1, length + 1) / COLLAPSE_RAMP)
            out[span, joints] = (1 - w[:, None, None]) * noisy[span, joints] + w[:, None, None] * target
        else:
            other = "Right" if side == "Left" else "Left"
            if mode == "drift-torso":
                target = noisy[span, layout.index(anchors[part][1]), None]
            else:
                target = noisy[span][:, [layout.index(layout.names[k].replace(side, other)) for k in joints]]
            onset = int(rng.integers(mix.drift_onset[0], mix.drift_onset[1] + 1))
            w = rng.uniform(*mix.drift) * _smoothstep(np.arange(1, length + 1) / onset)
            out[span, joints] = (1 - w[:, None, None]) * noisy[span, joints] + w[:, None, None] * target
        record(Event(OCCLUSION, start, start + length, tuple(joints), (name,), mode, honest()))

    spiky = [layout.index(n) for n in mix.spike_joints]
    limb_of = {k: name for name, js in limb.items() for k in js}
    for _ in range(_count(rng, mix.spike_rate, duration)):
        joint = spiky[int(rng.integers(len(spiky)))]
        length = int(rng.integers(mix.spike_frames[0], mix.spike_frames[1] + 1))
        where = placer.place(length, [(limb_of[joint],)])
        if where is None:
            continue
        start, chosen = where
        out[start:start + length, joint] += rng.uniform(*mix.spike_m) * _random_unit(rng)
        record(Event(SPIKE, start, start + length, (joint,), chosen, "", honest()))

    clean = kind == CLEAN
    state[clean & (rng.random((F, J)) < mix.inferred_clean)] = INFERRED
    return Corruption(out, state, noisy, kind, event, events)


def _count(rng: np.random.Generator, rate: float, duration: float) -> int:
    """How many events to try to place at `rate` per second in `duration` seconds (at least one if rate > 0)."""
    return max(1, int(rng.poisson(rate * duration))) if rate > 0 else 0
