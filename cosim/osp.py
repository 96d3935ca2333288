"""The OSP system structure (OspSystemStructure.xml, version 0.1, namespace
http://opensimulationplatform.com/MSMI/OSPSystemStructure): the configuration that DNV's libcosim
(Open Simulation Platform) reads natively, written for a loop of FMUs beside it.

One file holds StartTime, EndTime (the run's duration), BaseStepSize (the master's fixed step),
Algorithm fixedStep, one Simulator per component (source = the FMU file next to the XML, no
stepSize of its own: every simulator steps at the base step), its InitialValues (every parameter
value the scenario gives, typed Real/Integer/Boolean/String) and one VariableConnection per
connection (output first, then input). libcosim's fixed-step algorithm is Jacobi: every
simulator steps with the values of the previous step (docs/export.md).
"""
from __future__ import annotations

from pathlib import Path
from xml.etree import ElementTree as ET

from .fmu import read_model_info

NS = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"
FILENAME = "OspSystemStructure.xml"
TYPES = ("Real", "Integer", "Boolean", "String")

ET.register_namespace("", NS)


def _q(tag):
    return f"{{{NS}}}{tag}"


def _literal(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    # float(): a numpy float is a float too, and its repr is np.float64(...) (numpy 2)
    return repr(float(value)) if isinstance(value, float) else str(value)


def system_structure(sc, components, connections, parameters) -> bytes:
    """OspSystemStructure.xml for `components` {instance: fmu path} (each referenced by its file
    name: the FMUs lie beside the XML), `connections` [("a.y", "b.u")] and `parameters`
    {instance: {variable: value}}."""
    root = ET.Element(_q("OspSystemStructure"), version="0.1")
    for tag, value in (("StartTime", 0.0), ("EndTime", sc.duration),
                       ("BaseStepSize", sc.step_size)):
        ET.SubElement(root, _q(tag)).text = repr(float(value))
    ET.SubElement(root, _q("Algorithm")).text = "fixedStep"
    sims = ET.SubElement(root, _q("Simulators"))
    for inst, path in components.items():
        sim = ET.SubElement(sims, _q("Simulator"), name=inst, source=Path(path).name)
        model = read_model_info(path)
        given = [(v, value) for v, value in parameters.get(inst, {}).items()
                 if model.variables[v].type in TYPES]
        if not given:
            continue
        values = ET.SubElement(sim, _q("InitialValues"))
        for var, value in given:
            iv = ET.SubElement(values, _q("InitialValue"), variable=var)
            ET.SubElement(iv, _q(model.variables[var].type), value=_literal(value))
    if connections:
        cons = ET.SubElement(root, _q("Connections"))
        for src, dst in connections:
            vc = ET.SubElement(cons, _q("VariableConnection"))
            for end in (src, dst):
                inst, var = end.split(".", 1)
                ET.SubElement(vc, _q("Variable"), simulator=inst, name=var)
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)
