"""`pmp pipeline`: the whole paper from one command, on the virtual platform as the rig (with
--plant FMU, --bridge HOST:PORT or --recordings DIR: on a stage of your own, pmp.stage_pipeline).

1. record: the rig (PmpPlant.fmu with 10 nm sensor noise, any parameter changed by --rig) is
   driven (on the fast engine, engine.fast: the same samples as the master) by the identification excitations of pmp.experiments (the sine
   u = 18 sin(2 pi t + 1.5 pi) + 18 V for 3 s and the 1..100 Hz swept sine for 5 s); the
   recordings are written as CSV (t, u, y);
2. identify: BW by CMTPDE, the linear block by RLS, IBW by CMTPDE, PI by NNLS (params.toml);
3. build the controllers from the result: IBW, linear block and PI in the controller FMU, and
   the feedback gains by the same tuning procedure (pmp.tuning), now on the identified model;
4. compare: Tables 1-3, Fig. 15 and robustness with the rig as the platform, the identified model
   in Table 1 and the identified controllers everywhere (on the fast engine too).
"""
import contextlib
import datetime
import os
import sys
from pathlib import Path

from cosim import Scenario
from cosim.resultset import SetLock
from engine.engines import run_with
from fmus.build import ensure_fmus
from fmus.pmp_model import RBWPlant
from fmus.pmp_model._check import shown
from fmus.pmp_model.files import atomic_open, check_output_dir, dumps_toml, write_text_atomic
from fmus.pmp_model.recording import write_csv
from pmp.experiments import EXCITATIONS, FMUS
from pmp.paper import RESULT_NAMES, Comparison, report
from pmp.plant_fmu import parse_signals, parse_value
from pmp.stage import controller_parameters, tuning_inputs
from pmp.stage_pipeline import stage_pipeline
from pmp.tuning import gains_only, tune_all, write_gains

RIG = {"noise_std": 0.01, "noise_seed": 5}  # the virtual rig's sensor noise while recording


def _rig_scenario(name, reference, duration, rig):
    """A scenario that drives the rig (PmpPlant.fmu) with `reference` and records u and y."""
    body = "\n".join(f"{k} = {shown(v)}" for k, v in {**RIG, **rig}.items())  # TOML numbers
    return f'''name = "rig_recording"
duration = {duration}
record = ["plant.u", "plant.y"]

[[fmu]]
name = "plant"
path = "PmpPlant.fmu"
[fmu.parameters]
{body}

''' + dumps_toml({"reference": {**reference.describe(), "to": "plant.u"}})


def recording_scenarios(build_dir, rig):
    """{name: Scenario} of the excitation recordings; loading them checks the --rig names."""
    return {name: Scenario.from_text(_rig_scenario(name, ref, dur, rig), source=f"<pipeline {name}>",
                                     base_dir=".", build_dir=build_dir, default_name=name)
            for name, (ref, dur) in EXCITATIONS.items()}


def check_rig(rig):
    """ValueError naming the --rig value the model core rejects (as the FMU would, at its
    initialisation, after minutes of work)."""
    try:
        RBWPlant.from_parameters(**{**RIG, **rig})
    except ValueError as exc:
        given = " ".join(f"--rig {k}={v}" for k, v in rig.items())
        raise ValueError(f"{given}: {exc}") from None


def record(out_dir, build_dir, rig, scenarios=None):
    """The excitation recordings from the rig (`scenarios`, else recording_scenarios), as CSV
    files t, u, y; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, sc in (scenarios or recording_scenarios(build_dir, rig)).items():
        res = run_with(sc, "fast")[0]  # the fast engine: the FMU's samples, compiled
        path = out_dir / f"{name}.csv"
        with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
            write_csv(fh, res.t, res.signals["plant.u"], res.signals["plant.y"])
        paths.append(path)
    return paths


def check_outputs(out_dir):
    """The pipeline's folder and its recordings/ folder (made if missing, not a file), before work."""
    out = Path(out_dir)
    check_output_dir(out, ("params.toml", "gains.toml", *RESULT_NAMES))
    check_output_dir(out / "recordings", tuple(f"{n}.csv" for n in EXCITATIONS))


