"""The co-simulation master: runs FMI 2.0 co-simulation FMUs (any FMU; it knows no Bouc-Wen).

    from cosim import Scenario, run
    sc = Scenario.load("scenarios/x.toml").with_parameters({"controller.mode": 3})
    res = run(sc.with_duration(0.5))
    res.signals["plant.y"], res.t, res.metrics("plant.y"), res.write("out/")
    Result.load("out/<name>.json")      # a result set, checked against its manifest
"""
from . import references
from .errors import FMUError, ScenarioError
from .master import Interrupted, Master, run
from .plan import Plan
from .references import make_reference
from .results import Metrics, Result, Shortfall
from .resultset import OutputError
from .scenario import Connection, Expectation, FmuSpec, ReferenceSpec, Scenario

__all__ = ["Scenario", "run", "Master", "Plan", "Result", "Metrics", "Shortfall", "FMUError",
           "ScenarioError", "FmuSpec", "Connection", "ReferenceSpec", "Expectation",
           "references", "make_reference", "Interrupted", "OutputError"]
