"""Fixtures of the rig tests: the DCP conformance kit (built once per session; under CI=true a
failed build FAILS the tests that need it), free loopback ports, `pmp rig serve` processes
that stop by themselves, the rig log's rows and the bridge-only scenario the tests write."""
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.hosts import DCP_KIT

KIT = DCP_KIT
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def dcp_kit(tmp_path_factory):
    """The bin folder with dcp-master and dcp-reference-rig (build-dcp.sh, ~30 s the first time)."""
    script = Path(os.environ.get("PMP_DCP_KIT", KIT)) / "build-dcp.sh"
    out = Path(os.environ.get("PMP_DCP_BUILD", "/tmp/pmp-dcpkit"))
    why = None
    if not script.exists():
        why = f"DCP kit not found: {script}"
    else:
        proc = subprocess.run(["bash", str(script), str(out)], capture_output=True, text=True, timeout=900)
        if proc.returncode != 0:
            why = f"build-dcp.sh failed: {(proc.stderr or proc.stdout).strip().splitlines()[-1:]}"
    if why:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(why)
        pytest.skip(why)
    return Path(proc.stdout.strip().splitlines()[-1])


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RigProcess:
    """`pmp rig serve` (python -m rig.cli) on a free port, its stderr kept."""

    def __init__(self, tmp_path, *args, port=None, duration=60.0):
        self.port = port or free_port()
        self.log_dir = Path(tmp_path) / f"rig-logs-{self.port}"
        self.err_path = Path(tmp_path) / f"rig-{self.port}.err"
        cmd = [sys.executable, "-m", "rig.cli", "rig", "serve", "--port", str(self.port),
               "--log-dir", str(self.log_dir), "--duration", str(duration), *args]
        self.err = open(self.err_path, "w")
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=self.err)
        deadline = time.monotonic() + 20
        while "serving" not in self.stderr():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"rig server did not start: {self.stderr()}")
            time.sleep(0.02)

    def stderr(self):
        if not self.err.closed:
            self.err.flush()
        return self.err_path.read_text()

    def logs(self):
        return sorted(self.log_dir.glob("rig-*.csv"), key=lambda p: int(p.stem.rsplit("-", 1)[1]))

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()
        if not self.err.closed:
            self.err.close()


@pytest.fixture
def rig_server(tmp_path):
    started = []

    def start(*args, **kwargs):
        r = RigProcess(tmp_path, *args, **kwargs)
        started.append(r)
        return r

    yield start
    for r in started:
        r.stop()


def read_log(path):
    """The rows of a rig log: list of dicts (comment lines skipped)."""
    import csv
    with open(path, newline="") as fh:
        lines = [l for l in fh if not l.startswith("#")]
    return list(csv.DictReader(lines))


def bridge_scenario(path, port, duration, reference, parameters=""):
    """A scenario of PmpBridge.fmu alone ("rig") on the rig at port, its u from [reference]."""
    path.write_text(f"""name = "{path.stem}"
duration = {duration}
[[fmu]]
name = "rig"
path = "PmpBridge.fmu"
[fmu.parameters]
port = {port}
{parameters}
[reference]
{reference}
to = "rig.u"
""")
    return path
