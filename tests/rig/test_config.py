"""The rig's configuration is checked whole before anything is driven; the nidaqmx backend's
task set-up against a stand-in for NI's package (no device here)."""
import types

import pytest

from cosim.fmu import read_model_info
from rig.backends import ReplayBackend, SimBackend, make_backend
from rig.config import SIM_KINDS, RigConfig, load_config, parse_set, plant_table
from rig.nidaqmx_backend import NidaqmxBackend, check_nidaqmx_config


def write(tmp_path, text, name="rig.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text,fragment", [
    ("[rig]\nbackend = \"hil\"\n", "rig.backend = 'hil': accepted are sim, replay, nidaqmx"),
    ("[rig]\nport = 70000\n", "rig.port = 70000"),
    ("[rig]\nwatchdog_ms = -1\n", "must be > 0"),
    ("[rig]\nu_min = 10.0\n", "must contain 0 V"),
    ("[rig]\nu_min = 5.0\nu_max = 1.0\n", "must be < rig.u_max"),
    ("[rig]\nwachdog_ms = 5\n", "rig.wachdog_ms: unknown key"),
    ("[rigg]\n", "unknown table(s) ['rigg']"),
    ("[sim]\nnoise = 0.1\n", "sim parameter 'noise' is unknown"),
    ("[sim]\nbeta = 0.01\ngamma = 0.5\n", "sim parameters:"),
    ("[rig\n", "not a readable TOML file"),
])
def test_config_errors_name_the_file_and_key(tmp_path, text, fragment):
    p = write(tmp_path, text)
    with pytest.raises(ValueError) as info:
        load_config(p).check()
    assert fragment in str(info.value) and str(p) in str(info.value) and "\n" not in str(info.value)


def test_config_defaults_and_relative_paths(tmp_path):
    cfg = load_config(write(tmp_path, '[rig]\nlog_dir = "logs"\n[replay]\nfile = "rec.csv"\n'))
    assert cfg.host == "127.0.0.1" and cfg.port == 8080 and cfg.log_dir == str(tmp_path / "logs")
    assert cfg.replay["file"] == str(tmp_path / "rec.csv")
    assert parse_set(["noise_std=0.01", "noise_seed=1", "file=a.csv"]) == {
        "noise_std": 0.01, "noise_seed": 1, "file": "a.csv"}
    with pytest.raises(ValueError, match="expected NAME=VALUE"):
        parse_set(["noise_std"])


def test_parameter_file_plant_table(tmp_path):
    p = write(tmp_path, "[plant]\nd = 1\nnoise_seed = 3\na = [1.0]\n[plant.fit]\nrms_um = 0.2\n"
              "[other]\nx = 1\n", "identified.toml")
    table = plant_table(p)
    assert table == {"d": 1.0, "noise_seed": 3} and isinstance(table["d"], float)
    with pytest.raises(ValueError, match="has no table \\[plant\\]"):
        plant_table(write(tmp_path, "[bouc_wen]\nd = 1.0\n", "bw.toml"))
    backend = SimBackend(plant_table(p))
    assert backend.plant.bw.d == 1.0


def test_parameter_kinds_are_pmpplant_fmus(fmu_dir):
    """--parameters is typed as `pmp build --parameters` and the master type [plant]: by
    PmpPlant.fmu's model description (SIM_KINDS is derived from the core, as the wrapper is)."""
    variables = read_model_info(fmu_dir / "PmpPlant.fmu").variables.values()
    assert SIM_KINDS == {v.name: v.type.lower() for v in variables if v.causality == "parameter"}
    assert SIM_KINDS["noise_seed"] == "integer" and SIM_KINDS["d"] == "real"


@pytest.mark.parametrize("text,fragment", [
    # the rules of `pmp build --parameters` (one reader, fmus.pmp_model.files.read_fmu_tables): a
    # fit figure in [plant] itself is not a parameter (it belongs in [plant.fit]), as in the master
    ("[plant]\nd = 1.1\nrms_um = 0.2\n", "[plant] rms_um: not a parameter of PmpPlant; accepted: d, alpha"),
    ("[plant]\nd = true\n", "[plant] d = True: PmpPlant takes a number"),
    ("[plant]\nd = '1.1'\n", "[plant] d = '1.1': PmpPlant takes a number"),
    # refused when the file is read, so the line names it (not "command line: sim parameters")
    ("[plant]\nd = nan\n", "[plant] d = nan: PmpPlant takes a number, not NaN"),
    ("[plant]\nnoise_seed = 1.0\n", "[plant] noise_seed = 1.0: PmpPlant takes an integer"),
    ("plant = 1.0\n[fit]\nx = 1\n", "has no table [plant] (tables: fit)"),
    ("[plant\n", "not valid TOML"),
    (None, "no such file"),
])
def test_parameter_file_errors_name_the_file_and_key(tmp_path, text, fragment):
    p = write(tmp_path, text, "ident.toml") if text is not None else tmp_path / "ident.toml"
    with pytest.raises(ValueError) as info:
        plant_table(p)
    msg = str(info.value)
    assert msg.startswith(f"--parameters {p}: ") and fragment in msg and "\n" not in msg, msg


