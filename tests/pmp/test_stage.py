"""A stage's identified model after `pmp identify`: `pmp tune --parameters`, the stability check
the pipeline makes before any closed-loop run, and `pmp build --parameters --gains --mode`."""
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

from fmus.pmp_model import Controller
from fmus.start_values import core_arguments
from pmp.cli import main
from pmp.stage import check_loops, read_identified, tuning_inputs
from pmp.tuning import read_gains, write_gains

IDENTIFIED = Path(__file__).resolve().parents[2] / "scenarios" / "identified.toml"
GAINS = {"ibw_pid": {"kp": 0.3, "ki": 6000.0, "kd": 6e-6}, "ipi_pid": {"kp": 0.3, "ki": 6000.0, "kd": 5e-6},
         "rdi_pid": {"kp": 0.16, "ki": 2100.0, "kd": 2.9e-5}, "ibw_mrac": {"mu": 0.14},
         "rdi_mrac": {"mu": 0.001}}


def starts(fmu):
    root = ET.fromstring(zipfile.ZipFile(fmu).read("modelDescription.xml"))
    return {sv.get("name"): sv[0].get("start") for sv in root.iter("ScalarVariable")}


def one_line_error(capsys, argv, code=2):
    assert main(argv) == code
    err = [line for line in capsys.readouterr().err.strip().splitlines()
           if not line.startswith("building ")]
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def test_tune_on_an_identified_model_writes_gains_better_there(tmp_path, capsys):
    out = tmp_path / "gains.toml"
    assert main(["tune", "--parameters", str(IDENTIFIED), "-o", str(out)]) == 0
    assert f"written: {out}" in capsys.readouterr().out
    tuned, frozen = read_gains(out), read_gains()
    assert set(tuned) == set(frozen)
    text = out.read_text()
    assert "[rdi_pid.tuning]" in text and "(tuned on" not in text
    # the identified model is not the default platform: its own gains, and they do at least as
    # well there as the default platform's frozen ones (the same cost, pmp.tuning)
    from pmp.tuning import tuning_cost
    model, ctrl = tuning_inputs(read_identified(IDENTIFIED))
    assert tuned["rdi_pid"] != frozen["rdi_pid"]
    own = tuning_cost("rdi_pid", tuned["rdi_pid"], model, ctrl)
    assert own <= tuning_cost("rdi_pid", frozen["rdi_pid"], model, ctrl) * 1.001 and own < 0.03
    # held to ICC on the comparison's references there (pmp.tuning, against_icc), IBW+PID gives
    # up the three tones' optimum, which the frozen gains sit at: 9-27 % worse than ICC in MAX %
    # on the fast triangles (on the default platform, tests/pmp/test_tuning.py)
    import tomllib
    figures = {m: t["tuning"] for m, t in tomllib.loads(text).items()}
    assert all(f["icc_ratio"] <= 1.02 or "worse_than_icc" in f for f in figures.values()), figures
    assert figures["ibw_pid"]["icc_ratio"] < 1.1, figures
    assert tuning_cost("ibw_pid", tuned["ibw_pid"], model, ctrl) > \
        tuning_cost("ibw_pid", frozen["ibw_pid"], model, ctrl)


