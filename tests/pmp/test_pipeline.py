"""The pipeline's pieces end to end: record from the virtual rig through the master, identify,
build the controller from the result, and track with it."""
from cosim import Scenario, run
from identification.fit import identify
from pmp.paper import SCENARIOS
from pmp.pipeline import _assignment, controller_parameters, record


def test_record_identify_and_track_with_the_identified_controller(fmu_dir, tmp_path):
    sine, sweep = record(tmp_path, fmu_dir, {"d": 1.15, "fn": 1300.0})
    ident = identify(sine, sweep)
    assert abs(ident.bw_["d"] / 1.15 - 1) < 0.02 and abs(ident.fn_ / 1300 - 1) < 0.05
    params = controller_parameters(ident)
    assert len([k for k in params if k.startswith("controller.pi_w[")]) == 10
    # the rate-dependent inverse alone (no feedback to hide a wrong model)
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_icc.toml", build_dir=fmu_dir)
    rig = {"plant.d": 1.15, "plant.fn": 1300.0, "controller.mode": 4}
    own = run(sc.with_parameters({**params, **rig}), progress=False).metrics(actual="plant.y")
    default = run(sc.with_parameters(rig), progress=False).metrics(actual="plant.y")
    assert own.rms_um < 0.5 and own.rms_um < default.rms_um / 2  # built for the rig in front of it


def test_rig_assignment_errors_name_the_option():
    assert _assignment("fn=1200") == ("fn", 1200.0)
    for bad in ("fn", "fn=fast"):
        try:
            _assignment(bad)
        except ValueError as exc:
            assert "--rig" in str(exc)
        else:
            raise AssertionError(bad)
