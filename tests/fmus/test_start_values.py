"""Start values baked at build time (issue 9.3): the frozen gains in PmpController, so that every
feedback mode works in a tool that sets nothing; `pmp build --parameters FILE`."""
import zipfile
from xml.etree import ElementTree as ET

import pytest

from fmus.build import build_all
from fmus.pmp_model import Controller
from fmus.start_values import frozen_gains


def starts(fmu):
    root = ET.fromstring(zipfile.ZipFile(fmu).read("modelDescription.xml"))
    return {sv.get("name"): sv[0].get("start") for sv in root.iter("ScalarVariable")}


def test_controller_starts_from_the_frozen_gains(fmu_dir, open_fmu):
    gains = frozen_gains()
    assert set(gains) == {"kp", "ki", "kd", "mu"} and all(v > 0 for v in gains.values())
    md = starts(fmu_dir / "PmpController.fmu")
    assert {k: float(md[k]) for k in gains} == gains
    f = open_fmu(fmu_dir / "PmpController.fmu").init()  # nothing set, as fmusim does
    assert f.get(*gains) == list(gains.values())
    core = Controller.from_parameters(mode="ibw_mrac", **gains)
    for _ in range(50):
        f.set(r=10.0, y=9.0, r_next=10.0)
        f.s.doStep(0.0, 1e-4)
        assert f.get("u")[0] == core.step(10.0, 9.0, 10.0)


@pytest.mark.parametrize("mode", [1, 2, 3, 4, 5])
def test_every_feedback_mode_feeds_back_with_the_start_values(fmu_dir, open_fmu, mode):
    """A constant error of 1 um moves u away from the open-loop inverse's u in 100 samples."""
    u = {}
    for label, params in (("start", {}), ("no gains", dict(kp=0, ki=0, kd=0, mu=0))):
        f = open_fmu(fmu_dir / "PmpController.fmu", instance=f"{mode}{label}").init(mode=mode, **params)
        for _ in range(100):
            f.set(r=10.0, y=9.0, r_next=10.0)
            f.s.doStep(0.0, 1e-4)
        u[label] = f.get("u")[0]
    assert u["start"] - u["no gains"] > 1e-3  # the loop pushes u up towards r


def test_build_bakes_a_parameter_files_fmu_tables(tmp_path, open_fmu):
    params = tmp_path / "p.toml"
    params.write_text('[plant]\nd = 1.25\nfn = 1400.0\nb = [0.0, 1.0]\n[plant.fit]\nrms_um = 0.1\n'
                      '[controller]\nmode = 1\nkp = 0.2\n[bouc_wen]\nd = 9.0\n')
    out = build_all(tmp_path / "fmus", ["PmpPlant", "PmpController"], parameters=params)
    assert float(starts(out["PmpPlant"])["d"]) == 1.25 and float(starts(out["PmpPlant"])["fn"]) == 1400.0
    md = starts(out["PmpController"])
    assert md["mode"] == "1" and float(md["kp"]) == 0.2 and float(md["mu"]) == frozen_gains()["mu"]
    f = open_fmu(out["PmpPlant"]).init()
    assert f.get("d", "fn") == [1.25, 1400.0]


def test_an_unlimited_travel_bakes_a_valid_model_description(tmp_path, open_fmu):
    from fmpy.validation import validate_fmu  # why: only this test validates against the schema
    params = tmp_path / "p.toml"
    params.write_text("[plant]\ny_min = -inf\ny_max = inf\n")
    out = build_all(tmp_path / "fmus", ["PmpPlant"], parameters=params)
    assert validate_fmu(str(out["PmpPlant"])) == []  # repr's 'inf' is no xs:double; INF is
    assert (starts(out["PmpPlant"])["y_min"], starts(out["PmpPlant"])["y_max"]) == ("-INF", "INF")
    f = open_fmu(out["PmpPlant"]).init()
    assert f.get("y_min", "y_max") == [float("-inf"), float("inf")]


