"""Accuracy and detection scores of one method on one corrupted clip, and their pooling over clips.

Scores are over the scored joints (by default the 21 modelled Kinect v2 joints; benchmarks/sweep.py
scores all 25, hand tips and thumbs included), errors in mm against the ground truth; a frame-joint whose
truth is missing (a mocap file without finger joints) counts for nothing:
- MPJPE and p95 error on the frame-joints an event corrupted, per kind and over all kinds; MPJPE on the
  clean frame-joints (jitter and breathing only);
- jitter: the mean norm of the second difference of positions, mm/frame^2, at frame-joints that are
  clean together with both neighbours;
- bone-length variation: the standard deviation of each bone's length over the clip, averaged over bones
  (and over clips, weighted by frames);
- for methods that flag (physkel: output state REPAIRED): frame-joint precision, recall and F1 against
  the corruption labels; event recall (an event is detected if any of its joints is flagged within its
  span +-EVENT_SLACK frames); event precision (a flagged run, consecutive frames of one flagged joint, is
  right if it overlaps an event's span +-EVENT_SLACK on a joint of the same chain, i.e. the event's joint
  or one of its ancestors or descendants: repair takes whole sub-trees and blame may climb); false flags
  (the share of frame-joints flagged in frames farther than CLEAN_MARGIN frames from any corrupted
  frame-joint).
Frames passed as `ignore` (where the ground truth itself is broken) count for nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from benchmarks.corrupt import CLEAN, KIND_NAMES, Corruption
from physkel.dynamics.layouts import KINECT_V2, Layout

IGNORED = -1                        # kind of a frame-joint left out of every score
EVENT_SLACK = 2
CLEAN_MARGIN = 3
MODELLED = np.flatnonzero(KINECT_V2.modelled)
BONES = [(k, KINECT_V2.parents[k]) for k in MODELLED if KINECT_V2.parents[k] >= 0]


def same_chain(layout: Layout) -> np.ndarray:
    """(J, J) [k, e]: joint k is e, an ancestor of e or a descendant of e."""
    below = np.zeros((layout.n_joints,) * 2, bool)
    for j in range(layout.n_joints):
        below[j, list(layout.subtree(j))] = True
    return below | below.T


SAME_CHAIN = same_chain(KINECT_V2)


@dataclass
class CaseScore:
    """What pooled metrics need from one clip: per-frame-joint errors and labels, jitter samples, bone
    spreads and detection counts (zero when the method does not flag)."""
    err: np.ndarray                 # (F, M) mm
    kind: np.ndarray                # (F, M) corruption kind, IGNORED where not scored
    jitter: np.ndarray              # (n,) mm/frame^2
    bone_std: np.ndarray            # (B,) mm
    flags: bool
    tp: int = 0
    fp: int = 0
    fn: int = 0
    detected: tuple = ()            # (kind, detected) per scored event
    events: tuple = ()              # the scored events, in the order of `detected`
    runs: int = 0
    runs_right: int = 0
    clean_flagged: int = 0
    clean_total: int = 0


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) frame of each run of True in `mask` (F,)."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1))


def score_case(truth: np.ndarray, out: np.ndarray, corruption: Corruption, ignore: np.ndarray,
               flagged: np.ndarray | None = None, joints: np.ndarray = MODELLED) -> CaseScore:
    """Score `out` (F, J, 3) metres against `truth` on `joints` (indices), leaving out the frames `ignore`
    (F,) marks; `flagged` (F, J) for methods that flag."""
    joints = np.asarray(joints)
    kind = corruption.kind[:, joints].astype(np.int16)
    kind[ignore] = IGNORED
    kind[~np.isfinite(truth[:, joints]).all(axis=2)] = IGNORED
    err = 1000.0 * np.linalg.norm(out[:, joints] - truth[:, joints], axis=2)
    clean, corrupted = kind == CLEAN, kind > CLEAN
    second = out[2:, joints] - 2.0 * out[1:-1, joints] + out[:-2, joints]
    steady = clean[2:] & clean[1:-1] & clean[:-2]
    jitter = 1000.0 * np.linalg.norm(second, axis=2)[steady]
    kept, known = out[~ignore], np.isfinite(truth[~ignore]).all(axis=(0, 2))
    bones = [(k, p) for k in joints if (p := KINECT_V2.parents[k]) >= 0 and known[k] and known[p]]
    bone_std = 1000.0 * np.array([np.linalg.norm(kept[:, k] - kept[:, p], axis=1).std() for k, p in bones])
    score = CaseScore(err, kind, jitter, bone_std, flagged is not None)
    if flagged is None:
        return score

    flag = flagged[:, joints]
    score.tp = int((flag & corrupted).sum())
    score.fp = int((flag & clean).sum())
    score.fn = int((~flag & corrupted).sum())
    scored = set(joints[known[joints]].tolist())
    score.detected = tuple(
        (ev.kind, bool(flagged[max(ev.start - EVENT_SLACK, 0):ev.stop + EVENT_SLACK,
                               [k for k in ev.joints if k in scored]].any()))
        for ev in corruption.events if any(k in scored for k in ev.joints))
    score.events = tuple(ev for ev in corruption.events if any(k in scored for k in ev.joints))
    for k in joints:
        for first, last in _runs(flagged[:, k] & ~ignore):
            score.runs += 1
            score.runs_right += any(first <= ev.stop - 1 + EVENT_SLACK and ev.start - EVENT_SLACK <= last
                                    and SAME_CHAIN[k, list(ev.joints)].any() for ev in corruption.events)
    near = np.convolve((corruption.kind != CLEAN).any(axis=1), np.ones(2 * CLEAN_MARGIN + 1), mode="same") > 0
    calm = (~near & ~ignore)[:, None] & (kind != IGNORED)
    score.clean_flagged = int(flag[calm].sum())
    score.clean_total = int(calm.sum())
    return score


def _ratio(a: float, b: float) -> float:
    return a / b if b else float("nan")


def _f1(p: float, r: float) -> float:
    return 2 * p * r / (p + r) if p + r else float("nan")


def summarize(scores: list[CaseScore]) -> dict[str, float]:
    """Pooled metrics over clips: every frame-joint (and event) weighs the same."""
    err = np.concatenate([s.err.ravel() for s in scores])
    kind = np.concatenate([s.kind.ravel() for s in scores])
    out: dict[str, float] = {}
    for code, name in [*KIND_NAMES.items(), (None, "all")]:
        e = err[kind > CLEAN] if code is None else err[kind == code]
        out[f"{name}_mpjpe"] = float(e.mean()) if len(e) else float("nan")
        out[f"{name}_p95"] = float(np.percentile(e, 95)) if len(e) else float("nan")
    out["clean_mpjpe"] = float(err[kind == CLEAN].mean())
    out["jitter"] = float(np.concatenate([s.jitter for s in scores]).mean())
    frames = np.array([(s.kind[:, 0] != IGNORED).sum() for s in scores], float)
    out["bone_std"] = float((np.array([s.bone_std.mean() for s in scores]) * frames).sum() / frames.sum())
    if not all(s.flags for s in scores):
        return out
    tp, fp, fn = (sum(getattr(s, a) for s in scores) for a in ("tp", "fp", "fn"))
    out["precision"], out["recall"] = _ratio(tp, tp + fp), _ratio(tp, tp + fn)
    out["f1"] = _f1(out["precision"], out["recall"])
    detected = [d for s in scores for d in s.detected]
    for code, name in [*KIND_NAMES.items(), (None, "all")]:
        hits = [hit for k, hit in detected if code is None or k == code]
        out[f"{name}_event_recall"] = float(np.mean(hits)) if hits else float("nan")
    out["event_precision"] = _ratio(sum(s.runs_right for s in scores), sum(s.runs for s in scores))
    out["event_f1"] = _f1(out["event_precision"], out["all_event_recall"])
    out["false_flags"] = 100.0 * _ratio(sum(s.clean_flagged for s in scores), sum(s.clean_total for s in scores))
    return out
