"""The rig in the loop over DCP on this machine (docs/rig.md, "Speed"): no timed test, figures.

    .venv/bin/python benchmarks/bench_rig.py [--nrt-seconds 1] [--srt-seconds 10] [--build-dir DIR]

NRT: one scenario (an 18 V, 20 Hz sine into the plant's u) run by the master three ways, side by
side in one run: PmpPlant.fmu in process; PmpBridge.fmu against `pmp rig serve --backend sim`
(a second process on 127.0.0.1: per step DAT u, STC_do_step, STC_send_outputs, DAT y and the
state notifications, 9 datagrams); and the bare DcpMaster (no FMU) against the same server.
Printed: steps/s of each and the bridge's cost relative to the plant FMU.

SRT: the server clocks itself at 10 kHz for --srt-seconds; this process is the master, sending
a new u and waiting for the rig's next y, as PmpBridge.fmu does in op_mode "srt". From the rig's
own log: the sample rate achieved and the samples started more than one period late (deadline
misses). Round-trip latency: from sending u (each u value unique) to receiving the y of the
first rig sample that applied it (the rig log says which sample; DAT y's seq names the sample).
"""
import argparse
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # a script: the repository's packages without installing

from cosim import Scenario, run  # noqa: E402
from fmus.build import build_fmu  # noqa: E402
from fmus.pmp_dcp import PMP_RIG_UUID, DcpMaster  # noqa: E402
from fmus.pmp_dcp import pdu as P  # noqa: E402

SCENARIO = """name = "bench_rig"
duration = {duration}
[[fmu]]
name = "plant"
path = "{fmu}"
{params}
[reference]
kind = "sine"
amplitude = 18.0
frequency = 20.0
to = "plant.u"
"""


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(tmp, *extra):
    port = free_port()
    err = open(Path(tmp) / f"rig-{port}.err", "w+")
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "rig", "serve", "--port", str(port),
                             "--log-dir", str(Path(tmp) / f"logs-{port}"), "--duration", "300", *extra],
                            cwd=ROOT, stderr=err, stdout=subprocess.DEVNULL)
    t0 = time.monotonic()
    while "serving" not in Path(err.name).read_text():
        if proc.poll() is not None or time.monotonic() - t0 > 20:
            raise SystemExit(f"rig server did not start: {Path(err.name).read_text()}")
        time.sleep(0.02)
    return proc, port, Path(tmp) / f"logs-{port}"


def nrt(tmp, build_dir, seconds):
    proc, port, _ = serve(tmp)
    try:
        out = {}
        for label, fmu, params in (("PmpPlant.fmu (in process)", "PmpPlant.fmu", ""),
                                   ("PmpBridge.fmu -> pmp rig serve (NRT)", "PmpBridge.fmu",
                                    f"[fmu.parameters]\nport = {port}\n")):
            f = Path(tmp) / f"{fmu}.toml"
            f.write_text(SCENARIO.format(duration=seconds, fmu=fmu, params=params))
            res = run(Scenario.load(f, build_dir=build_dir), progress=False)
            out[label] = res.metadata["real_time_factor"] * 1e4
        m = DcpMaster("127.0.0.1", port, PMP_RIG_UUID, P.OP_NRT, 2.0, name="bench")
        m.start()
        n = int(seconds * 1e4)
        t0 = time.perf_counter()
        for k in range(n):
            m.step(18.0 + 18.0 * np.sin(2e-3 * k))
        out["DcpMaster -> pmp rig serve (no FMU)"] = n / (time.perf_counter() - t0)
        m.stop()
        m.close()
        return out
    finally:
        proc.terminate()
        proc.wait(10)


class TimedMaster(DcpMaster):
    """Keeps the arrival time of every DAT y by its seq, unwrapped past 2^16."""
    def _take_dat(self, msg, what):
        if self.y_seq is None:
            self.unwrapped = msg.seq
        else:
            self.unwrapped += (msg.seq - self.y_seq) & 0xFFFF
        self.arrivals[self.unwrapped] = time.monotonic()
        return super()._take_dat(msg, what)


