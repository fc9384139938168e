"""Reports of a recording's offline correction (`physkel analyze`), after the paper's Figures 3 and 4: per
body, the torque of the joints that matter before and after repair against the detector's threshold, with
the repaired intervals shaded, and a strip of skeletons across the worst repaired interval, raw against
corrected. Written as one PNG, or as a self-contained HTML page holding that PNG and a table per body."""
from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np

from physkel.dynamics.frames import Recording
from physkel.dynamics.offline import Settings, TrackResult, correct_recording
from physkel.dynamics.repair import runs

MIN_FRAMES = 10     # shorter tracks are not reported
MAX_PANELS = 8      # torque panels per body, besides the worst joint's
STRIP = 7           # skeletons in the strip
PANEL_HEIGHT, STRIP_HEIGHT, TITLE_HEIGHT = 2.0, 3.2, 0.5   # inches


def write_report(rec: Recording, output: str | Path, settings: Settings, source: str) -> str:
    """Correct `rec`, draw the report into `output` (.png or .html) and return a one-line summary."""
    ext = Path(output).suffix.lower()
    if ext not in (".png", ".html"):
        raise ValueError(f"{output}: cannot write a report as {ext or 'a file without extension'!r}; "
                         f"expected .png or .html")
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise ValueError("matplotlib is needed for reports: pip install 'physkel[plot]'") from None
    _, results, how = correct_recording(rec, settings)
    bodies = [r for r in results if len(r.track.frames) >= MIN_FRAMES]
    if not bodies:
        raise ValueError(f"{source}: no body is tracked for {MIN_FRAMES} frames or more; nothing to report")
    fig = Figure(figsize=(12, TITLE_HEIGHT + sum(_body_height(r) for r in bodies)), dpi=100,
                 layout="constrained")
    fig.suptitle(f"{source}\nlayout {rec.layout}, {_bodies(len(bodies))}, gravity: {how}", fontsize=11)
    subs = fig.subfigures(len(bodies), 1, height_ratios=[_body_height(r) for r in bodies], squeeze=False)
    for sub, res in zip(subs.ravel(), bodies):
        _draw_body(sub, res, rec.frames[0].t, settings)
    png = io.BytesIO()
    FigureCanvasAgg(fig).print_png(png)
    if ext == ".png":
        Path(output).write_bytes(png.getvalue())
    else:
        Path(output).write_text(_html(png.getvalue(), bodies, rec.layout, source), encoding="utf-8")
    return _summary(Path(output).name, bodies)


def excess(res: TrackResult, interval: tuple[int, int, int]) -> float:
    """Raw torque peak over a repaired interval (joint, start, end) as a multiple of the joint's threshold:
    a ratio, since the root's value is a force and the joints' torques differ in scale by 100x."""
    k, s, e = interval
    thr = res.detection.threshold[k]
    return float(res.torque_raw[s:e + 1, k].max() / thr) if np.isfinite(thr) and thr > 0 else 0.0


def worst_interval(res: TrackResult) -> tuple[int, int, int] | None:
    """The repaired interval with the largest excess, None if nothing was repaired."""
    return max(res.intervals, key=lambda interval: excess(res, interval), default=None)


def panel_joints(res: TrackResult) -> list[int]:
    """Joints with at least one flag, most flagged first, at most MAX_PANELS, plus the worst interval's."""
    flagged = res.detection.flag.sum(axis=0)
    joints = [int(k) for k in np.argsort(-flagged, kind="stable") if flagged[k] > 0][:MAX_PANELS]
    worst = worst_interval(res)
    if worst is not None and worst[0] not in joints:
        joints.append(worst[0])
    return joints


def _bodies(n: int) -> str:
    return f"{n} body" if n == 1 else f"{n} bodies"


def _fmt(x: float) -> str:
    """Three significant figures, without exponents for big values (3290, not 3.29e+03)."""
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def _unit(res: TrackResult, k: int) -> str:
    return "N" if k == res.model.layout.root else "N m"


