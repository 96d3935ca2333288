"""`pmp info FMU`: every variable with causality, unit, start and description; the controller's
modes by name; a warning for each feedback mode whose gains are all 0."""
from cosim.fmu import read_model_info
from fmus.pmp_model import MODES
from pmp.cli import main
from pmp.info import gain_warnings, modes_of


def _row(out, name):
    return next(line.split() for line in out.splitlines() if line.split()[:1] == [name])


def test_every_variable_of_the_plant(fmu_dir, capsys):
    path = fmu_dir / "PmpPlant.fmu"
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    model = read_model_info(path)
    for v in model.variables.values():
        row = _row(out, v.name)
        assert row[1:3] == [v.causality, v.type]
        assert v.description.split()[0] in out
    assert _row(out, "u")[3] == "V" and _row(out, "y")[3] == "um"
    assert _row(out, "beta")[4] == f"{model.variables['beta'].start:.10g}"
    assert "modes:" not in out and "warning" not in out


def test_controller_modes_by_name_and_zero_gain_warnings(fmu_dir, capsys):
    path = fmu_dir / "PmpController.fmu"
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    model = read_model_info(path)
    assert modes_of(model) == {v: k for k, v in MODES.items()}  # the core's MODES, by number
    modes_line = next(line for line in out.splitlines() if line.startswith("modes:"))
    assert all(f"{n} {name}" in modes_line for name, n in MODES.items())
    warned = [line for line in out.splitlines() if line.startswith("warning:")]
    assert warned == gain_warnings(model)
    pid_zero = all(model.variables[g].start == 0 for g in ("kp", "ki", "kd"))
    assert any("(ibw_pid)" in w for w in warned) == pid_zero


def test_zero_gain_warnings_follow_the_values(fmu_dir):
    model = read_model_info(fmu_dir / "PmpController.fmu")
    zero = gain_warnings(model, {"kp": 0.0, "ki": 0.0, "kd": 0.0, "mu": 0.0})
    assert [w.split("(")[1].split(")")[0] for w in zero] == [
        "ibw_pid", "ipi_pid", "ibw_mrac", "rdi_pid", "rdi_mrac"]  # icc has no feedback
    assert gain_warnings(model, {"kp": 0.0, "ki": 0.0, "kd": 0.0, "mu": 2.0}) == [
        w for w in zero if "pid" in w]
    assert gain_warnings(model, {"kp": 0.0, "ki": 30.0, "kd": 0.0, "mu": 2.0}) == []


def test_missing_fmu_is_one_line_exit_2(tmp_path, capsys):
    assert main(["info", str(tmp_path / "none.fmu")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "none.fmu: no such file" in err
    assert main(["info", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"pmp info: error: {tmp_path}: is a folder; an FMU file (.fmu) is expected"


def test_a_file_that_is_not_an_fmu_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "notes.fmu"
    bad.write_text("not a zip")
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"pmp info: error: {bad}: not a readable FMU"), err
