"""Scenario files: parsed once, validated once, every error one line naming file and key."""
import math
import sys
from pathlib import Path

import pytest

from tests.cosim.fixtures.cosim_fixtures import loop_text

from cosim import Scenario, ScenarioError
from cosim.references import Sine



@pytest.fixture
def fmu_dir(fmus):
    return fmus["cosim_fx_plant"].parent


def load(tmp_path, fmu_dir, text, name="x.toml"):
    path = tmp_path / name
    path.write_text(text)
    return Scenario.load(path, build_dir=fmu_dir)


def error(tmp_path, fmu_dir, text):
    with pytest.raises(ScenarioError) as e:
        load(tmp_path, fmu_dir, text)
    msg = str(e.value)
    assert "\n" not in msg, "errors are one line"
    assert msg.startswith(str(tmp_path / "x.toml") + ": "), msg
    return msg


def test_loads_into_typed_objects(tmp_path, fmu_dir):
    sc = load(tmp_path, fmu_dir, loop_text(duration=0.5))
    assert sc.name == "loop" and sc.n_steps == 5000 and sc.step_size == 1e-4
    assert [f.name for f in sc.fmus] == ["controller", "plant"]
    assert sc.fmus[0].parameters == {"kp": 0.5, "kff": 1.0, "kpre": 0.3}
    assert isinstance(sc.reference.signal, Sine)
    assert sc.reference.targets == ("controller.r",)
    assert sc.reference.ahead == ("controller.r_next",), "an input named r_next gets r[k+1]"
    assert [(c.source, c.target) for c in sc.connections] == [
        ("plant.y", "controller.y"), ("controller.u", "plant.u")]
    assert sc.recorded_names() == ["r", "controller.y", "controller.r", "controller.r_next",
                                   "controller.u", "controller.e", "plant.u", "plant.y"]
    # feedthrough from ModelStructure: u depends on inputs (row k), y on none (row k+1)
    assert sc.fmu("controller").output_row_offset("u") == 0
    assert sc.fmu("plant").output_row_offset("y") == 1


def test_unknown_key(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, "duraton = 1.0\n" + loop_text())
    assert "duraton: unknown key (did you mean 'duration'?" in msg
    msg = error(tmp_path, fmu_dir, loop_text().replace("[fmu.parameters]\ntau",
                                                       "[fmu.paramters]\ntau"))
    assert ": fmu[1].paramters: unknown key (did you mean 'parameters'?" in msg


def test_wrong_type(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text().replace("duration = 0.05", 'duration = "1"'))
    assert "duration: expected a number of seconds, got '1' (string)" in msg
    msg = error(tmp_path, fmu_dir, loop_text(kp="true"))
    assert "fmu[0].parameters.kp: kp is Real: expected a number, got True (boolean)" in msg
    text = loop_text().replace("kpre = 0.3", 'kpre = 0.3\nmode = "three"')
    msg = error(tmp_path, fmu_dir, text)
    assert "fmu[0].parameters.mode: mode is Integer: expected a whole number, got 'three'" in msg
    msg = error(tmp_path, fmu_dir, loop_text().replace("kpre = 0.3", "kpre = 0.3\nmode = 1.5"))
    assert "mode is Integer" in msg


def test_unknown_parameter_variable(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text().replace("kpre = 0.3", "kpre = 0.3\nmdoe = 3"))
    assert msg.endswith("x.toml: fmu[0].parameters.mdoe: unknown variable 'mdoe' (did you mean "
                        "'mode'? CosimFxPControl has: kp, kff, kpre, mode, y, r, r_next)"), msg


def test_output_is_not_settable(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text().replace("kpre = 0.3", "kpre = 0.3\nu = 1.0"))
    assert "fmu[0].parameters.u: 'u' is continuous output: only parameters and inputs" in msg


def test_missing_fmu_file(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text().replace("CosimFxPlant.fmu", "Nope.fmu"))
    assert "fmu[1].path: FMU file not found: 'Nope.fmu' (looked in " in msg
    assert str(fmu_dir) in msg and str(tmp_path) in msg


