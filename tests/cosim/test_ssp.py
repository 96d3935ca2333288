"""cosim.ssp: SSP 1.0 packages written from a loop of FMUs and read back into the master's Scenario
(schema-validated), on the master's fixture FMUs."""
import dataclasses
import zipfile

import numpy as np
import pytest
from fmpy.ssp.ssd import read_ssd

from tests.cosim.fixtures.cosim_fixtures import loop_text

from cosim import Scenario, ScenarioError, run, ssp


@pytest.fixture
def loop(tmp_path, fmus):
    """A closed loop with its reference held constant on the controller's inputs (no [reference]:
    cosim.ssp carries FMUs, connections and values only)."""
    text = loop_text(duration=0.01).split("[reference]")[0]  # inputs r, r_next held
    path = tmp_path / "held.toml"
    path.write_text(text)
    sc = Scenario.load(path, build_dir=fmus["cosim_fx_plant"].parent)
    return sc.with_parameters({"controller.r": 10.0, "controller.r_next": 10.0,
                               "controller.mode": 2})


def write(sc, out):
    return ssp.write_ssp(out, sc, {f.name: f.path for f in sc.fmus},
                         [(c.source, c.target) for c in sc.connections],
                         {f.name: dict(f.parameters) for f in sc.fmus})


def test_package_validates_and_reads_back_as_the_jacobi_scenario(loop, tmp_path):
    path = write(loop, tmp_path / "held.ssp")
    ssd = read_ssd(str(path), validate=True)
    assert [e.name for e in ssd.system.elements] == ["controller", "plant"]
    with zipfile.ZipFile(path) as z:
        assert sorted(n for n in z.namelist() if n.startswith("resources/")) == sorted(
            f"resources/{f.path.name}" for f in loop.fmus)
    back = ssp.load(path)
    assert back.algorithm == "jacobi" and back.duration == loop.duration
    assert back.step_size == loop.step_size and back.n_steps == 100
    assert {f.name: f.parameters for f in back.fmus} == {f.name: f.parameters for f in loop.fmus}
    assert isinstance(back.fmu("controller").parameters["mode"], int)
    assert back.connections == loop.connections
    a, b = run(back), run(dataclasses.replace(loop, algorithm="jacobi"))
    assert np.array_equal(a.signals["plant.y"], b.signals["plant.y"])
    assert b.signals["plant.y"][-1] > 1.0  # the loop moved


def _rewrite_ssd(path, edit):
    with zipfile.ZipFile(path) as z:
        items = {n: z.read(n) for n in z.namelist()}
    items["SystemStructure.ssd"] = edit(items["SystemStructure.ssd"].decode()).encode()
    with zipfile.ZipFile(path, "w") as z:
        for n, data in items.items():
            z.writestr(n, data)


@pytest.mark.parametrize("edit, says", [
    (lambda s: s.replace('stepSize="0.0001"', ""), "stepSize"),
    (lambda s: s.replace('stepSize="0.0001"', 'stepSize="1e-4s"'),
     "stepSize '1e-4s': expected a number of seconds"),
    (lambda s: s.replace('endConnector="u"', ""), "SystemStructure.ssd"),
    (lambda s: s.replace('name="controller.kp"', 'name="nothere.kp"'), "names no component"),
])
def test_a_bad_package_is_one_line_naming_it(loop, tmp_path, edit, says):
    path = write(loop, tmp_path / "bad.ssp")
    _rewrite_ssd(path, edit)
    with pytest.raises(ScenarioError) as e:
        ssp.load(path)
    assert says in str(e.value) and str(path) in str(e.value)
    assert "\n" not in str(e.value)


def test_not_a_package(tmp_path):
    path = tmp_path / "x.ssp"
    path.write_text("no zip")
    with pytest.raises(ScenarioError, match="not a readable SSP package"):
        ssp.load(path)


def _bindings(params_of):
    return {p.name: (p.type, p.value) for b in params_of.parameterBindings
            for pset in b.parameterValues for p in pset.parameters}


def test_each_component_carries_the_same_values_by_connector_name(loop, tmp_path):
    """libcosim reads a component's own ParameterBinding and not the system's dotted names
    (docs/export.md): both are written, with the same values."""
    path = write(loop, tmp_path / "held.ssp")
    ssd = read_ssd(str(path), validate=True)
    system = _bindings(ssd.system)
    for comp in ssd.system.elements:
        own = _bindings(comp)
        assert own and own == {k.split(".", 1)[1]: v for k, v in system.items()
                               if k.startswith(comp.name + ".")}
    assert _bindings(ssd.system.elements[0])["mode"] == ("Integer", "2")


def test_libcosims_algorithm_annotation_names_the_step(loop, tmp_path):
    """libcosim reads its algorithm and step from DefaultExperiment's com.opensimulationplatform
    annotation (none: libcosimpy's from_ssp_file crashed the process)."""
    from xml.etree import ElementTree as ET
    with zipfile.ZipFile(write(loop, tmp_path / "held.ssp")) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    alg = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation"
                    "[@type='com.opensimulationplatform']/osp:Algorithm/osp:FixedStepAlgorithm",
                    ssp.NS)
    assert float(alg.get("baseStepSize")) == loop.step_size == 1e-4


def test_a_component_binding_alone_reads_back_and_the_system_level_wins(loop, tmp_path):
    path = write(loop, tmp_path / "held.ssp")
    drop_system = lambda s: s[:s.index("<ssd:ParameterBindings>")] + s[s.index("<ssd:Elements>"):]
    _rewrite_ssd(path, drop_system)
    assert ssp.load(path).fmu("controller").parameters["mode"] == 2
    path = write(loop, tmp_path / "both.ssp")
    _rewrite_ssd(path, lambda s: s.replace('name="controller.mode"><ssv:Integer value="2"',
                                           'name="controller.mode"><ssv:Integer value="1"'))
    assert ssp.load(path).fmu("controller").parameters["mode"] == 1



def test_every_parameter_type_is_exported_strings_too(fmus, tmp_path):
    """Real, Integer, Boolean and String values (PmpDaq's `file` is a String) on the component
    and on the system, read back with their types."""
    path = tmp_path / "probe.toml"
    path.write_text(f'name = "probe"\nduration = 0.001\n[[fmu]]\nname = "probe"\n'
                    f'path = "{fmus["cosim_fx_probe"]}"\n[fmu.parameters]\nthreshold = 0.25\n'
                    'offset = 3\nenabled = false\nlabel = "run 7"\n')
    sc = Scenario.load(path)
    out = write(sc, tmp_path / "probe.ssp")
    ssd = read_ssd(str(out), validate=True)
    assert _bindings(ssd.system.elements[0]) == {
        "threshold": ("Real", "0.25"), "offset": ("Integer", "3"),
        "enabled": ("Boolean", "false"), "label": ("String", "run 7")}
    assert _bindings(ssd.system)["probe.label"] == ("String", "run 7")
    kinds = {c.name: c.kind for c in ssd.system.elements[0].connectors}
    assert kinds["label"] == "parameter"
    assert ssp.load(out).fmu("probe").parameters == {"threshold": 0.25, "offset": 3,
                                                      "enabled": False, "label": "run 7"}
