"""`pmp rig serve` as a process on 127.0.0.1, driven by the project's DCP master: exactness,
limits, the watchdog, one master, bad PDUs, restarts (docs/rig.md, "Safety")."""
import argparse
import math
from pathlib import Path
import re
import signal
import socket
import threading
import time

import numpy as np
import pytest

from fmus.pmp_dcp import PMP_RIG_UUID, DcpMaster, DcpMasterError
from fmus.pmp_dcp import pdu as P
from fmus.pmp_model import RBWPlant
from rig.backends import SimBackend
from rig.config import load_config, rig_options
from rig.server import BackendError, RigServer

from .conftest import free_port, read_log

NOISE = ("--set", "noise_std=0.01", "--set", "noise_seed=1")


def master(port, op=P.OP_NRT, timeout=2.0, name="test master"):
    return DcpMaster("127.0.0.1", port, PMP_RIG_UUID, op, timeout, name=name)


def core_run(u, **params):
    plant = RBWPlant.from_parameters(**params)
    y0, ys = plant.output(), []
    for uk in u:
        plant.step(uk)
        ys.append(plant.output())
    return y0, np.array(ys)


def exchange(sock, data, port, wait=0.3):
    """Send raw bytes to the rig, return the decoded replies that come within `wait` s."""
    sock.sendto(data, ("127.0.0.1", port))
    sock.settimeout(wait)
    out = []
    try:
        while True:
            out.append(P.decode(sock.recv(2048)))
            sock.settimeout(0.05)
    except socket.timeout:
        return out


def test_nrt_equals_the_model_core(rig_server):
    rig = rig_server(*NOISE)
    u = 18.0 + 18.0 * np.sin(2 * np.pi * 50.0 * 1e-4 * np.arange(3000) - np.pi / 2)
    m = master(rig.port)
    y0 = m.start()
    ys = np.array([m.step(float(uk)) for uk in u])
    m.stop()
    m.close()
    c0, cy = core_run(u, noise_std=0.01, noise_seed=1)
    assert y0 == c0 and np.array_equal(ys, cy)
    rows = [r for r in read_log(rig.logs()[-1]) if not r["event"]]
    assert len(rows) == 3000 and float(rows[-1]["y"]) == cy[-1] and float(rows[7]["u"]) == u[7]


def test_limits_are_enforced_whatever_the_master_sends(rig_server):
    rig = rig_server()
    m = master(rig.port)
    m.start()
    for u in (-20.0, 200.0, 75.0, math.nan):
        m.step(u)
    m.stop()
    rows = [r for r in read_log(rig.logs()[-1]) if not r["event"]]
    assert [float(r["u_cmd"]) for r in rows[:3]] == [-20.0, 200.0, 75.0]
    assert [float(r["u"]) for r in rows] == [0.0, 150.0, 75.0, 0.0]


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_signal_mid_run_loses_no_sample_and_marks_the_run(rig_server, sig):
    rig = rig_server()
    m = master(rig.port)
    m.start()
    for _ in range(321):   # fewer than the log's 1000-row flush: the rows are still buffered
        m.step(10.0)
    rig.proc.send_signal(getattr(signal, sig))
    assert rig.proc.wait(10) == 0
    m.close()
    rows = read_log(rig.logs()[-1])
    assert len([r for r in rows if not r["event"]]) == 321
    assert rows[-1]["event"] == f"server stopped ({sig}) in RUNNING: 0 V, run incomplete"
    assert (rows[-1]["k"], float(rows[-1]["u"])) == ("321", 0.0)


def test_second_master_is_refused(rig_server):
    rig = rig_server()
    a = master(rig.port, name="first")
    a.start()
    b = master(rig.port, name="second")
    with pytest.raises(DcpMasterError) as info:
        b.start()
    assert info.value.kind == "nack" and "0x1003" in str(info.value) and f"127.0.0.1:{rig.port}" in str(info.value)
    b.close()
    assert a.step(10.0) == core_run([10.0])[1][0]   # the first one is still served
    assert a.ping() == P.RUNNING
    a.stop()


