"""Identification from data that streams through the master: the DAQ FMU (and the same path a rig
bridge FMU takes), and the virtual platform driven by a scenario."""
import numpy as np
import pytest

from fmus.pmp_model import BW_DEFAULTS, RBWPlant
from fmus.pmp_model.recording import write_csv
from identification.fit import load_parameters
from pmp.cli import main

from .excitations import sine, sweep

DAQ = '''duration = {duration}
[[fmu]]
name = "daq"
path = "{fmu}"
[fmu.parameters]
file = "{data}"
'''
PLANT = '''duration = {duration}
[[fmu]]
name = "plant"
path = "{fmu}"
[fmu.parameters]
noise_std = 0.01
[reference]
{ref}
to = "plant.u"
'''
SINE = 'kind = "sine"\namplitude = 18.0\nfrequency = 1.0'
SWEEP = 'kind = "chirp"\namplitude = 18.0\nfrequency = 1.0\nfrequency_end = 100.0'


def excitation(kind, T):
    """(t, u, y): the 1 Hz sine or the 1..100 Hz sweep over T s into the noisy default plant."""
    t, u = sine(1.0, T) if kind == "sine" else sweep(1.0, 100.0, T)
    y, _ = RBWPlant.from_parameters(noise_std=0.01, noise_seed=4).simulate(u)
    return t, u, y


def test_identify_from_daq_fmu_scenarios(fmu_dir, tmp_path, capsys):
    scenarios = []
    for kind, T in (("sine", 3.0), ("sweep", 5.0)):
        t, u, y = excitation(kind, T)
        data = tmp_path / f"{kind}.csv"
        write_csv(data, t, u, y)
        sc = tmp_path / f"daq_{kind}.toml"
        sc.write_text(DAQ.format(duration=T, fmu=fmu_dir / "PmpDaq.fmu", data=data))
        scenarios.append(str(sc))
    out = tmp_path / "params.toml"
    assert main(["identify", *scenarios, "-o", str(out), "--build-dir", str(fmu_dir), "--structure", "rbw"]) == 0
    fit = load_parameters(out)
    for k, v in BW_DEFAULTS.items():
        assert abs(fit.bw_[k] / v - 1) < 0.03, (k, fit.bw_[k])
    assert abs(fit.fn_ / 1500 - 1) < 0.05
    assert "through the master" in out.read_text()


def test_identify_from_the_virtual_platform_driven_by_scenarios(fmu_dir, tmp_path):
    scenarios = []
    for name, ref, T in (("sine", SINE, 3.0), ("sweep", SWEEP, 5.0)):
        sc = tmp_path / f"plant_{name}.toml"
        sc.write_text(PLANT.format(duration=T, fmu=fmu_dir / "PmpPlant.fmu", ref=ref))
        scenarios.append(str(sc))
    out = tmp_path / "params.toml"
    assert main(["identify", *scenarios, "-o", str(out), "--signals", "u=plant.u,y=plant.y", "--structure", "rbw"]) == 0
    assert abs(load_parameters(out).bw_["d"] / BW_DEFAULTS["d"] - 1) < 0.03


def test_scenario_without_u_and_y_is_a_clear_error(fmu_dir, tmp_path, capsys):
    sc = tmp_path / "ctrl.toml"
    sc.write_text(f'duration = 0.01\n[[fmu]]\nname = "c"\npath = "{fmu_dir / "PmpController.fmu"}"\n')
    assert main(["identify", str(sc), str(sc), "-o", str(tmp_path / "p.toml")]) == 2
    err = capsys.readouterr().err
    assert "ctrl.toml" in err and "u=FMU.VAR,y=FMU.VAR" in err


def test_scenario_recording_is_checked_like_a_file(fmu_dir, tmp_path, monkeypatch, capsys):
    """A 0.02 s recording is too short whether it comes from a file or through the master; the
    command finds a scenario's FMUs by $PMP_BUILD_DIR (or --build-dir, else build/fmus)."""
    from identification.record import record_scenario
    t, u, y = excitation("sine", 0.02)
    data = tmp_path / "short.csv"
    write_csv(data, t, u, y)
    sc = tmp_path / "daq_short.toml"
    sc.write_text(DAQ.format(duration=0.02, fmu="PmpDaq.fmu", data=data))  # found in build_dir
    with pytest.raises(ValueError, match=r"daq_short.toml \(through the master\): too short: "
                                         r"\d+ sample\(s\), need at least 1000"):
        record_scenario(sc, build_dir=fmu_dir)
    monkeypatch.setenv("PMP_BUILD_DIR", str(fmu_dir))
    out = tmp_path / "p.toml"
    assert main(["identify", str(sc), str(sc), "-o", str(out)]) == 2
    assert "need at least 1000" in capsys.readouterr().err and not out.exists()