def test_not_an_fmu(tmp_path, fmu_dir):
    (tmp_path / "bad.fmu").write_text("not a zip")
    msg = error(tmp_path, fmu_dir, loop_text().replace("CosimFxPlant.fmu", str(tmp_path / "bad.fmu")))
    bad = tmp_path / "bad.fmu"
    assert f"fmu[1].path: {bad}: not a readable FMU (BadZipFile: " in msg, msg
    assert msg.count(str(bad)) == 1 and "an FMI 2.0 co-simulation .fmu" in msg
    (tmp_path / "Unpacked.fmu").mkdir()
    msg = error(tmp_path, fmu_dir, loop_text().replace("CosimFxPlant.fmu", "Unpacked.fmu"))
    assert msg.endswith(f"fmu[1].path: {tmp_path / 'Unpacked.fmu'}: is a folder; a .fmu file (a "
                        "zip with modelDescription.xml) is expected"), msg


def test_unknown_variable_in_connection(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text().replace('from = "plant.y"', 'from = "plant.yy"'))
    assert msg.endswith("connection[0].from: unknown output 'yy' of plant (did you mean 'y'? "
                        "CosimFxPlant has: y)"), msg
    msg = error(tmp_path, fmu_dir, loop_text().replace('from = "plant.y"', 'from = "plnt.y"'))
    assert ("connection[0].from: 'plnt.y': unknown FMU 'plnt' (did you mean 'plant'? "
            "FMUs: controller, plant)") in msg
    msg = error(tmp_path, fmu_dir, loop_text().replace('to = "controller.y"', 'to = "controller.u"'))
    assert "connection[0].to: 'u' of controller is an output variable, not an input" in msg


def test_input_driven_twice(tmp_path, fmu_dir):
    # an array-of-tables header after [reference] still appends to the top-level array
    text = loop_text() + '\n[[connection]]\nfrom = "controller.e"\nto = "plant.u"\n'
    msg = error(tmp_path, fmu_dir, text)
    assert "connection[2].to: plant.u is already driven by controller.u" in msg


def test_duration_not_whole_steps(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text(duration=0.00015))
    assert "duration: 0.00015 s is not a whole number of 0.0001 s steps (1.5 steps" in msg
    sc = load(tmp_path, fmu_dir, loop_text(duration=0.3))  # 0.3/1e-4 = 2999.9999999999995
    assert sc.n_steps == 3000
    with pytest.raises(ScenarioError, match="duration .override.: 0.12345 s is not a whole"):
        sc.with_duration(0.12345)
    assert sc.with_duration(0.5).n_steps == 5000


def test_toml_syntax_error(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text() + "\nthis is not toml\n")
    assert "not valid TOML" in msg and "line" in msg


def test_fmu_names(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text().replace('name = "plant"', 'name = "controller"'))
    assert "fmu[1].name: 'controller' is already the name of fmu[0]" in msg
    msg = error(tmp_path, fmu_dir, loop_text().replace('name = "plant"', 'name = "pl.ant"'))
    assert "fmu[1].name: 'pl.ant': expected letters" in msg


def test_reference_errors(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text().replace('kind = "sine"', 'kind = "sinus"'))
    assert "reference.kind: unknown kind 'sinus' (known: sine, triangle," in msg
    msg = error(tmp_path, fmu_dir, loop_text().replace("frequency = 100.0", "freq = 100.0"))
    assert "reference.freq: unknown parameter for kind 'sine' (accepted: amplitude, frequency" in msg
    msg = error(tmp_path, fmu_dir, loop_text().replace("frequency = 100.0", "frequency = -1"))
    assert "reference.frequency: -1 must be > 0" in msg
    msg = error(tmp_path, fmu_dir, loop_text().replace('to = "controller.r"', ""))
    assert "reference.to: missing" in msg
    # t is every result file's time column: a reference of that name would be a second one
    msg = error(tmp_path, fmu_dir, loop_text().replace('kind = "sine"', 'kind = "sine"\nname = "t"'))
    assert msg.endswith("reference.name: 't': expected letters, digits and _, not t (the time)")


