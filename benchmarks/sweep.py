"""The accuracy sweep (`benchmarks/accuracy.py --sweep`): corruption drawn per case from wide families, a
tune half and a held-out half of clips and families, medians and worst deciles per family.

Why: a fixed corruption mix on fixed clips can be tuned to; what a user meets is not that mix. Every case
here draws its own parameters (benchmarks/corrupt.py `Mix`) from its family's ranges with a seeded
generator: spike rate 0.1-4 /s on any of the 25 joints (hand tips and thumbs too), spike size 5-60 cm for
1-3 frames; freeze, collapse and drift occlusions of 0.2-2 s (drift: the limb slides 15-35 % of the way
toward the torso or the other limb, smooth onset over 4-10 frames); leg swaps of 0.1-2 s; jitter 2-10 mm
(the largest joints'; the others in proportion) growing with distance, lateral as z and axial as z^2 from
2.5 m; the body 1.2-4.5 m from the sensor; a window of 2-60 s cut from the clip (capped by the clip: the
longest shared clip is 23 s); in some families the body appears only after 0.3-3 s (frames with nobody
before); the sensor reports an event's joints INFERRED with a probability (its honesty) drawn 0-1 per case,
and 0-10 % of clean joints INFERRED.

Families come in pairs that differ in one respect (spike rate, where spikes land, freeze vs collapse,
drift target, swap length, short-with-entry vs long mixes). One member of each pair is in the tune half,
the other in the held-out half (by crc32 of the pair's name), so each half sees every kind of failure but
never the other half's parameter ranges; the clips are split too (CLIPS_TUNE / CLIPS_HELDOUT, one long clip
and one dance in each). Tune on `--split tune`; report both.

Methods are run in-process exactly as `physkel correct` runs them (the default configuration through
service.config.online_settings / settings, then dynamics.online.Pipeline.run or
dynamics.offline.correct_recording); `check_cli` proves it on one case against the real command.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmarks.accuracy import (BODY, DCUTOFF, TUNE, clip_paths, corrected, labelled_interpolation, make_case,
                                 place_in_camera, truth_glitches, tune_one_euro)
from benchmarks.corrupt import FPS, KIND_NAMES, SPIKE, Corruption, Mix, corrupt
from benchmarks.filters import HOLT_PRESETS, holt, one_euro
from benchmarks.scoring import score_case, summarize
from physkel.drivers.files import read_recording
from physkel.dynamics.frames import NOT_TRACKED, Body, CorrectedBody, CorrectedFrame, Frame, Recording
from physkel.dynamics.layouts import KINECT_V2

CLIPS_TUNE = ("01_01", "05_01", "05_15", "07_03", "07_06", "10_02", "16_15")
CLIPS_HELDOUT = ("08_08", "13_14", "16_31", "60_10", "131_01", "131_02")
ALL_JOINTS = np.arange(KINECT_V2.n_joints)
SENSOR = "sweep"
MIN_DEPTH = 0.8           # m: a body is pushed back so that no joint is nearer the sensor than this
EXTREMITIES = tuple(p + s for s in ("Left", "Right") for p in ("Wrist", "Hand", "HandTip", "Thumb", "Ankle", "Foot"))
CORE = tuple(n for n in KINECT_V2.names if n not in EXTREMITIES)
SPIKE_M = (0.05, 0.60)
OCCLUSION_S = (0.2, 2.0)
OCCLUSION_RATE = (0.05, 0.5)
SWAP_RATE = (0.05, 0.4)
SPIKE_RATE = (0.1, 4.0)
NONE = dict(spike_rate=0.0, occlusion_rate=0.0, swap_rate=0.0)
ALL_MODES = (("freeze", 1.0), ("collapse", 1.0), ("drift-torso", 1.0), ("drift-limb", 1.0))


@dataclass(frozen=True)
class Family:
    """A corruption family: `ranges` of Mix fields (a (lo, hi) pair is drawn per case, log-uniform for
    rates, uniform otherwise; anything else is taken as it is), the window length in seconds, and the
    probability that the body enters mid-clip."""
    name: str
    pair: str
    ranges: dict
    duration: tuple[float, float] = (2.0, 60.0)
    enter: float = 0.25


FAMILIES = (
    Family("spikes-sparse", "spike rate", {**NONE, "spike_rate": (0.1, 1.0)}),
    Family("spikes-dense", "spike rate", {**NONE, "spike_rate": (1.0, 4.0)}),
    Family("spikes-extremities", "spike place", {**NONE, "spike_rate": SPIKE_RATE, "spike_joints": EXTREMITIES}),
    Family("spikes-core", "spike place", {**NONE, "spike_rate": SPIKE_RATE, "spike_joints": CORE}),
    Family("freeze", "occlusion mode", {**NONE, "occlusion_rate": OCCLUSION_RATE, "modes": (("freeze", 1.0),)}),
    Family("collapse", "occlusion mode", {**NONE, "occlusion_rate": OCCLUSION_RATE,
                                          "modes": (("collapse", 1.0),)}),
    Family("drift-torso", "drift target", {**NONE, "occlusion_rate": OCCLUSION_RATE,
                                           "modes": (("drift-torso", 1.0),)}),
    Family("drift-limb", "drift target", {**NONE, "occlusion_rate": OCCLUSION_RATE,
                                          "modes": (("drift-limb", 1.0),)}),
    Family("swaps-short", "swap length", {**NONE, "swap_rate": SWAP_RATE, "swap_s": (0.1, 0.5)}),
    Family("swaps-long", "swap length", {**NONE, "swap_rate": SWAP_RATE, "swap_s": (0.5, 2.0)}),
    Family("mixed-entering", "mixed", {"spike_rate": SPIKE_RATE, "occlusion_rate": OCCLUSION_RATE,
                                       "swap_rate": SWAP_RATE, "swap_s": (0.1, 2.0), "modes": ALL_MODES},
           duration=(2.0, 9.0), enter=1.0),
    Family("mixed-long", "mixed", {"spike_rate": SPIKE_RATE, "occlusion_rate": OCCLUSION_RATE,
                                   "swap_rate": SWAP_RATE, "swap_s": (0.1, 2.0), "modes": ALL_MODES},
           duration=(15.0, 60.0), enter=0.0),
)
COMMON = {"spike_m": SPIKE_M, "spike_joints": KINECT_V2.names, "occlusion_s": OCCLUSION_S, "collapse": (0.5, 0.9),
          "drift": (0.15, 0.35), "drift_onset": (4, 10), "honesty": (0.0, 1.0), "inferred_clean": (0.0, 0.1),
          "jitter_mm": (2.0, 10.0), "depth_noise": True}
DISTANCE = (1.2, 4.5)
ENTER_S = (0.3, 3.0)
LOG_DRAWN = {"spike_rate", "occlusion_rate", "swap_rate"}


def half_of(family: Family) -> str:
    """Which half (tune or heldout) `family` is in: its pair's first member is tuned on when crc32(pair) is even."""
    members = [f.name for f in FAMILIES if f.pair == family.pair]
    first_tunes = zlib.crc32(family.pair.encode()) % 2 == 0
    return "tune" if (members.index(family.name) == 0) == first_tunes else "heldout"


