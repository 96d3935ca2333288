"""Python time per step of the model core's FMU path (RBWPlant, Controller), against another
revision's core, side by side in one run.

    .venv/bin/python benchmarks/bench_core_step.py [--base e985b8b] [--frequency 1 100] [--repeat 40]

The core at --base (default e985b8b, the commit before the kernel form and the exact Bouc-Wen
step) is read with `git show` into a temporary package (the core has relative imports only, so
it runs standalone), and both run the same input: an 18 V sine about 18 V at each --frequency,
2,000 samples a pass. Plant: step(u) and output() per sample (with and without noise and ADC);
controller: step(r, y, r_next) and reading e, ym, kc, as the FMU wrappers do, in every mode.
Figures are the smallest CPU time (time.process_time) of --repeat interleaved passes, so that a
loaded machine slows both alike; the ratio new/base is what to read.
"""
import argparse
import importlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import fmus.pmp_model as new

REPO = Path(__file__).resolve().parents[1]
CORE = "fmus/pmp_model"


def base_core(rev, folder):
    """Import the core of revision `rev` as the package `base_pmp_model` from `folder`."""
    names = subprocess.run(["git", "-C", str(REPO), "ls-tree", "--name-only", f"{rev}:{CORE}"],
                           check=True, capture_output=True, text=True).stdout.split()
    pkg = Path(folder) / "base_pmp_model"
    pkg.mkdir()
    for name in names:
        if name.endswith(".py"):
            text = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:{CORE}/{name}"],
                                  check=True, capture_output=True, text=True).stdout
            (pkg / name).write_text(text)
    sys.path.insert(0, str(folder))  # why: a second copy of the core, importable under its own name
    return importlib.import_module("base_pmp_model")


def plant_pass(M, u, **extras):
    plant = M.RBWPlant.from_parameters(**extras)
    step, output = plant.step, plant.output

    def run():
        for x in u:
            step(x)
            output()
    return run


def controller_pass(M, u, mode):
    c = M.Controller.from_parameters(mode=mode, kp=0.3, ki=300.0, mu=0.05)
    step = c.step

    def run():
        for k in range(len(u) - 1):
            step(u[k], 0.99 * u[k], u[k + 1])
            c.e, c.ym, c.kc
    return run


def cpu_time(f):
    t0 = time.process_time()
    f()
    return time.process_time() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="e985b8b", help="git revision of the core to compare with")
    ap.add_argument("--frequency", type=float, nargs="+", default=[1.0, 100.0],
                    help="sine frequencies of the input [Hz]")
    ap.add_argument("--repeat", type=int, default=40, help="interleaved passes per case")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        base = base_core(args.base, folder)
        for f in args.frequency:
            u = (18.0 * np.sin(2 * np.pi * f * np.arange(2000) * 1e-4) + 18.0).tolist()
            cases = [("plant", lambda M: plant_pass(M, u)),
                     ("plant+noise+ADC", lambda M: plant_pass(M, u, noise_std=0.01, adc_lsb=0.001))]
            cases += [(f"controller {name}", lambda M, m=m: controller_pass(M, u, m))
                      for name, m in new.MODES.items()]
            print(f"\n{f:g} Hz input: µs of CPU per step (min of {args.repeat})")
            print(f"{'case':24s} {args.base:>10s} {'new':>10s} {'new/base':>9s}")
            for name, make in cases:
                fb, fn = make(base), make(new)
                tb = tn = float("inf")
                for _ in range(args.repeat):  # interleaved: a load on the machine hits both alike
                    tb, tn = min(tb, cpu_time(fb)), min(tn, cpu_time(fn))
                a, b = tb / len(u) * 1e6, tn / len(u) * 1e6
                print(f"{name:24s} {a:10.3f} {b:10.3f} {b / a:9.2f}")


if __name__ == "__main__":
    main()
