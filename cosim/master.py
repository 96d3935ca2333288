"""The fixed-step co-simulation master (FMI 2.0 CS) for any set of FMUs.

Sampled-data order (Gauss-Seidel, the default): at step k the FMUs are stepped in the order the
scenario lists them; each one first gets its inputs (the latest values of the outputs driving them),
then fmi2DoStep(t[k], h), then gives its outputs. A controller listed before the plant thus reads
y[k], writes u[k], and the plant advances from t[k] to t[k+1] with u[k] held. With
algorithm = "jacobi" every FMU reads the outputs of the previous step.

Recording alignment: row k holds sample k (t = k*h), k = 0..N-1.
- An output that depends on inputs (ModelStructure/Outputs dependencies; no attribute = all
  inputs) is computed from the inputs of step k: it is written to row k ("feedthrough").
- An output that depends on none is the FMU's state at the end of step k: row k+1 ("state");
  row 0 holds its value after initialization.
The scenario can override this per FMU or per output (`output_timing`). An input shows the value it
was given at step k. The reference is r[k]; an input connected "one sample ahead" gets r[k+1].

Speed: the whole run writes into one preallocated float64 buffer (one row per sample, one column
per signal; a connected input shares its source's column). Columns are laid out so that each FMU's
outputs and, where possible, each FMU's inputs are contiguous: fmi2GetReal then writes straight
into the buffer row and fmi2SetReal reads straight from it, through ctypes prototypes on the fmi2
function addresses. The per-step code is generated once per run (no per-call dispatch), every
status return is checked with one int test, and non-contiguous inputs fall back to a gather into a
small staging array.
"""
from __future__ import annotations

import itertools
import logging
import math
import signal
import sys
import threading
import time
from ctypes import addressof, c_double, c_int, c_uint
from dataclasses import dataclass

import numpy as np

from .errors import FMUError
from .fmu import FmuInstance
from .progress import Progress
from .results import Result
from .scenario import Scenario

log = logging.getLogger("cosim.master")

CHUNK = 1000  # steps between progress / Ctrl-C checks (about 20 ms of wall time)
MAX_PERMUTED_BLOCKS = 7


@dataclass
class Node:
    """One buffer column: the reference, r[k+1], an FMU output/local, or a constant input."""
    name: str
    kind: str  # "ref" | "ahead" | "out" | "local" | "const"
    fmu: int = -1
    var: str = ""
    type: str = "Real"
    row: int = 0  # output: 0 = written to row k by step k, 1 = row k+1
    value: float = 0.0  # const
    col: int = -1


@dataclass
class _Input:
    var: str
    type: str
    vr: int
    node: int
    delta: int  # the value read at step k sits in row k + delta