def families(split: str) -> list[Family]:
    return [f for f in FAMILIES if split == "all" or half_of(f) == split]


@dataclass
class SweepCase:
    """One drawn case: a window of a clip, placed, corrupted by `mix`; the body is absent before
    `mix.first`. `ignore` marks frames left out of every score (absent, or the truth glitches)."""
    family: str
    index: int
    half: str
    clip: str
    start_s: float
    distance: float
    t: np.ndarray
    truth: np.ndarray
    corruption: Corruption
    ignore: np.ndarray
    mix: Mix

    @property
    def label(self) -> str:
        m = self.mix
        return (f"{self.family}#{self.index} {self.clip} {self.start_s:.1f}+{len(self.t) / FPS:.1f} s, "
                f"{self.distance:.1f} m, jitter {m.jitter_mm:.0f} mm, honesty {m.honesty:.2f}"
                + (f", enters at {m.first / FPS:.1f} s" if m.first else "")
                + (f", spikes {m.spike_rate:.2f}/s" if m.spike_rate else "")
                + (f", occl {m.occlusion_rate:.2f}/s" if m.occlusion_rate else "")
                + (f", swaps {m.swap_rate:.2f}/s" if m.swap_rate else ""))

    def recording(self) -> Recording:
        """The corrupted window as a sensor recording: no body before `mix.first`."""
        c, first = self.corruption, self.mix.first
        frames = [Frame(float(tk), ()) for tk in self.t[:first]]
        frames += [Frame(float(tk), (Body(BODY, p, s),)) for tk, p, s in
                   zip(self.t[first:], c.positions[first:], c.state[first:])]
        return Recording(KINECT_V2.name, self.label, frames, sensor=SENSOR)