def pipeline(out_dir="pipeline", build_dir=None, rig=None, as_json=False, stream=None,
             identify_options=None):
    """Record, identify, tune and compare (see the module docstring); returns the Comparison.
    identify_options: RBWIdentification's (popsize, maxiter, rng), its defaults if not given."""
    # numba (CMTPDE's fitness) is heavy: loaded only when the pipeline runs, not for `pmp --help`
    from identification import identify

    stream = stream or sys.stdout
    log = sys.stderr if as_json else stream  # with --json, stdout holds the JSON only
    rig = rig or {}
    out = Path(out_dir)
    check_outputs(out)
    build_dir = ensure_fmus(FMUS, build_dir)
    scenarios = recording_scenarios(build_dir, rig)  # an unknown --rig name fails here
    check_rig(rig)  # and a value the platform rejects
    print(f"1/4 recording the rig's excitation responses "
          f"({', '.join(f'{k}={v}' for k, v in rig.items()) or 'default rig'}) ...", file=log)
    sine, sweep = record(out / "recordings", build_dir, rig, scenarios)
    print("2/4 identifying ...", file=log)
    ident = identify(sine, sweep, **(identify_options or {}))
    ident.write(out / "params.toml")
    print(ident.summary(), file=log)
    print("3/4 tuning the feedback gains on the identified model ...", file=log)
    model, ctrl_core = tuning_inputs(ident)
    gains = tune_all(plant_params=model, controller_params=ctrl_core)
    write_gains(gains, out / "gains.toml", note="(tuned on the identified model by pmp pipeline)")
    print("4/4 comparing on the rig ...", file=log)
    params = {**controller_parameters(ident), **{f"model.{k}": v for k, v in model.items()},
              **{f"platform.{k}": v for k, v in rig.items()},
              **{f"plant.{k}": v for k, v in rig.items()}}
    cmp = Comparison(build_dir, parameters=params, gains=gains_only(gains), engine="fast").run_all()
    report(cmp, out, as_json, stream, also_written=(out / "params.toml", out / "gains.toml"))
    return cmp


UNFINISHED = "unfinished.txt"


def marked(out_dir, work):
    """`work()` with the folder locked (one pipeline at a time) and marked unfinished while it
    runs: `unfinished.txt` says when it started and, if it was stopped (SIGTERM, Ctrl-C, an
    error), why; it is removed only when the pipeline is done. A killed pipeline leaves it too."""
    out = Path(out_dir)
    check_outputs(out)
    out.mkdir(parents=True, exist_ok=True)
    mark = out / UNFINISHED
    with SetLock(out, "pipeline"):
        started = (f"pmp pipeline (pid {os.getpid()}) started "
                   f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%dT%H:%M:%SZ}")
        write_text_atomic(mark, started + "; not finished: its files may be of an earlier "
                          "pipeline or missing\n")
        try:
            done = work()
        except BaseException as e:
            with contextlib.suppress(OSError):
                write_text_atomic(mark, f"{started}; stopped: {str(e) or type(e).__name__}\n")
            raise
        mark.unlink(missing_ok=True)
        return done


def _assignment(text):
    name, sep, value = text.partition("=")
    if not sep:
        raise ValueError(f"--rig {text!r}: expected NAME=VALUE (a PmpPlant parameter)")
    try:
        v = float(value)
    except ValueError:
        raise ValueError(f"--rig {text!r}: {value!r} is not a number") from None
    if name.strip() != "noise_seed":
        return name.strip(), v
    if not v.is_integer():  # int() would take 1.5 for the seed 1 unsaid
        raise ValueError(f"--rig {text!r}: noise_seed must be a whole number")
    return "noise_seed", int(v)