def test_tune_with_parameters_never_writes_the_frozen_gains_unasked(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    bad = tmp_path / "gains_only.toml"
    write_gains({"ibw_mrac": {"mu": 1.0, "tuning": {"rms_um": 0.1, "cost_um": 0.1}}}, bad)
    for argv, said in ((["--parameters", str(tmp_path / "none.toml")], "none.toml: no such file"),
                       (["--parameters", str(bad)], "missing table [bouc_wen]")):
        err = one_line_error(capsys, ["tune", *argv])
        assert err.startswith("pmp tune: error: ") and said in err, err
    assert not (tmp_path / "gains.toml").exists()  # the default with --parameters, not written


def test_the_stability_check_passes_tuned_gains_and_refuses_a_limit_cycle():
    model, ctrl = tuning_inputs(read_identified(IDENTIFIED))
    figures = check_loops(GAINS, model, ctrl)
    assert set(figures) == set(GAINS)
    assert all(rms <= base * 1.01 for rms, base in figures.values()), figures  # none worse than ICC
    assert max(figures[m][0] for m in ("ibw_pid", "ipi_pid", "rdi_pid")) < 0.01, figures
    with pytest.raises(ValueError) as got:
        check_loops({**GAINS, "ibw_pid": {"kp": 5.0, "ki": 6000.0, "kd": 6e-6}}, model, ctrl)
    said = str(got.value)
    assert said.startswith("ibw_pid (kp = 5, ki = 6000, kd = 6e-06): the loop tuned on the "
                           "identified model is unstable") and "\n" not in said
    assert "nothing was run on the plant" in said


def test_build_bakes_the_stage_controller(tmp_path, open_fmu, capsys):
    gains = write_gains({m: {**g, "tuning": {"rms_um": 0.0, "cost_um": 0.0}}
                         for m, g in GAINS.items()}, tmp_path / "g.toml")
    out = tmp_path / "stage"
    assert main(["build", "--parameters", str(IDENTIFIED), "--gains", str(gains),
                 "--mode", "rdi_pid", "-o", str(out)]) == 0
    md = starts(out / "PmpController.fmu")
    ident = read_identified(IDENTIFIED).fmu_parameters()["controller"]
    assert {k: float(md[k]) for k in ident} == ident  # inverse, model, PI operators
    assert md["mode"] == "4" and [float(md[k]) for k in ("kp", "ki", "kd")] == [0.16, 2100.0, 2.9e-5]
    assert float(md["mu"]) == 0.14  # the IBW MRAC's, as the frozen default takes it
    # the FMU runs the stage's controller from its start values alone (as fmusim would)
    f = open_fmu(out / "PmpController.fmu").init()
    core = Controller.from_parameters(**core_arguments({**ident, "mode": 4, **GAINS["rdi_pid"]}))
    for k in range(30):
        r = 10.0 + 0.1 * k
        f.set(r=r, y=r - 1.0, r_next=r + 0.1)
        f.s.doStep(k * 1e-4, 1e-4)
        assert f.get("u")[0] == core.step(r, r - 1.0, r + 0.1)


def test_build_errors_are_one_line_and_build_nothing(tmp_path, capsys):
    out = tmp_path / "fmus"
    for argv, said in (
            (["--parameters", str(IDENTIFIED)], "--parameters: give the output folder (-o DIR)"),
            (["--mode", "icc", "-o", str(out)], "--mode 'icc': a feedback controller is expected"),
            (["--gains", str(tmp_path / "no.toml"), "-o", str(out)], "no.toml: no such gains file"),
            (["--parameters", str(tmp_path / "no.toml"), "-o", str(out)], "no.toml: no such file")):
        err = one_line_error(capsys, ["build", *argv])
        assert err.startswith("pmp build: error: ") and said in err, err
    assert not any(out.glob("*.fmu"))


class Extended:
    """An identification whose model has parts the paper's has not (the model core's optional
    asymmetry, an extra pole, an input delay): they come as entries of fmu_parameters()."""
    EXTRA = {"d2": 0.03, "fp1": 4000.0, "delay": 1}

    def fmu_parameters(self):
        t = read_identified(IDENTIFIED).fmu_parameters()
        return {"plant": {**t["plant"], **self.EXTRA}, "controller": t["controller"]}


def test_new_model_parameters_flow_through_tuning_the_check_and_the_build(tmp_path, capsys):
    import tomllib
    from fmus.pmp_model.files import dumps_toml
    from pmp.tuning import tracking_rms
    model, ctrl = tuning_inputs(Extended())
    plain = tuning_inputs(read_identified(IDENTIFIED))[0]
    assert model == {**plain, **Extended.EXTRA}
    # they reach the simulations: the same loop scores otherwise on the extended model
    gains = {"rdi_pid": GAINS["rdi_pid"]}
    assert check_loops(gains, model, ctrl)["rdi_pid"][0] > 10 * check_loops(gains, plain, ctrl)["rdi_pid"][0]
    assert tracking_rms("rdi_pid", GAINS["rdi_pid"], model, ctrl) > 10 * tracking_rms(
        "rdi_pid", GAINS["rdi_pid"], plain, ctrl)
    tables = tomllib.loads(IDENTIFIED.read_text())
    tables["plant"].update(Extended.EXTRA)
    (tmp_path / "ext.toml").write_text(dumps_toml(tables))
    assert main(["build", "--parameters", str(tmp_path / "ext.toml"), "-o", str(tmp_path / "b")]) == 0
    md = starts(tmp_path / "b" / "PmpPlant.fmu")
    assert (float(md["d2"]), float(md["fp1"]), md["delay"]) == (0.03, 4000.0, "1")


def test_the_identified_creep_reaches_the_baked_controller(tmp_path):
    """`pmp build --parameters` on a stage with creep: PmpController.fmu starts with the
    identified modes (its inverse creep feed-forward, docs/model.md "Creep compensation")."""
    from tests.pmp.test_tuning import FOREIGN
    ident = read_identified(FOREIGN)
    path = ident.write(tmp_path / "p.toml")  # as `pmp identify` writes it today
    assert main(["build", "--parameters", str(path), "-o", str(tmp_path / "b")]) == 0
    md = starts(tmp_path / "b" / "PmpController.fmu")
    want = {k: v for k, v in ident.fmu_parameters()["controller"].items() if k.startswith("creep_")}
    assert len(want) == 6 and want["creep_gain2"] > 0.01
    assert {k: float(md[k]) for k in want} == want