def draw_mix(rng: np.random.Generator, family: Family) -> dict:
    """Mix fields for one case of `family`."""
    out = {}
    for name, spec in {**COMMON, **family.ranges}.items():
        pair = isinstance(spec, tuple) and len(spec) == 2 and all(isinstance(v, float) for v in spec)
        if pair and name in LOG_DRAWN:
            out[name] = float(np.exp(rng.uniform(np.log(spec[0]), np.log(spec[1]))))
        elif pair and name not in ("spike_m", "occlusion_s", "collapse", "drift", "swap_s"):
            out[name] = float(rng.uniform(*spec))     # a per-case scalar; the others stay per-event ranges
        else:
            out[name] = spec
    return out


class Truths:
    """The shared clips, read once: clip -> (t, positions)."""

    def __init__(self):
        self.paths = clip_paths()
        self._cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def get(self, clip: str) -> tuple[np.ndarray, np.ndarray]:
        if clip not in self._cache:
            t, positions, _, _ = read_recording(self.paths[clip]).single_body_columns()
            self._cache[clip] = (t, positions)
        return self._cache[clip]


def make_sweep_case(truths: Truths, family: Family, index: int, seed: int = 0) -> SweepCase:
    """Case `index` of `family`: its clip (cycling through its half's clips), window, placement and mix,
    all from one generator seeded by (seed, family, index)."""
    half = half_of(family)
    clips = CLIPS_TUNE if half == "tune" else CLIPS_HELDOUT
    clip = clips[(index + zlib.crc32(family.name.encode())) % len(clips)]
    rng = np.random.default_rng([seed, zlib.crc32(family.name.encode()), index])
    t_all, p_all = truths.get(clip)
    total = len(t_all)
    want = float(np.exp(rng.uniform(*np.log(family.duration))))
    n = min(total, max(int(round(want * FPS)), int(2 * FPS)))
    start = int(rng.integers(0, total - n + 1))
    distance = float(rng.uniform(*DISTANCE))
    truth = place_in_camera(p_all[start:start + n], distance)
    truth[..., 2] += max(0.0, MIN_DEPTH - float(np.nanmin(truth[..., 2])))
    t = t_all[start:start + n] - t_all[start]
    fields = draw_mix(rng, family)
    first = 0
    if rng.random() < family.enter:
        first = int(round(rng.uniform(ENTER_S[0], min(ENTER_S[1], 0.5 * n / FPS)) * FPS))
    mix = Mix(**fields, first=first)
    c = corrupt(rng, truth, t, KINECT_V2, mix)
    c.positions[:first] = np.nan
    c.state[:first] = NOT_TRACKED
    ignore = truth_glitches(truth, t)
    ignore[:first] = True
    return SweepCase(family.name, index, half, clip, float(t_all[start]), float(np.nanmean(truth[:, 0, 2])),
                     t, truth, c, ignore, mix)


# ---------------------------------------------------------------- methods

@dataclass
class Runners:
    """How physkel is run: the settings `physkel correct` would use with the default configuration,
    with the benchmark's overrides on top."""
    online: object
    offline: object
    one_euro: tuple[float, float]
    methods: tuple[str, ...]

    def run(self, case: SweepCase) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
        """Method name -> (joints (F, J, 3), REPAIRED flags or None)."""
        pos, state = case.corruption.positions, case.corruption.state
        out = {"raw": (pos, None)}
        for preset, params in HOLT_PRESETS.items():
            out[f"Holt {preset}"] = (holt(pos, state, params), None)
        out["1-euro"] = (one_euro(pos, case.t, *self.one_euro, DCUTOFF), None)
        out["oracle"] = (labelled_interpolation(case), None)
        if "online" in self.methods:
            out["online"] = corrected(run_online(case.recording(), self.online), KINECT_V2.n_joints)
        if "offline" in self.methods:
            out["offline"] = corrected(run_offline(case.recording(), self.offline), KINECT_V2.n_joints)
        return out


FILTERS = tuple(f"Holt {p}" for p in HOLT_PRESETS) + ("1-euro",)


