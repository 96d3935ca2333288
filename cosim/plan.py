"""What a run does, worked out from the scenario alone (no FMU instance): the buffer's columns,
which row of the buffer each value sits in, and the fmi2 calls of one step.

Recording alignment: row k holds sample k (t = k*h), k = 0..N-1.
- An output that depends on inputs (ModelStructure/Outputs dependencies; no attribute = all
  inputs) is computed from the inputs of step k: it is written to row k ("feedthrough").
- An output that depends on none is the FMU's state at the end of step k: row k+1 ("state");
  row 0 holds its value after initialization.
An input shows the value it was given at step k. The reference is r[k]; an input connected
"one sample ahead" gets r[k+1].

The row offset has one name throughout: `offset`. A value with offset d at step k sits at sample
k + d (buffer row 1 + k + d; buffer row 0 is sample -1, the initial values).
"""
from __future__ import annotations

import enum
import itertools
import math
from dataclasses import dataclass

import numpy as np

from .errors import ScenarioError
from .scenario import Scenario

MAX_PERMUTED_BLOCKS = 7
SET, GET = "fmi2Set", "fmi2Get"


class Kind(enum.Enum):
    """What fills a buffer column."""
    REF = "ref"  # the reference r[k]
    AHEAD = "ahead"  # r[k+1]
    OUT = "out"  # an FMU output
    LOCAL = "local"  # a recorded FMU local
    CONST = "const"  # an unconnected input, held at its value

    @property
    def from_fmu(self):
        return self in (Kind.OUT, Kind.LOCAL)


@dataclass
class Node:
    """One buffer column."""
    name: str
    kind: Kind
    fmu: int = -1
    var: str = ""
    type: str = "Real"
    offset: int = 0  # an FMU's output after step k is sample k + offset (0 or 1)
    value: float = 0.0  # Kind.CONST
    col: int = -1


@dataclass(frozen=True)
class _Input:
    var: str
    type: str
    vr: int
    node: int
    offset: int  # the value read at step k is sample k + offset of its node


@dataclass(frozen=True)
class Call:
    """One fmi2 call of the step: `fmi2DoStep`, or a Get/Set of `type` on `vrs` either straight
    from/to the buffer (`direct` = (offset, first column): the values are contiguous there) or
    through a staging array (`staged` = ((offset, column), ...) gathered before a Set, scattered
    after a Get)."""
    fmu: int
    function: str
    vrs: tuple = ()
    type: str = "Real"
    direct: tuple | None = None
    staged: tuple = ()


