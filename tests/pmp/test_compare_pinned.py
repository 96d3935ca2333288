"""`pmp compare --json`'s figures are pinned to the bit: a refactor may not move any of them.

The pinned file is the output of `pmp compare --json` from the commit before the restructure
(issue 7). A change that is meant to move the figures (a new integration of the Bouc-Wen
recursion, retuned gains) regenerates it and says why in its commit message:

    python -m tests.pmp.test_compare_pinned   # rewrites compare_pinned.json from this tree
"""
import json
from pathlib import Path

from pmp.paper import Comparison

PINNED = Path(__file__).with_name("compare_pinned.json")


def test_compare_figures_equal_the_pinned_ones_to_the_bit(fmu_dir):
    pinned = json.loads(PINNED.read_text())["rows"]
    cmp = Comparison(build_dir=fmu_dir).run_all()
    rows = json.loads(cmp.as_json())["rows"]
    key = lambda r: (r["table"], r.get("waveform"), r["frequency_hz"], r["method"])  # noqa: E731
    assert [key(r) for r in rows] == [key(r) for r in pinned]
    for got, want in zip(rows, pinned):
        assert got == want, f"{key(want)}: {got} != {want}"


if __name__ == "__main__":
    import sys
    build = sys.argv[1] if len(sys.argv) > 1 else "build/fmus"
    PINNED.write_text(json.dumps(json.loads(Comparison(build_dir=build).run_all().as_json()), indent=1))
    print(f"written: {PINNED}")
