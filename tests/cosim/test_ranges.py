"""Warnings before a run from what the FMUs declare (model description min/max) and from hooks."""
import logging

import pytest

from tests.cosim.fixtures.cosim_fixtures import RANGES, loop_text

from cosim import Scenario, run
from cosim import ranges
from cosim.ranges import range_warnings


@pytest.fixture
def sc(tmp_path, fmus):
    path = tmp_path / "x.toml"
    path.write_text(loop_text(duration=0.01))
    return Scenario.load(path, build_dir=fmus["cosim_fx_plant"].parent)


def test_declared_ranges_are_read(sc):
    assert RANGES["cosim_fx_plant"]["tau"] == (1e-6, 1.0)
    v = sc.fmu("plant").model.variables["tau"]
    assert (v.min, v.max) == (1e-6, 1.0)
    assert sc.fmu("plant").model.variables["gain"].min is None


def test_values_inside_the_ranges_warn_nothing(sc):
    assert range_warnings(sc) == []  # tau = 1e-3; r spans 0..36 within r's 0..40


def test_a_parameter_and_a_reference_outside_their_ranges_warn(sc, caplog):
    far = sc.with_parameters({"plant.tau": 5.0}).with_reference(amplitude=30.0)
    found = range_warnings(far)
    assert [w.split(": ", 1)[1] for w in found] == [
        "plant.tau = 5 is outside the range 1e-06..1 that CosimFxPlant declares",
        "reference r spans -12..48, outside the range 0..40 of controller.r"]  # offset stays 18
    with caplog.at_level(logging.WARNING, logger="cosim.ranges"):
        run(far)
    assert sum("outside the range" in r.getMessage() for r in caplog.records) == 2


def test_hooks_add_their_warnings(sc, monkeypatch):
    monkeypatch.setattr(ranges, "HOOKS", [lambda s: [f"{s.name}: kp too large"]])
    assert range_warnings(sc) == ["loop: kp too large"]


def test_a_cli_run_computes_its_warnings_once(sc, fmus, monkeypatch, caplog):
    from cosim.cli import run_scenario_cli
    asked = []

    def hook(s):
        asked.append(s.name)
        return [f"{s.source}: {s.name}: kp too large"]

    monkeypatch.setattr(ranges, "HOOKS", [hook])
    with caplog.at_level(logging.WARNING, logger="cosim.ranges"):
        res = run_scenario_cli(sc.source, build_dir=fmus["cosim_fx_plant"].parent)  # CLI, master
    assert asked == ["loop"] and res.n == 100
    assert [r.getMessage() for r in caplog.records] == [f"{sc.source}: loop: kp too large"]
    # the same warnings, asked again of the same scenario; another scenario is checked anew
    assert ranges.warn(res.scenario) == ranges.warn(res.scenario) == range_warnings(res.scenario)
    assert asked == ["loop", "loop"]
    ranges.warn(sc.with_parameters({"plant.tau": 5.0}))
    assert len(asked) == 3


LOOP_OF_TWO = """
duration = 0.002
[[fmu]]
name = "a"
path = "CosimFxProbe.fmu"
[[fmu]]
name = "b"
path = "CosimFxProbe.fmu"
{timing}
[[connection]]
from = "a.echo"
to = "b.x"
[[connection]]
from = "b.echo"
to = "a.x"
"""


def test_an_algebraic_loop_of_two_feedthrough_fmus_is_named(tmp_path, fmus, caplog):
    """Two FMUs whose outputs each depend on their input within the step, connected round: the
    master breaks the loop by a one-step delay, and says so (issue 20.9)."""
    path = tmp_path / "loop2.toml"
    path.write_text(LOOP_OF_TWO.format(timing=""))
    sc = Scenario.load(path, build_dir=fmus["cosim_fx_probe"].parent)
    found = ranges.loop_warnings(sc)
    assert found == [f"{path}: algebraic loop a.echo -> b.echo -> a.echo: each of these outputs "
                     "depends on its input within the same step (feedthrough), so the master "
                     "breaks the loop by reading one of them a step late (a one-step delay); set "
                     "output_timing = \"state\" on one of them if that is what the model means, "
                     "or remove the feedthrough"]
    with caplog.at_level(logging.WARNING, logger="cosim.ranges"):
        run(sc)  # the run goes on, with the line said before it
    assert any("algebraic loop a.echo -> b.echo" in r.getMessage() for r in caplog.records)
    # one output declared a state: no loop within a step, nothing to say
    path.write_text(LOOP_OF_TWO.format(timing='output_timing = { echo = "state" }'))
    assert ranges.loop_warnings(Scenario.load(path, build_dir=fmus["cosim_fx_probe"].parent)) == []
