"""The comparison's figures, laid out like the paper's Figs. 9, 11-15 (docs/results.md).

Every figure has one legend, outside its axes (below them), so that no legend covers a curve.
The tracking-error figures mark the spikes at the period boundaries: there r = 0, the
controllers' output is held at u_min = 0 V, and the platform rests at its remanence (y about
0.43 um above r), which no controller can remove (docs/results.md).

matplotlib is imported when a figure is drawn, so that `pmp --help` and the runs do not load it.
"""
import contextlib
from pathlib import Path

import numpy as np

from fmus.pmp_model import DT, MODE_LABELS, RBWPlant
from fmus.pmp_model.files import StagedFiles
from pmp.experiments import CONTROLLERS, FIG15, FREQUENCIES, IDENT_SINE

LABELS = {**MODE_LABELS, "bw": "BW", "rbw": "RBW"}
NAMES = ("fig09_loops.png", "fig11_tracking_sine.png", "fig12_indices.png",
         "fig13_tracking_triangle.png", "fig15_damped.png")


def _first_period(f):
    return int(round((1.0 / f) / DT))


def remanence_marks(res, f, k0=0):
    """(t, e) of the lowest error near each period boundary t = k/f (k >= 1, from sample k0 on,
    within 2 % of a period, at least 5 samples) of a tracking run at f Hz: where the reference
    is at its minimum, r = 0, and y cannot go below the remanence."""
    n = len(res.t)
    half = max(5, int(round(0.02 / f / DT)))
    e_all = res.signals["r"] - res.signals["plant.y"]
    t, e = [], []
    for k in np.arange(1, int(n * DT * f) + 1):
        centre = int(round(k / f / DT))
        lo, hi = max(centre - half, k0), min(centre + half + 1, n)
        if lo < hi and centre - half < n:
            i = lo + int(np.argmin(e_all[lo:hi]))
            t.append(res.t[i])
            e.append(e_all[i])
    return np.array(t), np.array(e)


def draw(plt, cmp):
    """[(figure, file name)] for what the Comparison's recordings allow (a subset of NAMES)."""
    return [fig for fn in (_fig09, _fig11_13, _fig12, _fig15) for fig in fn(plt, cmp)]


def figures(cmp, out_dir, staged=None):
    """Draw the figures of a run Comparison into out_dir; returns the paths written. With
    `staged` (files.StagedFiles of out_dir), they are staged there for the caller to commit with
    the rest of its set, and their names are returned."""
    # matplotlib is heavy: loaded only when figures are drawn; Agg draws without a display
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after use("Agg"): pyplot picks its backend on import

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with contextlib.nullcontext(staged) if staged else StagedFiles(out_dir) as st:
        names = []
        for fig, name in draw(plt, cmp):
            try:
                with st.open(name) as fh:  # a Ctrl-C or a full disk leaves no half PNG
                    fig.savefig(fh, format="png", dpi=110)
            finally:
                plt.close(fig)
            names.append(name)
        if staged:
            return names
        st.commit(names)
    return [out_dir / n for n in names]


def _figure(plt, title, figsize=(11, 8)):
    # constrained layout makes room for a legend placed "outside" the axes
    fig, axes = plt.subplots(2, 2, figsize=figsize, layout="constrained")
    fig.suptitle(title)
    return fig, axes


