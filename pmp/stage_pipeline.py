"""`pmp pipeline --plant FMU | --bridge HOST:PORT | --recordings DIR`: the paper's workflow on a
stage of your own (docs/pipeline.md).

1. record: the two identification excitations of pmp.experiments into the plant (any FMI 2.0
   co-simulation FMU with u [V] in, y [um] out, or the rig through PmpBridge.fmu), through the
   master (a plant FMU of its own has no twin in the fast engine), written as CSV (t, u, y);
   `--recordings DIR` takes the two files from DIR instead;
2. identify (params.toml), 3. tune on the identified model, the one procedure (gains.toml);
4. check: every tuned loop on the identified model (pmp.stage.check_loops); an unstable one
   stops the pipeline in one line, before any closed-loop run on the plant;
5. bake: PmpController.fmu and PmpPlant.fmu with the identified values and the tuned gains as
   start values (`pmp build --parameters --gains`) into fmus/;
6. compare: Tables 1-3, Fig. 15 and the robustness runs with the plant as the platform, through
   the master, on the baked FMUs (pmp.paper.Comparison with a pmp.plant_fmu.PlantFMU); not with
   --recordings (no plant to run).
"""
import json
import sys
from pathlib import Path

from cosim import run
from fmus.build import build_all, ensure_fmus
from fmus.pmp_model.files import atomic_open, check_output_dir
from fmus.pmp_model.recording import write_csv
from pmp.experiments import EXCITATIONS, FMUS, STAGE_EXCITATIONS
from pmp.paper import RESULT_NAMES, Comparison, report
from pmp.plant_fmu import PlantFMU
from pmp.stage import check_loops, controller_parameters, tuning_inputs
from pmp.tuning import gains_only, tune_all, write_gains

FMU_DIR = "fmus"  # the baked FMUs, in the pipeline's folder
BAKED = ("PmpPlant", "PmpController")
WRITTEN = ("params.toml", "gains.toml")
FORMATS = (".csv", ".mat")


def recording_files(folder):
    """[sine, sweep(, wide)]: the excitation recordings in `folder`, named as the pipeline writes
    them (sine_1hz, sweep_1_100hz and, when there, chirp_1_3000hz; .csv or .mat); ValueError in
    one line naming what is missing."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"--recordings {folder}: " + ("is a file" if folder.exists() else
                         "no such folder") + "; a folder with the two excitation recordings "
                         "is expected")
    found, missing = [], []
    for name in STAGE_EXCITATIONS:  # the paper's two, then the wide chirp if it was recorded
        path = next((p for p in (folder / f"{name}{ext}" for ext in FORMATS) if p.is_file()), None)
        if path is not None:
            found.append(path)
        elif name in EXCITATIONS:
            missing.append(f"{name}.csv")
    if missing:
        raise ValueError(f"--recordings {folder}: no {' or '.join(missing)} (.csv or .mat); "
                         "expected the two excitation recordings `pmp pipeline` writes into "
                         f"its recordings/ folder: {', '.join(f'{n}.csv' for n in EXCITATIONS)}")
    return found


def record_on(platform, out_dir):
    """The excitation recordings from the plant, through the master, as CSV files t, u, y."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, (reference, duration) in STAGE_EXCITATIONS.items():
        res = run(platform.recording_scenario(name, reference, duration), progress=False)
        path = out_dir / f"{name}.csv"
        with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
            write_csv(fh, res.t, res.signals[f"plant.{platform.u}"],
                      res.signals[f"plant.{platform.y}"])
        paths.append(path)
    return paths


def _platform(plant, signals, bridge, build_dir, timeout_ms, values):
    if plant is not None:
        return PlantFMU.open(plant, signals, values)
    if bridge is not None:
        return PlantFMU.bridge(bridge, build_dir, timeout_ms)
    return None


def _identify(records, out, log, identify_options):
    from identification import identify  # numba: loaded only when the pipeline runs
    # structure selection is the default here (identify's own is the paper's class, rbw): it
    # fits the wide chirp; the paper's class takes the two
    options = {"structure": "auto", **identify_options}
    wide = records[2:] if options["structure"] == "auto" else []
    ident = identify(*records[:2], *wide, **options)
    ident.write(out / "params.toml")
    print(ident.summary(), file=log)
    return ident


