"""PmpBridge.fmu in the master, against `pmp rig serve` and against rigs that misbehave: the
swap is one line, the sim rig equals PmpPlant.fmu, and every fault ends in a bounded, named
error (docs/rig.md)."""
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cosim import Scenario, run
from cosim.errors import FMUError
from fmus.pmp_dcp import Slave, rig_info

from .conftest import bridge_scenario, free_port, read_log

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def test_bridge_with_the_sim_rig_equals_the_plant_fmu(fmu_dir, rig_server):
    rig = rig_server("--set", "noise_std=0.01", "--set", "noise_seed=1")
    twin = Scenario.load(SCENARIOS / "tracking" / "sine_10hz_ibw_mrac.toml", build_dir=fmu_dir)
    bridged = Scenario.load(SCENARIOS / "rig" / "sine_10hz_ibw_mrac.toml", build_dir=fmu_dir)
    a = run(twin.with_duration(0.25), progress=False)
    b = run(bridged.with_duration(0.25).with_parameters({"plant.port": rig.port}), progress=False)
    for name in ("plant.y", "plant.u", "controller.u", "controller.kc"):
        assert np.max(np.abs(a.signals[name] - b.signals[name])) <= 1e-9, name
    assert np.ptp(b.signals["plant.y"]) > 5.0


def test_rig_scenarios_are_their_twins_with_one_line_swapped():
    rig_files = sorted((SCENARIOS / "rig").glob("sine_*.toml"))
    assert len(rig_files) == len(list((SCENARIOS / "tracking").glob("sine_*hz_*.toml"))) == 24
    for f in rig_files:
        twin = (SCENARIOS / "tracking" / f.name).read_text().splitlines()
        mine = f.read_text().splitlines()
        changed = [l for l in mine if l not in twin and not l.startswith("#") and not l.startswith("name =")]
        assert changed == ['path = "PmpBridge.fmu"  # the rig (pmp rig serve, docs/rig.md) in place of PmpPlant.fmu'], \
            f"{f} differs from its twin by more than the swap: rerun `python -m scenarios.rig.generate`"


def excitation(tmp_path, port, duration=2.0, extra=""):
    return bridge_scenario(tmp_path / "excite.toml", port, duration,
                           'kind = "sine"\namplitude = 18.0\nfrequency = 5.0', f"timeout_ms = 300\n{extra}")


def test_rig_killed_mid_run(fmu_dir, rig_server, tmp_path):
    rig = rig_server()
    sc = Scenario.load(excitation(tmp_path, rig.port), build_dir=fmu_dir)
    killer = threading.Timer(0.6, rig.kill)
    killer.start()
    t0 = time.monotonic()
    with pytest.raises(FMUError) as info:
        run(sc, tmp_path / "out", progress=False)
    elapsed = time.monotonic() - t0
    killer.join()
    text = str(info.value)
    assert "rig (PmpBridge)" in text and f"rig at 127.0.0.1:{rig.port}" in text
    assert elapsed < 0.6 + 0.3 + 3.0   # the kill, one timeout, load and teardown
    files = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert "excite.incomplete.csv" in files and "excite.csv" not in files
    rows = (tmp_path / "out" / "excite.incomplete.csv").read_text().splitlines()
    assert 10 < len(rows) < 20000


class SlowLag:
    """A rig model that answers too late."""
    def __init__(self, delay):
        self.delay, self.y = delay, 0.0

    def configure(self):
        pass

    def step(self, u):
        time.sleep(self.delay)
        return self.y

    def output(self):
        return self.y

    def safe(self, reason):
        pass


def serve_in_thread(slave, port, stop):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.05)

    def loop():
        while not stop.is_set():
            try:
                data, addr = sock.recvfrom(2048)
            except socket.timeout:
                continue
            for out, a in slave.handle(data, addr):
                sock.sendto(out, a)
        sock.close()
    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t


