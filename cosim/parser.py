"""Scenario TOML -> the fields of a `Scenario`, validated against each FMU's model description.

The file format is documented in cosim/scenario.py and docs/master.md. Every error is one line:
`<file>: <key>: <what was wrong> (<what is accepted>)`.
"""
from __future__ import annotations

import fnmatch
import math
from pathlib import Path

from fmus.pmp_model._check import shown
from fmus.pmp_model.files import read_fmu_tables

from . import references
from .errors import ScenarioError
from .fmu import read_model_info
from .spec import (ALGORITHMS, BOUNDS, NAME, RESERVED_NAMES, STEP_SIZE, TIMINGS, Connection,
                   Expectation, FmuSpec, ReferenceSpec, did_you_mean, driven, duration,
                   reference_covers, signal_names, skip_within, type_name, typed_value,
                   unknown_keys)

TOP_KEYS = ("name", "description", "duration", "step_size", "algorithm", "stop_time_row",
            "record", "fmu", "connection", "reference", "expect")
FMU_KEYS = ("name", "path", "parameters", "parameter_file", "parameter_prefix", "output_timing")
CONNECTION_KEYS = ("from", "to")
REFERENCE_KEYS = ("kind", "name", "to", "ahead")
EXPECT_KEYS = ("desired", "actual", "error", "span", "max_percent", "rms_um", "max_abs_um",
               "skip")


