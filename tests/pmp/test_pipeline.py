"""The pipeline's pieces end to end: record from the virtual rig through the master, identify,
build the controller from the result, and track with it."""
from cosim import Scenario, run
from identification.fit import identify
from pmp.paper import SCENARIOS
from pmp.cli import main
from pmp.pipeline import controller_parameters, record


def test_record_identify_and_track_with_the_identified_controller(fmu_dir, tmp_path):
    sine, sweep = record(tmp_path, fmu_dir, {"d": 1.15, "fn": 1300.0})
    ident = identify(sine, sweep)
    assert abs(ident.bw_["d"] / 1.15 - 1) < 0.02 and abs(ident.fn_ / 1300 - 1) < 0.05
    params = controller_parameters(ident)
    assert len([k for k in params if k.startswith("controller.pi_w[")]) == 10
    # the rate-dependent inverse alone (no feedback to hide a wrong model)
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_icc.toml", build_dir=fmu_dir)
    # no feedback: the FMU's start values may hold the frozen gains, so zero them here
    rig = {"plant.d": 1.15, "plant.fn": 1300.0, "controller.mode": 4,
           "controller.kp": 0.0, "controller.ki": 0.0, "controller.kd": 0.0}
    own = run(sc.with_parameters({**params, **rig}), progress=False).metrics(actual="plant.y")
    default = run(sc.with_parameters(rig), progress=False).metrics(actual="plant.y")
    assert own.rms_um < 0.5 and own.rms_um < default.rms_um / 2  # built for the rig in front of it


def test_bad_rig_options_are_one_line_exit_2_before_any_run(fmu_dir, tmp_path, capsys):
    out = tmp_path / "out"
    for bad, said in ((["--rig", "fn"], "expected NAME=VALUE"),
                      (["--rig", "fn=fast"], "'fast' is not a number"),
                      (["--rig", "nosuch=1"], "nosuch"),
                      (["--rig", "noise_seed=1.5"], "noise_seed must be a whole number"),
                      (["--rig", "beta=0.1"], "beta = 0.1: must be > |gamma| = 0.2077")):
        code = main(["pipeline", "-o", str(out), "--build-dir", str(fmu_dir), *bad])
        err = capsys.readouterr().err.strip().splitlines()
        assert not any("Traceback" in line for line in err)
        # "building ..." when a source changed during the session (the FMUs are rebuilt)
        err = [line for line in err if not line.startswith("building ")]
        assert code == 2, bad
        assert len(err) == 1 and err[0].startswith("pmp pipeline: error: ") and said in err[0], err
    assert not (out / "recordings").exists()  # nothing recorded, nothing written