@pytest.mark.parametrize("text,words", [
    ("[plant]\nkp = 1.0\n", ["p.toml", "[plant] kp", "not a parameter of PmpPlant"]),
    ("[controller]\nmode = 1.5\n", ["p.toml", "[controller] mode", "an integer"]),
    ("[plant]\nd = 'x'\n", ["p.toml", "[plant] d", "a number"]),
    # as the master types it: an Integer takes a TOML integer, 1 not 1.0; a boolean is no number
    ("[controller]\nmode = 1.0\n", ["p.toml", "[controller] mode = 1.0", "an integer"]),
    ("[plant]\nd = true\n", ["p.toml", "[plant] d = True", "a number"]),
    # NaN: the core refuses it for every parameter; baked, start="nan" would never instantiate
    ("[controller]\nkp = nan\n", ["p.toml", "[controller] kp = nan", "a number, not NaN"]),
    ("[plant]\nd = 1.1\nrms_um = 0.2\n", ["p.toml", "[plant] rms_um", "not a parameter of PmpPlant"]),
    # each value fine, together not: the core's own check, before anything is built
    ("[plant]\nbeta = 0.1\n", ["p.toml: [plant] parameter beta = 0.1", "must be > |gamma|"]),
    ("[controller]\nkc_min = 2.0\nkc_max = 1.0\n", ["p.toml: [controller]", "kc_min"]),
    # a file that sets nothing is refused (it used to build with the defaults, silently)
    ("[bouc_wen]\nd = 1.1\n", ["p.toml: has no table [plant] or [controller] (tables: bouc_wen)"]),
    ("[plant\n", ["p.toml: not valid TOML"]),
    (b"\xff[plant]\n", ["p.toml: not valid TOML"]),
    (None, ["p.toml: no such file"]),
])
def test_a_bad_parameter_file_is_refused_before_any_build(tmp_path, text, words):
    params = tmp_path / "p.toml"
    if text is not None:
        params.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ValueError) as exc:
        build_all(tmp_path / "fmus", ["PmpPlant", "PmpController"], parameters=params)
    assert all(w in str(exc.value) for w in words) and "\n" not in str(exc.value), str(exc.value)
    assert not (tmp_path / "fmus").exists()


def test_a_parameter_file_for_no_fmu_being_built_is_refused(tmp_path):
    params = tmp_path / "p.toml"
    params.write_text("[plant]\nd = 1.1\n")
    with pytest.raises(ValueError, match="p.toml: sets \\[plant\\] of PmpPlant, \\[controller\\] of "
                                         "PmpController; none of these FMUs is being built"):
        build_all(tmp_path / "fmus", ["PmpDaq"], parameters=params)
    assert not (tmp_path / "fmus").exists()


def test_model_description_gives_the_bounds_the_core_enforces(fmu_dir):
    from fmpy import read_model_description
    ctl = {v.name: v for v in read_model_description(str(fmu_dir / "PmpController.fmu")).modelVariables}
    assert (ctl["mode"].min, ctl["mode"].max) == ("0", "5") or (int(ctl["mode"].min), int(ctl["mode"].max)) == (0, 5)
    assert float(ctl["mu"].min) == 0.0 and ctl["mu"].max is None
    plant = {v.name: v for v in read_model_description(str(fmu_dir / "PmpPlant.fmu")).modelVariables}
    assert float(plant["noise_std"].min) == 0.0 and float(plant["beta"].min) == 0.0
    assert plant["u"].min is None  # u is clamped by u_min/u_max, any value is accepted


@pytest.mark.parametrize("pid,mrac,words", [
    ("kp = nan\nki = 10.0", "mu = 0.05", ["gains.toml: parameter kp = nan", "finite"]),
    ("kp = 0.1\nki = inf", "mu = 0.05", ["gains.toml: parameter ki = inf", "finite"]),
    ("kp = 0.1\nki = 10.0", "mu = -1.0", ["gains.toml: parameter mu = -1.0", ">= 0"]),
])
def test_a_frozen_gain_the_controller_refuses_is_not_baked(tmp_path, pid, mrac, words):
    # baked, it would leave a PmpController that no tool can initialise with its start values
    gains = tmp_path / "gains.toml"
    gains.write_text(f"[ibw_pid]\n{pid}\nkd = 0.0\n[ibw_mrac]\n{mrac}\n")
    with pytest.raises(ValueError) as exc:
        frozen_gains(gains)
    assert all(w in str(exc.value) for w in words), str(exc.value)
