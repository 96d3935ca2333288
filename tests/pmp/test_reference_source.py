"""PmpReference.fmu (pmp/reference_source.py, built by pmp.export): it ships the FMI glue and the
model core like the project's FMUs, and its constructor gives back the reference to its script's
globals that pythonfmu 0.7.0's findClass takes at every fmi2Instantiate (docs/fmi-hosts.md,
"Unload", fault 1)."""
import gc
import sys
import zipfile

from cosim import Scenario
from cosim.plan import Plan
from pmp.export import build_reference_fmu

SCENARIO = "scenarios/tracking/sine_100hz_ibw_mrac.toml"
INSTANCES = 4


def test_reference_fmu_plays_its_samples_and_keeps_its_script_globals(fmu_dir, tmp_path,
                                                                      open_fmu):
    sc = Scenario.load(SCENARIO, build_dir=fmu_dir).with_duration(0.002)
    fmu = build_reference_fmu(sc, tmp_path)
    names = set(zipfile.ZipFile(fmu).namelist())
    assert {"resources/pmp_fmi_glue.py", "resources/pmp_model/__init__.py"} <= names
    r = Plan(sc).reference_samples()
    for i in range(INSTANCES):  # findClass runs at each fmi2Instantiate
        f = open_fmu(fmu, f"reference{i}").init()
        assert f.get("r", "r_next") == [r[0], r[1]]
        f.s.doStep(currentCommunicationPoint=0.0, communicationStepSize=sc.step_size)
        assert f.get("r", "r_next") == [r[1], r[2]]
    globals_ = sys.modules["reference_source"].__dict__
    # every referrer holds one reference at least: fewer references means the dict is freed early
    # (without the glue's hold: 6 references against 7 referrers after one instance)
    assert sys.getrefcount(globals_) - 1 >= len(gc.get_referrers(globals_))