def test_bad_pdus_are_nacked_or_dropped_and_the_server_keeps_serving(rig_server):
    rig = rig_server(*NOISE)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    uuid = P.uuid_bytes(PMP_RIG_UUID)
    # while ALIVE: wrong version, wrong type, truncated, garbage
    r = exchange(raw, P.encode(P.STC_REGISTER, 0, 1, P.ALIVE, uuid, P.OP_NRT, 2, 0), rig.port)
    assert [(m.type, m.error_code) for m in r] == [(P.RSP_NACK, P.E_MAJOR)]
    r = exchange(raw, P.encode(P.STC_REGISTER, 0, 1, P.ALIVE, uuid, P.OP_NRT, 1, 7), rig.port)
    assert [(m.type, m.error_code) for m in r] == [(P.RSP_NACK, P.E_MINOR)]
    assert exchange(raw, P.encode(P.STC_REGISTER, 0, 1, P.ALIVE, uuid, P.OP_NRT, 1, 0)[:20], rig.port)[0].error_code == P.E_LENGTH
    assert exchange(raw, b"\xee\x00\x01garbage", rig.port, 0.1) == []
    assert exchange(raw, P.encode(P.RSP_ACK, 0, 1), rig.port, 0.1) == []   # a master's PDU: dropped
    assert exchange(raw, P.encode(P.STC_PREPARE, 0, 1, P.ALIVE), rig.port)[0].error_code == P.E_NOT_ALLOWED
    # while a master runs: the same from another address, and out-of-sequence from the master's own
    m = master(rig.port)
    m.start()
    u = [10.0, 20.0, 30.0, 40.0]
    ys = [m.step(u[0])]
    assert exchange(raw, b"\x07\x01", rig.port, 0.1) == []
    assert exchange(raw, P.encode_dat(0, 1, (99.0,)), rig.port, 0.1) == []
    ys.append(m.step(u[1]))
    m.sock.send(P.encode(P.STC_DO_STEP, (m.seq + 40) & 0xFFFF, 1, P.RUNNING, 1))
    m.sock.settimeout(2.0)
    reply = P.decode(m.sock.recv(64))
    assert (reply.type, reply.error_code, reply.exp_seq) == (P.RSP_NACK, P.E_SEQ, m.seq)
    m.sock.send(P.encode(P.STC_DO_STEP, m.seq, 7, P.RUNNING, 1))   # wrong receiver: dropped
    ys += [m.step(u[2]), m.step(u[3])]
    m.stop()
    raw.close()
    assert np.array_equal(ys, core_run(u, noise_std=0.01, noise_seed=1)[1])
    time.sleep(0.1)
    rig.stop()
    tail = rig.stderr().strip().splitlines()[-1]
    dropped = int(re.search(r"(\d+) datagram\(s\) dropped", tail).group(1))
    assert dropped >= 5 and "NACKed" in tail


def watchdog_event(path):
    rows = read_log(path)
    ev = [i for i, r in enumerate(rows) if r["event"].startswith("watchdog")]
    assert len(ev) == 1, [r["event"] for r in rows if r["event"]]
    return rows, ev[0]


def test_watchdog_nrt(rig_server):
    rig = rig_server("--watchdog-ms", "100")
    m = master(rig.port, timeout=1.0)
    m.start()
    for _ in range(20):
        m.step(50.0)
    time.sleep(0.4)
    with pytest.raises(DcpMasterError) as info:
        m.step(50.0)
    assert info.value.kind in ("error_state", "nack")
    m.stop()   # deregisters from ERROR_RESOLVED
    assert m.state == P.ALIVE
    rows, i = watchdog_event(rig.logs()[-1])
    assert float(rows[i]["u"]) == 0.0 and float(rows[i - 1]["u"]) == 50.0
    silent_ms = float(re.search(r"silent ([\d.]+) ms", rows[i]["event"]).group(1))
    # measured on the wall clock by a poll that spins its last 1.5 ms; usually within 0.1 ms of
    # the deadline, but a server descheduled on a loaded machine wakes late (the SRT test below
    # counts in the rig's own samples instead): slack for that
    assert 100.0 <= silent_ms <= 100.0 + 0.1 + 100.0
    assert not [r for r in rows[i + 1:] if not r["event"]]   # nothing applied afterwards


