"""fmusim, the Modelica Association's C host (Reference FMUs 0.0.39), for tests: build it with the
shared script and run an FMU in it with the environment a C host needs for a pythonfmu FMU
(README, "Using the FMUs in another FMI tool")."""
import csv
import functools
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from tests.hosts import FMUSIM_SCRIPT

CACHE = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pmp-cosim" / "fmusim"


def build(out=CACHE):
    """Path of fmusim, built with the shared script (once: the script reuses OUTDIR/fmusim);
    raises RuntimeError with the script's message when it cannot be built."""
    if not FMUSIM_SCRIPT.exists() or shutil.which("bash") is None:
        raise RuntimeError(f"{FMUSIM_SCRIPT}: not found")
    proc = subprocess.run(["bash", str(FMUSIM_SCRIPT), str(out)], capture_output=True, text=True,
                          timeout=900)
    exe = Path(out) / "fmusim"
    if proc.returncode != 0 or not exe.exists():
        raise RuntimeError(f"{FMUSIM_SCRIPT} {out}: exit {proc.returncode}: {proc.stderr.strip()[-300:]}")
    return exe


@functools.lru_cache(maxsize=None)
def host_environment():
    """The environment lines a C host needs for these FMUs, as `pmp doctor` finds them: this
    interpreter's libpython preloaded, its home, and the site-packages that hold numpy and scipy."""
    from pmp.doctor import diagnose
    return dict(diagnose().env)


def exit_codes(exe, fmu, folder, stop_time, runs, start_values=None, parallel=4):
    """Exit codes of `runs` runs of fmu in fmusim, `parallel` processes at a time."""
    codes, running = [], []
    for i in range(runs):
        cmd, env = command(exe, fmu, Path(folder) / f"run{i}.csv", stop_time, None, start_values)
        running.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL))
        if len(running) == parallel or i == runs - 1:
            codes += [p.wait(timeout=300) for p in running]
            running = []
    return codes


def run(exe, fmu, out_csv, stop_time, input_csv=None, start_values=None, interval=1e-4, env=None):
    """Run fmu in fmusim; (exit code, {column: array}, its messages); no columns if nothing was written."""
    cmd, full_env = command(exe, fmu, out_csv, stop_time, input_csv, start_values, interval, env)
    proc = subprocess.run(cmd, env=full_env, capture_output=True, text=True, timeout=300)
    return proc.returncode, read_csv(out_csv), proc.stdout + proc.stderr


def command(exe, fmu, out_csv, stop_time, input_csv=None, start_values=None, interval=1e-4, env=None):
    """(argv, environment) of one fmusim run."""
    cmd = [str(exe), "--interface-type", "cs", "--stop-time", repr(stop_time),
           "--output-interval", repr(interval), "--output-file", str(out_csv)]
    if input_csv is not None:
        cmd += ["--input-file", str(input_csv)]
    for name, value in (start_values or {}).items():
        cmd += ["--start-value", name, str(value)]
    cmd.append(str(fmu))
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    full_env.update(env or host_environment())
    return cmd, full_env


def read_csv(path):
    if not Path(path).exists():
        return {}
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return {}
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def write_csv(path, columns):
    """A CSV input file for fmusim and fmpy: {name: array}, `time` first."""
    names = list(columns)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*(columns[n] for n in names)):
            w.writerow([repr(float(v)) for v in row])
    return path