def _peaks(res: TrackResult, k: int, frames: slice = slice(None)) -> tuple[float, float]:
    """Peak torque of joint k over `frames` (default all) before and after repair."""
    return float(res.torque_raw[frames, k].max()), float(res.torque[frames, k].max())


def _worst_text(res: TrackResult, interval: tuple[int, int, int]) -> str:
    k, s, e = interval
    before, after = _peaks(res, k, slice(s, e + 1))
    return f"worst {res.model.layout.names[k]} peak {_fmt(before)} -> {_fmt(after)} {_unit(res, k)}"


def _body_height(res: TrackResult) -> float:
    rows = max(-(-len(panel_joints(res)) // 2), 1)
    return TITLE_HEIGHT + rows * PANEL_HEIGHT + STRIP_HEIGHT


def _draw_body(sub, res: TrackResult, t0: float, settings: Settings) -> None:
    """One body's torque panels (two columns) above its skeleton strip."""
    worst = worst_interval(res)
    how = "given" if settings.height else "estimated"
    title = (f"body {res.track.id}: height {res.model.height:.2f} m ({how}), "
             f"{len(res.intervals)} repaired intervals")
    sub.suptitle(title + (f", {_worst_text(res, worst)}" if worst else ""), fontsize=10)
    joints = panel_joints(res)
    top, bottom = sub.subfigures(2, 1, height_ratios=[_body_height(res) - STRIP_HEIGHT, STRIP_HEIGHT])
    if joints:
        axes = top.subplots(-(-len(joints) // 2), 2, sharex=True, squeeze=False).ravel()
        for ax, k in zip(axes, joints):
            _torque_panel(ax, res, k, res.track.t - t0)
        axes[0].legend(fontsize=7, loc="upper right")
        for ax in axes[len(joints):]:
            ax.set_visible(False)
        top.supxlabel("time (s)", fontsize=8)
    else:
        top.text(0.5, 0.5, "no joint went over its threshold", ha="center", va="center")
    if worst:
        _strip(bottom, res, worst, t0)
    else:
        bottom.text(0.5, 0.5, "nothing repaired", ha="center", va="center")


def _torque_panel(ax, res: TrackResult, k: int, t: np.ndarray) -> None:
    """Joint k's torque norm before and after repair, its threshold, its repaired intervals shaded."""
    names, parent = res.model.layout.names, res.model.layout.parents[k]
    half = 0.5 * float(np.median(np.diff(t)))
    for i, (s, e) in enumerate(runs(res.detection.repair[:, k])):
        ax.axvspan(t[s] - half, t[e] + half, color="tab:red", alpha=0.2, lw=0, label=None if i else "repaired")
    ax.plot(t, res.torque_raw[:, k], color="tab:blue", lw=0.8, label="before repair")
    ax.plot(t, res.torque[:, k], color="tab:orange", lw=1.5, label="after repair")
    ax.axhline(res.detection.threshold[k], color="k", ls="--", lw=0.8, label="mean + alpha std")
    quantity = "force |F|" if k == res.model.layout.root else "torque |tau|"
    bone = "free-flyer root" if parent < 0 else f"bone {names[parent]}-{names[k]}"
    ax.set_title(f"{names[k]} ({bone}): {int(res.detection.flag[:, k].sum())} flagged frames", fontsize=9)
    ax.set_ylabel(f"{quantity} ({_unit(res, k)})", fontsize=8)
    ax.tick_params(labelsize=7)


def _strip(sub, res: TrackResult, interval: tuple[int, int, int], t0: float) -> None:
    """STRIP front views (x right, y up) spanning the interval and a frame or more each side: corrected
    skeleton solid, raw dashed over it (grey, red where the joint is repaired); the interval's joint marked
    raw x, corrected o."""
    k, s, e = interval
    T = len(res.track.t)
    if e - s + 3 <= STRIP:      # consecutive frames centred on the interval
        first = min(max(s - (STRIP - (e - s + 1)) // 2, 0), max(T - STRIP, 0))
        frames = np.arange(first, min(first + STRIP, T))
    else:
        frames = np.unique(np.round(np.linspace(max(s - 1, 0), min(e + 1, T - 1), STRIP)).astype(int))
    raw, fixed = res.track.positions[frames], res.joints[frames]
    both = np.concatenate([raw[..., :2].reshape(-1, 2), fixed[..., :2].reshape(-1, 2)])
    lo, hi = np.nanmin(both, axis=0), np.nanmax(both, axis=0)
    parents = res.model.layout.parents
    axes = sub.subplots(1, len(frames), squeeze=False)[0]
    for ax, n, P, C in zip(axes, frames, raw, fixed):
        repaired = res.detection.repair[n]
        for j, p in enumerate(parents):
            if p < 0:
                continue
            ax.plot(C[[p, j], 0], C[[p, j], 1], color="tab:orange", lw=2.5, alpha=0.8)
            ax.plot(P[[p, j], 0], P[[p, j], 1], ls="--", lw=1.2, color="tab:red" if repaired[j] else "0.3")
        ax.plot(P[k, 0], P[k, 1], "x", color="tab:red", ms=7)
        ax.plot(C[k, 0], C[k, 1], "o", color="tab:orange", ms=5, mfc="none")
        inside = s <= n <= e
        ax.set_title(f"t = {res.track.t[n] - t0:.2f} s" + (" (repaired)" if inside else ""), fontsize=8,
                     color="tab:red" if inside else "k")
        ax.set_xlim(lo[0] - 0.05, hi[0] + 0.05)      # 5 cm margins
        ax.set_ylim(lo[1] - 0.05, hi[1] + 0.05)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    name = res.model.layout.names[k]
    sub.supxlabel(f"{name} interval, frames {s}-{e}: raw dashed (red: repaired joints), corrected solid, "
                  f"{name} raw x / corrected o; front view, x right, y up", fontsize=8)


def _summary(name: str, bodies: list[TrackResult]) -> str:
    n = sum(len(r.intervals) for r in bodies)
    worst = [(r, w) for r in bodies if (w := worst_interval(r)) is not None]
    text = f"{name}: {_bodies(len(bodies))}, {n} repaired intervals"
    if worst:
        text += ", " + _worst_text(*max(worst, key=lambda item: excess(*item)))
    return text


def _html(png: bytes, bodies: list[TrackResult], layout: str, source: str) -> str:
    """A self-contained page: the figure as a base64 PNG, then one table per body."""
    tables = []
    for res in bodies:
        det, names = res.detection, res.model.layout.names
        counts = np.bincount([k for k, _, _ in res.intervals], minlength=len(names))
        rows = []
        for k in res.model.layout.model_order():
            before, after = _peaks(res, k)
            rows.append(f"<tr><td>{html.escape(names[k])}</td><td>{_unit(res, k)}</td>"
                        f"<td>{_fmt(det.threshold[k])}</td><td>{int(det.flag[:, k].sum())}</td>"
                        f"<td>{counts[k]}</td><td>{_fmt(before)}</td><td>{_fmt(after)}</td></tr>")
        tables.append(f'<h2>body {res.track.id}</h2>\n<table class="body" data-body="{res.track.id}">\n'
                      "<tr><th>joint</th><th>unit</th><th>threshold</th><th>flagged frames</th>"
                      "<th>repaired intervals</th><th>peak torque before</th><th>peak torque after</th></tr>\n"
                      + "\n".join(rows) + "\n</table>")
    title = html.escape(f"physkel report: {source} ({layout})")
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{title}</title>\n"
            "<style>body{font-family:sans-serif} table{border-collapse:collapse;margin-bottom:2em}"
            "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right} td:first-child{text-align:left}"
            "</style></head><body>\n"
            f"<h1>{title}</h1>\n<img alt=\"torques and repairs\" style=\"max-width:100%\" "
            f"src=\"data:image/png;base64,{base64.b64encode(png).decode('ascii')}\">\n"
            + "\n".join(tables) + "\n</body></html>\n")