def srt(tmp, seconds):
    proc, port, logs = serve(tmp, "--watchdog-ms", "1000")
    try:
        m = TimedMaster("127.0.0.1", port, PMP_RIG_UUID, P.OP_SRT, 2.0, name="bench")
        m.arrivals = {}
        m.start()
        sent = []
        t_end = time.monotonic() + seconds
        i = 0
        while time.monotonic() < t_end:
            u = 10.0 + 1e-9 * i   # unique: the rig log tells which sample first applied it
            sent.append((u, time.monotonic()))
            m.step(u)
            i += 1
        m.stop()
        m.close()
    finally:
        proc.terminate()
        proc.wait(10)
    log = sorted(logs.glob("rig-*.csv"))[-1]
    end = re.search(r"srt end: (\d+) samples in ([\d.]+) s, (\d+) late by more than one sample, "
                    r"(\d+) by more than 1 ms, max late (\d+) us", log.read_text())
    first = {}
    for line in log.read_text().splitlines():
        parts = line.split(",")
        if len(parts) == 6 and parts[5] == "" and parts[0].isdigit():
            first.setdefault(float(parts[2]), int(parts[0]))
    lat = []
    for u, t_send in sent:
        k = first.get(u)
        arrival = m.arrivals.get(k + 1) if k is not None else None
        if arrival is not None and arrival >= t_send:
            lat.append(arrival - t_send)
    n, wall, misses, misses_1ms, max_late = (int(end.group(1)), float(end.group(2)), int(end.group(3)),
                                             int(end.group(4)), int(end.group(5)))
    return {"samples": n, "seconds": wall, "rate_hz": n / wall, "misses": misses, "misses_1ms": misses_1ms,
            "max_late_us": max_late,
            "master_steps": len(sent), "latency_us": np.array(lat) * 1e6, "y_gaps": m.y_gaps}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nrt-seconds", type=float, default=1.0)
    ap.add_argument("--srt-seconds", type=float, default=10.0)
    ap.add_argument("--build-dir", default=None, help="where PmpPlant.fmu and PmpBridge.fmu are (built if missing)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_rig_") as tmp:
        build_dir = Path(args.build_dir or Path(tmp) / "fmus")
        for name in ("PmpPlant", "PmpBridge"):
            if not (build_dir / f"{name}.fmu").exists():
                build_fmu(name, build_dir)
        steps = nrt(tmp, build_dir, args.nrt_seconds)
        plant = steps["PmpPlant.fmu (in process)"]
        print(f"NRT, {args.nrt_seconds:g} s simulated ({args.nrt_seconds * 1e4:.0f} steps) per run:")
        for label, v in steps.items():
            print(f"  {label:42s} {v:9.0f} steps/s  ({v / 1e4:5.2f}x real time, {plant / v:5.1f}x the plant FMU's time)")
        s = srt(tmp, args.srt_seconds)
        lat = s["latency_us"]
        print(f"SRT, {s['seconds']:.2f} s of the rig's own 10 kHz clock:")
        print(f"  rate achieved        {s['rate_hz']:9.1f} Hz ({s['samples']} samples)")
        print(f"  deadline misses      {s['misses']:9d} samples started > 1 period late "
              f"({100 * s['misses'] / max(s['samples'], 1):.2f} %); {s['misses_1ms']} > 1 ms late "
              f"({100 * s['misses_1ms'] / max(s['samples'], 1):.2f} %); worst {s['max_late_us']} us late")
        print(f"  master               {s['master_steps']:9d} u sent ({s['master_steps'] / s['seconds']:.0f}/s), "
              f"{s['y_gaps']} y samples skipped by the master")
        if len(lat):
            print(f"  round trip u -> y    p50 {np.percentile(lat, 50):7.0f} us   p99 {np.percentile(lat, 99):7.0f} us"
                  f"   max {lat.max():7.0f} us   ({len(lat)} of {s['master_steps']} u values traced)")


if __name__ == "__main__":
    main()
