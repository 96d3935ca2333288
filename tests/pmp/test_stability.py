"""Issue 12.7: gains that make the loop unstable on the nominal model are warned about before the
run (a hook of cosim.ranges); the paper's frozen gains are not."""
import pytest

from cosim import Scenario, run
from cosim.ranges import HOOKS, range_warnings
from pmp import cli  # noqa: F401  (importing the CLI registers the hook)
from pmp.experiments import CONTROLLERS, tracking_file
from pmp.paper import SCENARIOS
from pmp.stability import loop_warnings


@pytest.fixture(scope="module")
def load(fmu_dir):
    return lambda rel: Scenario.load(SCENARIOS / rel, build_dir=fmu_dir)


def test_the_cli_registers_the_loop_check_once():
    assert HOOKS.count(loop_warnings) == 1


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_frozen_gains_give_no_warning(load, controller):
    assert loop_warnings(load(tracking_file("sine", 10, controller))) == []


@pytest.mark.parametrize("controller, change", [("ibw_pid", {"controller.kp": 5.0}),
                                                ("ipi_pid", {"controller.ki": 1e6}),
                                                ("ibw_mrac", {"controller.mu": 1000.0})])
def test_unstable_gains_are_warned_before_the_run_naming_the_gain(load, controller, change):
    sc = load(tracking_file("sine", 10, controller)).with_parameters(change)
    (msg,) = [w for w in range_warnings(sc) if "unstable" in w]
    name, value = next(iter(change.items()))
    assert f"{name.split('.')[1]} = {value:g}" in msg and "nominal model" in msg


def test_the_warning_is_borne_out_by_the_run(load):
    # the check's verdict and the full run agree: kp = 5 does limit-cycle (several um, not 0.08)
    sc = load(tracking_file("sine", 10, "ibw_pid"))
    bad = run(sc.with_parameters({"controller.kp": 5.0}), progress=False).metrics(actual="plant.y")
    good = run(sc, progress=False).metrics(actual="plant.y")
    assert bad.rms_um > 1.0 > 0.2 > good.rms_um