def _tune_and_check(ident, out, log):
    model, ctrl = tuning_inputs(ident)
    gains = tune_all(plant_params=model, controller_params=ctrl, against_icc=True)
    write_gains(gains, out / "gains.toml", note="(tuned on the identified model by pmp pipeline)")
    loops = check_loops(gains, model, ctrl)  # ValueError: nothing runs on the plant
    for mode, (rms, base) in loops.items():
        t = gains[mode].get("tuning", {})
        said = (f"; on the comparison's references at most {t['icc_ratio']:.2f}x ICC"
                if "icc_ratio" in t else "") + \
            (f", worse than ICC on {t['worse_than_icc']}" if "worse_than_icc" in t else "")
        print(f"  {mode:9s} r - y RMS {rms:.4f} um on the identified model's 23 Hz test tone "
              f"(ICC {base:.4f} um): stable{said}", file=log)
    return model, gains, loops


def stage_pipeline(out_dir="pipeline", build_dir=None, plant=None, signals=None, bridge=None,
                   recordings=None, as_json=False, stream=None, timeout_ms=1000,
                   identify_options=None, plant_parameters=None):
    """The workflow of the module docstring on one source (plant, bridge or recordings);
    returns the Comparison (None with recordings). plant_parameters: {name: value} given to
    the plant FMU in every run (--set)."""
    stream = stream or sys.stdout
    log = sys.stderr if as_json else stream  # with --json, stdout holds the JSON only
    out = Path(out_dir)
    check_output_dir(out, WRITTEN + (() if recordings else RESULT_NAMES))
    check_output_dir(out / FMU_DIR, tuple(f"{n}.fmu" for n in BAKED))
    if recordings is not None:
        records = recording_files(recordings)
    else:
        check_output_dir(out / "recordings", tuple(f"{n}.csv" for n in STAGE_EXCITATIONS))
    if recordings is None:  # the runs' FMUs; the baked ones are built from the sources
        build_dir = ensure_fmus(FMUS + (("PmpBridge",) if bridge else ()), build_dir)
    platform = _platform(plant, signals, bridge, build_dir, timeout_ms, plant_parameters)
    out.mkdir(parents=True, exist_ok=True)
    steps = 5 if platform is None else 6
    if platform is not None:
        print(f"1/{steps} recording the excitation responses of the {platform.label} "
              "(through the master) ...", file=log)
        records = record_on(platform, out / "recordings")
    else:
        print(f"1/{steps} reading the recordings {', '.join(map(str, records))} ...", file=log)
    print(f"2/{steps} identifying ...", file=log)
    ident = _identify(records, out, log, identify_options or {})
    print(f"3/{steps} tuning the feedback gains on the identified model ...", file=log)
    print(f"4/{steps} checking each tuned loop on the identified model ...", file=log)
    model, gains, loops = _tune_and_check(ident, out, log)
    print(f"5/{steps} baking the stage's FMUs into {out / FMU_DIR} ...", file=log)
    baked = build_all(out / FMU_DIR, BAKED, parameters=out / "params.toml",
                      gains=out / "gains.toml")
    written = (out / "params.toml", out / "gains.toml", *baked.values())
    if platform is None:
        _report_identified(gains, loops, written, as_json, stream)
        return None
    print(f"6/{steps} comparing on the {platform.label} (through the master) ...", file=log)
    params = {**controller_parameters(ident), **{f"model.{k}": v for k, v in model.items()}}
    cmp = Comparison(out / FMU_DIR, parameters=params, gains=gains_only(gains),
                     platform=platform).run_all()
    report(cmp, out, as_json, stream, also_written=written)
    return cmp


def _report_identified(gains, loops, written, as_json, stream):
    """--recordings: no closed-loop runs; the gains and the loop check, as text or JSON."""
    figures = {m: {"rms_um": rms, "icc_rms_um": base} for m, (rms, base) in loops.items()}
    if as_json:
        print(json.dumps({"rows": [], "gains": gains_only(gains), "loops": figures}, indent=2),
              file=stream)
    else:
        for mode, values in gains_only(gains).items():
            print(f"{mode:9s} " + "  ".join(f"{k}={v:.6g}" for k, v in values.items()),
                  file=stream)
    print("written: " + ", ".join(map(str, written)), file=sys.stderr if as_json else stream)