def test_infinite_step_size_and_bound_are_refused(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, "step_size = inf\n" + loop_text())
    assert msg.endswith("step_size: inf: expected a finite number of seconds > 0 (default "
                        "0.0001)"), msg
    msg = error(tmp_path, fmu_dir, loop_text(extra='\n[expect]\nactual = "plant.y"\n'
                                                   'rms_um = inf\n'))
    assert msg.endswith("expect.rms_um: inf: expected a finite number >= 0"), msg
    msg = error(tmp_path, fmu_dir, loop_text().replace('to = "controller.r"', 'to = "controller.y"'))
    assert "reference.to: controller.y is already driven by plant.y" in msg


def test_record_and_expect(tmp_path, fmu_dir):
    text = 'record = ["plant.*"]\n' + loop_text() + '\n[expect]\nactual = "plant.y"\nrms_um = 1.0\n'
    sc = load(tmp_path, fmu_dir, text)
    assert sc.recorded_names() == ["plant.u", "plant.y", "r"], "expectation signals are added"
    assert sc.expect[0].desired == "r" and sc.expect[0].bounds() == {"rms_um": 1.0}
    msg = error(tmp_path, fmu_dir, 'record = ["plnt.*"]\n' + loop_text())
    assert "record[0]: 'plnt.*' matches no signal (signals: r, controller.y" in msg
    msg = error(tmp_path, fmu_dir, loop_text() + '\n[expect]\nactual = "plant.y"\n')
    assert "expect: no bound given (expected one of max_percent, rms_um, max_abs_um)" in msg
    msg = error(tmp_path, fmu_dir, loop_text() + '\n[expect]\nactual = "plant.z"\nrms_um = 1\n')
    assert "expect.actual: unknown signal 'plant.z'" in msg
    msg = error(tmp_path, fmu_dir, loop_text() + '\n[[expect]]\nactual = "plant.y"\nrms = 1\n')
    assert "expect[0].rms: unknown key (did you mean 'rms_um'?" in msg


def test_parameter_file_with_prefix_map(tmp_path, fmu_dir):
    (tmp_path / "ident.toml").write_text(
        'fitted = "2026-01-01"\n[first_order]\ntau = 2e-3\ngain = 0.9\nb = [0.1, 0.2]\n'
        '[first_order.fit]\nrms_um = 0.1\n[fit]\nrounds = 3\n')  # arrays, nested tables: skipped
    base = loop_text().replace('path = "CosimFxPlant.fmu"',
                               'path = "CosimFxPlant.fmu"\nparameter_file = "ident.toml"\n'
                               'parameter_prefix = { first_order = "" }')
    sc = load(tmp_path, fmu_dir, base.replace("tau = 0.001\ngain = 1.0", "y0 = 1.0"))
    assert sc.fmu("plant").parameters == {"tau": 2e-3, "gain": 0.9, "y0": 1.0}
    # the scenario's own parameters override the file
    sc = load(tmp_path, fmu_dir, base)
    assert sc.fmu("plant").parameters["tau"] == 1e-3
    msg = error(tmp_path, fmu_dir, base.replace('first_order = ""', 'first_order = "", bw = "bw_"'))
    assert "fmu[1].parameter_prefix.bw: " in msg and "has no table [bw]" in msg
    (tmp_path / "ident2.toml").write_text("[lag]\ntau = 2e-3\nrms_um = 0.1\n")
    msg = error(tmp_path, fmu_dir, base.replace("ident.toml", "ident2.toml")
                .replace('first_order = ""', 'lag = "first_"'))
    assert "[lag] tau -> 'first_tau': unknown variable 'first_tau'" in msg
    # the master knows no fit-figure names: one in an applied table is an unknown variable, and
    # with a prefix map given, the error does not suggest giving one
    msg = error(tmp_path, fmu_dir, base.replace("ident.toml", "ident2.toml")
                .replace('first_order = ""', 'lag = ""'))
    assert "[lag] rms_um: unknown variable 'rms_um'" in msg and "parameter_prefix" not in msg


