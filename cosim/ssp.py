"""SSP 1.0 packages (System Structure and Parameterization, Modelica Association, 2019): write one
from a loop of FMUs, and read one into the master's `Scenario` (`pmp run loop.ssp`).

A package written here holds
- SystemStructure.ssd: one System whose Elements are the FMU components (source
  resources/<file>.fmu), their connectors (inputs, outputs and the bound parameters, typed with
  ssc:Real/Integer/Boolean/String), each component's own ParameterBinding (an inline
  ssv:ParameterSet named by its connectors: what libcosim reads), the Connections, and ONE
  system-level ParameterBinding with the same values named `<component>.<variable>` (SSP 1.0
  sec. 5.6: names below a system are dot paths to its elements' connectors; what fmpy's
  `set_parameters` expects). Both carry identical values, so the precedence of the higher level
  (sec. 5.2.3) cannot matter to any reader. DefaultExperiment (startTime,
  stopTime; inside it libcosim's annotation `com.opensimulationplatform` naming its fixed-step
  algorithm and base step) and an annotation `org.pmp-cosim.experiment` with what SSP 1.0 has no
  field for:
  the step size and the order (always Jacobi: every component reads the previous step's outputs);
- resources/*.fmu: the FMUs.

Reading checks the .ssd against the SSP 1.0 schema fmpy ships (`fmpy.ssp.ssd.read_ssd`,
validate=True), extracts the FMUs once per package content into a cache folder, and builds the
scenario the master runs (docs/export.md: how fmpy's `simulate_ssp` samples relate to it).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from fmpy.ssp.ssd import read_ssd

from .errors import ScenarioError
from .fmu import read_model_info
from .parser import Parser
from .scenario import Scenario

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "pmp": "https://pmp-cosim.org/ssp/experiment",
      # libcosim's annotation of DefaultExperiment: its algorithm and step (docs/export.md)
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}
OSP_ANNOTATION = "com.opensimulationplatform"
ANNOTATION = "org.pmp-cosim.experiment"
SYSTEM = "loop"
TYPES = ("Real", "Integer", "Boolean", "String")

for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def _literal(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    # float(): a numpy float is a float too, and its repr is np.float64(...) (numpy 2)
    return repr(float(value)) if isinstance(value, float) else str(value)


# --- writing --------------------------------------------------------------------------------------
def _connectors(parent, model, names):
    """ssd:Connectors of a component: the named variables, in model description order."""
    conns = ET.SubElement(parent, _q("ssd", "Connectors"))
    for v in model.variables.values():
        if v.name in names and v.type in TYPES:
            kind = v.causality if v.causality in ("input", "output") else "parameter"
            c = ET.SubElement(conns, _q("ssd", "Connector"), name=v.name, kind=kind)
            ET.SubElement(c, _q("ssc", v.type))


def system_structure(sc, components, connections, parameters) -> bytes:
    """SystemStructure.ssd for `components` {instance: fmu path}, `connections` [("a.y",
    "b.u")] and `parameters` {instance: {variable: value}} (SSP 1.0, ssd version 1.0)."""
    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0", name=sc.name,
                      generationTool="pmp-cosim")
    system = ET.SubElement(root, _q("ssd", "System"), name=SYSTEM,
                           description=sc.description or sc.name)
    models = {i: read_model_info(p) for i, p in components.items()}
    used = {i: set() for i in components}
    for end in (e for pair in connections for e in pair):
        inst, var = end.split(".", 1)
        used[inst].add(var)
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    for inst, path in components.items():
        comp = ET.SubElement(elements, _q("ssd", "Component"), name=inst,
                             type="application/x-fmu-sharedlibrary",
                             source=f"resources/{Path(path).name}")
        _connectors(comp, models[inst], used[inst] | set(parameters.get(inst, {})))
        _parameter_binding(comp, models, {inst: parameters.get(inst, {})}, qualified=False)
    # the schema wants at least one Connection in Connections (a DAQ alone has none)
    cons = ET.SubElement(system, _q("ssd", "Connections")) if connections else None
    for src, dst in connections:
        (a, x), (b, y) = src.split(".", 1), dst.split(".", 1)
        ET.SubElement(cons, _q("ssd", "Connection"), startElement=a, startConnector=x,
                      endElement=b, endConnector=y)
    _parameter_binding(system, models, parameters, qualified=True)
    de = ET.SubElement(root, _q("ssd", "DefaultExperiment"), startTime="0.0",
                       stopTime=repr(sc.duration))
    # libcosim takes its algorithm from here; without it libcosimpy's from_ssp_file with no step
    # of its own crashed the process (SIGSEGV). Its fixed-step algorithm is Jacobi, as ours.
    osp_note = ET.SubElement(ET.SubElement(de, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                             type=OSP_ANNOTATION)
    ET.SubElement(ET.SubElement(osp_note, _q("osp", "Algorithm")), _q("osp", "FixedStepAlgorithm"),
                  baseStepSize=repr(sc.step_size))
    notes = ET.SubElement(root, _q("ssd", "Annotations"))
    note = ET.SubElement(notes, _q("ssc", "Annotation"), type=ANNOTATION)
    ET.SubElement(note, _q("pmp", "Experiment"), stepSize=repr(sc.step_size),
                  algorithm="jacobi", scenario=sc.name)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def _parameter_binding(element, models, parameters, qualified):
    """An element's ParameterBinding: an inline ssv:ParameterSet of the given values, named
    `<instance>.<variable>` on the system (qualified), by the connector alone on a component.
    (The schema's element order puts ParameterBindings after Connectors (and ElementGeometry),
    before a system's Elements.)"""
    values = [(inst, var, value) for inst, given in parameters.items()
              for var, value in given.items()
              if models[inst].variables[var].type in TYPES]
    if not values:
        return
    bindings = ET.Element(_q("ssd", "ParameterBindings"))
    binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
    pv = ET.SubElement(binding, _q("ssd", "ParameterValues"))
    pset = ET.SubElement(pv, _q("ssv", "ParameterSet"), version="1.0", name="scenario")
    params = ET.SubElement(pset, _q("ssv", "Parameters"))
    for inst, var, value in values:
        p = ET.SubElement(params, _q("ssv", "Parameter"),
                          name=f"{inst}.{var}" if qualified else var)
        ET.SubElement(p, _q("ssv", models[inst].variables[var].type), value=_literal(value))
    if qualified:
        element.insert(0, bindings)
    else:
        connectors = element.find(_q("ssd", "Connectors"))
        element.insert(list(element).index(connectors) + 1 if connectors is not None else 0,
                       bindings)


def write_ssp(out, sc, components, connections, parameters) -> Path:
    """The package: SystemStructure.ssd and resources/<fmu files>; written beside `out`, then
    renamed (a reader never sees half a package)."""
    out = Path(out)
    ssd = system_structure(sc, components, connections, parameters)
    part = out.with_name(f".{out.name}.part")
    with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        for path in dict.fromkeys(Path(p) for p in components.values()):
            z.write(path, f"resources/{path.name}")
    os.replace(part, out)
    return out


# --- reading --------------------------------------------------------------------------------------
def _extracted(path: Path, digest: str) -> Path:
    """The package's files, extracted once per content into the temp folder."""
    folder = Path(tempfile.gettempdir()) / f"pmp-ssp-{digest[:16]}"
    if not folder.is_dir():
        tmp = Path(tempfile.mkdtemp(prefix=".pmp-ssp-", dir=folder.parent))
        with zipfile.ZipFile(path) as z:
            z.extractall(tmp)
        try:
            os.replace(tmp, folder)
        except OSError:  # another process extracted it first
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


def _experiment(path, root):
    """(stop time, step size) from DefaultExperiment and the pmp annotation."""
    de = root.find("ssd:DefaultExperiment", NS)
    if de is None or de.get("stopTime") is None:
        raise ScenarioError(path, "DefaultExperiment", "no stopTime (the run's duration)")
    note = root.find(f"ssd:Annotations/ssc:Annotation[@type='{ANNOTATION}']/pmp:Experiment", NS)
    step = note.get("stepSize") if note is not None else None
    if step is None:
        raise ScenarioError(path, f"Annotations/{ANNOTATION}", "no stepSize (the master's "
                            "fixed step; packages written by `pmp export` carry it)")
    try:  # the schema checks DefaultExperiment's doubles, not the annotation's
        step = float(step)
    except ValueError:
        raise ScenarioError(path, f"Annotations/{ANNOTATION}", f"stepSize {step!r}: expected a "
                            "number of seconds") from None
    return float(de.get("stopTime")) - float(de.get("startTime", 0.0)), step


def _value(param):
    kind, text = param.type, param.value
    if kind == "Real":
        return float(text)
    if kind == "Integer":
        return int(text)
    if kind == "Boolean":
        return text in ("true", "1")
    return text


def _bound(bindings, base):
    """(instance, variable, value) of every inline parameter of `bindings`; a name is
    base + prefix + the parameter's name, `<instance>.<variable>`."""
    for binding in bindings:
        for pset in binding.parameterValues:
            for p in pset.parameters:
                inst, _, var = (base + (binding.prefix or "") + p.name).partition(".")
                yield inst, var, _value(p)


def scenario_data(path, ssd, root) -> dict:
    """The scenario table the master's parser takes ({"fmu": [...], "connection": [...]})."""
    system = ssd.system
    comps = [e for e in system.elements if type(e).__name__ == "Component"]
    if len(comps) != len(system.elements):
        raise ScenarioError(path, "System/Elements", "only FMU components are run (no nested "
                            "systems or signal dictionaries)")
    given = {c.name: {} for c in comps}
    for c in comps:  # a component's own bindings name its connectors
        for _, var, value in _bound(c.parameterBindings, f"{c.name}."):
            given[c.name][var] = value
    for inst, var, value in _bound(system.parameterBindings, ""):
        if inst not in given:
            raise ScenarioError(path, f"ParameterBinding {inst}.{var}", "names no component "
                                f"(components: {', '.join(given)})")
        given[inst][var] = value  # the higher level takes precedence (SSP 1.0 sec. 5.2.3)
    duration, step = _experiment(path, root)
    return {"name": ssd.name or Path(path).stem, "duration": duration, "step_size": step,
            "algorithm": "jacobi",
            "fmu": [{"name": c.name, "path": c.source, "parameters": given[c.name]}
                    for c in comps],
            "connection": [{"from": f"{c.startElement}.{c.startConnector}",
                            "to": f"{c.endElement}.{c.endConnector}"}
                           for c in system.connections]}


def load(path, build_dir=None) -> Scenario:
    """An SSP package as the master's scenario (Jacobi; its FMUs from the package)."""
    path = Path(path)
    try:
        blob = path.read_bytes()
        ssd = read_ssd(str(path), validate=True)
        with zipfile.ZipFile(path) as z:
            text = z.read("SystemStructure.ssd").decode("utf-8")
    except (OSError, zipfile.BadZipFile, KeyError) as e:
        raise ScenarioError(path, "", f"not a readable SSP package ({e})") from None
    except Exception as e:  # fmpy raises a bare Exception naming the schema violations
        first = str(e).strip().splitlines()
        raise ScenarioError(path, "SystemStructure.ssd", " ".join(first[:2])) from None
    folder = _extracted(path, hashlib.sha256(blob).hexdigest())
    data = scenario_data(path, ssd, ET.fromstring(text))
    fields = Parser(str(path), folder, None).fields(data, path.stem)
    return Scenario(source=str(path), text=text, base_dir=folder, build_dir=None, **fields)
