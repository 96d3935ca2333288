"""The Monte Carlo robustness study (scenarios/robustness/monte_carlo.toml, docs/scale.md): every
controller's tracking error over many plants drawn around the nominal platform.

The study file is data, not a scenario (it has none of a scenario's keys, so `pmp check` skips
it):

    [monte_carlo]
    plants = 1000                   # plants drawn
    seed = 2021                     # the study's seed (engine.sweep: one SeedSequence per plant)
    spread = 0.10                   # each varied value uniform within +-10 % of its nominal one
    vary = ["plant.d", ...]         # the varied parameters ("fmu.variable")
    noise_std = 0.01                # um: sensor noise (each plant its own noise seed)
    frequencies = [10, 100]         # Hz
    controllers = ["icc", ...]
    scenario = "../tracking/sine_{frequency}hz_{controller}.toml"   # relative to the study file

Plant i is the same for every controller and frequency (its values and noise seed come from
run index i of engine.sweep.plan). The runs go to Dask in batches of plants, each batch running
all controllers and frequencies on its plants (each scenario's runs of the batch in one compiled
call, engine/batch.py).
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from cosim import Scenario
from engine import sweep as sw

KEYS = ("plants", "seed", "spread", "vary", "noise_std", "frequencies", "controllers", "scenario")


def load_study(path):
    """The [monte_carlo] table, checked; ValueError names the file and key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8")).get("monte_carlo")
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{path}: cannot read the study ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: missing table [monte_carlo]")
    missing = [k for k in KEYS if k not in data]
    unknown = [k for k in data if k not in KEYS]
    if missing or unknown:
        raise ValueError(f"{path}: [monte_carlo]: " + (f"missing {', '.join(missing)}" if missing
                         else f"unknown key {unknown[0]!r}") + f" (keys: {', '.join(KEYS)})")
    if not (isinstance(data["plants"], int) and data["plants"] > 0):
        raise ValueError(f"{path}: monte_carlo.plants = {data['plants']!r}: a whole number > 0")
    if not 0 <= float(data["spread"]) < 1:
        raise ValueError(f"{path}: monte_carlo.spread = {data['spread']!r}: within [0, 1)")
    return {**data, "path": path}


def scenarios(study, build_dir=None):
    """{(controller, frequency): Scenario} with the study's sensor noise."""
    out = {}
    for c in study["controllers"]:
        for f in study["frequencies"]:
            p = study["path"].parent / study["scenario"].format(controller=c, frequency=f)
            sc = Scenario.load(p, build_dir=build_dir)
            out[(c, f)] = sc.with_parameters({"plant.noise_std": float(study["noise_std"])})
    return out


def run_plants(scs, task, metrics):
    """One Dask task: every scenario on each of these plants (a sweep.Task); rows of plant,
    controller, frequency, the metrics and the error (if any), as sweep.Rows (one pickle)."""
    runs, rows = task.runs, []
    for (c, f), sc in scs.items():  # each scenario's runs in one compiled call (engine/batch.py)
        for run, row in zip(runs, sw.run_batch(sc, runs, "fast", metrics)):
            rows.append({"plant": run.index, "controller": c, "frequency_hz": f,
                         **{m: row[m] for m in metrics}, "error": row["error"]})
    return sw.Rows(rows)


def run_study(path, build_dir=None, workers=None, scheduler=None, progress=None):
    """(rows, plans): every controller's figures on every plant of the study."""
    study = load_study(path)
    scs = scenarios(study, build_dir)
    base = next(iter(scs.values()))
    try:
        vary = sw.spread(base, study["vary"], float(study["spread"]))
    except ValueError as e:
        raise ValueError(f"{study['path']}: monte_carlo.vary: {e}") from None
    runs = sw.plan(base, (), study["plants"], vary, int(study["seed"]))
    metrics = ("rms_um", "max_percent")

    def lost(batch, e):  # a task that failed as a whole (its worker died): failed rows
        return [{"plant": r.index, "controller": c, "frequency_hz": f,
                 **{m: math.nan for m in metrics}, "error": sw.lost_error(e)}
                for r in batch for c, f in scs]

    with sw.client(workers, scheduler) as client:
        n = max(1, len(client.scheduler_info().get("workers", {})))
        size = max(1, math.ceil(len(runs) / (8 * n)))
        remote = client.scatter(scs, broadcast=True)
        futures = {client.submit(run_plants, remote, sw.Task(runs[i:i + size]), metrics,
                                 pure=False):
                   runs[i:i + size] for i in range(0, len(runs), size)}
        rows, reason = sw.collect(client, futures, len(runs) * len(scs), lost, progress)
    if reason is not None:  # the study is one figure: an interrupted one is not shown
        stop = KeyboardInterrupt(reason)
        stop.exit_code = 143 if reason.startswith("SIGTERM") else 130  # 128 + the signal
        raise stop
    rows.sort(key=lambda r: (r["plant"], r["controller"], r["frequency_hz"]))
    return rows, study


def summary(rows, study):
    """[{controller, frequency_hz, plants, failed, median, q05, q95, max}] of the RMS error (µm)."""
    out = []
    for c in study["controllers"]:
        for f in study["frequencies"]:
            group = [r for r in rows if r["controller"] == c and r["frequency_hz"] == f]
            x = np.array([r["rms_um"] for r in group if not r["error"]], dtype=float)
            x = x[np.isfinite(x)]
            q = np.quantile(x, (0.05, 0.5, 0.95)) if len(x) else [math.nan] * 3
            out.append({"controller": c, "frequency_hz": f, "plants": len(group),
                        "failed": len(group) - len(x), "q05": float(q[0]), "median": float(q[1]),
                        "q95": float(q[2]), "max": float(x.max()) if len(x) else math.nan})
    return out