def run_online(rec: Recording, settings) -> list[CorrectedFrame]:
    """What `physkel correct --mode online` computes: service/batch.py's correct_frames itself."""
    from physkel.service.batch import correct_frames
    return correct_frames(rec, "online", settings)[0]


def run_offline(rec: Recording, settings) -> list[CorrectedFrame]:
    """What `physkel correct --mode offline` computes: service/batch.py's correct_frames itself."""
    from physkel.service.batch import correct_frames
    return correct_frames(rec, "offline", settings)[0]


def correct_settings(online_overrides: dict, offline_overrides: dict) -> tuple[object, object]:
    """(OnlineSettings, Settings) as `physkel correct` builds them from the default configuration, with
    `overrides` ({field: value}) on top."""
    from physkel.service.config import load, online_settings, settings
    config = load()
    online, offline = online_settings(config), settings(config)
    for base, overrides, what in ((online, online_overrides, "--setting"), (offline, offline_overrides,
                                                                            "--offline-setting")):
        unknown = set(overrides) - {f.name for f in dataclasses.fields(base)}
        if unknown:
            raise SystemExit(f"{what}: {type(base).__name__} has no field {', '.join(sorted(unknown))}")
    return dataclasses.replace(online, **online_overrides), dataclasses.replace(offline, **offline_overrides)


def runners(online_overrides: dict, offline_overrides: dict, methods: tuple[str, ...]) -> Runners:
    online, offline = correct_settings(online_overrides, offline_overrides)
    paths = clip_paths()
    legacy = [make_case(c, paths[c], 0) for c in TUNE]
    mincutoff, beta, _ = tune_one_euro(legacy)
    return Runners(online, offline, (mincutoff, beta), methods)


# ---------------------------------------------------------------- metrics

# metric -> (summary key or rule, whether larger is better)
METRICS = {"all": False, "vs_best": False, "spike": False, "swap": False, "occlusion": False, "spike_recall": True,
           "clean_mm": False, "false_flags": False}
TARGETS = {"all": 0.60, "vs_best": 0.60, "spike": 0.15, "swap": 0.30, "occlusion": 0.70, "spike_recall": 0.95,
           "clean_mm": 2.0, "false_flags": 1.0}
GROUPS = {"head/neck": ("Head", "Neck"), "spine": ("SpineBase", "SpineMid", "SpineShoulder"),
          "shoulders": ("ShoulderLeft", "ShoulderRight"), "elbows": ("ElbowLeft", "ElbowRight"),
          "wrists": ("WristLeft", "WristRight"), "hands": ("HandLeft", "HandRight"),
          "tips+thumbs": ("HandTipLeft", "HandTipRight", "ThumbLeft", "ThumbRight"),
          "hips": ("HipLeft", "HipRight"), "knees": ("KneeLeft", "KneeRight"),
          "ankles": ("AnkleLeft", "AnkleRight"), "feet": ("FootLeft", "FootRight")}
GROUP_OF = {KINECT_V2.index(n): g for g, names in GROUPS.items() for n in names}


def case_metrics(s: dict, raw: dict) -> dict[str, float]:
    """One case's metrics of a method (its summary `s`) against raw's: ratios of MPJPE on corrupted
    frame-joints, spike event recall, clean-frame MPJPE minus raw's (mm), calm-frame false flags (%)."""
    out = {k: s[f"{k}_mpjpe"] / raw[f"{k}_mpjpe"] if np.isfinite(raw[f"{k}_mpjpe"]) else float("nan")
           for k in ("all", *KIND_NAMES.values())}
    out["all_mm"] = s["all_mpjpe"]
    out["clean_mm"] = s["clean_mpjpe"] - raw["clean_mpjpe"]
    out["spike_recall"] = s.get("spike_event_recall", float("nan"))
    out["false_flags"] = s.get("false_flags", float("nan"))
    return out


@dataclass
class CaseResult:
    family: str
    index: int
    half: str
    label: str
    frames: int
    events: dict
    metrics: dict                    # method -> case_metrics
    scores: dict = field(repr=False)  # method -> CaseScore
    spike_hits: list = field(default_factory=list)   # (method, spiked joint, size m, detected)
    seconds: dict = field(default_factory=dict)