def test_parameter_file_without_prefix_map_reads_the_fmus_own_table(tmp_path, fmu_dir):
    """[plant] applies to the FMU named plant; [controller], [fit], ... are not read."""
    (tmp_path / "ident.toml").write_text('[plant]\ntau = 2e-3\n[plant.fit]\nrms_um = 0.1\n'
                                         '[controller]\nkp = 9.0\n[fit]\nrounds = 3\n')
    base = loop_text().replace('path = "CosimFxPlant.fmu"',
                               'path = "CosimFxPlant.fmu"\nparameter_file = "ident.toml"')
    sc = load(tmp_path, fmu_dir, base.replace("tau = 0.001\ngain = 1.0", "y0 = 1.0"))
    assert sc.fmu("plant").parameters == {"tau": 2e-3, "y0": 1.0}
    (tmp_path / "ident.toml").write_text('[plant]\ntua = 2e-3\n')
    msg = error(tmp_path, fmu_dir, base)
    assert "ident.toml: [plant] tua: unknown variable 'tua' (did you mean 'tau'?" in msg
    assert msg.endswith("; map tables to prefixes with parameter_prefix)"), msg
    (tmp_path / "ident.toml").write_text('[lag]\ntau = 2e-3\n')
    msg = error(tmp_path, fmu_dir, base)
    assert "fmu[1].parameter_file: " in msg and "has no table [plant], the one for FMU " \
        "'plant' (tables: lag; map one with parameter_prefix" in msg


def test_unreadable_parameter_file_is_one_line_naming_it(tmp_path, fmu_dir):
    """The one reader of parameter files (fmus.pmp_model.files.read_fmu_tables), under the key."""
    base = loop_text().replace('path = "CosimFxPlant.fmu"',
                               'path = "CosimFxPlant.fmu"\nparameter_file = "ident.toml"')
    ident = tmp_path / "ident.toml"
    msg = error(tmp_path, fmu_dir, base)
    assert msg.endswith(f"fmu[1].parameter_file: {ident}: no such file"), msg
    ident.write_text("[plant\n")
    assert f"fmu[1].parameter_file: {ident}: not valid TOML (" in error(tmp_path, fmu_dir, base)
    ident.write_bytes(b"[plant]\ntau = '\xff'\n")  # not UTF-8: one line too, no traceback
    assert f"fmu[1].parameter_file: {ident}: not valid TOML (" in error(tmp_path, fmu_dir, base)


def test_gains_file_as_a_parameter_file(tmp_path, fmu_dir):
    """The layout of scenarios/gains.toml: gains in [<set>], tuning figures in [<set>.tuning]."""
    (tmp_path / "gains.toml").write_text('# gains\n[p_only]\nkp = 0.4\n'
                                         '[p_only.tuning]\nrms_um = 0.02\ncost_um = 0.02\n')
    text = loop_text().replace('path = "CosimFxPControl.fmu"',
                               'path = "CosimFxPControl.fmu"\nparameter_file = "gains.toml"\n'
                               'parameter_prefix = { p_only = "" }')
    assert 'parameter_file = "gains.toml"' in text
    sc = load(tmp_path, fmu_dir, text.replace("kp = 0.5\n", ""))
    assert sc.fmu("controller").parameters["kp"] == 0.4


def test_with_parameters_typed(tmp_path, fmu_dir):
    sc = load(tmp_path, fmu_dir, loop_text())
    sc2 = sc.with_parameters({"controller.mode": 1, "plant.tau": 2})
    assert sc2.fmu("controller").parameters["mode"] == 1
    assert sc2.fmu("plant").parameters["tau"] == 2.0 and isinstance(
        sc2.fmu("plant").parameters["tau"], float)
    assert sc.fmu("controller").parameters.get("mode") is None, "the original is unchanged"
    with pytest.raises(ScenarioError, match=r"override controller.mdoe: unknown variable 'mdoe' "
                                            r"\(did you mean 'mode'\?"):
        sc.with_parameters({"controller.mdoe": 3})
    with pytest.raises(ScenarioError, match="override ctrl.mode: unknown FMU 'ctrl'"):
        sc.with_parameters({"ctrl.mode": 3})
    with pytest.raises(ScenarioError, match="mode is Integer: expected a whole number, got 3.5"):
        sc.with_parameters({"controller.mode": 3.5})


