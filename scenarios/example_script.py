"""A scenario script: load a scenario, change a parameter, run, read the signals and metrics.

    python scenarios/example_script.py [--build-dir DIR]

Runs the paper's proposed controller (IBW+MRAC) and the rate-dependent inverse on the 100 Hz sine
of Table 2, with the stage made 10 % stiffer than the model (d lower), and prints both errors.
"""
import argparse
from pathlib import Path

from cosim import Scenario, run
from fmus.build import ensure_fmus

HERE = Path(__file__).resolve().parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--build-dir", help="where the FMUs are, built there if missing "
                                        "(default: fmus.build.default_build_dir())")
    args = ap.parse_args(argv)

    build_dir = ensure_fmus(["PmpPlant", "PmpController"], args.build_dir)
    base = Scenario.load(HERE / "tracking" / "sine_100hz_ibw_mrac.toml", build_dir=build_dir)
    results = {}
    for label, mode in (("IBW+MRAC", 3), ("RDI+MRAC", 5)):
        sc = base.with_parameters({"controller.mode": mode, "plant.d": 0.9 * 1.0988})
        res = run(sc, progress=False)
        y = res.signals["plant.y"]            # numpy arrays at 10 kHz, row k = sample k
        kc = res.signals["controller.kc"]
        m = res.metrics(actual="plant.y")      # e = r - y, first period skipped
        results[label] = m
        print(f"{label}: MAX {m.max_percent:.2f} %  RMS {m.rms_um:.4f} um  "
              f"kc {kc[0]:.3f} -> {kc[-1]:.3f}  ({len(y)} samples)")
    return results


if __name__ == "__main__":
    main()
