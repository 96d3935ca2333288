"""The rig where a process cannot help itself (issue 20.11): the sim backend's imitated hardware
watchdog drives 0 V from a process of its own while the server is stopped (SIGSTOP); after a
watchdog trip the next master is accepted at once (no NACK 0x1003 for release_ms)."""
import os
import re
import signal
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from fmus.pmp_dcp import DcpMasterError
from fmus.pmp_dcp import pdu as P

from .test_server import NOISE, core_run, master


def _ao(path):
    return struct.unpack("<dddq", path.read_bytes()[:32])


def test_a_stopped_server_drives_0_v_and_the_next_master_is_taken_at_once(rig_server):
    rig = rig_server("--watchdog-ms", "100")
    path = re.search(r"the AO is (\S+), driven to 0 V", rig.stderr())
    assert path, rig.stderr()
    ao = Path(path.group(1))
    m = master(rig.port, timeout=1.0)
    m.start()
    for _ in range(20):
        m.step(29.8)
    assert _ao(ao)[0] == 29.8  # the last u is out
    os.kill(rig.proc.pid, signal.SIGSTOP)  # no thread of the server runs now
    try:
        t0 = time.monotonic()
        while _ao(ao)[0] != 0.0 and time.monotonic() - t0 < 5:
            time.sleep(0.005)
        held = time.monotonic() - t0
        volts, _, timeout, expired = _ao(ao)
        assert volts == 0.0 and expired == 1 and timeout == 0.1
        assert held < 0.1 + 0.5, held  # the timeout plus the poll, on a loaded machine
    finally:
        os.kill(rig.proc.pid, signal.SIGCONT)
    time.sleep(0.3)  # the server wakes and finds the trip first: the run is faulted, said so
    deadline = time.monotonic() + 5
    while "hardware watchdog tripped" not in rig.stderr() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert "hardware watchdog tripped: this server did not run for 100 ms" in rig.stderr()
    other = master(rig.port, timeout=1.0, name="next master")
    other.start()  # at once: before, NACK 0x1003 until release_ms had passed
    assert other.state != P.ALIVE
    for _ in range(5):
        other.step(10.0)
    assert _ao(ao)[:1] == (10.0,) and _ao(ao)[3] == 0  # re-armed for the new run
    other.stop()


def _slow_step(m, u, pause):
    """One NRT sample as DCPLib's master makes it, each of its two turnarounds `pause` s long:
    DAT u + STC_do_step -> COMPUTED, (pause) STC_send_outputs -> DAT y + RUNNING, (pause)."""
    m.send_u(u)
    seq = m._request(P.STC_DO_STEP, P.RUNNING, 1)
    m._expect("STC_do_step -> COMPUTED", {seq}, P.COMPUTED, (P.COMPUTING,))
    time.sleep(pause)
    seq = m._request(P.STC_SEND_OUTPUTS, P.COMPUTED)
    m._expect("STC_send_outputs -> RUNNING + DAT y", {seq}, P.RUNNING, (P.SENDING_D,), True)
    time.sleep(pause)
    return m.y


def test_a_slow_master_pausing_mid_run_keeps_its_u(rig_server):
    """Armed by default: a master that takes longer than the timeout between two NRT samples,
    yet is never silent that long, keeps its u on the AO and y goes on as the model core's:
    (a) heartbeats every 30 ms through a pause of three timeouts; (b) samples whose two
    turnarounds take 120 ms each (240 ms between samples, 200 ms timeout), as DCPLib's master
    with --initialize makes them, slowed. Before, the imitated watchdog was kicked by samples
    only: it drove 0 V silently in both, and y decayed for the rest of the run."""
    rig = rig_server("--watchdog-ms", "200", *NOISE)
    path = re.search(r"the AO is (\S+), driven to 0 V", rig.stderr())
    assert path, rig.stderr()  # armed without being asked
    ao = Path(path.group(1))
    m = master(rig.port, timeout=1.0)
    m.start()  # through STC_initialize and the INITIALIZING state, as --initialize
    u = [29.8] * 10 + [12.5] * 3 + [20.0] * 5
    ys = [m.step(uk) for uk in u[:10]]
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.6:  # three timeouts without a sample, never silent
        assert m.ping() == P.RUNNING
        time.sleep(0.03)
    assert _ao(ao)[0] == 29.8 and _ao(ao)[3] == 0  # the last u is still out
    ys += [_slow_step(m, uk, 0.12) for uk in u[10:13]]
    assert _ao(ao)[0] == 12.5 and _ao(ao)[3] == 0
    ys += [m.step(uk) for uk in u[13:]]
    m.stop()
    _, want = core_run(u, noise_std=0.01, noise_seed=1)
    assert np.max(np.abs(np.array(ys) - want)) <= 1e-12
    assert "watchdog:" not in rig.stderr() and "tripped" not in rig.stderr(), rig.stderr()


def test_a_hardware_watchdog_trip_is_never_silent(rig_server):
    """The server stopped (SIGSTOP) longer than the timeout while its master's datagrams queue:
    when it runs again its own watchdog sees no silence (the datagrams are there), but the AO
    went to 0 V; the run is put in ERROR_RESOLVED and the server says why. Before, the run went
    on at 0 V without a word."""
    rig = rig_server("--watchdog-ms", "100", *NOISE)
    ao = Path(re.search(r"the AO is (\S+), driven to 0 V", rig.stderr()).group(1))
    m = master(rig.port, timeout=2.0)
    m.start()
    for _ in range(10):
        m.step(29.8)
    os.kill(rig.proc.pid, signal.SIGSTOP)
    try:
        t0 = time.monotonic()
        while _ao(ao)[3] != 1 and time.monotonic() - t0 < 5:
            time.sleep(0.005)
        assert _ao(ao)[0] == 0.0 and _ao(ao)[3] == 1
        m.send_u(29.8)  # queued while the server is stopped
    finally:
        os.kill(rig.proc.pid, signal.SIGCONT)
    with pytest.raises(DcpMasterError) as exc:
        for _ in range(5):
            m.step(29.8)
    assert exc.value.kind in ("error_state", "nack"), exc.value
    deadline = time.monotonic() + 5
    while "hardware watchdog tripped" not in rig.stderr() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert "hardware watchdog tripped" in rig.stderr(), rig.stderr()
    assert "watchdog: master silent" not in rig.stderr()
    m.stop()  # from ERROR_RESOLVED: deregistered
    other = master(rig.port, timeout=1.0, name="next master")
    other.start()  # the AO re-armed for the new run
    other.step(10.0)
    assert _ao(ao)[0] == 10.0 and _ao(ao)[3] == 0
    other.stop()