def test_parameter_file_is_a_scenario_parameter_file(fmu_dir, tmp_path):
    """params.toml applies to PmpPlant with { plant = "" } and to PmpController with
    { controller = "" }: every name is one of the FMU's parameters."""
    from cosim import Scenario
    from fmus.pmp_model import IBW_DEFAULTS, PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS
    from identification.fit import RBWIdentification
    lin = {"b": [0.0, 0.2776164620072623, 0.1866622145467447],
           "a": [1.0, -0.7998116856565402, 0.26409036221054716], "dt": 1e-4}
    model = RBWIdentification.from_dict({
        "bouc_wen": dict(BW_DEFAULTS), "inverse_bouc_wen": dict(IBW_DEFAULTS), "linear": lin,
        "prandtl_ishlinskii": {"thresholds": list(PI_DEFAULT_THRESHOLDS),
                               "weights": list(PI_DEFAULT_WEIGHTS)}})
    model.write(tmp_path / "params.toml")
    sc = tmp_path / "apply.toml"
    sc.write_text(f'''duration = 0.001
[[fmu]]
name = "plant"
path = "{fmu_dir / 'PmpPlant.fmu'}"
parameter_file = "params.toml"
parameter_prefix = {{ plant = "" }}
[[fmu]]
name = "controller"
path = "{fmu_dir / 'PmpController.fmu'}"
parameter_file = "params.toml"
parameter_prefix = {{ controller = "" }}
''')
    fmus = {f.name: f.parameters for f in Scenario.load(sc).fmus}
    assert fmus["plant"] == {**BW_DEFAULTS, "fn": model.fn_, "zeta": model.zeta_}
    ctrl = fmus["controller"]
    assert {k: ctrl[k] for k in IBW_DEFAULTS} == IBW_DEFAULTS
    assert ctrl["fn"] == model.fn_ and abs(model.fn_ - 1513.46) < 0.01
    assert [ctrl[f"pi_w[{i}]"] for i in range(1, 11)] == list(PI_DEFAULT_WEIGHTS)
    assert [ctrl[f"pi_r[{i}]"] for i in range(1, 11)] == list(PI_DEFAULT_THRESHOLDS)


def test_a_recorded_file_and_the_same_data_through_the_master_give_the_same_fit(
        fmu_dir, tmp_path, monkeypatch):
    """scenarios/identify/ streams the two excitations' recordings through PmpDaq.fmu, the
    master path the live rig takes (scenarios/rig/): the fit equals the one from the files."""
    import tomllib
    from pathlib import Path

    from pmp.experiments import EXCITATIONS
    shipped = Path(__file__).resolve().parents[2] / "scenarios" / "identify"
    monkeypatch.chdir(tmp_path)  # the DAQ reads its file relative to the working directory
    files = []
    for name, (ref, seconds) in EXCITATIONS.items():
        n = int(round(seconds / 1e-4))
        u = ref.sample(n, 1e-4)
        y, _ = RBWPlant.from_parameters(d=1.05, fn=1100.0, noise_std=0.01, noise_seed=3).simulate(u)
        write_csv(tmp_path / f"{name}.csv", np.arange(n) * 1e-4, u, y)
        files.append(str(tmp_path / f"{name}.csv"))
    fast = ["--popsize", "8", "--maxiter", "30", "--structure", "rbw", "-q", "--build-dir", str(fmu_dir)]
    assert main(["identify", *files, "-o", "from_files.toml", *fast]) == 0
    scenarios = [str(shipped / "excite_sine_1hz.toml"), str(shipped / "excite_sweep.toml")]
    assert main(["identify", *scenarios, "-o", "through_master.toml", *fast]) == 0
    a, b = (tomllib.loads(Path(p).read_text()) for p in ("from_files.toml", "through_master.toml"))
    assert "through the master" in b["identification"]["sine_recording"]
    for table in ("bouc_wen", "linear", "inverse_bouc_wen", "prandtl_ishlinskii", "plant",
                  "controller"):
        assert a[table] == b[table], table
    assert abs(a["plant"]["d"] / 1.05 - 1) < 0.02


def test_the_shipped_excitation_scenarios_are_the_experiments_excitations():
    """scenarios/identify/ (PmpDaq.fmu) and scenarios/rig/ (PmpBridge.fmu) name the recordings
    and durations of pmp/experiments.py STAGE_EXCITATIONS (the two standard ones and the wide
    chirp of a stage of your own), and the rig's drive each one's reference."""
    import tomllib
    from pathlib import Path

    from pmp.experiments import STAGE_EXCITATIONS
    root = Path(__file__).resolve().parents[2] / "scenarios"
    stems = dict(zip(STAGE_EXCITATIONS, ("excite_sine_1hz", "excite_sweep", "excite_chirp")))
    for name, (ref, seconds) in STAGE_EXCITATIONS.items():
        daq = tomllib.loads((root / "identify" / f"{stems[name]}.toml").read_text())
        rig = tomllib.loads((root / "rig" / f"{stems[name]}.toml").read_text())
        assert daq["fmu"][0]["parameters"]["file"] == f"{name}.csv"
        assert daq["duration"] == rig["duration"] == seconds
        drive = {k: v for k, v in rig["reference"].items() if k not in ("name", "to")}
        assert drive and all(ref.describe()[k] == v for k, v in drive.items()), name