def test_replay_needs_a_file(tmp_path):
    with pytest.raises(ValueError, match="give the recording"):
        ReplayBackend({})
    with pytest.raises(ValueError, match="unknown option"):
        ReplayBackend({"file": "x.csv", "colum_u": "u"})
    with pytest.raises(ValueError, match="replay: file = 2024: a file or column name as text"):
        ReplayBackend({"file": 2024})   # --set file=2024 reads as a TOML integer
    with pytest.raises(ValueError, match="replay: column_y = True: a file or column name"):
        ReplayBackend({"file": "x.csv", "column_y": True})


# ---- nidaqmx: the config checks and the task set-up against a stand-in -----------------------
class FakeTask:
    def __init__(self, name, calls):
        self.name, self.calls, self.value = name, calls, 0.5
        self.ai_channels = types.SimpleNamespace(add_ai_voltage_chan=lambda *a, **k: calls.append((name, "ai_chan", a, k)))
        self.ao_channels = types.SimpleNamespace(add_ao_voltage_chan=lambda *a, **k: calls.append((name, "ao_chan", a, k)))
        self.timing = types.SimpleNamespace(cfg_samp_clk_timing=lambda *a, **k: calls.append((name, "timing", a, k)))

    def start(self):
        self.calls.append((self.name, "start"))

    def write(self, v):
        self.calls.append((self.name, "write", v))

    def read(self):
        return self.value

    def wait_for_next_sample_clock(self):
        self.calls.append((self.name, "wait"))
        return False

    def stop(self):
        self.calls.append((self.name, "stop"))

    def close(self):
        self.calls.append((self.name, "close"))


def fake_nidaqmx(calls):
    constants = types.SimpleNamespace(
        AcquisitionType=types.SimpleNamespace(HW_TIMED_SINGLE_POINT="HWSP"),
        TerminalConfiguration=types.SimpleNamespace(DIFF="diff", RSE="rse", NRSE="nrse", DEFAULT="default"))
    return types.SimpleNamespace(Task=lambda name: FakeTask(name, calls), constants=constants)


@pytest.mark.parametrize("table,fragment", [
    ({"rate": 5000.0}, "rate = 5000.0: the rig's DCP resolution is 1/10000 s"),
    ({"amplifier_gain": 10.0}, "needs 15 V of AO at amplifier_gain 10"),
    ({"ao_channel": "ao0"}, "a physical channel like 'Dev1/ao0'"),
    ({"ai_terminal": "DIFFERENTIAL"}, "accepted are DIFF, RSE"),
    ({"ai_min": 5.0, "ai_max": -5.0}, "ai_min = 5.0 must be < ai_max"),
    ({"sensor_gain": "ten"}, "sensor_gain = 'ten': a finite number"),
    ({"ai_chan": "Dev1/ai0"}, "unknown key(s) ['ai_chan']"),
])
def test_nidaqmx_config_checked_before_anything_is_driven(table, fragment):
    calls = []
    cfg = RigConfig(backend="nidaqmx", nidaqmx=table, source="rig.toml")
    with pytest.raises(ValueError) as info:
        make_backend(cfg.check(), nidaqmx_module=fake_nidaqmx(calls))
    assert fragment in str(info.value) and "rig.toml: [nidaqmx]" in str(info.value)
    assert calls == []   # no task was created


def test_nidaqmx_task_setup_and_samples():
    calls = []
    rig = RigConfig(backend="nidaqmx", u_min=0.0, u_max=150.0, source="rig.toml").check()
    c = check_nidaqmx_config({"sensor_gain": 4.0, "sensor_offset": 1.0}, rig)
    b = NidaqmxBackend(c, fake_nidaqmx(calls))
    chans = [x for x in calls if x[1] in ("ai_chan", "ao_chan", "timing")]
    assert chans[0] == ("pmp_rig_ai", "ai_chan", ("Dev1/ai0",), {"terminal_config": "diff", "min_val": -10.0, "max_val": 10.0})
    assert chans[1] == ("pmp_rig_ai", "timing", (10000.0,), {"sample_mode": "HWSP"})
    assert chans[2] == ("pmp_rig_ao", "ao_chan", ("Dev1/ao0",), {"min_val": 0.0, "max_val": 10.0})
    assert chans[3] == ("pmp_rig_ao", "timing", (10000.0,), {"source": "/Dev1/ai/SampleClock", "sample_mode": "HWSP"})
    # the AO starts before the AI (it waits for the AI's clock) and is at 0 V before the clock runs
    order = [x[:2] for x in calls if x[1] in ("start", "write")]
    assert order[:3] == [("pmp_rig_ao", "start"), ("pmp_rig_ao", "write"), ("pmp_rig_ai", "start")]
    assert calls[[x[:2] for x in calls].index(("pmp_rig_ao", "write"))][2] == 0.0
    assert b.output() == 4.0 * 0.5 + 1.0
    calls.clear()
    assert b.apply(75.0) == 3.0
    assert calls == [("pmp_rig_ao", "write", 5.0), ("pmp_rig_ai", "wait")]   # 75 V / gain 15
    b.safe()
    b.close()
    assert ("pmp_rig_ao", "write", 0.0) in calls and ("pmp_rig_ai", "close") in calls


