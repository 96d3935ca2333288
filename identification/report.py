"""What the identification shows a person: the parameter table, the validation table (the
paper's Table 1 layout) and the figure of the measured and modelled loops.

The figures themselves (RMS, MAX error rate) are the model core's (`metrics.error_figures`,
docs/model.md); the estimator computes them, this module only lays them out.
"""
import math
import os
from pathlib import Path

from fmus.pmp_model.files import atomic_open

from .data import dominant_frequency, first_period_samples


def summary(model):
    """Human-readable table of the identified parameters and their fit quality."""
    q = model.quality_
    lines = ["block               parameters" + " " * 38 + "RMS [um]  MAX [%]"]

    def row(name, text):
        qq = q.get(name, {})
        rm, mx = qq.get("rms_um", math.nan), qq.get("max_percent", math.nan)
        lines.append(f"{name:<19} {text:<48} {rm:8.4f}  {mx:7.3f}")

    row("bouc_wen", " ".join(f"{k}={v:.5g}" for k, v in model.bw_.items()))
    row("linear", f"fn={model.fn_:.5g} Hz zeta={model.zeta_:.4g} (ARX {len(model.linear_.a) - 1})")
    row("inverse_bouc_wen", " ".join(f"{k}={v:.5g}" for k, v in model.ibw_.items()))
    row("prandtl_ishlinskii", f"{len(model.pi_weights_)} play operators, "
                              f"r <= {max(model.pi_thresholds_):.3g} V")
    ext = getattr(model, "extended_", {})
    if ext:
        lines.append("extended parts        " + " ".join(
            f"{k}={v:.5g}" if k != "delay" else f"delay={v}" for k, v in ext.items()))
    fit = getattr(model, "fit_", {})
    if "cost_after_um" in fit and "iterations" in fit:
        lines.append(f"output-error refinement: RMS {fit['cost_before_um']:.5g} -> "
                     f"{fit['cost_after_um']:.5g} um over both records, "
                     f"{fit['iterations']} iterations")
    lines += structure_lines(model)
    for note in getattr(model, "warnings_", ()):
        lines.append(f"warning: {note}")
    return "\n".join(lines)


def structure_lines(model):
    """The candidates table of structure selection and the adequacy report."""
    rows = getattr(model, "candidates_", None)
    if not rows:
        return []
    chosen = getattr(model, "fit_", {}).get("structure")
    out = ["", "structure selection (held-out = the last 20 % of each record, never fitted):",
           f"  {'candidate':<52} {'params':>6} {'fit RMS':>9} {'held-out':>9}"]
    for r in rows:
        mark = "*" if r["structure"] == chosen else " "
        pinned = f"  (bound: {', '.join(r['at_bound'])})" if r["at_bound"] else ""
        out.append(f"{mark} {r['structure']:<52} {r['n_parameters']:>6} "
                   f"{r['estimation_rms_um'] * 1e3:7.2f}nm {r['held_out_rms_um'] * 1e3:7.2f}nm{pinned}")
    a = getattr(model, "adequacy_", None)
    if a:
        ac = " ".join(f"{k}:{v:+.2f}" for k, v in a["autocorrelation"].items())
        out += ["", f"adequacy: residual {a['residual_rms_um'] * 1e3:.2f} nm RMS against "
                    f"{a['noise_um'] * 1e3:.2f} nm of sensor noise estimated from the data "
                    f"({a['ratio']:.2f}x); residual autocorrelation at lags {ac}"]
        out += [f"  hint: {h}" for h in a["hints"]]
    return out


def format_validation(rows):
    """Table 1 layout: frequency, then BW and RBW MAX error rate [%] and RMS error [um]."""
    by_source = {}
    for r in rows:
        by_source.setdefault((r["source"], r["frequency_hz"]), {})[r["method"]] = r
    out = [f"{'input':<28} {'f [Hz]':>7}  {'BW MAX%':>8} {'BW RMS':>8}  {'RBW MAX%':>8} {'RBW RMS':>8}"]
    for (src, f), m in by_source.items():
        bw, rbw = m.get("bw", {}), m.get("rbw", {})
        out.append(f"{os.path.basename(src)[:28]:<28} {f:7.3g}  {bw.get('max_percent', math.nan):8.3f} "
                   f"{bw.get('rms_um', math.nan):8.4f}  {rbw.get('max_percent', math.nan):8.3f} "
                   f"{rbw.get('rms_um', math.nan):8.4f}")
    return "\n".join(out)


def plot_validation(model, recordings, path):
    """PNG of the measured loops (y against u) with the BW and RBW model loops of `model`."""
    # matplotlib only here: every other use of identification runs without loading it
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after use("Agg"): no display needed
    fig, axes = plt.subplots(1, len(recordings), figsize=(4.2 * len(recordings), 4.0),
                             squeeze=False)
    for ax, rec in zip(axes[0], recordings):
        w, y_model = model.predict(rec.u)
        k = first_period_samples(rec.u)
        ax.plot(rec.u[k:], rec.y[k:], "k-", lw=1.6, label="measured")
        ax.plot(rec.u[k:], w[k:], "C0--", lw=1.0, label="BW")
        ax.plot(rec.u[k:], y_model[k:], "C3:", lw=1.2, label="RBW")
        ax.set_title(f"{dominant_frequency(rec.u, rec.dt):.3g} Hz: "
                     f"{os.path.basename(rec.source)}", fontsize=9)
        ax.set_xlabel("u [V]")
        ax.set_ylabel("y [µm]")
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    # whole or not at all, in a folder made if missing (check_output_file accepts a new one)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format=Path(path).suffix[1:].lower() or "png", dpi=110)
    plt.close(fig)
    return path
