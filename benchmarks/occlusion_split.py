"""Where the online occlusion error goes (issue 10): per sweep family, the error on occluded frame-joints
split by what the occlusion stage did on each frame, and what its prediction alone is worth.

For every occlusion event of the chosen cases (`benchmarks/sweep.py`: the same draws), each frame of the
event is put in one class by whether the stage marked the limb OCCLUDED (cause bit) then:
- `flagged`: the stage predicted (or pushed back) the limb on this frame;
- `late`: before the stage's first flag in an event it did flag;
- `never`: an event the stage never flagged;
- `gap`: unflagged after a flag (released early, or a hole).
Each class's online error (summed over its frame-joints, mm) is printed as a share of the raw error of
all occluded frame-joints of the family, so the four shares add up to the pooled ratio to raw; the raw
error of each class is printed beside it (what the class could at most win back).

`predict-only`: the stage's prediction formula without its twin term (dynamics.occlusion, limb_step, less
the other limb's lagged mirror image that _twin_fit weighs), with perfect knowledge of
the corrupted frames: the running statistics learnt by limb_step itself on the uncorrupted measurement
(the sweep's `noisy`) up to the frame before each event, then the limb's offsets from its (measured)
carrier predicted over the event's frames, and scored on its modelled joints against the truth, as a
ratio to raw on the same frame-joints; with the other limb's term (`partner`) and without (`own`), and the
oracle's linear interpolation on the same frame-joints.

    .venv/bin/python benchmarks/occlusion_split.py --split tune [--family freeze] [--seed 0] [--cases 48]
    .venv/bin/python benchmarks/occlusion_split.py --case mixed-long#17 [--case F#N ...]   # every event of a case

With `--case`, one line per event as well: its first frame, mode, limb, length, the frame of the event it
was first flagged on, and its online, raw and oracle error (mm summed over its frame-joints) per class.
"""
from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path[0] = str(Path(__file__).resolve().parents[1])   # the checkout, for the benchmarks.* helpers

from benchmarks.accuracy import corrected, labelled_interpolation  # noqa: E402
from benchmarks.corrupt import OCCLUSION  # noqa: E402
from benchmarks.sweep import FAMILIES, Truths, correct_settings, half_of, make_sweep_case, run_online  # noqa: E402
from physkel.dynamics import occlusion as oc  # noqa: E402
from physkel.dynamics.frames import CAUSE_OCCLUDED  # noqa: E402
from physkel.dynamics.layouts import KINECT_V2  # noqa: E402

CLASSES = ("flagged", "late", "never", "gap")
CARRIER, LIMB_JOINT = oc.limb_plan(KINECT_V2)
LIMB_OF = {"armLeft": 0, "armRight": 1, "legLeft": 2, "legRight": 3}


def causes(frames, J):
    out = np.zeros((len(frames), J), np.uint8)
    for i, f in enumerate(frames):
        for b in f.bodies:
            if b.cause is not None:
                out[i] = b.cause
    return out


def predict_only(case, settings, events):
    """{event index: (pred_own, pred_partner, raw) errors (F_ev, m) mm on the limb's modelled joints}:
    limb_step run on the uncorrupted measurement learns the statistics; each event's frames are then
    predicted from the state at its first frame."""
    c = case.corruption
    P_all = np.where(np.isfinite(c.noisy), c.noisy, 0.0)
    T, J = P_all.shape[:2]
    t = case.t
    L = oc.N_LIMBS
    z3 = lambda: np.zeros((L, oc.LIMB_JOINTS, 3))  # noqa: E731
    st = dict(prev=z3(), prev2=z3(), nprev=np.zeros(L, np.int64), cprev=np.zeros((L, 3)),
              frozen_n=np.zeros(L, np.int64), shrunk_n=np.zeros(L, np.int64), noise=np.zeros(L), speed=np.zeros(L),
              sh_mean=np.zeros((L, 3)), sh_var=np.zeros((L, 3)), sh_w=np.zeros(L), sh_fast=np.zeros(L),
              sh_fast_var=np.zeros(L), on=np.zeros(L, np.bool_), kind=np.zeros(L, np.int64), t0=np.zeros(L),
              latched=np.zeros(L, np.bool_),
              quiet=np.zeros(L, np.int64), was=np.zeros(L, np.bool_), mean=z3(), vel=z3(), last=z3(),
              tlast=np.zeros(L), seen=np.zeros(L, np.bool_), cov=z3(), var_o=z3(), var_s=z3(), mean_o=z3(),
              ring=np.zeros((oc.RING, L, 3 * oc.LIMB_JOINTS)), ring_n=np.zeros(2, np.int64),
              twin=np.zeros((L, 2, 3 * oc.LIMB_JOINTS)), twin_fit=np.zeros((L, 2)))
    order = ("prev", "prev2", "nprev", "cprev", "frozen_n", "shrunk_n", "noise", "speed", "sh_mean", "sh_var", "sh_w",
             "sh_fast", "sh_fast_var", "on", "kind", "t0", "latched", "quiet", "was", "mean", "vel", "last", "tlast",
             "seen", "cov", "var_o", "var_s", "mean_o", "ring", "ring_n", "twin", "twin_fit")
    occl, quiet = np.zeros(J, np.uint8), np.zeros(J, np.bool_)
    parents = np.array(KINECT_V2.parents, np.int64)
    lengths = oc.offset_lengths(_offsets(P_all, case.mix.first))
    ok = np.ones(J, np.bool_)
    inf = np.zeros(J, np.bool_)
    starts = {}
    for e, ev in events:
        starts.setdefault(ev.start, []).append((e, ev))
    out = {}
    first = case.mix.first
    for n in range(first, T):
        dt = t[n] - t[n - 1] if n > first else 0.0
        frame = P_all[n].copy()
        oc._limb_step_py(CARRIER, LIMB_JOINT, parents, lengths, frame, ok, inf, P_all[n - 1] if n > first else P_all[n],
                     t[n], dt, settings.occlusion_horizon, settings.occlusion_revert, settings.occlusion_carry,
                     settings.occlusion_mean,
                     *(st[k] for k in order), occl, quiet)
        st["on"][:] = False       # the clean measurement: nothing is ever occluded here
        st["latched"][:] = False
        st["was"][:] = False
        for e, ev in starts.get(n, ()):
            i = LIMB_OF[ev.limbs[0]]
            out[e] = _predict(case, ev, i, {k: st[k].copy() for k in ("mean", "vel", "last", "tlast", "cov", "var_o",
                                                                      "var_s", "mean_o")}, settings)
    return out