def test_nidaqmx_setup_failure_is_one_line_and_closes_the_tasks():
    calls = []
    ni = fake_nidaqmx(calls)

    class DaqError(Exception):
        error_code = -200220

    def task(name):
        t = FakeTask(name, calls)
        if name == "pmp_rig_ao":
            def refuse(*a, **k):
                raise DaqError("Device identifier is invalid.\nDevice Specified: Dev9\nStatus Code: -200220")
            t.ao_channels.add_ao_voltage_chan = refuse
        return t
    ni.Task = task
    rig = RigConfig(backend="nidaqmx", source="rig.toml").check()
    with pytest.raises(ValueError) as info:
        NidaqmxBackend(check_nidaqmx_config({}, rig), ni)
    assert str(info.value) == ("nidaqmx: setting up AO Dev1/ao0 and AI Dev1/ai0 failed: Device identifier "
                               "is invalid. (status -200220)")
    assert ("pmp_rig_ai", "close") in calls and ("pmp_rig_ao", "close") in calls
    assert not [c for c in calls if c[1] == "write"]   # nothing was driven


class FakeWatchdog(FakeTask):
    def __init__(self, device, name, timeout, calls):
        super().__init__(name, calls)
        self.expired = False
        calls.append((name, "watchdog", device, timeout))

    def cfg_watchdog_ao_expir_states(self, states):
        self.calls.append((self.name, "expir_states", states))

    def reset_timer(self):
        self.calls.append((self.name, "kick"))

    def clear_expiration(self):
        self.calls.append((self.name, "clear"))


def test_nidaqmx_arms_the_devices_hardware_watchdog_or_says_it_has_none():
    """Issue 20.11: an NI-DAQmx watchdog task drives the AO to 0 V when the server stops kicking
    it (a SIGSTOP); every sample and every turn of the server's loop (kick) kicks it; a trip is
    said (tripped) and cleared for the next run. Against a stand-in: no DAQ on this machine."""
    calls = []
    ni = fake_nidaqmx(calls)
    ni.system = types.SimpleNamespace(
        WatchdogTask=lambda device, name, timeout: FakeWatchdog(device, name, timeout, calls),
        watchdog=types.SimpleNamespace(AOExpirationState=lambda **k: ("ao", k)))
    ni.constants.WatchdogAOExpirState = types.SimpleNamespace(VOLTAGE="volts")
    rig = RigConfig(backend="nidaqmx", source="rig.toml").check()
    b = NidaqmxBackend(check_nidaqmx_config({}, rig), ni)
    said = b.arm_watchdog(0.5)
    assert said == ("hardware watchdog: Dev1 drives Dev1/ao0 to 0 V when this server has not run "
                    "for 500 ms, whatever it is doing")
    assert ("pmp_rig_watchdog", "watchdog", "Dev1", 0.5) in calls
    assert ("pmp_rig_watchdog", "expir_states", [("ao", {
        "physical_channel": "Dev1/ao0", "expiration_state": 0.0, "output_type": "volts"})]) in calls
    calls.clear()
    b.apply(15.0)
    assert calls[:2] == [("pmp_rig_watchdog", "kick"), ("pmp_rig_ao", "write", 1.0)]
    calls.clear()
    b.kick()
    assert calls == [("pmp_rig_watchdog", "kick")] and not b.tripped()
    b.wd.expired = True
    assert b.tripped()
    b.reset()
    assert ("pmp_rig_watchdog", "clear") in calls
    b.close()
    assert ("pmp_rig_watchdog", "close") in calls

    def none(device, name, timeout):
        raise RuntimeError("The specified device does not support a watchdog timer.")
    ni.system.WatchdogTask = none
    b = NidaqmxBackend(check_nidaqmx_config({}, rig), ni)
    assert b.arm_watchdog(0.5).startswith("no hardware watchdog on Dev1 (The specified device "
                                          "does not support a watchdog timer.): only the server")
    assert b.wd is None
