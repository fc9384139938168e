"""Accuracy of physkel against the Kinect SDK's smoothing and the 1-euro filter, on clean CMU mocap
corrupted the way a Kinect fails, as one table.

    python benchmarks/accuracy.py [--seeds 0 1 2] [--clips tune|test|all] [--quick]
                                  [--setting name=value ...] [--json PATH]
    python benchmarks/accuracy.py --sweep [--split tune|heldout|all] [--quick] [--cases N] [--jobs N]
                                  [--family NAME ...] [--case FAMILY#INDEX ...] [--methods online offline] [--seed S]
                                  [--setting name=value ...] [--offline-setting name=value ...] [--json PATH]
                                  [--compare EARLIER.json]

Without --sweep: the fixed corruption mix below on fixed clips (what the defaults were first tuned on).
With --sweep: corruption drawn per case from wide families, a tune and a held-out half of clips and
families, medians and worst deciles per family (benchmarks/sweep.py; docs/accuracy.md).

Ground truth: every CMU clip under ../shared/data/mocap/cmu but scaled_131_01 (a copy of 131_01), read as
Kinect v2 at 30 Hz (body 0) and placed in Kinect v2 camera space (x to the sensor's left, y up, z toward
the person): turned about the vertical so that the person faces the sensor on average (the clip's own
turns are kept), the middle of the pelvis's horizontal travel 2.5 m in front of the sensor, the floor
(the mocap's y = 0) 0.8 m below it. Two clips have mocap glitches of their own (a foot jumping at 20-25
m/s in 05_15 and 60_10): frames where a true joint moves faster than TRUTH_MAX_SPEED, and IGNORE_SLACK
frames either side, are left out of every score.
Corruption: benchmarks/corrupt.py, one numpy Generator per (seed, clip).
Methods, on the same corrupted input: raw; the Kinect SDK's Holt filter with its four presets; the 1-euro
filter with mincutoff and beta tuned on the tuning clips (the paper's procedure: beta = 0 while choosing
mincutoff, then beta raised); physkel online (`dynamics.online.Pipeline`, OnlineSettings overridable with
--setting) and offline (`correct_recording`, default Settings); and an oracle that interpolates linearly
across the frames the labels say are corrupted (what detect-and-fill could reach with perfect detection).
Scores: benchmarks/scoring.py.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path[0] = str(Path(__file__).resolve().parents[1])   # the checkout, for the benchmarks.* helpers

from benchmarks.corrupt import CLEAN, KIND_NAMES, OCCLUSION, Corruption, corrupt   # noqa: E402
from benchmarks.filters import HOLT_PRESETS, holt, one_euro   # noqa: E402
from benchmarks.scoring import MODELLED, CaseScore, score_case, summarize   # noqa: E402
from physkel.drivers.files import read_recording   # noqa: E402
from physkel.drivers.files.assemble import recording   # noqa: E402
from physkel.dynamics.frames import NOT_TRACKED, REPAIRED, CorrectedFrame, Recording   # noqa: E402
from physkel.dynamics.layouts import KINECT_V2   # noqa: E402
from physkel.dynamics.offline import Settings, correct_recording   # noqa: E402

CMU = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap" / "cmu"
DUPLICATES = {"scaled_131_01.bvh"}
TUNE = ("05_01", "07_03", "10_02", "13_14", "01_01")
DISTANCE = 2.5        # m from the sensor to the middle of the pelvis's travel
SENSOR_HEIGHT = 0.8   # m above the floor
BODY = 0
MINCUTOFFS = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)      # Hz, tried with beta = 0
BETAS = tuple(float(f"{10 ** (e / 2):.3g}") for e in range(-6, 7))       # s/m, 0.001 to 1000 by x sqrt(10)
TRUTH_MAX_SPEED = 15.0   # m/s: no human joint moves this fast (a kick's foot reaches about 10)
IGNORE_SLACK = 2
SLOW = 0.1            # m/s: a joint this slow is "held steady" for the 1-euro mincutoff
DCUTOFF = 1.0
ONLINE, OFFLINE = "physkel online", "physkel offline"
NOT_AVAILABLE = "n/a (dynamics.online not available)"


@dataclass
class Case:
    """One clip corrupted with one seed."""
    clip: str
    seed: int
    t: np.ndarray
    truth: np.ndarray
    corruption: Corruption
    ignore: np.ndarray      # (F,) frames left out of the scores (the truth glitches there)

    def recording(self) -> Recording:
        """The corrupted clip as a sensor recording."""
        return recording(KINECT_V2.name, f"{self.clip} (seed {self.seed})", self.t, self.corruption.positions,
                         self.corruption.state, body_id=BODY)


def clip_paths() -> dict[str, Path]:
    """Clip name (e.g. "05_01") -> BVH file, sorted by name."""
    paths = {}
    for path in CMU.glob("*/*.bvh"):
        if path.name not in DUPLICATES:
            paths[path.stem.removesuffix("_scaled")] = path
    return dict(sorted(paths.items()))


def place_in_camera(positions: np.ndarray, distance: float = DISTANCE) -> np.ndarray:
    """Mocap positions (F, J, 3), Y up, floor at y = 0, in Kinect v2 camera space (module docstring), the
    middle of the pelvis's travel `distance` m in front of the sensor."""
    ix = KINECT_V2.index
    right = (positions[:, ix("HipRight")] - positions[:, ix("HipLeft")]
             + positions[:, ix("ShoulderRight")] - positions[:, ix("ShoulderLeft")])
    forward = np.stack([right[:, 2], np.zeros(len(right)), -right[:, 0]], axis=1)   # up x right
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    heading = np.arctan2(*forward.sum(axis=0)[[0, 2]])      # angle of forward from +z toward +x
    turn = np.pi - heading                                   # about +y, so that forward becomes -z
    c, s = np.cos(turn), np.sin(turn)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    out = positions @ rot.T
    pelvis = out[:, KINECT_V2.root]
    middle = 0.5 * (pelvis.min(axis=0) + pelvis.max(axis=0))
    return out - np.array([middle[0], SENSOR_HEIGHT, middle[2] - distance])