class Plan:
    """Columns and per-step calls for a scenario (see `describe()` and `calls`)."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.nodes: list[Node] = []
        self._alias: dict[str, int] = {}  # signal name -> node index
        self._offset: dict[str, int] = {}  # driven input -> offset of the value it is given
        self.ref_node = self.ahead_node = None
        if sc.reference is not None:
            self.ref_node = self._add(Node(sc.reference.name, Kind.REF))
            self._alias[sc.reference.name] = self.ref_node
            if sc.reference.ahead:
                self.ahead_node = self._add(Node(f"{sc.reference.name}[k+1]", Kind.AHEAD))
        self._add_outputs()
        drivers = self._drivers()
        self.inputs = [self._inputs_of(j, f, drivers) for j, f in enumerate(sc.fmus)]
        self._layout()
        self.calls = [c for j in range(len(sc.fmus)) for c in self._calls_of(j)]

    def _add(self, node):
        self.nodes.append(node)
        return len(self.nodes) - 1

    def _add_outputs(self):
        recorded = set(self.sc.recorded_names())
        for j, f in enumerate(self.sc.fmus):
            for v in f.model.variables.values():
                if v.type == "String":
                    continue
                name = f"{f.name}.{v.name}"
                if v.causality == "output":
                    self._alias[name] = self._add(Node(name, Kind.OUT, j, v.name, v.type,
                                                       f.output_row_offset(v.name)))
                elif v.causality == "local" and name in recorded:
                    offset = 0 if f.timing == "feedthrough" else 1
                    self._alias[name] = self._add(Node(name, Kind.LOCAL, j, v.name, v.type,
                                                       offset))

    def _drivers(self):
        sc = self.sc
        drivers = {c.target: self._alias[c.source] for c in sc.connections}
        if sc.reference is not None:
            drivers.update({t: self.ref_node for t in sc.reference.targets})
            drivers.update({t: self.ahead_node for t in sc.reference.ahead})
        return drivers

    def _inputs_of(self, j, f, drivers):
        ins = []
        for v in f.model.variables.values():
            if v.causality != "input" or v.type == "String":
                continue
            name = f"{f.name}.{v.name}"
            if name in drivers:
                n = drivers[name]
                ins.append(_Input(v.name, v.type, v.vr, n, self._read_offset(n, j)))
                self._alias[name] = n
                self._offset[name] = ins[-1].offset  # recorded as given
            else:  # unconnected: held at its start value (or the scenario's value)
                value = f.parameters.get(v.name, v.start)
                value = float(value) if value is not None else math.nan
                self._alias[name] = self._add(Node(name, Kind.CONST, j, v.name, v.type,
                                                   value=value))
        return ins

    def _read_offset(self, n, j):
        """Offset of the value FMU j reads at step k from node n: Gauss-Seidel reads what an FMU
        listed earlier produced in this step, else what it produced in the previous one."""
        node = self.nodes[n]
        if not node.kind.from_fmu:
            return 0
        stepped_this_step = self.sc.algorithm == "gauss-seidel" and node.fmu < j
        return (0 if stepped_this_step else -1) + node.offset

    # --- the calls of one step --------------------------------------------------------------------
    def _calls_of(self, j):
        """Set inputs (Real: one call per offset, direct if contiguous), DoStep, get outputs."""
        ins = self.inputs[j]
        col = {id(x): self.nodes[x.node].col for x in ins}
        vr_of = self.sc.fmus[j].model.variables
        for d in (-1, 0, 1):
            group = sorted([x for x in ins if x.type == "Real" and x.offset == d],
                           key=lambda x: col[id(x)])
            if group:
                cols = [col[id(x)] for x in group]
                vrs = tuple(x.vr for x in group)
                if _is_run(cols):
                    yield Call(j, SET + "Real", vrs, direct=(d, cols[0]))
                else:
                    yield Call(j, SET + "Real", vrs, staged=tuple((d, c) for c in cols))
        for typ in ("Integer", "Boolean"):
            group = [x for x in ins if x.type == typ]
            if group:
                yield Call(j, SET + typ, tuple(x.vr for x in group), typ,
                           staged=tuple((x.offset, col[id(x)]) for x in group))
        yield Call(j, "fmi2DoStep")
        outs = self.outputs_of(j)
        group = sorted([n for n in outs if n.type == "Real"], key=lambda n: (n.offset, n.col))
        if group:
            vrs = tuple(vr_of[n.var].vr for n in group)
            if len({n.offset for n in group}) == 1 and _is_run([n.col for n in group], True):
                yield Call(j, GET + "Real", vrs, direct=(group[0].offset, group[0].col))
            else:
                # outputs of both timings (rows k and k+1): one call into a staging array and a
                # scatter cost far less than a second call into a Python FMU
                yield Call(j, GET + "Real", vrs, staged=tuple((n.offset, n.col) for n in group))
        for typ in ("Integer", "Boolean"):
            group = [n for n in outs if n.type == typ]
            if group:
                yield Call(j, GET + typ, tuple(vr_of[n.var].vr for n in group), typ,
                           staged=tuple((n.offset, n.col) for n in group))

    def outputs_of(self, j):
        """The nodes FMU j fills (outputs and recorded locals)."""
        return [n for n in self.nodes if n.fmu == j and n.kind.from_fmu]

    # --- column layout ----------------------------------------------------------------------------
    def _layout(self):
        """Order columns so output groups are contiguous (always) and input groups are (if they
        can be): try block orders, place nodes inside a block toward the blocks they are read
        with, keep the arrangement with most contiguous input groups."""
        real = [i for i, n in enumerate(self.nodes) if n.type == "Real" and n.kind != Kind.CONST]
        blocks = [[i] for i in real if not self.nodes[i].kind.from_fmu]
        for j in range(len(self.sc.fmus)):
            for offset in (0, 1):
                b = [i for i in real if self.nodes[i].kind.from_fmu
                     and self.nodes[i].fmu == j and self.nodes[i].offset == offset]
                if b:
                    blocks.append(b)
        groups = []
        for ins in self.inputs:
            for d in (-1, 0, 1):
                g = [x.node for x in ins if x.type == "Real" and x.offset == d]
                if g:
                    groups.append(g)
        best = None
        perms = (itertools.permutations(range(len(blocks)))
                 if len(blocks) <= MAX_PERMUTED_BLOCKS else [tuple(range(len(blocks)))])
        for perm in perms:
            order = _arrange([blocks[b] for b in perm], groups)
            score = sum(_contiguous(g, order) for g in groups)
            if best is None or score > best[0]:
                best = (score, order)
                if score == len(groups):
                    break
        order = best[1] if best else []
        rest = [i for i in range(len(self.nodes)) if i not in set(order)]
        for col, i in enumerate(order + rest):
            self.nodes[i].col = col
        self.ncols = len(self.nodes)

    # --- the columns nothing steps ------------------------------------------------------------
    def reference_samples(self, k0=0, k1=None, sample=None):
        """r[k] for k = k0..k1-1 (default 0..N: N + 1 values, the last feeds r[k+1] at k = N-1),
        or None; a ScenarioError naming the time of the first value that is not finite (an
        overflow of finite parameters, e.g. offset = amplitude = 1e308: reported here, not warned
        about). `sample(signal, k0, k1, h, duration)` samples it (default: the signal's
        sample_range; engine/feed.py gives a memo)."""
        sc = self.sc
        if sc.reference is None:
            return None
        k1 = sc.n_steps + 1 if k1 is None else k1
        sample = sample or (lambda signal, *a: signal.sample_range(*a))
        with np.errstate(over="ignore", invalid="ignore"):
            r = sample(sc.reference.signal, k0, k1, sc.step_size, sc.duration)
        if not np.all(np.isfinite(r)):
            bad = k0 + int(np.argmax(~np.isfinite(r)))
            raise ScenarioError(sc.source, "reference", f"not finite at t = "
                                f"{bad * sc.step_size:g} s (expected finite values: lower the "
                                "amplitude or offset)")
        return r

    def fill(self, buf, r):
        """Write into the buffer what no FMU produces: the reference r[k] (row 0 = r[0]), r[k+1]
        and the held inputs (every row)."""
        self.fill_rows(buf, r, 0, self.sc.n_steps + 3)

    def fill_rows(self, buf, r, a, b, lo=0):
        """fill() for buffer rows a..b-1 only, r holding the reference's samples from r[lo] on (lo
        <= max(a - 1, 0), through r[min(b, N + 1) - 1]): a long fast run's rows are filled in parts
        beside its loop (engine/feed.py), the same values as fill's."""
        N = self.sc.n_steps
        for n in self.nodes:
            if n.kind == Kind.REF:  # row j holds r[j - 1]
                j0, j1 = max(a, 1), min(b, N + 2)
                buf[j0:j1, n.col] = r[j0 - 1 - lo:j1 - 1 - lo]
            elif n.kind == Kind.AHEAD:  # row j holds r[j], and row N + 1 r[N] (held)
                j0, j1 = max(a, 1), min(b, N + 1)
                buf[j0:j1, n.col] = r[j0 - lo:j1 - lo]
                if a <= N + 1 < b:
                    buf[N + 1, n.col] = r[N - lo]
            elif n.kind == Kind.CONST:
                buf[a:b, n.col] = n.value
            if a == 0 and n.kind in (Kind.REF, Kind.AHEAD):  # row 0: r[0] (lo is 0 then)
                buf[0, n.col] = r[0]

    def hold_feedthrough(self, buf):
        """The stop-time row (scenario key stop_time_row): buffer row N + 1 already holds every
        state output after the last step (sample N), the reference r[N] and the held inputs; a
        feedthrough output (and a feedthrough local) has no sample N, since no step N is taken:
        it holds its value of the last step, as a host that reads the outputs after the last
        fmi2DoStep (fmusim, fmpy) writes it. An input that reads an output of its step ahead
        (Gauss-Seidel, from a state output of an FMU listed earlier) holds that output's sample
        N: buffer row N + 2, which the master allocates for it."""
        N = self.sc.n_steps
        for n in self.nodes:
            if n.kind.from_fmu and not n.offset:
                buf[N + 1, n.col] = buf[N, n.col]
        buf[N + 2] = buf[N + 1]

    def node(self, name) -> Node:
        """The node (column) that holds signal `name`."""
        return self.nodes[self._alias[name]]

    # --- what the recording asks ------------------------------------------------------------------
    def column(self, name):
        """(column, offset): sample k of signal `name` is buffer row 1 + k + offset."""
        return self.nodes[self._alias[name]].col, self._offset.get(name, 0)

    def alignment(self, name):
        """"k" (row k holds the value computed in step k, or given at it) or "k+1" (an FMU
        state at the end of step k-1, i.e. at t[k])."""
        node = self.nodes[self._alias[name]]
        return "k+1" if node.kind.from_fmu and node.offset else "k"

    def describe(self):
        """Columns and alignment, for the metadata and for tests."""
        return {n.name: {"column": n.col, "kind": n.kind.value,
                         "row": "k+1" if n.kind.from_fmu and n.offset else "k"}
                for n in self.nodes}


def _is_run(cols, allow_repeats=False):
    """Columns that follow one another (a group the call can read or write in place)."""
    if not allow_repeats and len(set(cols)) != len(cols):
        return False
    return cols[-1] - cols[0] == len(cols) - 1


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


def _contiguous(group, order):
    if len(set(group)) != len(group):
        return False
    idx = sorted(order.index(i) for i in group)
    return idx[-1] - idx[0] == len(idx) - 1