def _run(a):
    """The default path (the virtual rig, --rig) or a stage of your own (pmp.stage_pipeline)."""
    given = [f for f, v in (("--plant", a.plant), ("--bridge", a.bridge),
                            ("--recordings", a.recordings)) if v is not None]
    if len(given) > 1:
        raise ValueError(f"{given[0]} and {given[1]}: give one source (--plant FMU, --bridge "
                         "HOST:PORT or --recordings DIR)")
    if a.signals is not None and a.plant is None:
        raise ValueError("--signals: names the variables of a --plant FMU (the bridge's are u, y)")
    if a.set and a.plant is None:
        raise ValueError("--set: sets a parameter of a --plant FMU; give --plant")
    if a.rig and given:
        raise ValueError(f"--rig: sets the virtual rig, which {given[0]} replaces")
    # the virtual rig is inside the paper's class; any other stage never is (structure
    # selection, docs/identification.md)
    structure = a.structure or ("auto" if given else "rbw")
    options = {"popsize": a.popsize, "maxiter": a.maxiter, "rng": a.seed, "structure": structure}
    if not given:
        rig = dict(map(_assignment, a.rig))
        return marked(a.out, lambda: pipeline(a.out, a.build_dir, rig, a.json,
                                              identify_options=options)) and 0
    signals = parse_signals(a.signals) if a.signals is not None else None
    values = dict(map(parse_value, a.set))
    marked(a.out, lambda: stage_pipeline(
        a.out, a.build_dir, plant=a.plant, bridge=a.bridge, recordings=a.recordings,
        signals=signals, as_json=a.json, timeout_ms=a.timeout_ms, identify_options=options,
        plant_parameters=values))
    return 0


def add_pipeline_parser(sub):
    p = sub.add_parser("pipeline", help="record excitation data, identify, build the controllers, "
                                        "compare (the virtual rig, a plant FMU, a rig or files)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("-o", "--out", default="pipeline", metavar="DIR",
                   help="output folder: recordings/, params.toml, gains.toml, comparison.csv and "
                        "the figures (default: pipeline); with a source below also fmus/, the "
                        "stage's baked PmpController.fmu and PmpPlant.fmu")
    p.add_argument("--build-dir", metavar="DIR",
                   help="where the FMUs are, built there if missing or stale (default: "
                        "$PMP_BUILD_DIR, else ~/.cache/pmp-cosim/fmus-<version>-<digest>)")
    p.add_argument("--rig", action="append", default=[], metavar="NAME=VALUE",
                   help="a PmpPlant parameter of the virtual rig, e.g. --rig d=1.15 --rig fn=1200 "
                        "(repeatable)")
    p.add_argument("--plant", metavar="FMU",
                   help="the stage: any FMI 2.0 co-simulation FMU with a Real input u [V] and "
                        "output y [um], run through the master (docs/pipeline.md)")
    p.add_argument("--signals", metavar="u=NAME,y=NAME",
                   help="the --plant FMU's input and output, when not named u and y")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the --plant FMU, given in every run (repeatable)")
    p.add_argument("--bridge", metavar="HOST:PORT",
                   help="the stage: a rig (`pmp rig serve`) through PmpBridge.fmu (docs/rig.md)")
    p.add_argument("--timeout-ms", type=int, default=1000, metavar="MS",
                   help="with --bridge: the longest wait for the rig (default: %(default)s)")
    p.add_argument("--recordings", metavar="DIR",
                   help="identify and tune from the two excitation recordings in DIR "
                        "(sine_1hz.csv, sweep_1_100hz.csv, as recordings/ holds them); no "
                        "closed-loop runs")
    p.add_argument("--popsize", type=int, default=20,
                   help="CMTPDE population size of the identification (default: %(default)s)")
    p.add_argument("--maxiter", type=int, default=200,
                   help="CMTPDE generations of the identification (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="CMTPDE seed (default: %(default)s)")
    p.add_argument("--structure", choices=("auto", "rbw"),
                   help="identification: auto (structure selection: creep, asymmetry, order, "
                        "delay) or rbw (the paper's class); default: rbw on the virtual rig, auto "
                        "with --plant, --bridge or --recordings")
    p.add_argument("--json", action="store_true",
                   help="print the comparison as JSON on stdout, the schema of pmp compare --json "
                        "(progress goes to stderr)")
    p.set_defaults(func=_run)
    return p