def make_case(clip: str, path: Path, seed: int) -> Case:
    """Read, place and corrupt one clip; joints the file lacks stay NOT_TRACKED."""
    t, positions, state, _ = read_recording(path).single_body_columns()
    truth = place_in_camera(positions)
    rng = np.random.default_rng([seed, zlib.crc32(clip.encode())])
    c = corrupt(rng, truth, t)
    c.state[state == NOT_TRACKED] = NOT_TRACKED
    return Case(clip, seed, t, truth, c, truth_glitches(truth, t))


def truth_glitches(truth: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(F,) frames within IGNORE_SLACK of a step where a modelled joint of the truth is too fast."""
    speed = np.linalg.norm(np.diff(truth[:, MODELLED], axis=0), axis=2).max(axis=1) / np.diff(t)
    fast = np.zeros(len(t), bool)
    fast[:-1] |= speed > TRUTH_MAX_SPEED
    fast[1:] |= speed > TRUTH_MAX_SPEED
    return np.convolve(fast, np.ones(2 * IGNORE_SLACK + 1), mode="same") > 0


def labelled_interpolation(case: Case) -> np.ndarray:
    """The oracle: each joint interpolated linearly across the frames the labels say are corrupted."""
    out = case.corruption.positions.copy()
    frames = np.arange(len(out))
    for k in np.flatnonzero((case.corruption.kind != CLEAN).any(axis=0)):
        bad = case.corruption.kind[:, k] != CLEAN
        for axis in range(3):
            out[bad, k, axis] = np.interp(frames[bad], frames[~bad], out[~bad, k, axis])
    return out


def corrected(frames: list[CorrectedFrame], n_joints: int) -> tuple[np.ndarray, np.ndarray]:
    """Body BODY's corrected joints (F, J, 3) and REPAIRED flags (F, J) from physkel's output frames."""
    joints = np.full((len(frames), n_joints, 3), np.nan)
    flagged = np.zeros((len(frames), n_joints), bool)
    for i, frame in enumerate(frames):
        for body in frame.bodies:
            if body.id == BODY:
                joints[i], flagged[i] = body.joints, body.state == REPAIRED
    return joints, flagged


def tuning_masks(case: Case) -> tuple[np.ndarray, np.ndarray]:
    """(clean, clean and slow) modelled frame-joints (F, M): the 1-euro tuning objectives' frame-joints,
    slow meaning a true speed below SLOW."""
    clean = (case.corruption.kind[:, MODELLED] == CLEAN) & ~case.ignore[:, None]
    speed = np.full(clean.shape, np.inf)
    step = np.linalg.norm(case.truth[2:, MODELLED] - case.truth[:-2, MODELLED], axis=2)
    speed[1:-1] = step / (case.t[2:] - case.t[:-2])[:, None]
    return clean, clean & (speed < SLOW)


def tune_one_euro(cases: list[Case]) -> tuple[float, float, list[tuple[float, float, str, float]]]:
    """(mincutoff, beta, every (mincutoff, beta, objective, MPJPE mm) tried), the paper's procedure on
    `cases`: with beta = 0, the mincutoff of least error while the joints are slow (jitter against
    responsiveness); then, with that mincutoff, beta raised through BETAS and the one of least error on
    all clean frame-joints kept (lag in fast motion)."""
    masks = [tuning_masks(c) for c in cases]
    log = []

    def cost(mincutoff: float, beta: float, slow: bool) -> float:
        err = [np.linalg.norm(one_euro(c.corruption.positions, c.t, mincutoff, beta, DCUTOFF)[:, MODELLED]
                              - c.truth[:, MODELLED], axis=2)[m[slow]] for c, m in zip(cases, masks)]
        value = 1000.0 * float(np.concatenate(err).mean())
        log.append((mincutoff, beta, "slow" if slow else "clean", value))
        return value

    at_rest = {m: cost(m, 0.0, True) for m in MINCUTOFFS}
    mincutoff = min(at_rest, key=at_rest.get)
    moving = {b: cost(mincutoff, b, False) for b in (0.0, *BETAS)}
    beta = min(moving, key=moving.get)
    return mincutoff, beta, log


def online_method(overrides: dict[str, object]):
    """(run(case) -> (joints, flags), settings as a dict, note) for physkel online, or run None with the
    reason in the note when dynamics.online cannot be imported."""
    try:
        from physkel.dynamics.online import OnlineSettings, Pipeline
    except Exception as exc:        # missing, or half-written: either way the other rows still run
        if isinstance(exc, ModuleNotFoundError) and exc.name == "physkel.dynamics.online":
            return None, overrides, NOT_AVAILABLE
        return None, overrides, f"n/a (dynamics.online failed to import: {type(exc).__name__}: {exc})"
    base = OnlineSettings()
    unknown = set(overrides) - {f.name for f in dataclasses.fields(base)}
    if unknown:
        raise SystemExit(f"--setting: OnlineSettings has no field {', '.join(sorted(unknown))}")
    settings = dataclasses.replace(base, **overrides)

    def run(case: Case):
        return corrected(Pipeline(settings).run(case.recording()), KINECT_V2.n_joints)
    return run, dataclasses.asdict(settings), ""


def offline_run(case: Case):
    frames, _, _ = correct_recording(case.recording(), Settings())
    return corrected(frames, KINECT_V2.n_joints)


def parse_setting(text: str) -> tuple[str, object]:
    """'name=value' -> (name, value as a Python literal, or the text itself)."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected name=value, got {text!r}")
    try:
        return name.strip(), ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return name.strip(), value


