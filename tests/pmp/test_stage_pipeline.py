"""`pmp pipeline --plant FMU`, `--recordings DIR` and `--bridge HOST:PORT` end to end on a stage
that is not the default platform: PmpPlant.fmu built with other values (d, fn, zeta, 6 nm
noise) as a plant FMU of its own, run through the master.

The closed-loop part runs a reduced set of the paper's experiments (100 Hz, three controllers,
one Fig. 15 reference, two robustness runs) to keep the suite short: the pipeline's code is the
same for every experiment; `pmp pipeline --plant` runs them all (docs/pipeline.md)."""
import contextlib
import io
import json
import zipfile
from xml.etree import ElementTree as ET

import pytest

from fmus.build import build_all
from identification.params import BW_NAMES
from pmp import figures, paper
from pmp.cli import main
from pmp.tuning import read_gains

STAGE = {"d": 1.15, "fn": 1300.0, "zeta": 0.6, "noise_std": 0.006, "noise_seed": 3}
# a small search, and the paper's class (the stage is in it; structure selection is
# identification's to test): the pipeline's path is the same
FAST = ["--popsize", "10", "--maxiter", "60", "--structure", "rbw"]
REDUCED = {"FREQUENCIES": (100,), "CONTROLLERS": ("icc", "ibw_pid", "rdi_pid"),
           "FIG15": ("damped_sine",), "ROBUSTNESS": ("drift", "noise")}


def starts(fmu):
    root = ET.fromstring(zipfile.ZipFile(fmu).read("modelDescription.xml"))
    return {sv.get("name"): sv[0].get("start") for sv in root.iter("ScalarVariable")}


@pytest.fixture(scope="module")
def stage_fmu(tmp_path_factory):
    """PmpPlant.fmu with the stage's values as start values: a plant FMU the pipeline knows
    nothing of (it sets none of its parameters)."""
    tmp = tmp_path_factory.mktemp("stage")
    (tmp / "stage.toml").write_text("[plant]\n" + "".join(f"{k} = {v!r}\n" for k, v in STAGE.items()))
    return build_all(tmp / "fmu", ["PmpPlant"], parameters=tmp / "stage.toml")["PmpPlant"]


@pytest.fixture(scope="module")
def reduced():
    with pytest.MonkeyPatch.context() as mp:
        for name, value in REDUCED.items():
            for module in (paper, figures):
                if hasattr(module, name):
                    mp.setattr(module, name, value)
        yield


@pytest.fixture(scope="module")
def plant_run(stage_fmu, fmu_dir, reduced, tmp_path_factory):
    """pmp pipeline --plant STAGE --json: (output folder, JSON document, stderr)."""
    out = tmp_path_factory.mktemp("pipeline") / "out"
    stdout, stderr = io.StringIO(), io.StringIO()  # (capsys is function-scoped)
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(["pipeline", "--plant", str(stage_fmu), "-o", str(out), "--json",
                     "--build-dir", str(fmu_dir), *FAST])
    assert code == 0, stderr.getvalue()
    return out, json.loads(stdout.getvalue()), stderr.getvalue()


def test_plant_pipeline_identifies_tunes_bakes_and_compares_on_the_plant(plant_run):
    out, doc, err = plant_run
    params = (out / "params.toml").read_text()
    from identification import load_parameters
    ident = load_parameters(out / "params.toml")
    assert abs(ident.bw_["d"] / STAGE["d"] - 1) < 0.02, params
    assert abs(ident.fn_ / STAGE["fn"] - 1) < 0.02 and abs(ident.zeta_ / STAGE["zeta"] - 1) < 0.05
    assert "4/6 checking each tuned loop" in err and err.count(": stable") == 5
    rows = doc["rows"]
    assert set(rows[0]) == {"table", "waveform", "frequency_hz", "method", "max_error_percent",
                            "rms_error_um", "paper_max_error_percent", "paper_rms_error_um"}
    t1 = {r["method"]: r["rms_error_um"] for r in rows if r["table"] == 1}
    assert set(t1) == {"bw", "rbw"} and t1["rbw"] < 2 * STAGE["noise_std"] < t1["bw"], t1
    sine = {r["method"]: r["rms_error_um"] for r in rows if r["table"] == 2}
    # tuned on the identified model, the loops track the plant: the rate-dependent inverse
    # under PID at 100 Hz within 0.15 um, every feedback controller better than ICC
    assert sine["rdi_pid"] < 0.15 and sine["rdi_pid"] < sine["icc"] / 5, sine
    assert sine["ibw_pid"] < sine["icc"], sine
    robust = {(r["waveform"], r["method"]) for r in rows if r["table"] == "robustness"}
    assert robust == {(w, c) for w in REDUCED["ROBUSTNESS"] for c in REDUCED["CONTROLLERS"]}
    written = {p.name for p in out.iterdir()}
    assert {"comparison.csv", "params.toml", "gains.toml", "fig12_indices.png",
            "fig15_damped.png", "recordings", "fmus"} <= written, written
    assert len((out / "comparison.csv").read_text().splitlines()) == len(rows) + 1