def _offsets(P, first):
    """Bone offsets of the layout's joints with the median length measured over the body's first 8
    frames (along x: the occlusion test uses only their norms)."""
    parents = KINECT_V2.parents
    off = np.zeros((KINECT_V2.n_joints, 3))
    for k, p in enumerate(parents):
        if p >= 0:
            off[k, 0] = np.median(np.linalg.norm(P[first:first + 8, k] - P[first:first + 8, p], axis=1))
    return off


def _predict(case, ev, i, s, settings):
    c = case.corruption
    t = case.t
    js = LIMB_JOINT[i][LIMB_JOINT[i] >= 0]
    cj = CARRIER[i]
    o, co = i ^ 1, CARRIER[i ^ 1]
    jo = LIMB_JOINT[o][:len(js)]
    own, part, raw = [], [], []
    for n in range(ev.start, ev.stop):
        d = t[n] - s["tlast"][i]
        pull = np.exp(-d / settings.occlusion_revert)
        carry = settings.occlusion_carry * (1 - np.exp(-d / settings.occlusion_carry))
        Pc = c.positions[n, cj]
        mu, x0, v0 = s["mean"][i, :len(js)], s["last"][i, :len(js)], s["vel"][i, :len(js)]
        x = mu + (x0 - mu + v0 * carry) * pull
        y = c.positions[n, jo] - c.positions[n, co]
        dy = y - s["mean_o"][i, :len(js)]
        cov, vo, vs = s["cov"][i, :len(js)], s["var_o"][i, :len(js)], s["var_s"][i, :len(js)]
        with np.errstate(divide="ignore", invalid="ignore"):
            r2 = np.minimum(1.0, cov * cov / (vo * vs))
            term = np.where((vo > 1e-12) & (vs > 1e-12), r2 * cov / vo * dy, 0.0)
        bound = oc.PARTNER_BOUND * np.sqrt(vs)
        term = np.clip(term, -bound, bound)
        truth = case.truth[n, js]
        own.append(np.linalg.norm(Pc + x - truth, axis=1) * 1000)
        part.append(np.linalg.norm(Pc + x + (1 - pull) * term - truth, axis=1) * 1000)
        raw.append(np.linalg.norm(c.positions[n, js] - truth, axis=1) * 1000)
    return np.array(own), np.array(part), np.array(raw)


def study(job):
    fname, index, seed = job
    family = next(f for f in FAMILIES if f.name == fname)
    case = make_sweep_case(TRUTHS, family, index, seed)
    online, _ = correct_settings({}, {})
    frames = run_online(case.recording(), online)
    out, _ = corrected(frames, KINECT_V2.n_joints)
    cause = causes(frames, KINECT_V2.n_joints)
    oracle = labelled_interpolation(case)
    c = case.corruption
    rows = []
    evs = [(e, ev) for e, ev in enumerate(c.events) if ev.kind == OCCLUSION]
    pred = predict_only(case, online, evs)
    for e, ev in evs:
        i = LIMB_OF[ev.limbs[0]]
        js = list(ev.joints)
        modelled = LIMB_JOINT[i][LIMB_JOINT[i] >= 0]
        span = np.arange(ev.start, ev.stop)
        keep = ~case.ignore[span]
        flag = (cause[span][:, modelled] & CAUSE_OCCLUDED).any(axis=1)
        err_on = np.linalg.norm(out[span][:, js] - case.truth[span][:, js], axis=2) * 1000
        err_raw = np.linalg.norm(c.positions[span][:, js] - case.truth[span][:, js], axis=2) * 1000
        err_or = np.linalg.norm(oracle[span][:, js] - case.truth[span][:, js], axis=2) * 1000
        valid = np.isfinite(case.truth[span][:, js]).all(axis=2)
        cls = np.empty(len(span), object)
        if flag.any():
            f0 = int(np.argmax(flag))
            cls[:f0] = "late"
            cls[f0:] = np.where(flag[f0:], "flagged", "gap")
        else:
            cls[:] = "never"
        po = pred.get(e)
        rows.append(dict(case=index, start=ev.start, mode=ev.mode, limb=ev.limbs[0], length=len(span), flag=flag,
                         cls=cls, keep=keep, on=np.where(valid, err_on, 0.0), raw=np.where(valid, err_raw, 0.0),
                         oracle=np.where(valid, err_or, 0.0),
                         lag=int(np.argmax(flag)) if flag.any() else -1, pred=po))
    return fname, index, rows