# The table: (group, header, summary key, format); ratio rows show "mm" columns only.
COLUMNS = [(name, head, f"{name}_{key}", fmt) for name in KIND_NAMES.values()
           for head, key, fmt in (("mm", "mpjpe", "mm"), ("p95", "p95", "mm"), ("evR", "event_recall", "frac"))]
COLUMNS += [("all corrupted", h, k, f) for h, k, f in (
    ("mm", "all_mpjpe", "mm"), ("p95", "all_p95", "mm"), ("P", "precision", "frac"), ("R", "recall", "frac"),
    ("F1", "f1", "frac"), ("evP", "event_precision", "frac"), ("evR", "all_event_recall", "frac"),
    ("evF1", "event_f1", "frac"))]
COLUMNS += [("clean", h, k, f) for h, k, f in (
    ("mm", "clean_mpjpe", "mm"), ("jit", "jitter", "mm"), ("bone", "bone_std", "mm"), ("FF%", "false_flags", "pct"))]
# Targets for physkel: (summary key, "" for the value itself or the ratio row "raw"/"best") -> (bound, op).
TARGETS = {
    ("spike_mpjpe", "raw"): (0.15, "<="), ("spike_event_recall", ""): (0.95, ">="),
    ("swap_mpjpe", "raw"): (0.30, "<="), ("occlusion_mpjpe", "raw"): (0.70, "<="),
    ("all_mpjpe", "raw"): (0.60, "<="), ("all_mpjpe", "best"): (0.60, "<="),
    ("f1", ""): (0.85, ">="), ("false_flags", ""): (1.0, "<="),
}
CLEAN_SLACK_MM = 2.0   # clean-frame MPJPE may exceed raw's by this much
WIDTH, LABEL = 7, 24


