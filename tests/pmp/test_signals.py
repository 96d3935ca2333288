"""SIGTERM (a CI timeout, `kill`) in every command: one line saying SIGTERM, exit 143, as `pmp
run` does; a stopped pipeline leaves its folder marked unfinished (issue 20.8). Real processes,
signalled once the command's handler is in place (read from /proc, not guessed by a sleep)."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fmus.pmp_model import RBWPlant
from fmus.pmp_model.recording import write_csv

REPO = Path(__file__).resolve().parents[2]


def _catches_sigterm(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            mask = next(int(line.split()[1], 16) for line in f if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(mask & (1 << (signal.SIGTERM - 1)))


def _recording(tmp_path):
    t = np.arange(30000) * 1e-4
    u = 18 * np.sin(2 * np.pi * t + 1.5 * np.pi) + 18
    y = RBWPlant().simulate(u)[0]
    path = tmp_path / "sine.csv"
    write_csv(path, t, u, y)
    return path


@pytest.mark.parametrize("command", ["identify", "pipeline", "compare"])
def test_sigterm_says_so_and_exits_143(command, tmp_path, fmu_dir):
    args = {"identify": [str(_recording(tmp_path)), "-o", str(tmp_path / "p.toml")],
            "pipeline": ["-o", str(tmp_path / "pipe"), "--build-dir", str(fmu_dir)],
            "compare": ["-o", str(tmp_path / "results"), "--build-dir", str(fmu_dir)]}[command]
    p = subprocess.Popen([sys.executable, "-m", "pmp.cli", command, *args], cwd=REPO,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not _catches_sigterm(p.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _catches_sigterm(p.pid), "the command never set its SIGTERM handler"
        time.sleep(1.0)  # into the work
        p.send_signal(signal.SIGTERM)
        err = p.communicate(timeout=120)[1]
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143, err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"pmp {command}: ") and "SIGTERM" in last, err
    assert "Traceback" not in err
    if command == "pipeline":
        mark = (tmp_path / "pipe" / "unfinished.txt").read_text()
        assert "started" in mark and "stopped: " in mark and "SIGTERM" in mark
    if command == "compare":
        assert not (tmp_path / "results" / "comparison.json").exists()