def evaluate_case(case: SweepCase, run: Runners) -> CaseResult:
    t0 = time.perf_counter()
    outputs = run.run(case)
    seconds = {"all": time.perf_counter() - t0}
    scores = {name: score_case(case.truth, joints, case.corruption, case.ignore, flags, ALL_JOINTS)
              for name, (joints, flags) in outputs.items()}
    summaries = {name: summarize([s]) for name, s in scores.items()}
    metrics = {name: case_metrics(s, summaries["raw"]) for name, s in summaries.items()}
    best = min(summaries[f]["all_mpjpe"] for f in FILTERS)
    for m in metrics.values():
        m["vs_best"] = m["all_mm"] / best if best > 0 else float("nan")
    c = case.corruption

    def size(ev) -> float:
        k = ev.joints[0]
        return float(np.linalg.norm(c.positions[ev.start, k] - c.noisy[ev.start, k]))
    hits = [(name, ev.joints[0], size(ev), hit) for name, s in scores.items() if s.flags
            for ev, (kind, hit) in zip(s.events, s.detected) if kind == SPIKE]
    events = {n: sum(ev.kind == k for ev in case.corruption.events) for k, n in KIND_NAMES.items()}
    return CaseResult(case.family, case.index, case.half, case.label, int((~case.ignore).sum()), events, metrics,
                      scores, hits, seconds)


_WORKER: dict = {}


def _init_worker(run: Runners, seed: int) -> None:
    _WORKER.update(run=run, seed=seed, truths=Truths())


def _work(job: tuple[str, int]) -> CaseResult:
    family = next(f for f in FAMILIES if f.name == job[0])
    return evaluate_case(make_sweep_case(_WORKER["truths"], family, job[1], _WORKER["seed"]), _WORKER["run"])


def run_cases(jobs: list[tuple[str, int]], run: Runners, seed: int, workers: int) -> list[CaseResult]:
    if workers <= 1:
        _init_worker(run, seed)
        return [_work(j) for j in jobs]
    with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(run, seed)) as pool:
        return list(pool.map(_work, jobs, chunksize=2))


def _stat(values: list[float], better_high: bool) -> tuple[float, float]:
    """(median, worst decile) of the finite values: the 10th percentile if larger is better, else the 90th."""
    v = np.array([x for x in values if np.isfinite(x)])
    if not len(v):
        return float("nan"), float("nan")
    return float(np.median(v)), float(np.percentile(v, 10 if better_high else 90))


SIZE_BINS = ("5-15 cm", "15-30 cm", "30-60 cm")


def _size_bin(size: float) -> str:
    return SIZE_BINS[0] if size < 0.15 else SIZE_BINS[1] if size < 0.30 else SIZE_BINS[2]


def _recall(hits: list[tuple[str, bool]], keys) -> dict:
    """{key: {events, recall}} from (key, detected) pairs."""
    return {key: {"events": sum(1 for k, _ in hits if k == key),
                  "recall": float(np.mean([h for k, h in hits if k == key])) if any(k == key for k, _ in hits)
                  else float("nan")} for key in keys}


