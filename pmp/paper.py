"""The paper's experiments from the scenario files: Tables 1-3 and Figs. 9, 11-15 (`pmp compare`).

`Comparison` runs every scenario of scenarios/table1, tracking, fig15 and robustness through the
master (both FMUs, 10 kHz) and holds the figures; `report` prints tables laid out like the paper's
with the paper's rig figures beside ours and writes comparison.csv and the PNG figures
(pmp.figures). The ranking is reported as measured. See docs/results.md.
"""
import csv
import json
import sys
from pathlib import Path

from cosim import Scenario, run
from engine.engines import run_with
from fmus.build import default_build_dir, ensure_fmus
from cosim.resultset import SetLock
from engine import table
from fmus.pmp_model.files import StagedFiles, WriteError, atomic_open, check_output_dir
from pmp.experiments import (CONTROLLERS, FIG15, FMUS, FREQUENCIES, ROBUSTNESS, WAVES,
                             fig15_file, robustness_file, table1_file, tracking_file)
from pmp.figures import LABELS, NAMES as FIGURE_NAMES, figures
from pmp.sweep import MC_NAMES, MonteCarlo

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
PAPER_TABLES = SCENARIOS / "paper-tables.csv"  # the paper's Tables 1-3
RESULT_NAMES = ("comparison.csv", *FIGURE_NAMES, "comparison.json")  # what report() writes into its folder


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