def test_watchdog_srt_within_one_sample(rig_server):
    rig = rig_server("--watchdog-ms", "20")
    m = master(rig.port, op=P.OP_SRT, timeout=1.0)
    m.start()
    for _ in range(30):
        m.step(60.0)
    time.sleep(0.3)
    with pytest.raises(DcpMasterError):
        for _ in range(5):
            m.step(60.0)
    m.stop()
    assert m.state == P.ALIVE
    rows, i = watchdog_event(rig.logs()[-1])
    ev = rows[i]
    last = int(re.search(r"last master PDU before sample (\d+)", ev["event"]).group(1))
    # the rig counts its own samples: 0 V is out within watchdog_ms (200 samples) plus one sample
    assert int(ev["k"]) - last <= 200 + 1 and float(ev["u"]) == 0.0
    assert float(rows[i - 1]["u"]) == 60.0
    assert not [r for r in rows[i + 1:] if not r["event"]]


def test_restarted_server_serves_the_next_run(rig_server):
    first = rig_server()
    m = master(first.port)
    m.start()
    m.step(1.0)
    first.kill()
    with pytest.raises(DcpMasterError) as info:
        m.step(1.0)
    assert info.value.kind in ("refused", "timeout")
    m.close()
    second = rig_server(port=first.port)
    m = master(second.port)
    m.start()
    assert m.step(10.0) == core_run([10.0])[1][0]
    m.stop()


def test_a_silent_registered_master_is_released(rig_server, tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[rig]\nrelease_ms = 200\n")
    rig = rig_server("--config", str(cfg))
    gone = master(rig.port, name="gone")
    gone.open()
    seq = gone._request(P.STC_REGISTER, P.ALIVE, P.uuid_bytes(PMP_RIG_UUID), P.OP_NRT, 1, 0)
    gone._expect("register", {seq}, P.CONFIGURATION)
    gone.close()   # never deregisters
    time.sleep(0.5)
    m = master(rig.port)
    m.start()
    m.stop()
    assert "released" in rig.stderr()


def test_replay_backend_streams_the_recording(rig_server, tmp_path):
    rec = tmp_path / "rec.csv"
    t = np.arange(50) * 1e-4
    y = np.cos(t * 300.0)
    rec.write_text("t,u,y\n" + "".join(f"{a!r},{1.0 + a!r},{b!r}\n" for a, b in zip(t.tolist(), y.tolist())))
    rig = rig_server("--backend", "replay", "--set", f"file={str(rec)!r}".replace("'", '"'))
    m = master(rig.port)
    y0 = m.start()
    ys = [m.step(5.0) for _ in range(60)]
    m.stop()
    assert y0 == y[0] and ys[:49] == list(y[1:]) and ys[49:] == [y[-1]] * 11


def test_parameters_file_sets_the_sim_plant(rig_server):
    from rig.config import plant_table
    ident = Path(__file__).resolve().parents[2] / "scenarios" / "identified.toml"
    rig = rig_server("--parameters", str(ident), "--set", "noise_std=0.02")
    m = master(rig.port)
    m.start()
    u = [5.0 * k for k in range(20)]
    ys = [m.step(uk) for uk in u]
    m.stop()
    params = {**plant_table(ident), "noise_std": 0.02}
    assert np.array_equal(ys, core_run(u, **params)[1]) and not np.array_equal(ys, core_run(u, noise_std=0.02)[1])


class FailingSim(SimBackend):
    """The sim plant, whose device fails at its third sample (as a DAQ unplugged mid-run)."""

    def apply(self, u):
        if self.plant.k >= 2:
            raise RuntimeError("Device not present.\nStatus Code: -201003")
        return super().apply(u)


def test_a_backend_failing_mid_run_stops_the_server_with_one_line(tmp_path):
    cfg = rig_options(argparse.Namespace(port=free_port(), log_dir=str(tmp_path)), load_config(None))
    server, failed = RigServer(cfg, FailingSim({})), []

    def serve():
        try:
            server.serve(10.0)
        except BackendError as exc:
            failed.append(str(exc))
    thread = threading.Thread(target=serve)
    thread.start()
    m = master(cfg.port, timeout=0.5)
    m.start()
    m.step(1.0), m.step(2.0)
    with pytest.raises(DcpMasterError):
        m.step(3.0)
    m.close()
    thread.join(10)
    assert failed == ["sim backend failed at sample 2: Device not present."]
    rows = read_log(server.log.path)
    assert [float(r["u"]) for r in rows if not r["event"]] == [1.0, 2.0]
    assert rows[-1]["event"] == "server stopped (error) in COMPUTING: 0 V, run incomplete"