def _events(rows):
    """One line per event: where, what, how long, the frame it was first flagged on, and its online,
    raw and oracle error (mm summed over its frame-joints) per class."""
    for r in rows:
        keep = r["keep"]
        line = (f"  #{r['case']} @{r['start']:4d} {r['mode']:12s} {r['limb']:9s} {r['length']:3d} fr, flagged from "
                f"{r['lag']:3d}: online {r['on'][keep].sum():8.0f} raw {r['raw'][keep].sum():8.0f} "
                f"oracle {r['oracle'][keep].sum():8.0f} mm")
        for k in CLASSES:
            sel = keep & (r["cls"] == k)
            if sel.any():
                line += f" | {k} {r['on'][sel].sum():.0f}/{r['raw'][sel].sum():.0f}"
        if r["pred"] is not None:
            line += f" | predict-only {r['pred'][1].sum():.0f}/{r['pred'][2].sum():.0f}"
        print(line)


def _init():
    global TRUTHS
    TRUTHS = Truths()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="tune")
    ap.add_argument("--family", action="append")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", type=int, default=48)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--case", action="append", default=[],
                    help="FAMILY#INDEX: only this case, every event of it printed (repeatable)")
    a = ap.parse_args()
    fams = [f for f in FAMILIES if (a.family and f.name in a.family) or
            (not a.family and half_of(f) == a.split and
             any(m in f.name for m in ("freeze", "collapse", "drift", "mixed")))]
    jobs = [(f.name, k, a.seed) for f in fams for k in range(a.cases)]
    if a.case:
        jobs = [(c.split("#")[0], int(c.split("#")[1]), a.seed) for c in a.case]
    with ProcessPoolExecutor(a.jobs, initializer=_init) as pool:
        results = list(pool.map(study, jobs, chunksize=2))
    by_family: dict = {}
    for fname, index, rows in results:
        by_family.setdefault(fname, []).extend(rows)
    for fname, rows in by_family.items():
        print(f"== {fname}: {len(rows)} occlusion events")
        if a.case:
            _events(rows)
        for mode in sorted({r["mode"] for r in rows}) + ["all"]:
            rs = [r for r in rows if mode == "all" or r["mode"] == mode]
            raw_tot = sum(r["raw"][r["keep"]].sum() for r in rs)
            if raw_tot <= 0:
                continue
            on_tot = sum(r["on"][r["keep"]].sum() for r in rs)
            or_tot = sum(r["oracle"][r["keep"]].sum() for r in rs)
            parts = []
            for k in CLASSES:
                on_k = sum(r["on"][r["keep"] & (r["cls"] == k)].sum() for r in rs)
                raw_k = sum(r["raw"][r["keep"] & (r["cls"] == k)].sum() for r in rs)
                nfr = sum(int((r["keep"] & (r["cls"] == k)).sum()) for r in rs)
                parts.append(f"{k} {on_k / raw_tot:.3f} (raw {raw_k / raw_tot:.3f}, {nfr} fr)")
            lags = [r["lag"] for r in rs if r["lag"] >= 0]
            never = sum(r["lag"] < 0 for r in rs)
            print(f"  {mode:12s} pooled online {on_tot / raw_tot:.3f}  oracle {or_tot / raw_tot:.3f} | "
                  + "; ".join(parts)
                  + f" | lag median {np.median(lags) if lags else -1:.0f} fr, never {never}/{len(rs)}")
            pr = [r["pred"] for r in rs if r["pred"] is not None]
            if pr:
                own = sum(p[0].sum() for p in pr)
                part = sum(p[1].sum() for p in pr)
                raw = sum(p[2].sum() for p in pr)
                print(f"  {'':12s} predict-only (modelled joints, perfect detection): own {own / raw:.3f}, "
                      f"with partner {part / raw:.3f}")
        # per case ratio, like the sweep
        cases = sorted({r["case"] for r in rows})
        ratios = []
        for k in cases:
            rs = [r for r in rows if r["case"] == k]
            raw = sum(r["raw"][r["keep"]].sum() for r in rs)
            if raw > 0:
                ratios.append(sum(r["on"][r["keep"]].sum() for r in rs) / raw)
        print(f"  median case ratio (occluded limb joints only) {np.median(ratios):.3f}")


if __name__ == "__main__":
    main()
