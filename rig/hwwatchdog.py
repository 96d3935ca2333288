"""The sim backend's imitation of a DAQ's hardware watchdog timer (NI-DAQmx watchdog tasks):
the output voltage lives outside the server process, and a process of its own drives it to 0 V
when the server has not kicked the timer within the timeout, whatever the server is doing (a
SIGSTOP, a hang, a SIGKILL). A watchdog thread in the server could not act: a stopped process
runs none of its threads.

The "DAQ" is a small shared file, `<log_dir>/sim-ao-<server pid>.bin` (struct "<dddq": the AO
voltage, the monotonic time of the last kick, the timeout in s, expired 0/1), mapped by the
server (SimAO) and by the watchdog process (python -m rig.hwwatchdog FILE PID). After an
expiration the AO holds 0 V until the server re-arms it (a new run), as the hardware does.
"""
import mmap
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

LAYOUT = struct.Struct("<dddq")


class SimAO:
    """The server's side: write the AO (kicks the timer), read it back, re-arm after a trip."""

    def __init__(self, folder, timeout_s):
        self.path = Path(folder) / f"sim-ao-{os.getpid()}.bin"
        if self.path.is_file() and not self.path.is_symlink():
            self.path.unlink()  # an earlier server of the same pid, killed: its AO is gone
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        try:
            os.write(fd, LAYOUT.pack(0.0, time.monotonic(), float(timeout_s), 0))
            self.map = mmap.mmap(fd, LAYOUT.size)
        finally:
            os.close(fd)
        self.proc = subprocess.Popen([sys.executable, "-m", "rig.hwwatchdog", str(self.path),
                                      str(os.getpid())], stdin=subprocess.DEVNULL,
                                     start_new_session=True)  # a Ctrl-C to the server's group
        # does not end it; it ends itself when the server is gone

    def read(self):
        return LAYOUT.unpack_from(self.map)

    def write(self, u):
        """u on the AO and a kick; returns the voltage actually out (0 V after a trip)."""
        _, _, timeout, expired = self.read()
        out = 0.0 if expired else float(u)
        LAYOUT.pack_into(self.map, 0, out, time.monotonic(), timeout, expired)
        return out

    def rearm(self):
        _, _, timeout, _ = self.read()
        LAYOUT.pack_into(self.map, 0, 0.0, time.monotonic(), timeout, 0)

    def expired(self):
        return bool(self.read()[3])

    def close(self):
        LAYOUT.pack_into(self.map, 0, 0.0, time.monotonic(), self.read()[2], 0)
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.map.close()
        self.path.unlink(missing_ok=True)


def watch(path, pid):
    """The watchdog process: 0 V once the server's last kick is older than the timeout, or the
    server is gone; polled at a tenth of the timeout (at most 5 ms)."""
    with open(path, "r+b") as f:
        m = mmap.mmap(f.fileno(), LAYOUT.size)
    while True:
        ao, kicked, timeout, expired = LAYOUT.unpack_from(m)
        try:
            os.kill(pid, 0)
            gone = False
        except ProcessLookupError:
            gone = True
        if (gone or time.monotonic() - kicked > timeout) and not expired and ao != 0.0:
            LAYOUT.pack_into(m, 0, 0.0, kicked, timeout, 1)
        if gone:
            return
        time.sleep(min(timeout / 10, 0.005))


if __name__ == "__main__":
    watch(sys.argv[1], int(sys.argv[2]))
