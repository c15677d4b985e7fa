"""A sweep's maps and summary, from its results.csv (so that ``hil sweep
--plot`` redraws them without running anything).

* ``map_X_Y_METRIC.png``: METRIC over two axes, each cell the worst value
  over the other axes; the boundary drawn along the cell edges where points
  stop holding (unstable: diverged or a spectral radius >= 1, crossed; or
  stable but not settled within 2 %, circled);
* ``SUMMARY.md``: the boundary in words (the largest latency that stays
  stable at each value of the other axes; the coarsest quantization, and the
  formats, that keep the link RMSE within 5 % of float: the sweep's float
  reference points, float64 on an ideal board), and the best and worst points.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from bus.files import atomic_write
from hil.campaigns.sweep import Sweep, number

LATENCY_AXES = ("latency_ms", "latency_ticks")
#: quantization axes and which way is coarser (lower value = coarser, except the LSB)
QUANTIZATION = {"dac_bits": -1, "encoder_bits": -1, "counts_per_rev": -1, "rate_lsb_rad_s": +1}
FORMAT_ORDER = ["float64", "float32", "q31", "q15"]
RMSE_TOLERANCE = 0.05


def stable(r: dict) -> bool:
    if str(r.get("diverged")) in ("1", "True"):
        return False
    rho = number(r.get("spectral_radius"))
    return not (rho >= 1.0)


def settled(r: dict) -> bool:
    """Both links inside the 2 % band by the end of the run."""
    return all(math.isfinite(number(r.get(f"settling_time_{k}_s"))) for k in ("link1", "link2"))


def holds(r: dict) -> bool:
    """Stable and settled: the point does its job."""
    return stable(r) and settled(r)


def link_rmse(r: dict) -> float:
    return max(number(r.get("rmse_link1")), number(r.get("rmse_link2")))


def _key(v):
    try:
        return (0, float(v))
    except ValueError:
        return (1, FORMAT_ORDER.index(v) if v in FORMAT_ORDER else 99, v)


def heatmap(folder: pathlib.Path, sweep: Sweep, rows: list[dict], x: str, y: str | None, metric: str) -> pathlib.Path:
    rows = [r for r in rows if not is_reference(r)]
    from hil.outputs import pyplot, save_png

    plt = pyplot()
    from matplotlib.colors import LogNorm

    xs = sorted({r[x] for r in rows}, key=_key)
    ys = sorted({r[y] for r in rows}, key=_key) if y else [""]
    val = np.full((len(ys), len(xs)), np.nan)
    ok = np.ones((len(ys), len(xs)), dtype=bool)
    for r in rows:
        i, j = ys.index(r[y]) if y else 0, xs.index(r[x])
        v = number(r.get(metric))
        val[i, j] = v if np.isnan(val[i, j]) else max(val[i, j], v)
        ok[i, j] &= stable(r)
    held = np.ones_like(ok)
    for r in rows:
        held[ys.index(r[y]) if y else 0, xs.index(r[x])] &= holds(r)
    fig, ax = plt.subplots(figsize=(max(6, 0.5 * len(xs) + 3), max(4, 0.4 * len(ys) + 2.8)))
    finite = val[np.isfinite(val)]
    shown = np.where(np.isfinite(val), val, np.nan)
    positive = finite[finite > 0]
    norm = LogNorm(vmin=positive.min(), vmax=positive.max()) if metric.startswith("rmse") and positive.size and \
        positive.max() > positive.min() else None
    im = ax.imshow(shown, origin="lower", aspect="auto", cmap="viridis", norm=norm)
    fig.colorbar(im, ax=ax, label=metric + (" (worst over the other axes)" if len(sweep.axis_names) > 2 else ""))
    for i, j in zip(*np.nonzero(~ok)):
        ax.plot(j, i, "x", color="red", ms=9, mew=2)
    for i, j in zip(*np.nonzero(ok & ~held)):
        ax.plot(j, i, "o", mfc="none", mec="orange", ms=9, mew=2)
    # the boundary: cell edges between a point that holds and one that does not
    for i in range(len(ys)):
        for j in range(len(xs)):
            if j + 1 < len(xs) and held[i, j] != held[i, j + 1]:
                ax.plot([j + 0.5, j + 0.5], [i - 0.5, i + 0.5], color="cyan", lw=2.5)
            if i + 1 < len(ys) and held[i, j] != held[i + 1, j]:
                ax.plot([j - 0.5, j + 0.5], [i + 0.5, i + 0.5], color="cyan", lw=2.5)
    ax.set_xticks(range(len(xs)), [_short(v) for v in xs], rotation=45 if len(xs) > 8 else 0)
    ax.set_yticks(range(len(ys)), [_short(v) for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y or "")
    ax.set_title(f"{sweep.name}: {metric}", fontsize=11)
    fig.text(0.01, 0.01, "x unstable (diverged or spectral radius >= 1)    o stable, not settled (2 % band)\n"
             "cyan line: where points stop holding    blank: no finite value", fontsize=7)
    fig.subplots_adjust(bottom=0.22)
    path = folder / f"map_{x}_{y or 'none'}_{metric}.png"
    return save_png(fig, path)


def _short(v: str) -> str:
    try:
        f = float(v)
        return f"{f:g}"
    except ValueError:
        return v


def is_reference(r: dict) -> bool:
    return str(r.get("reference")) == "1"


def summary_lines(sweep: Sweep, rows: list[dict]) -> list[str]:
    refs = [r for r in rows if is_reference(r)]
    rows = [r for r in rows if not is_reference(r)]
    n_stable, n_held = sum(stable(r) for r in rows), sum(holds(r) for r in rows)
    lines = [f"{len(rows)} points: {n_held} stable and settled, {n_stable - n_held} stable but not settled, "
             f"{len(rows) - n_stable} unstable"]
    axes = sweep.axis_names
    if "bitrate" in axes:
        others = [a for a in axes if a != "bitrate"]
        lines.append("")
        lines.append("Lowest bitrate that is stable and settles" + (f", by {', '.join(others)}:" if others else ":"))
        groups: dict = {}
        for r in rows:
            groups.setdefault(tuple(r[a] for a in others), []).append(r)
        for key in sorted(groups, key=lambda k: tuple(_key(v) for v in k)):
            g = sorted(groups[key], key=lambda r: float(r["bitrate"]))
            where = ", ".join(f"{a} = {_short(v)}" for a, v in zip(others, key)) or "all points"
            good = [r for r in g if holds(r)]
            if not good:
                lines.append(f"- {where}: none of the bitrates tried")
            else:
                lo = good[0]
                load = number(lo.get("bus_load_percent"))
                lines.append(f"- {where}: {_short(lo['bitrate'])} bit/s (bus load {load:.0f} %, latency "
                             f"{number(lo.get('latency_ticks_effective')):.2f} ticks)")
    lat = next((a for a in LATENCY_AXES if a in axes), None)
    if lat:
        others = [a for a in axes if a != lat]
        lines.append("")
        lines.append(f"Largest {lat} that stays stable" + (f", by {', '.join(others)}:" if others else ":"))
        groups: dict = {}
        for r in rows:
            groups.setdefault(tuple(r[a] for a in others), []).append(r)
        for key in sorted(groups, key=lambda k: tuple(_key(v) for v in k)):
            g = sorted(groups[key], key=lambda r: float(r[lat]))
            good = [float(r[lat]) for r in g if stable(r)]
            first_bad = next((float(r[lat]) for r in g if not stable(r)), None)
            where = ", ".join(f"{a} = {_short(v)}" for a, v in zip(others, key)) or "all points"
            if not good:
                lines.append(f"- {where}: unstable at every {lat} tried (from {_short(g[0][lat])})")
            elif first_bad is None:
                lines.append(f"- {where}: stable up to the largest tried, {good[-1]:g}")
            else:
                below = [v for v in good if v < first_bad]
                lines.append(f"- {where}: stable up to {max(below) if below else good[0]:g}, unstable from "
                             f"{first_bad:g}")
    q_axes = [q for q in (*QUANTIZATION, "format") if q in axes]
    for q in q_axes:
        others = [a for a in axes if a not in QUANTIZATION and a != "format"]
        fixed_q = [a for a in q_axes if a != q]
        lines.append("")
        what = "Formats" if q == "format" else f"Coarsest {q}"
        lines.append(f"{what} with the link RMSE within {RMSE_TOLERANCE:.0%} of float (float64 firmware, 24-bit "
                     f"encoders, 16-bit DAC, same latency and period)"
                     + (f", by {', '.join(others + fixed_q)}:" if others or fixed_q else ":"))
        ref_of = {tuple(r[a] for a in others): link_rmse(r) for r in refs}
        groups = {}
        for r in rows:
            groups.setdefault(tuple(r[a] for a in others + fixed_q), []).append(r)
        for key in sorted(groups, key=lambda k: tuple(_key(v) for v in k)):
            ref = ref_of.get(key[:len(others)], math.nan)
            where = ", ".join(f"{a} = {_short(v)}" for a, v in zip(others + fixed_q, key)) or "all points"
            ok = [r for r in groups[key] if stable(r) and link_rmse(r) <= ref * (1 + RMSE_TOLERANCE)]
            if not math.isfinite(ref):
                lines.append(f"- {where}: no float reference")
            elif q == "format":
                names = [r["format"] for r in sorted(ok, key=lambda r: _key(r["format"]))]
                lines.append(f"- {where}: {', '.join(names) or 'none'} (float: link RMSE {ref:.4g} rad)")
            elif not ok:
                lines.append(f"- {where}: none of those tried (float: link RMSE {ref:.4g} rad)")
            else:
                coarsest = max(ok, key=lambda r: QUANTIZATION[q] * float(r[q]))  # fewest bits, largest LSB
                lines.append(f"- {where}: {_short(coarsest[q])} (link RMSE {link_rmse(coarsest):.4g} rad, float "
                             f"{ref:.4g})")
    ranked = sorted((r for r in rows if math.isfinite(link_rmse(r))), key=link_rmse)
    if ranked:
        def describe(r):
            return ", ".join(f"{a} = {_short(r[a])}" for a in axes) + f": link RMSE {link_rmse(r):.4g} rad"

        lines += ["", f"Best point: {describe(ranked[0])}", f"Worst finite point: {describe(ranked[-1])}"]
    diverged = [r for r in rows if str(r.get("diverged")) in ("1", "True")]
    if diverged:
        lines.append(f"Diverged: {len(diverged)} points")
    return lines


def write_all(folder: pathlib.Path, sweep: Sweep, rows: list[dict], complete: bool = True) -> list[pathlib.Path]:
    paths = [folder / "results.csv"]
    all_rows, rows = rows, [r for r in rows if not is_reference(r)]
    axes = sweep.axis_names
    if rows:
        if len(axes) >= 2:
            pairs = [(axes[0], axes[1])]
        else:
            pairs = [(axes[0], None)]
        for x, y in pairs:
            for metric in ("rmse_link1", "spectral_radius"):
                paths.append(heatmap(folder, sweep, rows, x, y, metric))
    text = [f"# Sweep {sweep.name}", "",
            f"Scenario {sweep.scenario.name} ({sweep.scenario.horizon_s:g} s), back-end {sweep.backend}, axes: "
            + ", ".join(f"{a} ({len(v)} values)" for a, v in sweep.axes.items()) + ".", ""]
    if not complete:
        text += [f"**Interrupted: {len(rows)} of {len(sweep.points())} points. `hil sweep --resume {folder}` runs "
                 f"the rest.**", ""]
    text += summary_lines(sweep, all_rows) if rows else ["No points finished."]
    text += ["", "Unstable: the point diverged (an error passed 20 rad or the plant failed), or the linearised "
             "sampled loop's spectral radius is >= 1. Not settled: a link was outside 2 % of its set point at the "
             "end. Each map cell is the worst value over the other axes.", ""]
    path = folder / "SUMMARY.md"
    with atomic_write(path) as f:
        f.write("\n".join(text))
    paths.append(path)
    return paths
