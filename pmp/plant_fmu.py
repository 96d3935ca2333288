"""A plant of its own in the place of the virtual platform (`pmp pipeline --plant FMU`,
`--bridge HOST:PORT`; docs/pipeline.md).

`PlantFMU` is any FMI 2.0 co-simulation FMU with a Real input u [V] and a Real output y [um]
(other names by `--signals u=NAME,y=NAME`), or PmpBridge.fmu talking to a rig (docs/rig.md). It
takes the virtual platform's place in the paper's scenarios (`swap`: the instance `platform` of
Table 1, `plant` of the others) and in the excitation recordings. Every run goes through the
master: a foreign FMU has no twin in the fast engine.

The virtual platform's own rig effects in the scenarios (10 nm sensor noise, any seed) are not
given to a plant of its own: it has its own. A robustness run's perturbation (gain drift, a
displacement disturbance, 50 nm noise) is given when the plant has those parameters (PmpPlant.fmu
built with other values has); otherwise that run is skipped and said so (`lacks`).
"""
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from cosim import Scenario
from cosim.fmu import ModelInfo, read_model_info
from cosim.scenario import Connection
from cosim.spec import did_you_mean, typed_value
from fmus.pmp_model.files import dumps_toml
from pmp.experiments import NOISE

SWAPPED = ("platform", "plant")  # the virtual platform's instance names (Table 1, the others)
PLATFORM_MODEL = "PmpPlant"
RIG_EFFECTS = ("noise_std", "noise_seed")  # the experiments' 10 nm noise: the plant has its own


def parse_signals(text):
    """'u=volt,y=disp' -> {"u": "volt", "y": "disp"}; ValueError in one line."""
    out = {}
    for item in (text or "").split(","):
        sig, sep, name = item.partition("=")
        if not sep or sig.strip() not in ("u", "y") or not name.strip() or "." in name:
            raise ValueError(f"--signals {text!r}: expected u=NAME,y=NAME (the plant FMU's "
                             "variable names, either or both)")
        out[sig.strip()] = name.strip()
    return out


def parse_value(text):
    """'stage=3' -> ("stage", 3): a --set value as the FMU variable's type will take it (a whole
    number, a number, true/false, else text); ValueError in one line."""
    name, sep, value = str(text).partition("=")
    if not sep or not name.strip():
        raise ValueError(f"--set {text!r}: expected NAME=VALUE (a parameter of the --plant FMU)")
    value = value.strip()
    for convert in (int, float):
        try:
            return name.strip(), convert(value)
        except ValueError:
            pass
    return name.strip(), {"true": True, "false": False}.get(value, value)


