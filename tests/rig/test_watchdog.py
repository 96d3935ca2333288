"""The rig where a process cannot help itself (issue 20.11): the sim backend's imitated hardware
watchdog drives 0 V from a process of its own while the server is stopped (SIGSTOP); after a
watchdog trip the next master is accepted at once (no NACK 0x1003 for release_ms)."""
import os
import re
import signal
import struct
import time

from fmus.pmp_dcp import pdu as P

from .test_server import master


def _ao(path):
    return struct.unpack("<dddq", path.read_bytes()[:32])


def test_a_stopped_server_drives_0_v_and_the_next_master_is_taken_at_once(rig_server, monkeypatch):
    monkeypatch.setenv("PMP_SIM_HW_WATCHDOG", "1")  # the sim's imitation is opt-in (rig/cli.py)
    rig = rig_server("--watchdog-ms", "100")
    path = re.search(r"the AO is (\S+), driven to 0 V", rig.stderr())
    assert path, rig.stderr()
    from pathlib import Path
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
    time.sleep(0.3)  # the server wakes, its own watchdog trips (the master was silent)
    deadline = time.monotonic() + 5
    while "watchdog: master silent" not in rig.stderr() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert "watchdog: master silent" in rig.stderr()
    other = master(rig.port, timeout=1.0, name="next master")
    other.start()  # at once: before, NACK 0x1003 until release_ms had passed
    assert other.state != P.ALIVE
    for _ in range(5):
        other.step(10.0)
    assert _ao(ao)[:1] == (10.0,) and _ao(ao)[3] == 0  # re-armed for the new run
    other.stop()