def test_with_reference(tmp_path, fmu_dir):
    sc = load(tmp_path, fmu_dir, loop_text()).with_reference(frequency=50.0)
    assert sc.reference.signal.frequency == 50.0 and sc.reference.signal.amplitude == 18.0
    assert math.isclose(sc.skip_seconds(), 0.02)
    with pytest.raises(ScenarioError, match=r"reference.freq \(override\): unknown parameter"):
        sc.with_reference(freq=3)
    with pytest.raises(ScenarioError, match=r"reference.kind \(override\): the kind is the "
                       "scenario's; only its parameters can be overridden$"):
        sc.with_reference(kind="chirp")


def test_output_timing_option(tmp_path, fmu_dir):
    text = loop_text().replace('path = "CosimFxPControl.fmu"',
                               'path = "CosimFxPControl.fmu"\noutput_timing = { u = "state" }')
    sc = load(tmp_path, fmu_dir, text)
    assert sc.fmu("controller").output_row_offset("u") == 1
    assert sc.fmu("controller").output_row_offset("e") == 0
    msg = error(tmp_path, fmu_dir, text.replace('{ u = "state" }', '"later"'))
    assert "fmu[0].output_timing: 'later' is not one of auto, feedthrough, state" in msg
    msg = error(tmp_path, fmu_dir, text.replace('{ u = "state" }', '{ v = "state" }'))
    assert "fmu[0].output_timing.v: unknown output" in msg


def test_a_value_for_a_driven_input_is_an_error(tmp_path, fmu_dir):
    msg = error(tmp_path, fmu_dir, loop_text().replace("tau = 0.001", "tau = 0.001\nu = 1.0"))
    assert "fmu[1].parameters.u: plant.u is driven by controller.u: a value given here" in msg
    sc = load(tmp_path, fmu_dir, loop_text())
    with pytest.raises(ScenarioError, match=r"override controller.r: controller.r is driven by r"):
        sc.with_parameters({"controller.r": 1.0})
    with pytest.raises(ScenarioError, match=r"controller.r_next is driven by r\[k\+1\]"):
        sc.with_parameters({"controller.r_next": 1.0})


def test_edge_cases_are_load_errors(tmp_path, fmu_dir):
    """issue 12.7: a skip longer than the run, an infinite duration, a [[fmus]] typo."""
    msg = error(tmp_path, fmu_dir, loop_text(duration=0.05)
                + '\n[expect]\nactual = "plant.y"\nrms_um = 1.0\nskip = 0.05\n')
    assert msg.endswith("expect.skip: 0.05 s leaves nothing of the 0.05 s run to check "
                        "(expected < 0.05 s)"), msg
    msg = error(tmp_path, fmu_dir, loop_text().replace("duration = 0.05", "duration = inf"))
    assert msg.endswith("duration: inf s: must be finite"), msg
    typo = loop_text().replace("[[fmu]]", "[[fmus]]").replace("[fmu.", "[fmus.")
    msg = error(tmp_path, fmu_dir, typo)
    assert ": fmus: unknown key (did you mean 'fmu'? accepted: " in msg, msg
    sc = load(tmp_path, fmu_dir, loop_text(duration=0.05)
              + '\n[expect]\nactual = "plant.y"\nrms_um = 1.0\nskip = 0.04\n')
    assert sc.expect[0].skip == 0.04


def test_changed_scenarios_get_derived_names(tmp_path, fmu_dir):
    """issue 12.12: the copy's files do not overwrite the base scenario's."""
    sc = load(tmp_path, fmu_dir, loop_text())
    assert sc.with_parameters({"controller.kp": 0.8}).name == "loop+controller.kp=0.8"
    assert sc.with_reference(frequency=50.0).name == "loop+reference.frequency=50.0"
    assert sc.with_parameters({}).name == "loop" and sc.with_duration(0.02).name == "loop"
    many = sc.with_parameters({"controller.kp": 0.8, "controller.kff": 0.9, "plant.tau": 2e-3,
                               "plant.gain": 0.7})
    assert many.name.startswith("loop+") and len(many.name) == len("loop+") + 10
    assert many.name != sc.with_parameters({"controller.kp": 0.8, "controller.kff": 0.9,
                                            "plant.tau": 2e-3, "plant.gain": 0.6}).name
    assert sc.with_parameters({"controller.kp": 0.8}).with_name("mine").name == "mine"
