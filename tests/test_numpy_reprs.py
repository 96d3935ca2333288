"""numpy scalars are shown as the numbers they hold, never as `np.float64(0.1)` (numpy 2's repr),
in messages and in the files the project writes (issue 20.8): a scan of the packages for the
one pattern that leaks them into files, and a few messages and writers fed numpy scalars."""
import ast
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("cosim", "engine", "identification", "rig", "pmp", "fmus")


def _repr_of_a_float_test(node):
    """`repr(v) if isinstance(v, float) else ...` with v not wrapped in float(): a numpy float
    is a float too, so it gets np.float64(...)."""
    if not (isinstance(node, ast.IfExp) and isinstance(node.test, ast.Call)
            and getattr(node.test.func, "id", None) == "isinstance"
            and getattr(node.test.args[1], "id", None) == "float"):
        return False
    body = node.body
    return (isinstance(body, ast.Call) and getattr(body.func, "id", None) == "repr"
            and not (isinstance(body.args[0], ast.Call)
                     and getattr(body.args[0].func, "id", None) == "float"))


def test_no_writer_reprs_a_float_that_may_be_numpys():
    found = []
    for pkg in PACKAGES:
        for p in sorted((REPO / pkg).rglob("*.py")):
            tree = ast.parse(p.read_text(encoding="utf-8"))
            found += [f"{p.relative_to(REPO)}:{n.lineno}" for n in ast.walk(tree)
                      if _repr_of_a_float_test(n)]
    assert found == []


def test_files_written_from_numpy_floats_hold_plain_numbers():
    from cosim.osp import _literal as osp_literal
    from cosim.ssp import _literal as ssp_literal
    from engine.table import csv_text
    from pmp.export import _literal as export_literal
    x = np.float64(0.1)
    assert csv_text([{"a": x, "b": 2}], ["a", "b"]) == "a,b\n0.1,2\n"
    assert osp_literal(x) == ssp_literal(x) == export_literal(x) == "0.1"


def test_messages_fed_numpy_scalars_show_numbers():
    from identification.cmtpde import CMTPDESolver
    from identification.rls import ARXRLS
    from rig.backends import SimBackend
    with pytest.raises(ValueError, match=r"^cmtpde: popsize = 2: each population"):
        CMTPDESolver(lambda x: 0.0, [(0.0, 1.0)], popsize=np.int64(2))
    with pytest.raises(ValueError, match=r"lambda = 1\.5: must be in \(0, 1\]$"):
        ARXRLS(lam=np.float64(1.5))
    shown = SimBackend({"noise_std": np.float64(0.01), "noise_seed": np.int64(3)}).describe()
    assert shown == "sim (RBWPlant: noise_seed=3, noise_std=0.01)"