def _legend(fig, ax, ncol=7):
    """One legend for the figure, below the axes: it covers no curve."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=ncol, fontsize=8, frameon=False)


def _fig09(plt, cmp):
    if ("table1", 1) not in cmp.recordings:
        return
    fig, axes = _figure(plt, "Fig. 9: hysteresis loops of the platform, the BW model and the "
                             "RBW model", figsize=(10, 8))
    for ax, f in zip(axes.flat, FREQUENCIES):
        s = cmp.recordings[("table1", f)].signals
        k0 = _first_period(f)
        u = s["platform.u"][k0:]
        ax.plot(u, s["platform.y"][k0:], "k", lw=1.6, label="platform")
        ax.plot(u, s["model.w"][k0:], "b--", lw=1, label="BW model")
        ax.plot(u, s["model.y"][k0:], "r:", lw=1.2, label="RBW model")
        ax.set_title(f"{f} Hz")
        ax.set_xlabel("u [V]")
        ax.set_ylabel("y [µm]")
    _legend(fig, axes.flat[0])
    yield fig, "fig09_loops.png"


def remanence():
    """y [um] of the default platform where u is back at u_min = 0 V after one period of the
    experiments' 18 V sine: the remanent displacement (docs/model.md), which no controller can
    undo while u >= u_min = 0."""
    u = IDENT_SINE.sample(int(round(IDENT_SINE.period / DT)) + 1, DT)
    y, _ = RBWPlant.from_parameters().simulate(u)
    return float(y[-1])


def _mark_remanence(ax, runs, f, k0, rem):
    """A line at e = -remanence and a triangle on every boundary spike that reaches it (within
    0.05 um); a controller that lags (ICC at 100 Hz) is further below and is not marked."""
    ax.axhline(-rem, color="k", lw=0.6, ls=":")
    t, e = map(np.concatenate, zip(*[remanence_marks(res, f, k0) for res in runs]))
    at = np.abs(e + rem) < 0.05
    ax.plot(t[at], e[at], "kv", ms=5, ls="none",
            label=f"spike at a period boundary: r = 0, u held at u_min = 0 V,\n"
                  f"y at the remanence {rem:.2f} µm (dotted: e = -{rem:.2f} µm)")


def _fig11_13(plt, cmp):
    for wave, name, figno in (("sine", "fig11_tracking_sine.png", 11),
                              ("triangle", "fig13_tracking_triangle.png", 13)):
        if (wave, 1, "icc") not in cmp.recordings:
            continue
        rem = remanence()
        fig, axes = _figure(plt, f"Fig. {figno}: tracking errors of the controllers ({wave} "
                                 "references), first period skipped")
        for ax, f in zip(axes.flat, FREQUENCIES):
            k0 = _first_period(f)
            for c in CONTROLLERS:
                res = cmp.recordings[(wave, f, c)]
                e = res.signals["r"][k0:] - res.signals["plant.y"][k0:]
                ax.plot(res.t[k0:], e, lw=0.9, label=LABELS[c])
            _mark_remanence(ax, [cmp.recordings[(wave, f, c)] for c in CONTROLLERS], f, k0, rem)
            ax.set_title(f"{wave}, {f} Hz: tracking error r - y")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("e [µm]")
        _legend(fig, axes.flat[0], ncol=4)
        yield fig, name


def _fig12(plt, cmp):
    rows = [r for r in cmp.rows if r["table"] in (2, 3)]
    if not rows:
        return
    fig, axes = _figure(plt, "Figs. 12 and 14: performance indices")
    width = 0.8 / len(CONTROLLERS)
    x = np.arange(len(FREQUENCIES))
    for j, (table, wave) in enumerate(((2, "sine"), (3, "triangle"))):
        for i, key in enumerate(("max_error_percent", "rms_error_um")):
            ax = axes[i, j]
            for n, c in enumerate(CONTROLLERS):
                vals = [next(r[key] for r in rows if r["table"] == table and
                             r["frequency_hz"] == f and r["method"] == c) for f in FREQUENCIES]
                ax.bar(x + n * width, vals, width, label=LABELS[c])
            ax.set_xticks(x + 0.4 - width / 2, [f"{f} Hz" for f in FREQUENCIES])
            ax.set_ylabel("MAX error [%]" if i == 0 else "RMS error [µm]")
            ax.set_title(f"{wave} reference")
    _legend(fig, axes[0, 0])
    yield fig, "fig12_indices.png"


def _fig15(plt, cmp):
    if (FIG15[0], "icc") not in cmp.recordings:
        return
    fig, axes = _figure(plt, "Fig. 15: damped amplitude, changing frequency")
    for j, name in enumerate(FIG15):
        res0 = cmp.recordings[(name, "icc")]
        # the reference wide and pale under the outputs, so that both stay visible
        axes[0, j].plot(res0.t, res0.signals["r"], color="0.75", lw=4, label="reference r")
        for c in CONTROLLERS:
            res = cmp.recordings[(name, c)]
            axes[0, j].plot(res.t, res.signals["plant.y"], lw=0.7, label=LABELS[c])
            axes[1, j].plot(res.t, res.signals["r"] - res.signals["plant.y"], lw=0.7,
                            label=LABELS[c])
        axes[0, j].set_title(name.replace("_", " ") + ": r and every y (all within 0.3 µm of r)")
        axes[1, j].set_title(name.replace("_", " ") + ": tracking error r - y")
        axes[0, j].set_ylabel("y [µm]")
        axes[1, j].set_ylabel("r - y [µm]")
        for ax in axes[:, j]:
            ax.set_xlabel("t [s]")
    _legend(fig, axes[0, 0])
    yield fig, "fig15_damped.png"
