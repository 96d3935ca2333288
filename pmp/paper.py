"""The paper's experiments from the scenario files: Tables 1-3 and Figs. 9, 11, 12, 15.

`compare` runs every scenario of scenarios/table1, tracking, fig15 and robustness through the
master (both FMUs, 10 kHz), prints tables laid out like the paper's with the paper's rig figures
beside ours, and writes PNG figures. The ranking is reported as measured.
"""
import csv
import json
import sys
from pathlib import Path

import numpy as np

from fmus.pmp_model import MODE_LABELS
from scenarios.generate import CONTROLLERS, FREQUENCIES

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
PAPER_TABLES = SCENARIOS / "paper-tables.csv"  # the paper's Tables 1-3 (a copy of shared/paper-tables.csv)
LABELS = {**MODE_LABELS, "bw": "BW", "rbw": "RBW"}


def read_paper_tables(path=PAPER_TABLES):
    """{(table, frequency, method): (max %, rms um)} from paper-tables.csv, or {} if absent."""
    path = Path(path)
    if not path.exists():
        return {}
    rows = [line for line in path.read_text().splitlines() if line and not line.startswith("#")]
    out = {}
    for row in csv.DictReader(rows):
        out[(int(row["table"]), int(row["frequency_hz"]), row["method"])] = (
            float(row["max_error_percent"]), float(row["rms_error_um"]))
    return out


def ensure_fmus(build_dir):
    """Build the FMUs if they are missing or older than the sources they are made of."""
    from fmus.build import CORE, FMUS, WRAPPERS, build_all
    build_dir = Path(build_dir)
    fmus = [build_dir / f"{n}.fmu" for n in FMUS]
    sources = list(CORE.glob("*.py")) + list(WRAPPERS.glob("*.py"))
    newest = max(p.stat().st_mtime for p in sources)
    if not all(f.exists() and f.stat().st_mtime >= newest for f in fmus):
        print(f"building the FMUs into {build_dir} ...", file=sys.stderr)
        build_all(build_dir)


