"""Several of our FMUs in one process, one after another: what a master and a user's CI do."""
import shutil
import zipfile

import numpy as np

from cosim import Scenario, run
from cosim.references import make_reference
from fmus.pmp_model import RBWPlant
from fmus.pmp_model.recording import write_csv

PLANT = '''duration = 0.05
[[fmu]]
name = "plant"
path = "{fmu}"
[reference]
kind = "sine"
amplitude = 18.0
frequency = 10.0
to = "plant.u"
'''
DAQ = '''duration = 0.05
[[fmu]]
name = "daq"
path = "{fmu}"
[fmu.parameters]
file = "{data}"
'''


def test_daq_runs_after_a_plant_in_the_same_process(fmu_dir, tmp_path):
    # the plant's run imports pmp_model from its unzipped folder, which is deleted at the end;
    # the DAQ must not trip over the stale module
    (tmp_path / "a.toml").write_text(PLANT.format(fmu=fmu_dir / "PmpPlant.fmu"))
    t = np.arange(1000) * 1e-4
    u = 18 * np.sin(2 * np.pi * 10 * t - np.pi / 2) + 18
    write_csv(tmp_path / "rec.csv", t, u, 0.9 * u)
    (tmp_path / "b.toml").write_text(DAQ.format(fmu=fmu_dir / "PmpDaq.fmu", data=tmp_path / "rec.csv"))
    a = run(Scenario.load(tmp_path / "a.toml"), progress=False)
    b = run(Scenario.load(tmp_path / "b.toml"), progress=False)
    assert np.allclose(b.signals["daq.u"], u[:500]) and np.ptp(a.signals["plant.y"]) > 1


def test_identification_parameter_file_applies_through_parameter_prefix(fmu_dir, tmp_path):
    (tmp_path / "params.toml").write_text('''
[identification]
created = "now"
[plant]
d = 1.2
fn = 900.0
[plant.fit]
rms_um = 0.01
[linear]
fn = 900.0
b = [0.0, 0.1, 0.05]
''')
    text = PLANT.format(fmu=fmu_dir / "PmpPlant.fmu").replace(
        '[reference]', 'parameter_file = "params.toml"\nparameter_prefix = { plant = "" }\n[reference]')
    (tmp_path / "p.toml").write_text(text)
    sc = Scenario.load(tmp_path / "p.toml")
    assert sc.fmus[0].parameters["d"] == 1.2 and sc.fmus[0].parameters["fn"] == 900.0
    res = run(sc, progress=False)
    u = res.signals["plant.u"]
    ref = RBWPlant.from_parameters(d=1.2, fn=900.0).simulate(u)[0]
    assert np.max(np.abs(res.signals["plant.y"] - ref)) < 1e-12


def test_csv_reference_survives_an_override(tmp_path, monkeypatch):
    sub = tmp_path / "sub"
    sub.mkdir()
    t = np.arange(200) * 1e-4
    np.savetxt(sub / "traj.csv", np.column_stack([t, 5 + t]), delimiter=",", header="t,r", comments="")
    monkeypatch.chdir(tmp_path)
    ref = make_reference("csv", {"file": "traj.csv"}, base_dir="sub")
    again = make_reference("csv", {k: v for k, v in ref.describe().items() if k != "kind"},
                           base_dir="sub")
    assert again.file == ref.file


def test_a_second_fmu_with_other_model_code_warns(fmu_dir, tmp_path, open_fmu):
    # a plant FMU whose shipped core differs (as if built from another version)
    other = tmp_path / "PmpPlant.fmu"
    with zipfile.ZipFile(fmu_dir / "PmpPlant.fmu") as zin, zipfile.ZipFile(other, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "resources/pmp_model/metrics.py":
                data += b"\n# another version\n"
            zout.writestr(item, data)
    first = open_fmu(fmu_dir / "PmpController.fmu", "c").init()
    second = open_fmu(other, "p").init()
    assert not [m for s, m in first.messages if s == 1]
    assert any(s == 1 and "differs" in m for s, m in second.messages), second.messages