def aggregate(results: list[CaseResult], methods: tuple[str, ...]) -> dict:
    """Per half: per family and method each metric's median and worst decile and the worst case (largest
    all-corrupted ratio online, else offline); the median over families of the family medians; pooled
    numbers (every frame-joint of the half weighing the same); spike event recall per joint group."""
    out = {}
    shown = [m for m in ("online", "offline") if m in methods]
    for half in ("tune", "heldout"):
        mine = [r for r in results if r.half == half]
        if not mine:
            continue
        fams = {}
        for name in dict.fromkeys(r.family for r in mine):
            rs = [r for r in mine if r.family == name]
            entry = {"cases": len(rs), "frames": sum(r.frames for r in rs),
                     "events": {k: sum(r.events[k] for r in rs) for k in KIND_NAMES.values()}}
            for method in [*shown, "oracle", *FILTERS]:
                entry[method] = {k: dict(zip(("median", "worst_decile"), _stat([r.metrics[method][k] for r in rs], hi)))
                                 for k, hi in METRICS.items()}
            best = min(FILTERS, key=lambda f: np.nan_to_num(entry[f]["all"]["median"], nan=np.inf))
            entry["best_filter"] = {"name": best, **entry[best]}
            for f in FILTERS:
                del entry[f]
            key = shown[0] if shown else "oracle"
            worst = max(rs, key=lambda r: np.nan_to_num(r.metrics[key]["all"], nan=-1.0))
            entry["worst_case"] = {"label": worst.label, "method": key,
                                   **{k: worst.metrics[key][k] for k in ("all", "all_mm")}}
            fams[name] = entry
        summary = {}
        for method in [*shown, "oracle", "best_filter"]:
            summary[method] = {k: float(np.nanmedian([f[method][k]["median"] for f in fams.values()]))
                               if any(np.isfinite(f[method][k]["median"]) for f in fams.values()) else float("nan")
                               for k in METRICS}
        pooled = {}
        raw = summarize([r.scores["raw"] for r in mine])
        for method in [*shown, "oracle", *FILTERS]:
            pooled[method] = case_metrics(summarize([r.scores[method] for r in mine]), raw)
        best = min(pooled[f]["all_mm"] for f in FILTERS)
        for m in pooled.values():
            m["vs_best"] = m["all_mm"] / best
        pooled["raw"] = {"all_mm": raw["all_mpjpe"], "clean_mpjpe": raw["clean_mpjpe"]}
        groups, joints, sizes = {}, {}, {}
        for method in shown:
            hits = [(k, size, h) for r in mine for m, k, size, h in r.spike_hits if m == method]
            groups[method] = _recall([(GROUP_OF[k], h) for k, _, h in hits], GROUPS)
            joints[method] = _recall([(KINECT_V2.names[k], h) for k, _, h in hits], KINECT_V2.names)
            sizes[method] = _recall([(_size_bin(size), h) for _, size, h in hits], SIZE_BINS)
        out[half] = {"families": fams, "median_over_families": summary, "pooled": pooled,
                     "spike_recall_by_group": groups, "spike_recall_by_joint": joints,
                     "spike_recall_by_size": sizes, "cases": len(mine),
                     "frames": sum(r.frames for r in mine)}
    return out


# ---------------------------------------------------------------- the CLI check

def check_cli(case: SweepCase, run: Runners) -> dict[str, float]:
    """Write `case` as a physkel recording, run `python -m physkel correct` on it in both modes and the
    in-process runners on the same file as read back; max |difference| of the corrected joints (mm) per mode.
    Only valid with no --setting overrides (the command uses the default configuration)."""
    from physkel.service.batch import read_input
    from physkel.service.config import load
    from physkel.service.recording import RecordingWriter, read_physkel_recording

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "case.physkel"
        rec = case.recording()
        with RecordingWriter(src, rec.layout, rec.sensor, case.label, load()) as w:
            for i, f in enumerate(rec.frames):
                bodies = tuple(CorrectedBody(b.id, np.nan_to_num(b.positions).astype(np.float32),
                                             b.positions.astype(np.float32), np.zeros(len(b.state), np.uint8),
                                             np.zeros(len(b.state), np.float32), b.state) for b in f.bodies)
                w.write(CorrectedFrame(i, f.t, rec.layout, rec.sensor, bodies), [b.state for b in f.bodies])
        again = read_input(str(src))
        for mode, fn, settings in (("online", run_online, run.online), ("offline", run_offline, run.offline)):
            dst = Path(tmp) / f"{mode}.physkel"
            env = {**os.environ, "PYTHONWARNINGS": "ignore"}
            done = subprocess.run([sys.executable, "-m", "physkel", "correct", str(src), "-o", str(dst), "--mode",
                                   mode], capture_output=True, text=True, env=env)
            if done.returncode:
                last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
                raise SystemExit(f"CLI check: `physkel correct --mode {mode}` failed: {last}")
            _, cli = read_physkel_recording(dst)
            mine = fn(again, settings)
            a, _ = corrected(cli, KINECT_V2.n_joints)
            b, _ = corrected(mine, KINECT_V2.n_joints)
            b = b.astype(np.float32).astype(np.float64)
            both = np.isfinite(a) & np.isfinite(b)
            same_missing = bool((np.isfinite(a) == np.isfinite(b)).all())
            out[mode] = float(1000.0 * np.abs(a[both] - b[both]).max()) if same_missing else float("inf")
    return out


# ---------------------------------------------------------------- the report

SHORT = {"all": "all", "vs_best": "all/bestF", "spike": "spike", "spike_recall": "spkR", "swap": "swap",
         "occlusion": "occl", "clean_mm": "clean+mm", "false_flags": "FF%"}


def _fmt(v: float, metric: str) -> str:
    if not np.isfinite(v):
        return "-"
    return f"{v:+.1f}" if metric == "clean_mm" else f"{v:.1f}" if metric == "false_flags" else f"{v:.2f}"