def parse_address(text):
    """'HOST:PORT' -> (host, port); ValueError in one line."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--bridge {text!r}: expected HOST:PORT (e.g. 127.0.0.1:8080, the "
                         "address of `pmp rig serve`)")
    return host, int(port)


def _variable(model, path, role, name, causality, flag):
    v = model.variables.get(name)
    if v is not None and v.causality == causality and v.type == "Real":
        return name
    have = model.names((causality,), ("Real",))
    said = (f"{name!r} is {v.type} {v.causality}, not a Real {causality}" if v is not None
            else f"no Real {causality} {name!r}")
    raise ValueError(f"{flag} {path}: {said} for {role} ({did_you_mean(name, have)}Real "
                     f"{causality}s: {', '.join(have) or 'none'}); name it with --signals "
                     f"{role}=NAME")


@dataclass(frozen=True)
class PlantFMU:
    """The plant FMU, its u and y variables and the parameters every run gives it."""
    path: Path
    model: ModelInfo
    u: str = "u"
    y: str = "y"
    parameters: dict = field(default_factory=dict)  # e.g. the bridge's host and port
    label: str = ""

    @classmethod
    def open(cls, path, signals=None, parameters=None, label=None, flag="--plant"):
        """The FMU at `path` checked: FMI 2.0 co-simulation, a Real input u and output y."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{flag} {path}: " + ("is a folder; " if path.is_dir() else
                             "no such file; ") + "an FMI 2.0 co-simulation FMU is expected")
        try:
            model = read_model_info(path)
        except ValueError as exc:  # the master's own line: the path, what is wrong, accepted
            raise ValueError(f"{flag} {exc}") from None
        except Exception as exc:  # noqa: BLE001 - fmpy raises many kinds for a bad zip or XML
            raise ValueError(f"{flag} {path}: not a readable FMI 2.0 co-simulation FMU "
                             f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
                             ) from None
        if not str(model.fmi_version).startswith("2."):
            raise ValueError(f"{flag} {path}: FMI {model.fmi_version}; an FMI 2.0 "
                             "co-simulation FMU is expected")
        names = {"u": "u", "y": "y", **(signals or {})}
        u = _variable(model, path, "u", names["u"], "input", flag)
        y = _variable(model, path, "y", names["y"], "output", flag)
        params = {k: typed_value(str(path), f"{flag} parameter {k}", model, k, v)
                  for k, v in (parameters or {}).items()}
        return cls(path.resolve(), model, u, y, params, label or f"plant FMU {path}")

    @classmethod
    def bridge(cls, address, build_dir, timeout_ms=1000):
        """PmpBridge.fmu (in build_dir) to the rig at HOST:PORT (docs/rig.md)."""
        host, port = parse_address(address)
        return cls.open(Path(build_dir) / "PmpBridge.fmu", flag="--bridge", label=f"rig at "
                        f"{host}:{port}", parameters={"host": host, "port": port,
                                                       "timeout_ms": int(timeout_ms)})

    # ---- the excitation recordings -------------------------------------------------------------
    def recording_scenario(self, name, reference, duration):
        """A scenario that drives the plant with `reference` into u and records u and y."""
        table = "".join(f"{k} = {json.dumps(v)}\n" for k, v in self.parameters.items())
        text = (f'name = "{name}"\nduration = {duration}\n'
                f'record = ["plant.{self.u}", "plant.{self.y}"]\n\n[[fmu]]\nname = "plant"\n'
                f"path = {json.dumps(str(self.path))}\n[fmu.parameters]\n{table}\n"
                + dumps_toml({"reference": {**reference.describe(), "to": f"plant.{self.u}"}}))
        return Scenario.from_text(text, source=f"<pipeline {name} on the {self.label}>",
                                  default_name=name)

    # ---- in the paper's scenarios --------------------------------------------------------------
    def _platform(self, sc):
        return next((f for f in sc.fmus if f.name in SWAPPED
                     and f.model.model_name == PLATFORM_MODEL), None)

    def _carried(self, spec):
        """The swapped instance's parameters that the plant gets: a perturbation, not the
        experiments' own 10 nm noise."""
        p = spec.parameters
        if p.get("noise_std", NOISE) == NOISE:
            return {k: v for k, v in p.items() if k not in RIG_EFFECTS}
        return dict(p)

    def lacks(self, sc):
        """The parameters of sc's perturbation that the plant has not ([] when it has them)."""
        spec = self._platform(sc)
        return [] if spec is None else [k for k in self._carried(spec)
                                        if k not in self.model.variables]

    def swap(self, sc):
        """sc with the plant in the virtual platform's place: its u and y wired where the
        platform's were, the bounds and records renamed (see lacks for what it is given)."""
        spec = self._platform(sc)
        if spec is None:
            return sc
        inst = spec.name
        names = {f"{inst}.u": f"{inst}.{self.u}", f"{inst}.y": f"{inst}.{self.y}"}

        def ren(n):
            return names.get(n, n)
        carried = {k: typed_value(sc.source, f"{inst}.{k}", self.model, k, v)
                   for k, v in self._carried(spec).items()}
        new = dataclasses.replace(spec, path=self.path, model=self.model, parameter_file=None,
                                  parameters={**self.parameters, **carried}, timing="auto",
                                  output_timing={})
        ref = sc.reference and dataclasses.replace(
            sc.reference, targets=tuple(map(ren, sc.reference.targets)),
            ahead=tuple(map(ren, sc.reference.ahead)))
        expect = tuple(dataclasses.replace(x, desired=x.desired and ren(x.desired),
                                           actual=x.actual and ren(x.actual),
                                           span=x.span and ren(x.span)) for x in sc.expect)
        return dataclasses.replace(
            sc, fmus=tuple(new if f.name == inst else f for f in sc.fmus), reference=ref,
            connections=tuple(Connection(ren(c.source), ren(c.target)) for c in sc.connections),
            record=sc.record and tuple(map(ren, sc.record)), expect=expect)

    def alias(self, res):
        """res with the plant's u and y also under the platform's names (<instance>.u, .y), as
        the tables and figures read them."""
        for inst in SWAPPED:
            for role, name in (("u", self.u), ("y", self.y)):
                have = f"{inst}.{name}"
                if have in res.signals and f"{inst}.{role}" not in res.signals:
                    res.signals[f"{inst}.{role}"] = res.signals[have]
        return res