class Comparison:
    """Runs the experiments and holds their figures: rows of dicts, and the recordings."""

    def __init__(self, build_dir="build/fmus", scenarios=SCENARIOS, parameters=None, gains=None,
                 progress=False):
        self.build_dir = Path(build_dir)
        self.scenarios = Path(scenarios)
        self.parameters = parameters or {}  # {"fmu.variable": value} applied to every run
        self.gains = gains or {}  # {controller: {gain: value}} in place of the files' frozen ones
        self.progress = progress
        self.rows = []
        self.recordings = {}

    def _run(self, rel, overrides=None, controller=None):
        from cosim import Scenario, run
        sc = Scenario.load(self.scenarios / rel, build_dir=self.build_dir)
        gains = {f"controller.{k}": v for k, v in self.gains.get(controller, {}).items()}
        values = {k: v for k, v in {**self.parameters, **gains, **(overrides or {})}.items()
                  if k.split(".")[0] in {f.name for f in sc.fmus}}
        if values:
            sc = sc.with_parameters(values)
        return sc, run(sc, progress=self.progress)

    def table1(self, model_parameters=None):
        """BW-only and RBW modelling error at each frequency (the platform against the model)."""
        for f in FREQUENCIES:
            sc, res = self._run(f"table1/sine_{f}hz.toml", model_parameters)
            self.recordings[("table1", f)] = res
            for method, actual in (("bw", "model.w"), ("rbw", "model.y")):
                m = res.metrics(actual=actual, desired="platform.y", span="platform.y")
                self.rows.append(dict(table=1, waveform="sine", frequency_hz=f, method=method,
                                      max_error_percent=m.max_percent, rms_error_um=m.rms_um))

    def tracking(self, controller_parameters=None):
        for wave, table in (("sine", 2), ("triangle", 3)):
            for f in FREQUENCIES:
                for c in CONTROLLERS:
                    sc, res = self._run(f"tracking/{wave}_{f}hz_{c}.toml", controller_parameters, c)
                    self.recordings[(wave, f, c)] = res
                    m = res.metrics(actual="plant.y")
                    self.rows.append(dict(table=table, waveform=wave, frequency_hz=f, method=c,
                                          max_error_percent=m.max_percent, rms_error_um=m.rms_um))

    def extras(self, controller_parameters=None):
        """Fig. 15 and the robustness scenarios: MAX % and RMS of every controller."""
        for group, names in (("fig15", ("damped_sine", "damped_triangle")),
                             ("robustness", ("drift", "disturbance", "noise"))):
            for name in names:
                for c in CONTROLLERS:
                    sc, res = self._run(f"{group}/{name}_{c}.toml", controller_parameters, c)
                    self.recordings[(name, c)] = res
                    exp = sc.expect[0] if sc.expect else None
                    m = res.metrics(actual="plant.y", skip=exp.skip if exp else None)
                    self.rows.append(dict(table=group, waveform=name, frequency_hz=None, method=c,
                                          max_error_percent=m.max_percent, rms_error_um=m.rms_um))

    def run_all(self, model_parameters=None, controller_parameters=None, stream=sys.stderr):
        for what, step, params in (("Table 1", self.table1, model_parameters),
                                   ("Tables 2 and 3", self.tracking, controller_parameters),
                                   ("Fig. 15 and robustness", self.extras, controller_parameters)):
            if stream is not None:
                print(f"running {what} ...", file=stream, flush=True)
            step(params)
        return self

    # ---- reporting -----------------------------------------------------------------------
    def table_text(self, paper=None):
        paper = read_paper_tables() if paper is None else paper
        out = []

        def cell(row, key):
            ours = f"{row['max_error_percent']:.2f}/{row['rms_error_um']:.4f}"
            p = paper.get(key)
            return ours + (f" [{p[0]:.2f}/{p[1]:.4f}]" if p else "")

        titles = {1: "Table 1: modelling error, sine voltage (BW-only against RBW model)",
                  2: "Table 2: tracking, sine reference", 3: "Table 3: tracking, triangle reference"}
        for table in (1, 2, 3):
            rows = [r for r in self.rows if r["table"] == table]
            if not rows:
                continue
            methods = list(dict.fromkeys(r["method"] for r in rows))
            out.append(f"{titles[table]} -- MAX error (%)/RMS error (um); virtual platform "
                       "[paper, real rig]")
            width = 28 if paper else 15
            out.append("freq    " + "".join(f"{LABELS[m]:<{width}}" for m in methods))
            for f in FREQUENCIES:
                by = {r["method"]: r for r in rows if r["frequency_hz"] == f}
                if by:
                    out.append(f"{f:>3} Hz  " + "".join(
                        f"{cell(by[m], (table, f, m)):<{width}}" for m in methods if m in by))
            ranking = []
            for f in FREQUENCIES:
                by = sorted((r for r in rows if r["frequency_hz"] == f), key=lambda r: r["rms_error_um"])
                if by:
                    ranking.append(f"{f} Hz: " + " < ".join(LABELS[r["method"]] for r in by))
            out.append("ranking by RMS (measured): " + "; ".join(ranking))
            out.append("")
        for group, title in (("fig15", "Fig. 15: damped references"),
                             ("robustness", "Beyond the paper: robustness (20 Hz sine)")):
            rows = [r for r in self.rows if r["table"] == group]
            if not rows:
                continue
            out.append(f"{title} -- MAX error (%)/RMS error (um)")
            out.append(f"{'':18s}" + "".join(f"{LABELS[c]:<15}" for c in CONTROLLERS))
            for name in dict.fromkeys(r["waveform"] for r in rows):
                by = {r["method"]: r for r in rows if r["waveform"] == name}
                out.append(f"{name:18s}" + "".join(
                    f"{by[c]['max_error_percent']:.2f}/{by[c]['rms_error_um']:.4f}".ljust(15)
                    for c in CONTROLLERS if c in by))
            out.append("")
        return "\n".join(out)

    def as_json(self):
        paper = read_paper_tables()
        rows = []
        for r in self.rows:
            p = paper.get((r["table"], r["frequency_hz"], r["method"])) if isinstance(r["table"], int) else None
            rows.append({**r, "paper_max_error_percent": p[0] if p else None,
                         "paper_rms_error_um": p[1] if p else None})
        return json.dumps({"rows": rows}, indent=2)

    def write_csv(self, path):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(self.rows[0]))
            w.writeheader()
            w.writerows(self.rows)
        tmp.replace(path)
        return path

    def figures(self, out_dir):
        """fig09_loops.png, fig11_tracking_sine.png, fig12_indices.png, fig13_tracking_triangle.png,
        fig15_damped.png in out_dir."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        written = []

        def save(fig, name):
            p = out_dir / name
            fig.tight_layout()
            fig.savefig(p, dpi=110)
            plt.close(fig)
            written.append(p)

        if ("table1", 1) in self.recordings:
            fig, axes = plt.subplots(2, 2, figsize=(10, 8))
            for ax, f in zip(axes.flat, FREQUENCIES):
                res = self.recordings[("table1", f)]
                s = res.signals
                k0 = int(round((1.0 / f) / 1e-4))
                u = s["platform.u"][k0:]
                ax.plot(u, s["platform.y"][k0:], "k", lw=1.6, label="platform")
                ax.plot(u, s["model.w"][k0:], "b--", lw=1, label="BW model")
                ax.plot(u, s["model.y"][k0:], "r:", lw=1.2, label="RBW model")
                ax.set_title(f"{f} Hz")
                ax.set_xlabel("u [V]")
                ax.set_ylabel("y [µm]")
                ax.legend(fontsize=8)
            fig.suptitle("Fig. 9: hysteresis loops of the platform, the BW model and the RBW model")
            save(fig, "fig09_loops.png")

        for wave, name, figno in (("sine", "fig11_tracking_sine.png", 11),
                                  ("triangle", "fig13_tracking_triangle.png", 13)):
            if (wave, 1, "icc") not in self.recordings:
                continue
            fig, axes = plt.subplots(2, 2, figsize=(11, 8))
            for ax, f in zip(axes.flat, FREQUENCIES):
                for c in CONTROLLERS:
                    res = self.recordings[(wave, f, c)]
                    k0 = int(round((1.0 / f) / 1e-4))
                    e = res.signals["r"][k0:] - res.signals["plant.y"][k0:]
                    ax.plot(res.t[k0:], e, lw=0.9, label=LABELS[c])
                ax.set_title(f"{wave}, {f} Hz: tracking error r - y")
                ax.set_xlabel("t [s]")
                ax.set_ylabel("e [µm]")
                ax.legend(fontsize=7, ncol=2)
            fig.suptitle(f"Fig. {figno}: tracking errors of the controllers ({wave} references)")
            save(fig, name)

        rows = [r for r in self.rows if r["table"] in (2, 3)]
        if rows:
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
            save(fig, "fig12_indices.png")

        if ("damped_sine", "icc") in self.recordings:
            fig, axes = plt.subplots(2, 2, figsize=(11, 8))
            for j, name in enumerate(("damped_sine", "damped_triangle")):
                res0 = self.recordings[(name, "icc")]
                axes[0, j].plot(res0.t, res0.signals["r"], "k", lw=1, label="reference")
                for c in CONTROLLERS:
                    res = self.recordings[(name, c)]
                    axes[0, j].plot(res.t, res.signals["plant.y"], lw=0.7, label=LABELS[c])
                    axes[1, j].plot(res.t, res.signals["r"] - res.signals["plant.y"], lw=0.7,
                                    label=LABELS[c])
                axes[0, j].set_title(name.replace("_", " "))
                axes[0, j].set_ylabel("y [µm]")
                axes[1, j].set_ylabel("r - y [µm]")
                axes[1, j].set_xlabel("t [s]")
                axes[0, j].legend(fontsize=7, ncol=2)
            fig.suptitle("Fig. 15: damped amplitude, changing frequency")
            save(fig, "fig15_damped.png")
        return written


def compare(build_dir="build/fmus", out_dir="results", as_json=False, parameters=None,
            scenarios=SCENARIOS, stream=sys.stdout):
    """Run the whole comparison; print the tables (or JSON); write CSV and figures to out_dir."""
    ensure_fmus(build_dir)
    cmp = Comparison(build_dir, scenarios, parameters).run_all()
    report(cmp, out_dir, as_json, stream)
    return cmp


def report(cmp, out_dir, as_json=False, stream=sys.stdout, also_written=()):
    """Tables (or JSON) to stream; comparison.csv and the figures into out_dir."""
    out = Path(out_dir)
    written = [*also_written, cmp.write_csv(out / "comparison.csv"), *cmp.figures(out)]
    print(cmp.as_json() if as_json else cmp.table_text(), file=stream)
    print("written: " + ", ".join(str(p) for p in written), file=stream)


def add_compare_parser(sub):
    p = sub.add_parser("compare", help="the paper's experiments: Tables 1-3, Figs. 9, 11-15")
    p.add_argument("-o", "--out", default="results", help="folder for comparison.csv and figures")
    p.add_argument("--build-dir", default="build/fmus", help="where the FMUs are (built if missing)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=lambda a: compare(a.build_dir, a.out, a.json) and 0)


def add_pipeline_parser(sub):
    from pmp.pipeline import add_pipeline_arguments
    p = sub.add_parser("pipeline", help="record excitation data, identify, build the controllers, compare")
    add_pipeline_arguments(p)