def _miss(v: float, metric: str) -> bool:
    if not np.isfinite(v):
        return False
    return v < TARGETS[metric] if METRICS[metric] else v > TARGETS[metric]


def _cell(v: float, metric: str, judged: bool) -> str:
    return _fmt(v, metric) + ("!" if judged and _miss(v, metric) else " ")


def report(agg: dict, methods: tuple[str, ...]) -> list[str]:
    """The printed report: per half and method a table of families (median / worst decile of each
    metric, '!' where the median misses the issue's target), the median over families, the pooled row,
    the oracle and best filter per family, spike recall per joint group and the worst case per family."""
    lines = []
    shown = [m for m in ("online", "offline") if m in methods]
    cols = list(METRICS)
    head = f"{'family':<20}{'cases':>6} " + "".join(f"{SHORT[k]:>15}" for k in cols)
    for half, h in agg.items():
        lines.append("")
        lines.append(f"=== {half} half: {h['cases']} cases, {h['frames']} scored frames; families: "
                     + ", ".join(h["families"]))
        for method in [*shown, "oracle", "best_filter"]:
            lines.append(f"--- {method}: ratio to raw on corrupted frame-joints (all, all vs the best filter's mm, "
                         "spike, swap, occl), spike event recall, clean-frame error minus raw's (mm), calm-frame "
                         "false flags (%); median / worst decile over cases")
            lines.append(head)
            for name, f in h["families"].items():
                m = f[method]
                label = name if method != "best_filter" else f"{name} ({m['name'][:10]})"
                cells = "".join(f"{_cell(m[k]['median'], k, method in shown) + '/' + _fmt(m[k]['worst_decile'], k):>15}"
                                for k in cols)
                lines.append(f"{label[:20]:<20}{f['cases']:>6} {cells}")
            s = h["median_over_families"][method]
            lines.append(f"{'median of families':<26} " + "".join(
                f"{_cell(s[k], k, method in shown):>15}" for k in cols))
            if method != "best_filter":
                p = h["pooled"][method]
                lines.append(f"{'pooled (frame-joints)':<26} " + "".join(f"{_fmt(p[k], k) + ' ':>15}" for k in cols)
                             + f"   all {p['all_mm']:.1f} mm vs raw {h['pooled']['raw']['all_mm']:.1f}")
        lines.append(f"{'targets':<26} " + "".join(
            f"{('>=' if METRICS[k] else '<=') + _fmt(TARGETS[k], k) + ' ':>15}" for k in cols))
        for method in shown:
            for what in ("group", "size"):
                g = h[f"spike_recall_by_{what}"][method]
                lines.append(f"spike event recall by {'joint group' if what == 'group' else what}, {method}: "
                             + ", ".join(f"{name} {_fmt(v['recall'], 'spike_recall')} ({v['events']})"
                                         for name, v in g.items()))
        for name, f in h["families"].items():
            w = f["worst_case"]
            lines.append(f"worst {name}: {w['label']}: {w['method']} all {w['all']:.2f} of raw ({w['all_mm']:.0f} mm)")
    if len(agg) == 2:
        lines.append("")
        tune, held = agg["tune"]["median_over_families"], agg["heldout"]["median_over_families"]
        lines.append("gap held-out minus tune, median of families: " + "; ".join(
            f"{method} " + ", ".join(f"{SHORT[k]} {held[method][k] - tune[method][k]:+.2f}" for k in cols)
            for method in shown))
    return lines


def compare(agg: dict, before: dict, methods: tuple[str, ...]) -> list[str]:
    """Lines of this run's numbers minus those of an earlier run's JSON (`before`, its "halves"): per half
    and method the median over families, then each family's median; '+' is worse for every metric but
    recall. Families or metrics missing from either run are left out."""
    lines = ["", "=== change against --compare (this run minus that one; medians)"]
    for half, h in agg.items():
        if half not in before:
            continue
        for method in (m for m in ("online", "offline") if m in methods):
            rows = [("median of families", h["median_over_families"].get(method, {}),
                     before[half]["median_over_families"].get(method, {}))]
            rows += [(name, {k: v["median"] for k, v in f[method].items()},
                      {k: v["median"] for k, v in before[half]["families"][name][method].items()})
                     for name, f in h["families"].items()
                     if name in before[half]["families"] and method in before[half]["families"][name]]
            lines.append(f"{half + ', ' + method:<20} " + "  ".join(f"{SHORT[k]:>9}" for k in METRICS))
            for name, now, then in rows:
                cells = []
                for k in METRICS:
                    a, b = now.get(k), then.get(k)
                    ok = a is not None and b is not None and np.isfinite(a) and np.isfinite(b)
                    cells.append(f"{a - b:+9.2f}" if ok else f"{'-':>9}")
                lines.append(f"{name[:20]:<20} " + "  ".join(cells))
    return lines


