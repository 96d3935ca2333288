"""cosim.osp: the OSP system structure (OspSystemStructure.xml, the format libcosim reads) of a loop
of FMUs, on the master's fixture FMUs (run in libcosim: tests/pmp/test_export_libcosim.py)."""
from xml.etree import ElementTree as ET

from tests.cosim.fixtures.cosim_fixtures import loop_text

from cosim import Scenario, osp

NS = {"o": osp.NS}


def _structure(sc):
    return ET.fromstring(osp.system_structure(
        sc, {f.name: f.path for f in sc.fmus}, [(c.source, c.target) for c in sc.connections],
        {f.name: dict(f.parameters) for f in sc.fmus}))


def test_the_loop_its_step_values_and_connections(tmp_path, fmus):
    path = tmp_path / "loop.toml"
    path.write_text(loop_text(duration=0.01).split("[reference]")[0])
    root = _structure(Scenario.load(path, build_dir=fmus["cosim_fx_plant"].parent))
    assert root.tag == f"{{{osp.NS}}}OspSystemStructure" and root.get("version") == "0.1"
    assert [(e.tag.split("}")[1], e.text) for e in root][:4] == [
        ("StartTime", "0.0"), ("EndTime", "0.01"), ("BaseStepSize", "0.0001"),
        ("Algorithm", "fixedStep")]
    sims = root.findall("o:Simulators/o:Simulator", NS)
    assert [(s.get("name"), s.get("source")) for s in sims] == [
        ("controller", "CosimFxPControl.fmu"), ("plant", "CosimFxPlant.fmu")]
    kp = sims[0].find("o:InitialValues/o:InitialValue[@variable='kp']/o:Real", NS)
    assert float(kp.get("value")) == 0.5
    ends = [[(v.get("simulator"), v.get("name")) for v in c]
            for c in root.findall("o:Connections/o:VariableConnection", NS)]
    assert ends == [[("plant", "y"), ("controller", "y")], [("controller", "u"), ("plant", "u")]]


def test_every_type_and_no_connections_element_without_connections(tmp_path, fmus):
    path = tmp_path / "probe.toml"
    path.write_text(f'duration = 0.001\n[[fmu]]\nname = "probe"\npath = "{fmus["cosim_fx_probe"]}"'
                    '\n[fmu.parameters]\nthreshold = 0.25\noffset = 3\nenabled = false\n'
                    'label = "run 7"\n')
    root = _structure(Scenario.load(path))
    values = {iv.get("variable"): (iv[0].tag.split("}")[1], iv[0].get("value"))
              for iv in root.iterfind("o:Simulators/o:Simulator/o:InitialValues/o:InitialValue",
                                      NS)}
    assert values == {"threshold": ("Real", "0.25"), "offset": ("Integer", "3"),
                      "enabled": ("Boolean", "false"), "label": ("String", "run 7")}
    assert root.find("o:Connections", NS) is None  # a DAQ alone has none: no element