class Plan:
    """Columns and per-step calls for a scenario (no FMU needed: see `describe()`)."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.nodes: list[Node] = []
        self.alias: dict[str, int] = {}  # signal name -> node index
        self.shift: dict[str, int] = {}  # driven input -> row offset of the value it is given
        self.ref_node = self.ahead_node = None
        if sc.reference is not None:
            self.ref_node = self._add(Node(sc.reference.name, "ref"))
            self.alias[sc.reference.name] = self.ref_node
            if sc.reference.ahead:
                self.ahead_node = self._add(Node(f"{sc.reference.name}[k+1]", "ahead"))
        recorded = set(sc.recorded_names())
        for j, f in enumerate(sc.fmus):
            for v in f.model.variables.values():
                if v.type == "String":
                    continue
                name = f"{f.name}.{v.name}"
                if v.causality == "output":
                    row = f.output_row_offset(v.name)
                    self.alias[name] = self._add(Node(name, "out", j, v.name, v.type, row))
                elif v.causality == "local" and name in recorded:
                    row = 0 if f.timing == "feedthrough" else 1
                    self.alias[name] = self._add(Node(name, "local", j, v.name, v.type, row))
        drivers = {c.target: self.alias[c.source] for c in sc.connections}
        if sc.reference is not None:
            drivers.update({t: self.ref_node for t in sc.reference.targets})
            drivers.update({t: self.ahead_node for t in sc.reference.ahead})
        self.inputs: list[list[_Input]] = []
        for j, f in enumerate(sc.fmus):
            ins = []
            for v in f.model.variables.values():
                if v.causality != "input" or v.type == "String":
                    continue
                name = f"{f.name}.{v.name}"
                if name in drivers:
                    n = drivers[name]
                    ins.append(_Input(v.name, v.type, v.vr, n, self._delta(n, j)))
                    self.alias[name] = n
                    self.shift[name] = ins[-1].delta  # recorded as given: source row k + delta
                else:  # unconnected: held at its start value (or the scenario's value)
                    value = f.parameters.get(v.name, v.start)
                    value = float(value) if value is not None else math.nan
                    self.alias[name] = self._add(Node(name, "const", j, v.name, v.type,
                                                      value=value))
            self.inputs.append(ins)
        self._layout()

    def _add(self, node):
        self.nodes.append(node)
        return len(self.nodes) - 1

    def _delta(self, n, j):
        """Row offset of the value FMU j reads at step k from node n."""
        node = self.nodes[n]
        if node.kind in ("ref", "ahead"):
            return 0
        i = node.fmu
        stepped_this_step = self.sc.algorithm == "gauss-seidel" and i < j
        return (0 if stepped_this_step else -1) + node.row

    # --- column layout ----------------------------------------------------------------------------
    def _layout(self):
        """Order columns so output groups are contiguous (always) and input groups are (if they
        can be): try block orders, place nodes inside a block toward the blocks they are read
        with, keep the arrangement with most contiguous input groups."""
        real = [i for i, n in enumerate(self.nodes) if n.type == "Real" and n.kind != "const"]
        blocks = []
        for i in real:
            n = self.nodes[i]
            if n.kind in ("ref", "ahead"):
                blocks.append([i])
        for j in range(len(self.sc.fmus)):
            for row in (0, 1):
                b = [i for i in real if self.nodes[i].kind in ("out", "local")
                     and self.nodes[i].fmu == j and self.nodes[i].row == row]
                if b:
                    blocks.append(b)
        groups = []
        for ins in self.inputs:
            for d in (-1, 0, 1):
                g = [x.node for x in ins if x.type == "Real" and x.delta == d]
                if g:
                    groups.append(g)
        best = None
        perms = (itertools.permutations(range(len(blocks)))
                 if len(blocks) <= MAX_PERMUTED_BLOCKS else [tuple(range(len(blocks)))])
        for perm in perms:
            order = self._arrange([blocks[b] for b in perm], groups)
            score = sum(self._contiguous(g, order) for g in groups)
            if best is None or score > best[0]:
                best = (score, order)
                if score == len(groups):
                    break
        order = best[1] if best else []
        rest = [i for i in range(len(self.nodes)) if i not in set(order)]
        for col, i in enumerate(order + rest):
            self.nodes[i].col = col
        self.ncols = len(self.nodes)

    @staticmethod
    def _arrange(blocks, groups):
        pos = {i: p for p, b in enumerate(blocks) for i in b}
        out = []
        for p, b in enumerate(blocks):
            def lean(i):
                s = 0.0
                for g in groups:
                    if i in g:
                        others = [pos[x] for x in g if x != i and x in pos]
                        if others:
                            s += float(np.sign(np.mean(others) - p))
                return s
            out.extend(sorted(b, key=lean))
        return out

    @staticmethod
    def _contiguous(group, order):
        if len(set(group)) != len(group):
            return False
        idx = sorted(order.index(i) for i in group)
        return idx[-1] - idx[0] == len(idx) - 1

    def source(self, name):
        """(column, row offset): sample k of signal `name` is buffer row 1 + k + offset."""
        return self.nodes[self.alias[name]].col, self.shift.get(name, 0)

    def describe(self):
        """Columns and alignment, for the metadata and for tests."""
        return {n.name: {"column": n.col, "kind": n.kind,
                         "row": ("k+1" if n.row else "k") if n.kind in ("out", "local") else "k"}
                for n in self.nodes}


class Master:
    """Runs one scenario: instantiate, initialise, step N times, terminate, free."""

    def __init__(self, scenario: Scenario, *, progress=None, hold_gil=True, logging_on=True,
                 max_warnings=10):
        self.sc = scenario
        self.progress = progress
        self.hold_gil = hold_gil
        self.logging_on = logging_on
        self.max_warnings = max_warnings
        self.plan = Plan(scenario)
        self.instances: list[FmuInstance] = []
        self.warnings = 0
        self._interrupted = False

    # --- the run ----------------------------------------------------------------------------------
    def run(self) -> Result:
        sc, plan = self.sc, self.plan
        N, h = sc.n_steps, sc.step_size
        buf = np.zeros((N + 2, plan.ncols))  # row k+1 = sample k; row 0 = sample -1 (initial)
        self.buf = buf
        at = [0]
        started = time.perf_counter()
        loop_wall = 0.0
        error = None
        try:
            self._start(buf)
            loop = self._compile(buf)
            prog = Progress(sc.name, N, h, self.progress)
            old_handler = self._trap_sigint()
            try:
                k = 0
                t0 = time.perf_counter()
                while k < N:
                    k = loop(k, min(N, k + CHUNK), at)
                    at[0] = k
                    if self._interrupted:
                        raise KeyboardInterrupt
                    prog.update(k)
                loop_wall = time.perf_counter() - t0
            finally:
                loop_wall = loop_wall or (time.perf_counter() - t0)
                self._restore_sigint(old_handler)
                prog.close()
            for inst in self.instances:
                inst.terminate()
        except (FMUError, KeyboardInterrupt) as e:
            error = e
        finally:
            for inst in reversed(self.instances):
                inst.free()
        n = N if error is None else at[0]
        result = Result.from_run(sc, plan, buf, n, complete=error is None,
                                 stopped=None if error is None else _describe(error),
                                 guids={i.name: i.model.guid for i in self.instances},
                                 wall=time.perf_counter() - started, loop_wall=loop_wall,
                                 warnings=self.warnings)
        if error is not None:
            if isinstance(error, FMUError):
                error.result = result
            else:
                error.args = (f"interrupted at t = {n * h:.4g} s: {n} of {N} samples recorded",)
                error.result = result
            raise error
        return result

    def _trap_sigint(self):
        """Ctrl-C sets a flag checked every CHUNK steps, so it is not raised inside a Python FMU
        (which would turn it into fmi2Fatal); a second Ctrl-C interrupts at once."""
        if threading.current_thread() is not threading.main_thread():
            return None

        def handler(signum, frame):
            self._interrupted = True
            signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            return signal.signal(signal.SIGINT, handler)
        except (ValueError, OSError):
            return None

    def _restore_sigint(self, old):
        if old is not None:
            signal.signal(signal.SIGINT, old)

    # --- initialisation ---------------------------------------------------------------------------
    def _start(self, buf):
        sc, plan = self.sc, self.plan
        for f in sc.fmus:
            self.instances.append(FmuInstance(f.name, f.model, logging_on=self.logging_on,
                                              hold_gil=self.hold_gil))
        for inst, f in zip(self.instances, sc.fmus):
            if f.parameters:
                inst.set_values(f.parameters)
        for inst in self.instances:
            inst.setup(0.0, sc.duration)
        for inst in self.instances:
            inst.enter_initialization()
        r = None
        if sc.reference is not None:
            # r[k] for k = 0..N (N+1 values: the last feeds r[k+1] at k = N-1)
            r = sc.reference.signal.sample(sc.n_steps + 1, sc.step_size, sc.duration)
            if not np.all(np.isfinite(r)):
                bad = int(np.argmax(~np.isfinite(r)))
                raise ValueError(f"{sc.source}: reference: not finite at t = {bad * sc.step_size:g}"
                                 " s")
            for inst, f in zip(self.instances, sc.fmus):
                vals = {t.split(".", 1)[1]: float(r[0]) for t in sc.reference.targets
                        if t.split(".", 1)[0] == f.name}
                vals.update({t.split(".", 1)[1]: float(r[1]) for t in sc.reference.ahead
                             if t.split(".", 1)[0] == f.name})
                if vals:
                    inst.set_values(vals)
        for inst in self.instances:
            inst.exit_initialization()
        N = sc.n_steps
        for n in plan.nodes:
            if n.kind == "ref":
                buf[1:, n.col] = r
                buf[0, n.col] = r[0]
            elif n.kind == "ahead":
                buf[1:N + 1, n.col] = r[1:]
                buf[N + 1, n.col] = r[N]
                buf[0, n.col] = r[0]
            elif n.kind == "const":
                buf[:, n.col] = n.value
        for j, inst in enumerate(self.instances):
            names = [n for n in plan.nodes if n.fmu == j and n.kind in ("out", "local")]
            if names:
                values = inst.get_values([n.var for n in names])
                for n in names:  # after initialization: the state at t = 0 (row 0 = sample -1 for
                    buf[1 if n.row else 0, n.col] = float(values[n.var])  # feedthrough outputs)

    # --- the generated step loop ------------------------------------------------------------------
    def _compile(self, buf):
        """Generate the per-step code: one line per fmi2 call with its arguments as constants.

        Pointers: p is the address of sample k's row (buffer row k+1), so the value of a column
        at sample k+d sits at p + (1+d)*stride + col*8; mv is the buffer as a flat memoryview for
        the staged (gather/scatter) cases, with i = k*ncols."""
        plan, sc = self.plan, self.sc
        stride, ncols = buf.strides[0], plan.ncols
        env = {"base": buf.ctypes.data, "stride": stride, "ncols": ncols,
               "times": [k * sc.step_size for k in range(sc.n_steps)], "h": sc.step_size,
               "status": self._status, "mv": memoryview(buf).cast("B").cast("d")}
        keep = []  # ctypes arrays the generated code points into
        self.calls = []  # (fmu index, fmi2 function, value references) per step, in order
        body = []

        def bind(obj, prefix):
            name = f"{prefix}{len(env)}"
            env[name] = obj
            return name

        def c_array(ctype, values):
            a = (ctype * max(1, len(values)))(*values)
            keep.append(a)
            return addressof(a), bind(a, "st")

        def call(j, inst, fname, vrs=None, where=None):
            key = (j, fname)
            if key not in fns:
                fns[key] = bind(inst.raw(fname), f"f{j}_")
            if fname == "fmi2DoStep":
                args = f"{inst.component}, t, h, 1"
            else:
                vr, _ = c_array(c_uint, vrs)
                args = f"{inst.component}, {vr}, {len(vrs)}, {where}"
            self.calls.append((j, fname, tuple(vrs or ())))
            body.append(f"s = {fns[key]}({args})")
            body.append(f"if s: status({j}, {fname!r}, s, k)")

        def direct(offset):
            return "p" if offset == 0 else f"p + {offset}"

        def flat(delta, col):  # index into mv of a column at sample k + delta
            return f"i + {(1 + delta) * ncols + col}"

        fns = {}
        for j, inst in enumerate(self.instances):
            ins = plan.inputs[j]
            col = {id(x): plan.nodes[x.node].col for x in ins}
            # inputs, Real: one call per row delta, straight from the buffer when the columns are
            # contiguous, else gathered into a staging array
            for d in (-1, 0, 1):
                group = sorted([x for x in ins if x.type == "Real" and x.delta == d],
                               key=lambda x: col[id(x)])
                if not group:
                    continue
                cols = [col[id(x)] for x in group]
                if len(set(cols)) == len(cols) and cols[-1] - cols[0] == len(cols) - 1:
                    call(j, inst, "fmi2SetReal", [x.vr for x in group],
                         direct((1 + d) * stride + cols[0] * 8))
                else:
                    addr, stn = c_array(c_double, [0.0] * len(group))
                    body.extend(f"{stn}[{m}] = mv[{flat(d, c)}]" for m, c in enumerate(cols))
                    call(j, inst, "fmi2SetReal", [x.vr for x in group], addr)
            for typ, conv in (("Integer", "int"), ("Boolean", "bool")):
                group = [x for x in ins if x.type == typ]
                if group:
                    addr, stn = c_array(c_int, [0] * len(group))
                    body.extend(f"{stn}[{m}] = {conv}(mv[{flat(x.delta, col[id(x)])}])"
                                for m, x in enumerate(group))
                    call(j, inst, f"fmi2Set{typ}", [x.vr for x in group], addr)
            call(j, inst, "fmi2DoStep")
            outs = [n for n in plan.nodes if n.fmu == j and n.kind in ("out", "local")]
            vr_of = inst.model.variables
            group = sorted([n for n in outs if n.type == "Real"], key=lambda n: (n.row, n.col))
            if group:
                cols = [n.col for n in group]
                if len({n.row for n in group}) == 1 and cols[-1] - cols[0] == len(cols) - 1:
                    call(j, inst, "fmi2GetReal", [vr_of[n.var].vr for n in group],
                         direct((1 + group[0].row) * stride + cols[0] * 8))
                else:
                    # outputs of both timings (rows k and k+1): one call into a staging array
                    # and a scatter cost far less than a second call into a Python FMU
                    addr, stn = c_array(c_double, [0.0] * len(group))
                    call(j, inst, "fmi2GetReal", [vr_of[n.var].vr for n in group], addr)
                    body.extend(f"mv[{flat(n.row, n.col)}] = {stn}[{m}]"
                                for m, n in enumerate(group))
            for typ in ("Integer", "Boolean"):
                group = [n for n in outs if n.type == typ]
                if group:
                    addr, stn = c_array(c_int, [0] * len(group))
                    call(j, inst, f"fmi2Get{typ}", [vr_of[n.var].vr for n in group], addr)
                    body.extend(f"mv[{flat(n.row, n.col)}] = {stn}[{m}]"
                                for m, n in enumerate(group))
        uses_i = any("mv[" in line for line in body)
        head = ["p = base + k * stride"] + (["i = k * ncols"] if uses_i else []) + ["t = times[k]"]
        pad = " " * 16
        src = ("def _factory(" + ", ".join(env) + "):\n"
               "    def _loop(k0, k1, at):\n"
               "        k = k0\n"
               "        try:\n"
               "            for k in range(k0, k1):\n"
               + "".join(pad + line + "\n" for line in head + body) +
               "        except BaseException:\n"
               "            at[0] = k\n"
               "            raise\n"
               "        return k1\n"
               "    return _loop\n")
        self.source = src
        self._keep = keep
        ns = {}
        exec(compile(src, f"<cosim loop: {sc.name}>", "exec"), ns)
        return ns["_factory"](**env)

    def _status(self, j, function, s, k):
        """A non-OK status from the hot loop: warning -> log and go on; anything else stops."""
        inst = self.instances[j]
        t = k * self.sc.step_size
        if s == 1:
            self.warnings += 1
            if self.warnings <= self.max_warnings:
                said = inst.texts()[-1:] or ["(no message)"]
                log.warning("%s: %s returned fmi2Warning at t = %.6g s: %s%s", inst.name,
                            function, t, said[0],
                            " (further warnings not shown)" if self.warnings == self.max_warnings
                            else "")
            return
        if s == 4:
            inst.fatal = True
        raise FMUError(inst.name, inst.model.model_name, function, s, t, inst.texts())


def _describe(error):
    if isinstance(error, KeyboardInterrupt):
        return "KeyboardInterrupt"
    return f"FMUError: {error}"


def run(scenario: Scenario, out_dir=None, *, progress=None, formats=("csv", "mat"),
        hold_gil=True, logging_on=True) -> Result:
    """Run a scenario; with out_dir, write the recording there (also, marked incomplete, when an
    FMU fails or the run is interrupted; the error is then re-raised with `.result`)."""
    master = Master(scenario, progress=progress, hold_gil=hold_gil, logging_on=logging_on)
    try:
        result = master.run()
    except (FMUError, KeyboardInterrupt) as e:
        partial = getattr(e, "result", None)
        if out_dir is not None and partial is not None:
            paths = partial.write(out_dir, formats=formats)
            print(f"[cosim] {scenario.name}: run stopped; {partial.n} samples written to "
                  f"{paths.get('csv') or next(iter(paths.values()))}", file=sys.stderr)
        raise
    if out_dir is not None:
        result.write(out_dir, formats=formats)
    return result