def test_the_baked_controller_holds_the_identified_values_and_tuned_gains(plant_run):
    out, _, _ = plant_run
    from identification import load_parameters
    ident = load_parameters(out / "params.toml").fmu_parameters()
    gains = read_gains(out / "gains.toml")
    ctrl, plant = starts(out / "fmus" / "PmpController.fmu"), starts(out / "fmus" / "PmpPlant.fmu")
    assert {k: float(ctrl[k]) for k in ident["controller"]} == ident["controller"]
    assert {k: float(ctrl[k]) for k in ("kp", "ki", "kd")} == gains["ibw_pid"]
    assert float(ctrl["mu"]) == gains["ibw_mrac"]["mu"]
    assert {k: float(plant[k]) for k in ident["plant"]} == ident["plant"]


def test_recordings_identify_and_tune_the_same_without_closed_loop_runs(plant_run, tmp_path,
                                                                        fmu_dir, capsys):
    out, _, _ = plant_run
    again = tmp_path / "again"
    assert main(["pipeline", "--recordings", str(out / "recordings"), "-o", str(again),
                 "--build-dir", str(fmu_dir), "--json", *FAST]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["rows"] == [] and set(doc["loops"]) == set(doc["gains"])
    from identification import load_parameters
    a, b = (load_parameters(p / "params.toml") for p in (out, again))
    assert [a.bw_[k] for k in BW_NAMES] == [b.bw_[k] for k in BW_NAMES]  # the same data, seed
    assert a.fmu_parameters() == b.fmu_parameters()
    assert read_gains(again / "gains.toml") == read_gains(out / "gains.toml")
    assert not (again / "comparison.csv").exists() and (again / "fmus" / "PmpController.fmu").exists()


def test_an_unstable_tuned_loop_stops_before_any_run_on_the_plant(plant_run, tmp_path, fmu_dir,
                                                                  capsys, monkeypatch):
    from identification import load_parameters
    from pmp import stage_pipeline
    out, _, _ = plant_run
    ident = load_parameters(out / "params.toml")
    monkeypatch.setattr(stage_pipeline, "_identify", lambda *a: ident)
    tuned = read_gains(out / "gains.toml")
    tuned["ibw_pid"]["kp"] = 5.0  # a limit cycle on any model near this one
    monkeypatch.setattr(stage_pipeline, "tune_all", lambda **kw: tuned)
    monkeypatch.setattr(stage_pipeline, "record_on",
                        lambda *a: pytest.fail("the check comes after the recordings are given"))
    again = tmp_path / "again"
    assert main(["pipeline", "--recordings", str(out / "recordings"), "-o", str(again),
                 "--build-dir", str(fmu_dir)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert len(err) == 1 and err[0].startswith("pmp pipeline: error: ibw_pid (kp = 5, "), err
    assert "unstable on it" in err[0] and "nothing was run on the plant" in err[0]
    assert not (again / "fmus" / "PmpController.fmu").exists()


def test_structure_selection_is_the_default_and_fits_the_wide_chirp(tmp_path, monkeypatch):
    """From Python with no identify options the pipeline identifies as its CLI does (structure
    auto, the three recordings), not by identify()'s own default (rbw, which refuses the chirp)."""
    import identification
    from pmp import stage_pipeline
    calls = []

    class Fitted:
        def write(self, path):
            calls.append(("write", path))

        def summary(self):
            return "fitted"

    def identify(*records, **options):
        calls.append((records, options))
        return Fitted()
    monkeypatch.setattr(identification, "identify", identify)
    stage_pipeline._identify(["sine", "sweep", "chirp"], tmp_path, io.StringIO(), {})
    stage_pipeline._identify(["sine", "sweep", "chirp"], tmp_path, io.StringIO(), {"structure": "rbw"})
    assert calls[0] == (("sine", "sweep", "chirp"), {"structure": "auto"})
    assert calls[2] == (("sine", "sweep"), {"structure": "rbw"})