def _cell(value: float | None, fmt: str) -> str:
    if value is None:
        return ""
    if not np.isfinite(value):
        return "-"
    return f"{value:.1f}" if fmt in ("mm", "pct") else f"{value:.2f}"


def _missed(value: float, bound: float, op: str) -> bool:
    return not (value <= bound if op == "<=" else value >= bound)


def table(summaries: dict[str, dict | str], raw: dict, best: dict) -> list[str]:
    """The lines of the table: one row per method (a string summary is printed as the row), ratio rows
    under each physkel row, then the targets; '!' marks a physkel number that misses its target."""
    groups = []
    for group, *_ in COLUMNS:
        if not groups or groups[-1][0] != group:
            groups.append([group, 0])
        groups[-1][1] += 1
    head1 = " " * LABEL + "".join(f"|{g:^{n * WIDTH - 1}}" for g, n in groups)
    head2 = f"{'method':<{LABEL}}" + "".join(
        ("|" if i == 0 or COLUMNS[i - 1][0] != c[0] else " ") + f"{c[1]:>{WIDTH - 2}} " for i, c in enumerate(COLUMNS))
    lines = [head1, head2, "-" * len(head2)]

    def row(label: str, cells: list[tuple[str, bool]]) -> str:
        return f"{label:<{LABEL}}" + "".join(f" {text:>{WIDTH - 2}}{'!' if miss else ' '}" for text, miss in cells)

    for name, summary in summaries.items():
        if isinstance(summary, str):
            lines.append(f"{name:<{LABEL}}{summary}")
            continue
        physkel = name in (ONLINE, OFFLINE)
        cells = []
        for _, _, key, fmt in COLUMNS:
            text = _cell(summary.get(key), fmt)
            miss = physkel and ((key, "") in TARGETS and _missed(summary[key], *TARGETS[(key, "")])
                                or key == "clean_mpjpe" and summary[key] > raw[key] + CLEAN_SLACK_MM)
            cells.append((text, miss))
        lines.append(row(name, cells))
        if physkel:
            for ref, label, values in (("raw", "  / raw", raw), ("best", "  / best Holt/1-euro", best)):
                cells = []
                for _, _, key, fmt in COLUMNS:
                    ratio = summary[key] / values[key] if fmt == "mm" else None
                    miss = (key, ref) in TARGETS and _missed(ratio, *TARGETS[(key, ref)])
                    cells.append((_cell(ratio, "frac"), miss))
                lines.append(row(label, cells))
    target_cells = []
    for _, _, key, _ in COLUMNS:
        shown = [f"{op}{bound:g}" for (k, _), (bound, op) in TARGETS.items() if k == key]
        target_cells.append((f"+{CLEAN_SLACK_MM:g}" if key == "clean_mpjpe" else (shown[0] if shown else ""), False))
    lines.append(row("targets", target_cells))
    return lines