def test_replies_later_than_the_timeout(fmu_dir, tmp_path):
    port, stop = free_port(), threading.Event()
    thread = serve_in_thread(Slave(rig_info(port), SlowLag(0.5)), port, stop)
    try:
        sc = Scenario.load(excitation(tmp_path, port, 0.01), build_dir=fmu_dir)
        t0 = time.monotonic()
        with pytest.raises(FMUError) as info:
            run(sc, progress=False)
        assert time.monotonic() - t0 < 0.3 + 2.0
    finally:
        stop.set()
        thread.join(5)
    assert "timeout: no reply within 300 ms" in str(info.value) and f"127.0.0.1:{port}" in str(info.value)


def test_nack_at_initialisation_is_named(fmu_dir, rig_server, tmp_path):
    rig = rig_server()
    sc = Scenario.load(excitation(tmp_path, rig.port, 0.01, 'uuid = "00000000-0000-0000-0000-000000000001"'),
                       build_dir=fmu_dir)
    with pytest.raises(FMUError) as info:
        run(sc, progress=False)
    assert "0x2011 INVALID_UUID" in str(info.value) and "rig (PmpBridge)" in str(info.value)


def test_u_outside_the_limits_is_clamped_on_both_sides(fmu_dir, rig_server, tmp_path):
    rig = rig_server()
    for i, extra in enumerate(("", "u_min = -1000.0\nu_max = 1000.0")):
        f = bridge_scenario(tmp_path / f"clamp{i}.toml", rig.port, 0.002,
                            'kind = "sine"\namplitude = 200.0\nfrequency = 250.0\noffset = 0.0', extra)
        run(Scenario.load(f, build_dir=fmu_dir), progress=False)
    bridge_side, rig_side = ([r for r in read_log(p) if not r["event"]] for p in rig.logs()[-2:])
    sent = [float(r["u_cmd"]) for r in bridge_side]
    assert min(sent) == 0.0 and max(sent) == 150.0          # the bridge clamped before sending
    asked = [float(r["u_cmd"]) for r in rig_side]
    applied = [float(r["u"]) for r in rig_side]
    assert min(asked) < -100 and max(asked) > 190           # sent as asked ...
    assert min(applied) == 0.0 and max(applied) == 150.0    # ... and clamped by the rig


def test_srt_the_rig_clocks_itself(fmu_dir, rig_server, tmp_path):
    rig = rig_server()
    f = bridge_scenario(tmp_path / "srt.toml", rig.port, 0.05, 'kind = "constant"\nvalue = 30.0', 'op_mode = "srt"')
    res = run(Scenario.load(f, build_dir=fmu_dir), progress=False)
    y = res.signals["rig.y"]
    assert np.all(np.isfinite(y)) and 20.0 < y[-1] < 40.0     # settled near d * 30 V
    rows = read_log(rig.logs()[-1])
    samples = [r for r in rows if not r["event"]]
    assert samples and {float(r["u"]) for r in samples[-10:]} == {30.0}
    ends = [r for r in rows if r["event"].startswith("srt end")]
    # the event's commas are CSV-quoted: one field, read whole (no spill-over columns under None)
    assert len(ends) == 1 and "late by more than one sample, " in ends[0]["event"] and None not in ends[0]


def test_a_nan_u_is_not_sent(fmu_dir, rig_server, open_fmu):
    rig = rig_server()
    bridge = open_fmu(fmu_dir / "PmpBridge.fmu", "rig").init(port=rig.port)
    bridge.set(u=10.0)
    bridge.s.doStep(0.0, 1e-4)
    bridge.set(u=float("nan"))
    with pytest.raises(Exception):
        bridge.s.doStep(1e-4, 1e-4)
    assert [m for s, m in bridge.messages if "input u = nan" in m] == [
        f"PmpBridge 'rig': rig at 127.0.0.1:{rig.port}: input u = nan at t = 0.0001 s: not sent"]
    bridge.s.terminate()   # STC_stop, STC_deregister (the fixture frees the instance)
    rows = read_log(rig.logs()[-1])
    assert [float(r["u_cmd"]) for r in rows if not r["event"]] == [10.0]
