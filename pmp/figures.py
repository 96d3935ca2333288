"""The comparison's figures, laid out like the paper's Figs. 9, 11-15 (docs/results.md).

matplotlib is imported when a figure is drawn, so that `pmp --help` and the runs do not load it.
"""
from pathlib import Path

import numpy as np

from fmus.pmp_model import DT, MODE_LABELS
from pmp.experiments import CONTROLLERS, FIG15, FREQUENCIES

LABELS = {**MODE_LABELS, "bw": "BW", "rbw": "RBW"}
NAMES = ("fig09_loops.png", "fig11_tracking_sine.png", "fig12_indices.png",
         "fig13_tracking_triangle.png", "fig15_damped.png")


def _first_period(f):
    return int(round((1.0 / f) / DT))


def figures(cmp, out_dir):
    """Draw the figures of a run Comparison into out_dir (those its recordings allow); returns
    the paths written, a subset of NAMES."""
    # matplotlib is heavy: loaded only when figures are drawn; Agg draws without a display
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after use("Agg"): pyplot picks its backend on import

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []

    def save(fig, name):
        p = out_dir / name
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)

    for draw in (_fig09, _fig11_13, _fig12, _fig15):
        for fig, name in draw(plt, cmp):
            save(fig, name)
    return written


def _fig09(plt, cmp):
    if ("table1", 1) not in cmp.recordings:
        return
    fig, axes = plt.subplots(2, 2, figsize=(10, 8))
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
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 9: hysteresis loops of the platform, the BW model and the RBW model")
    yield fig, "fig09_loops.png"


def _fig11_13(plt, cmp):
    for wave, name, figno in (("sine", "fig11_tracking_sine.png", 11),
                              ("triangle", "fig13_tracking_triangle.png", 13)):
        if (wave, 1, "icc") not in cmp.recordings:
            continue
        fig, axes = plt.subplots(2, 2, figsize=(11, 8))
        for ax, f in zip(axes.flat, FREQUENCIES):
            k0 = _first_period(f)
            for c in CONTROLLERS:
                res = cmp.recordings[(wave, f, c)]
                e = res.signals["r"][k0:] - res.signals["plant.y"][k0:]
                ax.plot(res.t[k0:], e, lw=0.9, label=LABELS[c])
            ax.set_title(f"{wave}, {f} Hz: tracking error r - y")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("e [µm]")
            ax.legend(fontsize=7, ncol=2)
        fig.suptitle(f"Fig. {figno}: tracking errors of the controllers ({wave} references)")
        yield fig, name


def _fig12(plt, cmp):
    rows = [r for r in cmp.rows if r["table"] in (2, 3)]
    if not rows:
        return
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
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
            ax.legend(fontsize=7, ncol=2)
    fig.suptitle("Figs. 12 and 14: performance indices")
    yield fig, "fig12_indices.png"


def _fig15(plt, cmp):
    if (FIG15[0], "icc") not in cmp.recordings:
        return
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for j, name in enumerate(FIG15):
        res0 = cmp.recordings[(name, "icc")]
        axes[0, j].plot(res0.t, res0.signals["r"], "k", lw=1, label="reference")
        for c in CONTROLLERS:
            res = cmp.recordings[(name, c)]
            axes[0, j].plot(res.t, res.signals["plant.y"], lw=0.7, label=LABELS[c])
            axes[1, j].plot(res.t, res.signals["r"] - res.signals["plant.y"], lw=0.7,
                            label=LABELS[c])
        axes[0, j].set_title(name.replace("_", " "))
        axes[0, j].set_ylabel("y [µm]")
        axes[1, j].set_ylabel("r - y [µm]")
        axes[1, j].set_xlabel("t [s]")
        axes[0, j].legend(fontsize=7, ncol=2)
    fig.suptitle("Fig. 15: damped amplitude, changing frequency")
    yield fig, "fig15_damped.png"
