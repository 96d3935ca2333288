"""The rig's own sample log: every sample applied and measured, one CSV file per run.

A run starts at STC_configure; its file `<log_dir>/rig-<UTC time>-<pid>-<run>.csv` is written
as the run goes (flushed every 1000 rows and at every event), so a crash loses at most the
unflushed rows; in target mode rig/streamer.py writes the samples, and a crash of the server
loses none the loop counted. Columns (docs/rig.md, "The log"):

    k        sample index (y[k+1] measured after u[k] was applied)
    wall_s   seconds since the run started (monotonic clock)
    u_cmd    V the master asked for (last DAT u; blank for an event that is not a sample)
    u        V applied after the rig's limits (0 after a stop, deregister or watchdog)
    y        um measured after the sample
    event    blank for a sample; start, stop, deregister, watchdog (with the silence in ms), ...
"""
import contextlib
import os
import secrets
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
        self.path, self.fh = _create(self.dir, f"rig-{stamp}-{os.getpid()}-{self.runs}")
        for line in header:
            self._write(f"# {line}\n")
        self._write("k,wall_s,u_cmd,u,y,event\n")
        self.t0 = time.monotonic()
        self.n = 0
        return self.path

    def _write(self, text, flush=False):
        """One write; a failing one (a full disk, `ulimit -f`) closes the log and raises LogError
        naming it (once: later samples are not logged)."""
        try:
            self.fh.write(text)
            if flush:
                self.fh.flush()
        except OSError as exc:
            fh, self.fh = self.fh, None
            with contextlib.suppress(OSError):
                fh.close()
            raise LogError(exc.errno, f"{exc.strerror or exc} (the rig's sample log)",
                           str(self.path)) from None

    def sample(self, k, u_cmd, u, y, wall=None):
        """wall: the sample's start (s since the run started; default now)."""
        if self.fh is None:
            return
        if wall is None:
            wall = time.monotonic() - self.t0
        self.n += 1
        self._write(sample_line(k, wall, u_cmd, u, y), flush=self.n % self.FLUSH == 0)

    def event(self, k, u, y, text):
        if self.fh is None:
            return
        if "," in text or '"' in text:  # quoted as CSV quotes (RFC 4180): "srt end: N samples, M late"
            text = '"' + text.replace('"', '""') + '"'
        self._write(f"{k},{time.monotonic() - self.t0:.6f},,{u!r},{y!r},{text}\n", flush=True)

    def close(self):
        if self.fh is not None:
            fh, self.fh = self.fh, None
            try:
                fh.close()
            except OSError as exc:  # the last rows could not be written
                raise LogError(exc.errno, f"{exc.strerror or exc} (the rig's sample log)",
                               str(self.path)) from None


def sample_line(k, wall, u_cmd, u, y):
    """One sample's row (the columns above); rig/streamer.py writes target mode's with it."""
    return f"{k},{wall:.6f},{float(u_cmd)!r},{float(u)!r},{float(y)!r},\n"


class LogError(OSError):
    """The rig's sample log could not be written: names the file."""


def _create(folder, stem):
    """A new log file, created with O_EXCL | O_NOFOLLOW: a file or a link planted under the
    (predictable) name is never opened or truncated; the log takes another name beside it."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
    for n in range(100):
        path = folder / (f"{stem}.csv" if n == 0 else f"{stem}-{secrets.token_hex(3)}.csv")
        try:
            fd = os.open(path, flags, 0o666)
        except FileExistsError:
            continue
        return path, os.fdopen(fd, "w", encoding="utf-8", newline="\n")
    raise LogError(f"{folder}: no new log file could be created there (all names taken)")
