"""Conformance with DCPLib, the DCP reference implementation (docs/rig.md): its master drives our
rig server, our bridge drives its reference slave, 10,000 steps each, compared exactly."""
import subprocess
import time

import numpy as np
import pytest

from cosim import Scenario, run
from fmus.pmp_model import RBWPlant
from rig.cli import main as rig_main

from .conftest import bridge_scenario, free_port

REFERENCE_UUID = "2f7c1e0a-5b3d-4c8e-9a61-d0c4b2e8f513"


@pytest.mark.parametrize("initialize", [False, True], ids=["plain", "initialize"])
def test_dcp_master_drives_pmp_rig_serve(dcp_kit, rig_server, tmp_path, initialize):
    rig = rig_server("--set", "noise_std=0.01", "--set", "noise_seed=3")
    xml = tmp_path / "rig.xml"
    assert rig_main(["rig", "describe", "--port", str(rig.port), "-o", str(xml)]) == 0
    out = tmp_path / "out.csv"
    cmd = [str(dcp_kit / "dcp-master"), str(xml), "--steps", "10000", "--ramp", "0.001", "--output",
           str(out), "--master-port", str(free_port()), "--timeout-ms", "3000"]
    proc = subprocess.run(cmd + (["--initialize"] if initialize else []), capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "OK" in proc.stdout and "WARNING" not in proc.stdout
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    plant = RBWPlant.from_parameters(noise_std=0.01, noise_seed=3)
    want = []
    for uk in data[:, 1]:
        plant.step(uk)
        want.append(plant.output())   # row k of out.csv: y received after step k
    assert len(data) == 10000 and np.array_equal(data[:, 1], 0.001 * np.arange(10000))
    assert np.max(np.abs(data[:, 2] - want)) <= 1e-12


def test_bridge_drives_the_dcp_reference_rig(dcp_kit, fmu_dir, tmp_path):
    port = free_port()
    ref = subprocess.Popen([str(dcp_kit / "dcp-reference-rig"), "--port", str(port)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(0.3)
        sc_file = bridge_scenario(tmp_path / "bridge_vs_reference_rig.toml", port, 1.0,
                                  'kind = "sine"\namplitude = 18.0\nfrequency = 37.0',
                                  f'uuid = "{REFERENCE_UUID}"\ntimeout_ms = 3000\nu_min = -100.0\nu_max = 100.0')
        res = run(Scenario.load(sc_file, build_dir=fmu_dir), progress=False)
    finally:
        ref.kill()
        ref.wait(10)
    u, y = res.signals["rig.u"].tolist(), res.signals["rig.y"].tolist()
    assert len(y) == 10000 and y[0] == 0.0
    # the reference rig's model, in IEEE double: y[k+1] = y[k] + 0.1 * (u[k] - y[k])
    bad = [k for k in range(len(y) - 1) if y[k + 1] != y[k] + 0.1 * (u[k] - y[k])]
    assert bad == [] and max(y) > 30.0