class Comparison:
    """Runs the experiments and holds their figures: rows of dicts, and the recordings."""

    def __init__(self, build_dir=None, scenarios=SCENARIOS, parameters=None, gains=None,
                 progress=False, engine="fmu", platform=None):
        self.engine = engine  # "fmu" (the master) or "fast" (engine.fast: the same samples)
        # pmp.plant_fmu.PlantFMU in the virtual platform's place (through the master), or None
        self.platform = platform
        self.skipped = []  # (scenario, why): a robustness run the platform cannot take
        self.build_dir = Path(build_dir) if build_dir else default_build_dir()
        self.scenarios = Path(scenarios)
        self.parameters = parameters or {}  # {"fmu.variable": value} applied to every run
        self.gains = gains or {}  # {controller: {gain: value}} in place of the files' frozen ones
        self.progress = progress
        self.rows = []
        self.recordings = {}
        self.monte_carlo = None  # pmp.sweep.MonteCarlo: the robustness study, when compare runs it

    def _run(self, rel, overrides=None, controller=None):
        """(scenario, result) of one experiment; (scenario, None) when the platform of its
        own lacks the run's perturbation parameters (noted in self.skipped)."""
        sc = Scenario.load(self.scenarios / rel, build_dir=self.build_dir)
        if self.platform is not None:
            lacks = self.platform.lacks(sc)
            if lacks:
                self.skipped.append((sc.name, f"the {self.platform.label} has no parameter "
                                              f"{', '.join(lacks)}"))
                return sc, None
            sc = self.platform.swap(sc)
        gains = {f"controller.{k}": v for k, v in self.gains.get(controller, {}).items()}
        values = {k: v for k, v in {**self.parameters, **gains, **(overrides or {})}.items()
                  if k.split(".")[0] in {f.name for f in sc.fmus}}
        if values:
            sc = sc.with_parameters(values)
        if self.platform is not None:  # a foreign FMU: through the master only
            return sc, self.platform.alias(run(sc, progress=self.progress))
        if self.engine == "fmu":
            return sc, run(sc, progress=self.progress)
        return sc, run_with(sc, self.engine, progress=self.progress)[0]

    def table1(self, model_parameters=None):
        """BW-only and RBW modelling error at each frequency (the platform against the model)."""
        for f in FREQUENCIES:
            sc, res = self._run(table1_file(f), model_parameters)
            self.recordings[("table1", f)] = res
            for method, actual in (("bw", "model.w"), ("rbw", "model.y")):
                m = res.metrics(actual=actual, desired="platform.y", span="platform.y")
                self.rows.append(dict(table=1, waveform="sine", frequency_hz=f, method=method,
                                      max_error_percent=m.max_percent, rms_error_um=m.rms_um))

    def tracking(self, controller_parameters=None):
        for wave, table in WAVES.items():
            for f in FREQUENCIES:
                for c in CONTROLLERS:
                    sc, res = self._run(tracking_file(wave, f, c), controller_parameters, c)
                    self.recordings[(wave, f, c)] = res
                    m = res.metrics(actual="plant.y")
                    self.rows.append(dict(table=table, waveform=wave, frequency_hz=f, method=c,
                                          max_error_percent=m.max_percent, rms_error_um=m.rms_um))

    def extras(self, controller_parameters=None):
        """Fig. 15 and the robustness scenarios: MAX % and RMS of every controller."""
        for group, names, file in (("fig15", FIG15, fig15_file),
                                   ("robustness", ROBUSTNESS, robustness_file)):
            for name in names:
                for c in CONTROLLERS:
                    sc, res = self._run(file(name, c), controller_parameters, c)
                    if res is None:
                        continue
                    self.recordings[(name, c)] = res
                    exp = sc.expect[0] if sc.expect else None
                    m = res.metrics(actual="plant.y", skip=exp.skip if exp else None)
                    self.rows.append(dict(table=group, waveform=name, frequency_hz=None, method=c,
                                          max_error_percent=m.max_percent, rms_error_um=m.rms_um))

    def run_all(self, model_parameters=None, controller_parameters=None, stream=sys.stderr):
        """Table 1, Tables 2 and 3, then Fig. 15 and robustness; progress lines to `stream`."""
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
            where = self.platform.label if self.platform is not None else "virtual platform"
            out.append(f"{titles[table]} -- MAX error (%)/RMS error (um); {where} "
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
        whys = {}
        for name, why in self.skipped:  # one line per cause: the runs it skipped
            whys.setdefault(why, []).append(name)
        out += [f"skipped {', '.join(names)}: {why}" for why, names in whys.items()]
        if self.monte_carlo is not None:
            out.append(self.monte_carlo.table_text())
        return "\n".join(out)

    def as_json(self):
        paper = read_paper_tables()
        rows = []
        for r in self.rows:
            p = paper.get((r["table"], r["frequency_hz"], r["method"])) if isinstance(r["table"], int) else None
            rows.append({**r, "paper_max_error_percent": p[0] if p else None,
                         "paper_rms_error_um": p[1] if p else None})
        doc = {"rows": rows}
        if self.monte_carlo is not None:
            doc["monte_carlo"] = self.monte_carlo.as_dict()
        return json.dumps(doc, indent=2)

    def write_csv(self, path):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(path, "w", encoding="utf-8", newline="") as f:
            self.write_rows(f)
        return path

    def write_rows(self, f):
        w = csv.DictWriter(f, fieldnames=list(self.rows[0]))
        w.writeheader()
        w.writerows(self.rows)

    def figures(self, out_dir):
        """The PNG figures (pmp.figures.NAMES) into out_dir; returns their paths."""
        return figures(self, out_dir)


def compare(build_dir=None, out_dir="results", as_json=False, parameters=None,
            scenarios=SCENARIOS, stream=None):
    """Run the whole comparison; print the tables (or JSON); write CSV and figures to out_dir.
    The output folder is checked before anything runs; only the FMUs the experiments run are
    built (into the default build folder unless build_dir is given)."""
    check_output_dir(out_dir, RESULT_NAMES + MC_NAMES)
    build_dir = ensure_fmus(FMUS, build_dir)
    cmp = Comparison(build_dir, scenarios, parameters).run_all()
    print("running the Monte Carlo robustness study (fast engine, Dask) ...", file=sys.stderr)
    cmp.monte_carlo = MonteCarlo(build_dir)
    report(cmp, out_dir, as_json, stream)
    return cmp


def report(cmp, out_dir, as_json=False, stream=None, also_written=()):
    """Tables (or JSON) to stream (default stdout); comparison.csv and the figures into out_dir.
    With as_json the stream gets the JSON document only; the written paths go to stderr."""
    stream = stream or sys.stdout
    written = [*also_written, *write_results(cmp, out_dir)]
    print(cmp.as_json() if as_json else cmp.table_text(), file=stream)
    print("written: " + ", ".join(str(p) for p in written),
          file=sys.stderr if as_json else stream)


MANIFEST = "comparison.json"


def write_results(cmp, out_dir):
    """comparison.csv, the figures and the Monte Carlo files as one unit (as a sweep's table,
    engine/table.py): staged, then switched, the manifest comparison.json last, listing each file
    with its size and sha256. A write that fails keeps the earlier comparison's files as they
    were (WriteError names the file); files of the earlier comparison that this one does not
    write are removed. One writer at a time (the folder's `.comparison.lock`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    earlier = table.listed(out / MANIFEST)
    with SetLock(out, "comparison"), StagedFiles(out) as st:
        for tmp in out.glob(".*.tmp"):  # a killed comparison's staged files (under the lock)
            if tmp.name[1:].split(".tmp")[0].rsplit(".", 1)[0] in (*RESULT_NAMES, *MC_NAMES):
                tmp.unlink(missing_ok=True)
        try:
            with st.open("comparison.csv", "w", encoding="utf-8", newline="") as f:
                cmp.write_rows(f)
            names = ["comparison.csv", *figures(cmp, out, staged=st)]
            if cmp.monte_carlo is not None:
                names += cmp.monte_carlo.write(out, staged=st)
            doc = {"complete": True, "files": {n: table.digest(st.path(n), n) for n in names}}
            with st.open(MANIFEST, "w", encoding="utf-8") as f:
                f.write(json.dumps(doc, indent=1) + "\n")
        except OSError as e:
            kept = f"; the earlier comparison's {out / MANIFEST} is kept as it was" if earlier else ""
            raise WriteError(f"{e.filename or out}: {e.strerror or e}{kept}") from None
        st.commit([*names, MANIFEST])
    for name in earlier - {*names, MANIFEST}:
        (out / name).unlink(missing_ok=True)
    return [out / n for n in names]


def add_compare_parser(sub):
    p = sub.add_parser("compare", help="the paper's experiments: Tables 1-3, Figs. 9, 11-15",
                       description="Run the paper's experiments on the virtual platform: print "
                                   "Tables 1-3 beside the paper's figures, write comparison.csv "
                                   "and the figures.")
    p.add_argument("-o", "--out", default="results", metavar="DIR",
                   help="output folder for comparison.csv and the figures (default: results)")
    p.add_argument("--build-dir", metavar="DIR",
                   help="where the FMUs are, built there if missing or stale (default: "
                        "$PMP_BUILD_DIR, else ~/.cache/pmp-cosim/fmus-<version>-<digest>)")
    p.add_argument("--json", action="store_true",
                   help="print the figures as JSON on stdout (the written paths go to stderr)")
    p.set_defaults(func=lambda a: compare(a.build_dir, a.out, a.json) and 0)
    return p
