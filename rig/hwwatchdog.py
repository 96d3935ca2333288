"""The sim backend's imitation of a DAQ's hardware watchdog timer (NI-DAQmx watchdog tasks):
the output voltage lives outside the server process, and a process of its own drives it to 0 V
when the server has not kicked the timer within the timeout, whatever the server is doing (a
SIGSTOP, a hang, a SIGKILL). A watchdog thread in the server could not act: a stopped process
runs none of its threads.

The "DAQ" is a small shared file, `<log_dir>/sim-ao-<server pid>.bin`: four 8-byte words
(struct "<dddq" on this little-endian machine: the AO voltage, the monotonic time of the last
kick, the timeout in s, expired 0/1), mapped by the server (SimAO) and by the watchdog process
(python -m rig.hwwatchdog FILE PID). Each word is read and written whole (a memoryview cast to
8-byte items: one aligned store), never byte by byte as struct.pack_into does, so neither side
sees a half-written time. After an expiration the AO holds 0 V until the server re-arms it (a
new run), as the hardware does.

What kicks the timer is the server being alive, not the master's samples (docs/rig.md, "Safety"):
the server kicks it at every turn of its loop, which turns at least every quarter of the timeout,
and with every sample. A master that is slow between two NRT samples is the server's own
watchdog's business (it counts the master's silence); kicked by samples only, this one drove 0 V
silently whenever a master took longer than the timeout between two samples while it went on
talking (DCPLib's master under load, heartbeats).
"""
import mmap
import os
import subprocess
import sys
import time
from pathlib import Path

SIZE = 32  # AO volts, kicked (monotonic s), timeout s: float64; expired: int64
AO, KICKED, TIMEOUT = 0, 1, 2


class _Words:
    """The shared file's four words as whole 8-byte items."""

    def __init__(self, fd):
        self.map = mmap.mmap(fd, SIZE)
        self.f = memoryview(self.map)[:24].cast("d")
        self.expired = memoryview(self.map)[24:32].cast("q")

    def read(self):
        return self.f[AO], self.f[KICKED], self.f[TIMEOUT], self.expired[0]

    def close(self):
        self.f.release()
        self.expired.release()
        self.map.close()


class SimAO:
    """The server's side: kick the timer, write the AO (a kick too), re-arm after a trip."""

    def __init__(self, folder, timeout_s):
        self.path = Path(folder) / f"sim-ao-{os.getpid()}.bin"
        if self.path.is_file() and not self.path.is_symlink():
            self.path.unlink()  # an earlier server of the same pid, killed: its AO is gone
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        try:
            os.write(fd, bytes(SIZE))
            self.words = _Words(fd)
        finally:
            os.close(fd)
        self.words.f[TIMEOUT] = float(timeout_s)
        self.words.f[KICKED] = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "rig.hwwatchdog", str(self.path),
                                      str(os.getpid())], stdin=subprocess.DEVNULL,
                                     start_new_session=True)  # a Ctrl-C to the server's group
        # does not end it; it ends itself when the server is gone

    def read(self):
        return self.words.read()

    def kick(self):
        self.words.f[KICKED] = time.monotonic()

    def write(self, u):
        """u on the AO and a kick; returns the voltage actually out (0 V after a trip)."""
        w = self.words
        w.f[KICKED] = time.monotonic()
        w.f[AO] = float(u)
        if w.expired[0]:  # tripped (perhaps just now, between the two stores): it holds 0 V
            w.f[AO] = 0.0
            return 0.0
        return float(u)

    def rearm(self):
        w = self.words
        w.f[AO] = 0.0
        w.f[KICKED] = time.monotonic()
        w.expired[0] = 0

    def expired(self):
        return bool(self.words.expired[0])

    def close(self):
        self.rearm()
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.words.close()
        self.path.unlink(missing_ok=True)


def watch(path, pid):
    """The watchdog process: 0 V once the server's last kick is older than the timeout, or the
    server is gone; polled at a tenth of the timeout (at most 5 ms). The time is taken before
    the kick is read, so a watchdog that is itself not run for a while (a loaded machine) never
    compares a stale kick with a new time. Once expired, 0 V is held against any late write."""
    with open(path, "r+b") as f:
        w = _Words(f.fileno())
    while True:
        try:
            os.kill(pid, 0)
            gone = False
        except ProcessLookupError:
            gone = True
        now = time.monotonic()
        kicked, timeout = w.f[KICKED], w.f[TIMEOUT]
        if w.expired[0]:
            if w.f[AO] != 0.0:
                w.f[AO] = 0.0
        elif gone or now - kicked > timeout:
            if w.f[AO] != 0.0:  # an AO already at 0 V has nothing to drive
                w.expired[0] = 1
                w.f[AO] = 0.0
        if gone:
            return
        time.sleep(min(timeout / 10, 0.005))


if __name__ == "__main__":
    watch(sys.argv[1], int(sys.argv[2]))
