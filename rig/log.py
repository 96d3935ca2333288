"""The rig's own sample log: every sample applied and measured, one CSV file per run.

A run starts at STC_configure; its file `<log_dir>/rig-<UTC time>-<pid>-<run>.csv` is written
as the run goes (flushed every 1000 rows and at every event), so a crash loses at most the
unflushed rows. Columns (docs/rig.md, "The log"):

    k        sample index (y[k+1] measured after u[k] was applied)
    wall_s   seconds since the run started (monotonic clock)
    u_cmd    V the master asked for (last DAT u; blank for an event that is not a sample)
    u        V applied after the rig's limits (0 after a stop, deregister or watchdog)
    y        um measured after the sample
    event    blank for a sample; start, stop, deregister, watchdog (with the silence in ms), ...
"""
import os
import time
from datetime import datetime, timezone
from pathlib import Path


class SampleLog:
    FLUSH = 1000

    def __init__(self, log_dir):
        self.dir = Path(log_dir)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"rig.log_dir (--log-dir) {log_dir}: cannot make the log folder "
                             f"({exc.strerror or exc})") from None
        self.fh = None
        self.path = None
        self.runs = 0
        self.t0 = time.monotonic()

    def start(self, header):
        self.close()
        self.runs += 1
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
        self.path = self.dir / f"rig-{stamp}-{os.getpid()}-{self.runs}.csv"
        self.fh = open(self.path, "w", encoding="utf-8", newline="\n")
        for line in header:
            self.fh.write(f"# {line}\n")
        self.fh.write("k,wall_s,u_cmd,u,y,event\n")
        self.t0 = time.monotonic()
        self.n = 0
        return self.path

    def sample(self, k, u_cmd, u, y):
        if self.fh is None:
            return
        self.fh.write(f"{k},{time.monotonic() - self.t0:.6f},{u_cmd!r},{u!r},{y!r},\n")
        self.n += 1
        if self.n % self.FLUSH == 0:
            self.fh.flush()

    def event(self, k, u, y, text):
        if self.fh is None:
            return
        if "," in text or '"' in text:  # quoted as CSV quotes (RFC 4180): "srt end: N samples, M late"
            text = '"' + text.replace('"', '""') + '"'
        self.fh.write(f"{k},{time.monotonic() - self.t0:.6f},,{u!r},{y!r},{text}\n")
        self.fh.flush()

    def close(self):
        if self.fh is not None:
            self.fh.close()
            self.fh = None