def parse_case(text: str) -> tuple[str, int]:
    """'FAMILY#INDEX' (as the report names a case) -> (family, index)."""
    name, _, index = text.partition("#")
    if name not in {f.name for f in FAMILIES} or not index.isdigit():
        raise SystemExit(f"--case: expected FAMILY#INDEX with FAMILY one of "
                         f"{', '.join(f.name for f in FAMILIES)}, got {text!r}")
    return name, int(index)


def sweep(args) -> dict:
    """Run the sweep the parsed `args` of benchmarks/accuracy.py ask for; print the report; return the
    JSON-able result."""
    started = time.perf_counter()
    methods = tuple(args.methods)
    chosen = [f for f in families(args.split) if not args.family or f.name in args.family]
    if not chosen:
        raise SystemExit(f"--family: none of {args.family} in the {args.split} split; families: "
                         + ", ".join(f"{f.name} ({half_of(f)})" for f in FAMILIES))
    n_cases = args.cases or (3 if args.quick else 48)
    jobs = [(f.name, i) for f in chosen for i in range(n_cases)]
    if args.case:
        jobs = [parse_case(text) for text in args.case]
    run = runners(dict(args.setting), dict(args.offline_setting), methods)
    results = run_cases(jobs, run, args.seed, args.jobs)
    agg = aggregate(results, methods)
    cli = {}
    if args.cli_check and not args.setting and not args.offline_setting:
        truths = Truths()
        family = next(f for f in FAMILIES if f.name == "mixed-entering")
        cli = check_cli(make_sweep_case(truths, family, 0, args.seed), run)
    print(f"sweep: split {args.split}, seed {args.seed}, {n_cases} cases per family, {len(jobs)} cases; "
          f"clips tune {' '.join(CLIPS_TUNE)}, held-out {' '.join(CLIPS_HELDOUT)}; families "
          + ", ".join(f"{f.name} ({half_of(f)})" for f in FAMILIES))
    print(f"online: {dataclasses.asdict(run.online)}")
    print(f"offline: {dataclasses.asdict(run.offline)}; 1-euro {run.one_euro[0]:g} Hz, beta {run.one_euro[1]:g} "
          f"(tuned as benchmarks/accuracy.py does)")
    if cli:
        print("in-process == `physkel correct` on mixed-entering#0: max |diff| "
              + ", ".join(f"{m} {v:.3g} mm" for m, v in cli.items()))
    for line in report(agg, methods):
        print(line)
    if args.compare:
        for line in compare(agg, json.loads(args.compare.read_text())["halves"], methods):
            print(line)
    if args.case:
        for r in results:
            print(f"case {r.label}: events {r.events}; " + "; ".join(
                f"{m} " + ", ".join(f"{SHORT[k]} {_fmt(r.metrics[m][k], k)}" for k in METRICS)
                for m in ("online", "offline", "oracle") if m in r.metrics))
    elapsed = time.perf_counter() - started
    print(f"{elapsed:.0f} s ({args.jobs} worker{'s' if args.jobs > 1 else ''})")
    return {"split": args.split, "seed": args.seed, "cases_per_family": n_cases, "clips": {
        "tune": CLIPS_TUNE, "heldout": CLIPS_HELDOUT},
        "families": {f.name: {"half": half_of(f), "pair": f.pair, "duration": f.duration, "enter": f.enter,
                              "ranges": {**COMMON, **f.ranges}} for f in FAMILIES},
        "settings": {"online": dataclasses.asdict(run.online), "offline": dataclasses.asdict(run.offline),
                     "one_euro": run.one_euro},
        "cli_check_mm": cli, "halves": agg, "seconds": elapsed,
        "cases": [{"family": r.family, "index": r.index, "half": r.half, "label": r.label, "frames": r.frames,
                   "events": r.events, "metrics": r.metrics} for r in results]}
