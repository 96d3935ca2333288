"""Identification data recorded through the co-simulation master.

A scenario that streams a recording (PmpDaq.fmu), drives the virtual platform (PmpPlant.fmu) or a
rig bridge FMU is run by the master, and its u and y become a Recording, checked exactly like a
file. This is the path that serves a live rig: swap the DAQ or plant FMU for the bridge and the
identification does not change.
"""
import numpy as np

from cosim import Scenario, run
from fmus.pmp_model.recording import Recording, validate

from .data import DT, MIN_SAMPLES


def find_signals(sc):
    """(u, y) signal names in a scenario: an FMU with outputs u and y (a DAQ), else one with
    input u and output y (a plant or rig bridge). ValueError if none or several fit."""
    daq, plant = [], []
    for f in sc.fmus:
        outs, ins = set(f.model.outputs), set(f.model.inputs)
        if {"u", "y"} <= outs:
            daq.append((f"{f.name}.u", f"{f.name}.y"))
        elif "u" in ins and "y" in outs:
            plant.append((f"{f.name}.u", f"{f.name}.y"))
    found = daq or plant
    if len(found) != 1:
        what = "none" if not found else ", ".join(f"{u}/{y}" for u, y in found)
        raise ValueError(f"{sc.source}: cannot tell which u and y to identify from ({what}); "
                         "name them: u=FMU.VAR,y=FMU.VAR")
    return found[0]


def record_scenario(path, build_dir=None, signals=None, min_samples=MIN_SAMPLES):
    """Run a scenario through the master and return its u, y as a validated Recording.

    signals: {"u": "fmu.var", "y": "fmu.var"}; found by `find_signals` when not given. The data
    pass the checks a file gets from `identification.data.load_recording`: the same minimum
    length (MIN_SAMPLES), the 1e-4 s sample interval, finite values, a non-constant input.
    """
    sc = Scenario.load(path, build_dir=build_dir)
    if signals:
        missing = [k for k in ("u", "y") if k not in signals]
        if missing:
            raise ValueError(f"{path}: signals: give both u and y (missing {', '.join(missing)})")
        u_name, y_name = signals["u"], signals["y"]
    else:
        u_name, y_name = find_signals(sc)
    res = run(sc, progress=False)
    for name in (u_name, y_name):
        if name not in res.signals:
            raise ValueError(f"{path}: signal {name!r} was not recorded "
                             f"(recorded: {', '.join(sorted(res.signals))})")
    data = {"t": np.asarray(res.t, float), "u": np.asarray(res.signals[u_name], float),
            "y": np.asarray(res.signals[y_name], float)}
    names = {"t": "t", "u": u_name, "y": y_name}
    source = f"{path} (through the master)"
    # against the identification's DT, not the scenario's step: the fit assumes 10 kHz (as a file)
    validate(data, names, source, dt=DT, min_samples=min_samples)
    return Recording(data["t"], data["u"], data["y"], source=source, dt=DT)