class Parser:
    def __init__(self, source, base_dir: Path, build_dir: Path | None):
        self.source = source
        self.base_dir = base_dir
        self.build_dir = build_dir

    def err(self, key, message):
        return ScenarioError(self.source, key, message)

    def need(self, table, key, where, types, what):
        if key not in table:
            raise self.err(f"{where}.{key}" if where else key, f"missing (expected {what})")
        return self.typed(table[key], f"{where}.{key}" if where else key, types, what)

    def typed(self, value, key, types, what):
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if not ok:
            raise self.err(key, f"expected {what}, got {shown(value)} ({type_name(value)})")
        return value

    def string_list(self, value, key, what="a string or a list of strings"):
        if isinstance(value, str):
            return (value,)
        if isinstance(value, list) and all(isinstance(x, str) for x in value):
            return tuple(value)
        raise self.err(key, f"expected {what}, got {shown(value)} ({type_name(value)})")

    def known(self, names, limit=14):
        return "signals: " + ", ".join(names[:limit]) + (", ..." if len(names) > limit else "")

    # -- top level
    def fields(self, data, default_name) -> dict:
        """The keyword arguments of `Scenario` (besides source, text and the folders)."""
        unknown_keys(self.source, "", data, TOP_KEYS)
        out = {"name": self.typed(data.get("name", default_name), "name", (str,), "a string"),
               "description": self.typed(data.get("description", ""), "description", (str,),
                                         "a string")}
        h = self.typed(data.get("step_size", STEP_SIZE), "step_size", (int, float), "a number")
        if not (h > 0 and math.isfinite(h)):
            raise self.err("step_size", f"{h!r}: expected a finite number of seconds > 0 "
                           f"(default {STEP_SIZE:g})")
        out["step_size"] = h = float(h)
        if "duration" not in data:
            raise self.err("duration", "missing (expected the run's length in seconds)")
        out["duration"] = d = duration(self.source, "duration", data["duration"], h)
        out["algorithm"] = self.typed(data.get("algorithm", "gauss-seidel"), "algorithm", (str,),
                                      "a string")
        if out["algorithm"] not in ALGORITHMS:
            raise self.err("algorithm", f"{out['algorithm']!r} is not one of "
                           f"{', '.join(ALGORITHMS)}")
        out["stop_time_row"] = self.typed(data.get("stop_time_row", False), "stop_time_row",
                                          (bool,), "true or false")
        fmus = self.fmus(data.get("fmu"))
        by_name = {f.name: f for f in fmus}
        connected: dict = {}
        raw_conns = data.get("connection", [])
        if not isinstance(raw_conns, list):
            raise self.err("connection", "expected an array of tables: [[connection]] entries")
        out["connections"] = tuple(self.connection(i, t, by_name, connected)
                                   for i, t in enumerate(raw_conns))
        reference = None
        if "reference" in data:
            reference = self.reference(data["reference"], by_name, connected, d)
            if reference.name in by_name:
                raise self.err("reference.name", f"{reference.name!r} is also an FMU's name")
        for i, f in enumerate(fmus):
            for var in f.parameters:
                if f"{f.name}.{var}" in connected:
                    raise self.err(f"fmu[{i}].parameters.{var}", driven(f.name, var, connected))
        names = signal_names(reference, fmus)
        out.update(fmus=tuple(fmus), reference=reference, record=self.record(data, names),
                   expect=self.expectations(data, names, reference, d))
        return out

    def fmus(self, raw):
        if raw is None:
            raise self.err("fmu", "missing: at least one [[fmu]] entry (name, path)")
        if not isinstance(raw, list) or not raw:
            raise self.err("fmu", "expected an array of tables: [[fmu]] entries")
        fmus = []
        for i, t in enumerate(raw):
            fmus.append(self.fmu(i, t, [f.name for f in fmus]))
        return fmus

    def record(self, data, names):
        if "record" not in data:
            return None
        record = self.string_list(data["record"], "record", "a list of signal names or patterns")
        for j, pattern in enumerate(record):
            if not any(fnmatch.fnmatchcase(n, pattern) for n in names):
                raise self.err(f"record[{j}]", f"{pattern!r} matches no signal "
                               f"({self.known(names)})")
        return record

    def expectations(self, data, names, reference, run_duration):
        if "expect" not in data:
            return ()
        raw = data["expect"]
        many = isinstance(raw, list)
        out = tuple(self.expectation(j, t, names, reference, many)
                    for j, t in enumerate(raw if many else [raw]))
        for x in out:
            if x.skip is not None:
                skip_within(self.source, (f"expect[{x.index}]" if many else "expect") + ".skip",
                            x.skip, run_duration)
        return out

    # -- [[fmu]]
    def fmu(self, i, t, taken):
        where = f"fmu[{i}]"
        if not isinstance(t, dict):
            raise self.err(where, "expected a table ([[fmu]] with name and path)")
        unknown_keys(self.source, where, t, FMU_KEYS)
        name = self.need(t, "name", where, (str,), "a name such as \"plant\"")
        if not NAME.match(name) or name in RESERVED_NAMES:
            raise self.err(f"{where}.name", f"{name!r}: expected letters, digits and _ (not "
                           "starting with a digit, no dots), and not "
                           f"{' or '.join(RESERVED_NAMES)}")
        if name in taken:
            raise self.err(f"{where}.name",
                           f"{name!r} is already the name of fmu[{taken.index(name)}]")
        path = self.resolve_fmu(self.need(t, "path", where, (str,), "the path of a .fmu file"),
                                f"{where}.path")
        try:
            model = read_model_info(path)
        except ValueError as e:  # its own one line: the path, what is wrong, what is accepted
            raise self.err(f"{where}.path", str(e)) from None
        except Exception as e:
            raise self.err(f"{where}.path", f"{path}: not a readable FMI 2.0 co-simulation FMU "
                           f"({e})") from None
        if not str(model.fmi_version).startswith("2."):
            raise self.err(f"{where}.path", f"{path}: FMI {model.fmi_version}; this master runs "
                           "FMI 2.0 co-simulation FMUs")
        if model.binary_problem:  # before the run, not fmpy's traceback from the temp folder
            raise self.err(f"{where}.path", model.binary_problem)
        params, pfile = self.file_parameters(t, where, name, model)
        table = self.typed(t.get("parameters", {}), f"{where}.parameters", (dict,),
                           "a table of variable = value")
        for var, value in table.items():
            params[var] = typed_value(self.source, f"{where}.parameters.{var}", model, var, value)
        timing, per_output = self.output_timing(t, where, model)
        return FmuSpec(name=name, path=path, model=model, parameters=params, parameter_file=pfile,
                       timing=timing, output_timing=per_output)

    def output_timing(self, t, where, model):
        if "output_timing" not in t:
            return "auto", {}
        raw, key = t["output_timing"], f"{where}.output_timing"
        if isinstance(raw, str):
            if raw not in TIMINGS:
                raise self.err(key, f"{raw!r} is not one of {', '.join(TIMINGS)}")
            return raw, {}
        if not isinstance(raw, dict):
            raise self.err(key, f"expected one of {', '.join(TIMINGS)} or a table "
                           "{ output = \"state\" }")
        for out, mode in raw.items():
            if out not in model.outputs:
                raise self.err(f"{key}.{out}", f"unknown output ({did_you_mean(out, model.outputs)}"
                               f"{model.has(('output',))})")
            if mode not in TIMINGS:
                raise self.err(f"{key}.{out}", f"{mode!r} is not one of {', '.join(TIMINGS)}")
        return "auto", dict(raw)

    def resolve_fmu(self, given, key):
        p = Path(given)
        if p.is_absolute():
            tried = [p]
        else:
            tried = ([self.build_dir / p] if self.build_dir is not None else []) + \
                    [self.base_dir / p]
        for c in tried:
            if c.is_file():
                return c.resolve()
        for c in tried:
            if c.is_dir():  # e.g. an unpacked FMU: not what fmpy loads
                raise self.err(key, f"{c}: is a folder; a .fmu file (a zip with "
                               "modelDescription.xml) is expected")
        where = ", ".join(str(c.parent) or "." for c in tried)
        raise self.err(key, f"FMU file not found: {given!r} (looked in {where})")

    # -- parameter files
    def file_parameters(self, t, where, fmu_name, model):
        """(values, path) from `parameter_file` with `parameter_prefix` (see parameter_file)."""
        prefix = None
        if "parameter_prefix" in t:
            prefix = self.typed(t["parameter_prefix"], f"{where}.parameter_prefix", (dict,),
                                "a table: { table = \"prefix\" }")
            for k, v in prefix.items():
                self.typed(v, f"{where}.parameter_prefix.{k}", (str,), "a prefix string")
        if "parameter_file" not in t:
            if prefix is not None:
                raise self.err(f"{where}.parameter_prefix", "given without parameter_file")
            return {}, None
        pfile = self.base_dir / self.typed(t["parameter_file"], f"{where}.parameter_file",
                                           (str,), "a path")
        return self.parameter_file(pfile, prefix, model, where, fmu_name), pfile

    def parameter_file(self, path, prefix, model, where, fmu_name):
        """Tables of name = value. Applied: the tables `prefix` maps, each table's names given
        its prefix; without a prefix map, the table named after the FMU instance ([plant] for
        the FMU "plant"). Every other table is not read. Inside an applied table arrays (ARX
        coefficients) and nested tables (fit figures, tuning figures) are skipped; any other
        name must be a parameter or input of the FMU."""
        key = f"{where}.parameter_file"
        try:
            tables = read_fmu_tables(path)
        except ValueError as e:
            raise self.err(key, str(e)) from None
        mapping = prefix if prefix is not None else {fmu_name: ""}
        for tname in mapping:
            if tname not in tables:
                have = f"tables: {', '.join(tables) or 'none'}"
                if prefix is not None:
                    raise self.err(f"{where}.parameter_prefix.{tname}",
                                   f"{path} has no table [{tname}] ({have})")
                raise self.err(key, f"{path} has no table [{tname}], the one for FMU {tname!r} "
                               f"({have}; map one with parameter_prefix = {{ table = \"\" }})")
        hint = "" if prefix is not None else "; map tables to prefixes with parameter_prefix"
        out = {}
        for tname, pre in mapping.items():
            for name, value in tables[tname].items():  # arrays, nested tables: skipped
                var = pre + name
                at = f"{key}: {path}: [{tname}] {name}" + (f" -> {var!r}" if pre else "")
                out[var] = typed_value(self.source, at, model, var, value, hint)
        return out

    # -- [[connection]]
    def endpoint(self, text, key, by_name, causality):
        if "." not in text:
            raise self.err(key, f"{text!r}: expected 'fmu.variable' (FMUs: {', '.join(by_name)})")
        fname, var = text.split(".", 1)
        f = by_name.get(fname)
        if f is None:
            raise self.err(key, f"{text!r}: unknown FMU {fname!r} ({did_you_mean(fname, by_name)}"
                           f"FMUs: {', '.join(by_name)})")
        v = f.model.variables.get(var)
        if v is None or v.causality != causality:
            hint = did_you_mean(var, f.model.names((causality,)))
            has = f.model.has((causality,))
            if v is None:
                raise self.err(key, f"unknown {causality} {var!r} of {fname} ({hint}{has})")
            a = "an" if v.causality[0] in "aeiou" else "a"
            raise self.err(key, f"{var!r} of {fname} is {a} {v.causality} variable, not an "
                           f"{causality} ({hint}{has})")
        if v.type == "String":
            raise self.err(key, f"{text}: String variables cannot be connected")
        return f, v

    def connection(self, i, t, by_name, connected):
        where = f"connection[{i}]"
        if not isinstance(t, dict):
            raise self.err(where, "expected a table with from and to")
        unknown_keys(self.source, where, t, CONNECTION_KEYS)
        src = self.need(t, "from", where, (str,), "an output, \"fmu.variable\"")
        dst = self.need(t, "to", where, (str,), "an input, \"fmu.variable\"")
        _, sv = self.endpoint(src, f"{where}.from", by_name, "output")
        _, dv = self.endpoint(dst, f"{where}.to", by_name, "input")
        if sv.type != dv.type:
            raise self.err(f"{where}.to", f"{dst} is {dv.type}, {src} is {sv.type}: types must "
                           "match")
        if dst in connected:
            raise self.err(f"{where}.to", f"{dst} is already driven by {connected[dst]}")
        connected[dst] = src
        return Connection(src, dst)

    # -- [reference]
    def reference(self, t, by_name, connected, run_duration):
        if not isinstance(t, dict):
            raise self.err("reference", "expected a table: [reference] kind = ..., to = ...")
        kind = self.need(t, "kind", "reference", (str,),
                         f"one of {', '.join(references.KINDS)}")
        name = self.typed(t.get("name", "r"), "reference.name", (str,), "a signal name")
        if not NAME.match(name) or name == "t":  # t: the time column of every result file
            raise self.err("reference.name", f"{name!r}: expected letters, digits and _, "
                           "not t (the time)")
        params = {k: v for k, v in t.items() if k not in REFERENCE_KEYS}
        try:
            sig = references.make_reference(kind, params, self.base_dir)
        except references.ParameterError as e:
            raise self.err(f"reference.{e.key}", e.detail) from None
        reference_covers(self.source, sig, run_duration)
        if "to" not in t:
            raise self.err("reference.to", "missing (expected the input(s) it drives, "
                           "e.g. \"controller.r\")")
        targets = self.string_list(t["to"], "reference.to")
        self.claim(targets, "to", name, by_name, connected)
        if "ahead" in t:
            ahead = self.string_list(t["ahead"], "reference.ahead")
        else:  # an unconnected input named r_next on an FMU the reference drives gets r[k+1]
            ahead = []
            for dst in targets:
                f = by_name[dst.split(".", 1)[0]]
                cand = f"{f.name}.r_next"
                v = f.model.variables.get("r_next")
                if v is not None and v.causality == "input" and v.type == "Real" \
                        and cand not in connected and cand not in ahead:
                    ahead.append(cand)
        self.claim(ahead, "ahead", f"{name}[k+1]", by_name, connected)
        return ReferenceSpec(name=name, signal=sig, targets=targets, ahead=tuple(ahead))

    def claim(self, inputs, field, driver, by_name, connected):
        """Each input the reference drives: a Real input, not driven by anything else."""
        for j, dst in enumerate(inputs):
            key = f"reference.{field}[{j}]" if len(inputs) > 1 else f"reference.{field}"
            _, v = self.endpoint(dst, key, by_name, "input")
            if v.type != "Real":
                raise self.err(key, f"{dst} is {v.type}: the reference is Real")
            if dst in connected:
                raise self.err(key, f"{dst} is already driven by {connected[dst]}")
            connected[dst] = driver

    # -- [expect]
    def expectation(self, j, t, names, reference, many):
        where = f"expect[{j}]" if many else "expect"
        if not isinstance(t, dict):
            raise self.err(where, "expected a table of bounds")
        unknown_keys(self.source, where, t, EXPECT_KEYS)
        vals = {}
        for k in ("desired", "actual", "error", "span"):
            if k in t:
                vals[k] = self.typed(t[k], f"{where}.{k}", (str,), "a signal name")
                if vals[k] not in names:
                    raise self.err(f"{where}.{k}", f"unknown signal {vals[k]!r} "
                                   f"({did_you_mean(vals[k], names)}{self.known(names)})")
        for k in BOUNDS + ("skip",):
            if k in t:
                v = self.typed(t[k], f"{where}.{k}", (int, float), "a number")
                if not (math.isfinite(v) and v >= 0):
                    raise self.err(f"{where}.{k}", f"{shown(v)}: expected a finite number >= 0")
                vals[k] = float(v)
        self.complete_expectation(where, vals, reference)
        return Expectation(index=j, **vals)

    def complete_expectation(self, where, vals, reference):
        """What e is made of: error (scaled by span or desired), or desired - actual."""
        if "error" in vals:
            if "actual" in vals:
                raise self.err(f"{where}.actual", "give either error or desired/actual")
            if "span" not in vals and "desired" not in vals and reference is None:
                raise self.err(f"{where}.span", "missing: the signal whose range scales "
                               "max_percent")
        else:
            if "actual" not in vals:
                raise self.err(f"{where}.actual", "missing (the measured signal, e.g. "
                               "\"plant.y\"; or give error)")
            if "desired" not in vals:
                if reference is None:
                    raise self.err(f"{where}.desired", "missing (there is no [reference])")
                vals["desired"] = reference.name
        if not any(k in vals for k in BOUNDS):
            raise self.err(where, f"no bound given (expected one of {', '.join(BOUNDS)})")
        if "error" in vals and "desired" not in vals and "span" not in vals:
            vals["span"] = reference.name
