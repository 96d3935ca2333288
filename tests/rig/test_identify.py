"""Identification from the rig: the excitation recorded live through PmpBridge.fmu is the same
data, to the bit, as the virtual platform's recording and as that recording read back from a
file, so the fit (deterministic in its data and seed) is the same on each path (docs/rig.md)."""
from pathlib import Path

import numpy as np

from cosim import Scenario, run
from fmus.pmp_model.recording import load_recording
from identification.record import record_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def test_live_rig_recording_equals_the_file_path(fmu_dir, rig_server, tmp_path):
    rig = rig_server("--set", "noise_std=0.01", "--set", "noise_seed=1")
    text = (SCENARIOS / "rig" / "excite_sine_1hz.toml").read_text()
    live_file = tmp_path / "excite_sine_1hz.toml"
    live_file.write_text(text.replace('path = "PmpBridge.fmu"\n', f'path = "PmpBridge.fmu"\n[fmu.parameters]\nport = {rig.port}\n'))
    live = record_scenario(live_file, build_dir=fmu_dir)
    assert live.source.endswith("(through the master)") and len(live) == 30000
    # the same excitation into the virtual platform: the plant FMU with the rig's parameters
    virtual = tmp_path / "virtual.toml"
    virtual.write_text(text.replace('path = "PmpBridge.fmu"\n',
                                    'path = "PmpPlant.fmu"\n[fmu.parameters]\nnoise_std = 0.01\nnoise_seed = 1\n'))
    res = run(Scenario.load(virtual, build_dir=fmu_dir), tmp_path / "rec", progress=False)
    assert np.array_equal(live.u, res.signals["rig.u"]) and np.array_equal(live.y, res.signals["rig.y"])
    # and read back as a recorded file (the path PmpDaq.fmu and `pmp identify FILE` take)
    rec = load_recording(res.paths["csv"], columns={"u": "rig.u", "y": "rig.y"})
    assert np.max(np.abs(rec.u - live.u)) <= 1e-9 and np.max(np.abs(rec.y - live.y)) <= 1e-9