def strict_json(value):
    """`value` with NaN (an undefined ratio or an empty category) as None, for strict JSON readers."""
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def methods_for(mincutoff: float, beta: float, online_run) -> dict[str, object]:
    """Method name -> run(case) -> (joints (F, J, 3), REPAIRED flags (F, J) or None); None for physkel
    online when it is not available."""
    methods = {"raw": lambda c: (c.corruption.positions, None)}
    for preset, params in HOLT_PRESETS.items():
        methods[f"Holt {preset}"] = lambda c, p=params: (holt(c.corruption.positions, c.corruption.state, p), None)
    methods[f"1-euro {mincutoff:g} Hz b={beta:g}"] = lambda c: (
        one_euro(c.corruption.positions, c.t, mincutoff, beta, DCUTOFF), None)
    methods["oracle (labels + lerp)"] = lambda c: (labelled_interpolation(c), None)
    methods[ONLINE] = online_run
    methods[OFFLINE] = offline_run
    return methods


def evaluate(methods: dict[str, object], cases: list[Case]) -> tuple[dict[str, list[CaseScore]], dict[str, float]]:
    """Every available method on every case: its scores per case and its total run time in seconds."""
    scores = {name: [] for name, run in methods.items() if run is not None}
    seconds = dict.fromkeys(scores, 0.0)
    for c in cases:
        for name in scores:
            t0 = time.perf_counter()
            out, flagged = methods[name](c)
            seconds[name] += time.perf_counter() - t0
            scores[name].append(score_case(c.truth, out, c.corruption, c.ignore, flagged))
    return scores, seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--clips", choices=("tune", "test", "all"), default="all")
    ap.add_argument("--quick", action="store_true", help="2 clips, 1 seed: a smoke run")
    ap.add_argument("--setting", type=parse_setting, action="append", default=[],
                    help="name=value: override an OnlineSettings field (repeatable)")
    ap.add_argument("--json", type=Path, help="write every number here")
    sw = ap.add_argument_group("sweep (benchmarks/sweep.py)")
    sw.add_argument("--sweep", action="store_true", help="wide corruption families, tune / held-out halves")
    sw.add_argument("--split", choices=("tune", "heldout", "all"), default="all")
    sw.add_argument("--cases", type=int, help="cases per family (default 48, 3 with --quick)")
    sw.add_argument("--family", action="append", default=[], help="only this family (repeatable)")
    sw.add_argument("--case", action="append", default=[],
                    help="only this case, FAMILY#INDEX as the report names it (repeatable); prints its metrics")
    sw.add_argument("--methods", nargs="+", choices=("online", "offline"), default=["online", "offline"])
    sw.add_argument("--seed", type=int, default=0, help="base seed of the drawn cases")
    sw.add_argument("--jobs", type=int, default=1, help="worker processes")
    sw.add_argument("--offline-setting", type=parse_setting, action="append", default=[],
                    help="name=value: override an offline Settings field (repeatable)")
    sw.add_argument("--compare", type=Path, help="an earlier --sweep --json: print this run's changes against it")
    sw.add_argument("--no-cli-check", dest="cli_check", action="store_false",
                    help="skip checking the in-process runs against `physkel correct` on one case")
    args = ap.parse_args()
    started = time.perf_counter()
    if args.sweep:
        from benchmarks.sweep import sweep
        result = sweep(args)
        if args.json:
            args.json.write_text(json.dumps(strict_json(result), indent=1, default=str))
        return

    paths = clip_paths()
    chosen = [c for c in paths if args.clips == "all" or (c in TUNE) == (args.clips == "tune")]
    seeds = args.seeds[:1] if args.quick else args.seeds
    if args.quick:
        chosen = chosen[:2]
    online_run, online_settings, online_note = online_method(dict(args.setting))
    cache = {(c, s): make_case(c, paths[c], s) for s in seeds for c in {*chosen, *TUNE}}
    cases = [cache[c, s] for s in seeds for c in chosen]
    mincutoff, beta, tune_log = tune_one_euro([cache[c, s] for s in seeds for c in TUNE])
    methods = methods_for(mincutoff, beta, online_run)
    scores, seconds = evaluate(methods, cases)

    truth = summarize([score_case(c.truth, c.truth, c.corruption, c.ignore) for c in cases])
    summaries: dict[str, dict | str] = {"truth": {k: truth[k] for k in ("jitter", "bone_std")}}
    summaries.update({name: summarize(scores[name]) if name in scores else online_note for name in methods})
    raw = summaries["raw"]
    filters = [summaries[n] for n in methods if n.startswith(("Holt", "1-euro"))]
    best = {k: min(f[k] for f in filters) for k in raw}

    events = [ev for c in cases for ev in c.corruption.events]
    occlusions = [ev for ev in events if ev.kind == OCCLUSION]
    n_frames = sum(len(c.t) for c in cases)
    corrupted = np.mean(np.concatenate([(c.corruption.kind[:, MODELLED] != CLEAN).ravel() for c in cases]))
    ignored = {f"{c.clip}/{c.seed}": int(c.ignore.sum()) for c in cases if c.ignore.any()}
    print(f"clips ({args.clips}{', quick' if args.quick else ''}): {' '.join(chosen)}")
    print(f"seeds: {' '.join(map(str, seeds))}; {n_frames} frames; events: "
          + ", ".join(f"{sum(ev.kind == k for ev in events)} {n}" for k, n in KIND_NAMES.items())
          + f" (occlusions: {sum(ev.mode == 'freeze' for ev in occlusions)} freeze, "
          f"{sum(ev.mode == 'collapse' for ev in occlusions)} collapse); {100 * corrupted:.1f} % of modelled "
          f"frame-joints corrupted; not scored (truth glitches): {sum(ignored.values())} frames "
          f"({', '.join(sorted({k.split('/')[0] for k in ignored})) or 'none'})")
    print(f"1-euro tuned on {' '.join(TUNE)} (seeds {' '.join(map(str, seeds))}): mincutoff {mincutoff:g} Hz, "
          f"beta {beta:g} s/m, dcutoff {DCUTOFF:g} Hz")
    print(f"physkel online: {online_note or online_settings}; offline: default Settings")
    print("mm = MPJPE, p95 = 95th percentile error (mm) on corrupted frame-joints; clean: MPJPE, jitter "
          "(|2nd difference|, mm/frame^2), bone-length std (mm), false flags (%); P/R/F1 per frame-joint, "
          "ev* per event; / best = ratio to the best Holt/1-euro number per column; truth: the motion's own; "
          "! = misses its target (last row: ratios to raw, for all corrupted also to best)")
    for line in table(summaries, raw, best):
        print(line)
    print(f"{time.perf_counter() - started:.0f} s; per method: "
          + ", ".join(f"{n} {s:.1f} s" for n, s in seconds.items()))

    if args.json:
        per_clip = {clip: {name: summarize([s for s, c in zip(case_scores, cases) if c.clip == clip])
                           for name, case_scores in scores.items()} for clip in chosen}
        ratios = {n: {"raw": {k: summaries[n][k] / raw[k] for k in raw},
                      "best_filter": {k: summaries[n][k] / best[k] for k in raw}}
                  for n in (ONLINE, OFFLINE) if n in scores}
        dump = {"clips": chosen, "seeds": seeds, "frames": n_frames, "not_scored": ignored,
                "events": {n: sum(ev.kind == k for ev in events) for k, n in KIND_NAMES.items()},
                "one_euro": {"mincutoff": mincutoff, "beta": beta, "dcutoff": DCUTOFF, "tuning_clips": TUNE,
                             "tried": [{"mincutoff": m, "beta": b, "objective": o, "mpjpe": v}
                                       for m, b, o, v in tune_log]},
                "online": {"available": online_run is not None, "note": online_note, "settings": online_settings},
                "offline": {"settings": dataclasses.asdict(Settings())},
                "methods": summaries, "ratios": ratios, "best_filter": best, "per_clip": per_clip,
                "seconds": seconds}
        args.json.write_text(json.dumps(strict_json(dump), indent=1, default=str))


if __name__ == "__main__":
    main()
