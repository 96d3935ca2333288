"""Target mode on the hardware-paced path (`paced_by_hardware`: the nidaqmx backend, whose AI
sample clock paces the loop and whose late flags are the late samples), against a real
`pmp rig serve --backend nidaqmx` process with a stand-in for NI's package that has a software
sample clock (tests/fixtures/fake_nidaqmx): no DAQ is on this machine (docs/rig.md)."""
import json
from pathlib import Path

import numpy as np

from .conftest import ROOT, read_log
from .test_target import PATIENT, lateness_from_log, on_rig

FAKE = ROOT / "tests" / "fixtures" / "fake_nidaqmx"


def test_the_daq_s_sample_clock_paces_the_loop_and_its_late_flags_count(
        fmu_dir, rig_server, tmp_path, monkeypatch, capsys):
    edges = tmp_path / "edges.bin"
    monkeypatch.setenv("PYTHONPATH", str(FAKE))
    monkeypatch.setenv("PMP_FAKE_DAQ_EDGES", str(edges))
    monkeypatch.setenv("PMP_FAKE_DAQ_STALL", "1500:3")   # the driver misses ~30 edges there
    (tmp_path / "rig.toml").write_text('[rig]\nbackend = "nidaqmx"\n[nidaqmx]\ndevice = "Dev1"\n')
    rig = rig_server("--config", str(tmp_path / "rig.toml"), *PATIENT)
    assert on_rig(fmu_dir, tmp_path / "o", rig.port, duration=0.3) == 0
    assert "nidaqmx (AO Dev1/ao0" in rig.stderr() and "no hardware watchdog on Dev1" in rig.stderr()
    meta = json.loads((tmp_path / "o" / "rig_sine_10hz_ibw_mrac.json").read_text())
    rt = meta["real_time"]
    assert meta["complete"] and rt["samples"] == 3000
    rows = read_log(rig.logs()[-1])
    ks, _ = lateness_from_log(rows)
    assert list(ks) == list(range(3000))
    # paced by the DAQ's edges, not the rig's own deadlines: each sample waited for one edge;
    # after the stall the driver skipped the missed ones and flagged the sample late, and every
    # flagged sample (a gap in the edges) is a late sample of the report, the others are not
    # (the deadlines go on from the edge it took: one stall is not 1,500 late samples)
    at = np.frombuffer(Path(edges).read_bytes(), dtype="<i8")
    assert len(at) == 3000 and np.all(np.diff(at) >= 100_000)
    gaps = np.flatnonzero(np.diff(at) > 100_000) + 1
    assert np.diff(at)[1498] >= 30 * 100_000            # the 3 ms stall in the 1,500th wait
    # (+1: the first wait, on a task started when the server did, is late by the driver too)
    assert len(gaps) <= rt["late_samples"] <= len(gaps) + 2, (len(gaps), rt["late_samples"])
    assert rt["lateness_us"]["p50"] < 100     # not every sample after the first miss
    u = np.array([float(r["u"]) for r in rows if not r["event"]])
    y = np.array([float(r["y"]) for r in rows if not r["event"]])
    assert np.ptp(u) > 1.0 and 0.5 < np.ptp(y) / np.ptp(u) < 0.8   # the fake stage: 10/15 um/V
