"""DNV's libcosim (Open Simulation Platform, through libcosimpy) as a host for the exported loop:
run an SSP package, an OspSystemStructure.xml or one FMU, record every Real output after each
step, and line the rows up with `pmp run` (docs/export.md, "libcosim").

libcosim's times are integer nanoseconds: the step is round(h * 1e9) ns (1e-4 s = 100,000 ns,
exact). Its fixed-step algorithm is Jacobi. Row j (j = 1..N) holds the outputs after j steps:
an output that depends on no input is the state after step j - 1, the master's row j; a
direct-feedthrough output was computed from step j - 1's inputs, the master's row j - 1.
"""
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

log_output_level(CosimLogLevel.ERROR)  # its debug log names every FMU library call

FMU_INSTANCE = "loop"
REPO = Path(__file__).resolve().parents[2]


def nanoseconds(h):
    return round(h * 1e9)


def execution(path, step_size):
    """An execution of a .ssp or an OspSystemStructure.xml (at the step each names), or of one
    .fmu (as instance `loop`, at step_size)."""
    path = str(path)
    if path.endswith(".xml"):
        return CosimExecution.from_osp_config_file(path)
    if path.endswith(".fmu"):
        ex = CosimExecution.from_step_size(nanoseconds(step_size))
        ex.add_local_slave(CosimLocalSlave(fmu_path=path, instance_name=FMU_INSTANCE))
        return ex
    # the package's own step: its DefaultExperiment's com.opensimulationplatform annotation
    return CosimExecution.from_ssp_file(path)


def outputs(ex, single_fmu):
    """{"<instance>.<variable>": (slave index, value reference)} of every Real output (a single
    FMU's variables are already named so: the container's `plant.y`)."""
    found = {}
    for s in ex.slave_infos():
        for v in ex.slave_variables(s.index):
            if (v.type == CosimVariableType.REAL.value
                    and v.causality == CosimVariableCausality.OUTPUT.value):
                name = v.name.decode()
                found[name if single_fmu else f"{s.name.decode()}.{name}"] = (s.index, v.reference)
    return found


def run(path, n_steps, step_size):
    """{signal: array of n_steps rows}: row j - 1 of the array is libcosim's row j."""
    ex = execution(path, step_size)
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    vars_ = outputs(ex, str(path).endswith(".fmu"))
    rows = np.empty((n_steps, len(vars_)))
    for j in range(n_steps):
        assert ex.step(1), f"libcosim failed at step {j + 1}"
        rows[j] = [obs.last_real_values(i, [vr])[0] for i, vr in vars_.values()]
    # the step libcosim took (a package's own, read from its file): n steps of exactly h
    assert ex.status().current_time == n_steps * nanoseconds(step_size)
    return {name: rows[:, c] for c, name in enumerate(vars_)}


def run_apart(paths, n_steps, step_size):
    """[run(path) for path in paths], each in a fresh process of its own (started together), as
    a libcosim user runs it, a clean exit demanded. In one process, a second execution of the
    pythonfmu FMUs after the first was destroyed crashed in libcosim's worker thread (SIGSEGV),
    and in the suite's process a garbage collection during a run once did (docs/export.md)."""
    with tempfile.TemporaryDirectory(prefix="libcosim_") as tmp:
        outs = [Path(tmp) / f"rows{i}.npz" for i in range(len(paths))]
        procs = [subprocess.Popen(
            [sys.executable, "-m", "tests.pmp.libcosim_host", str(out), str(n_steps),
             repr(step_size), str(path)], cwd=REPO, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
            for out, path in zip(outs, paths)]
        for path, proc in zip(paths, procs):
            err = proc.communicate(timeout=600)[1]
            assert proc.returncode == 0, f"{path}: exit {proc.returncode}: {err[-2000:]}"
        rows = []
        for out in outs:
            with np.load(out) as data:
                rows.append({k: data[k] for k in data.files})
        return rows


def differences(host, result, scenario):
    """{signal: max |libcosim - pmp run|} over every row both have, each output on its
    documented row (feedthrough: the master's row j - 1; else row j); the master's reference
    column is compared with the reference FMU's r."""
    feedthrough = {f"{f.name}.{o}": f.model.output_depends_on_inputs(o)
                   for f in scenario.fmus for o in f.model.dependencies}
    out = {}
    for name, lc in host.items():
        master = result.signals.get(name)
        if name.endswith(".r") and name.split(".")[0] == "reference_source":
            master, feedthrough[name] = result.signals[scenario.reference.name], False
        if master is None:
            continue
        n = len(master)
        if feedthrough.get(name, False):
            out[name] = float(np.max(np.abs(lc[:n] - master[:n])))
        else:
            out[name] = float(np.max(np.abs(lc[:n - 1] - master[1:n])))
    return out


if __name__ == "__main__":  # run_apart's child: OUT.npz N_STEPS STEP PATH
    out, n, h, given = sys.argv[1:]
    np.savez(out, **run(given, int(n), float(h)))
