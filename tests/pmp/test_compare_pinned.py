"""`pmp compare --json`'s figures are pinned (to 1e-12, RTOL below): a refactor may not move any.

The pinned file is the output of `pmp compare --json` from the commit before the restructure
(issue 7). A change that is meant to move the figures (a new integration of the Bouc-Wen
recursion, retuned gains) regenerates it and says why in its commit message:

    python -m tests.pmp.test_compare_pinned   # rewrites compare_pinned.json from this tree
"""
import json
from pathlib import Path

from pmp.paper import Comparison

PINNED = Path(__file__).with_name("compare_pinned.json")


# Relative agreement asked of every figure. Not the bit: glibc picks its exp/expm1/log variant
# by the CPU (FMA or not), so the same code gives figures a few units in the 14th digit apart on
# another machine (Table 1's 1 Hz BW row: 0.14299773276499192 pinned, 0.1429977327649828 on an
# AVX2+FMA host, same sources). A refactor that moves a figure moves it far more than this.
RTOL = 1e-12


def _same(got, want):
    if isinstance(want, float) and isinstance(got, (int, float)):
        return got == want or abs(got - want) <= RTOL * max(abs(got), abs(want))
    return got == want


def test_compare_figures_equal_the_pinned_ones(fmu_dir):
    pinned = json.loads(PINNED.read_text())["rows"]
    cmp = Comparison(build_dir=fmu_dir).run_all()
    rows = json.loads(cmp.as_json())["rows"]
    key = lambda r: (r["table"], r.get("waveform"), r["frequency_hz"], r["method"])  # noqa: E731
    assert [key(r) for r in rows] == [key(r) for r in pinned]
    for got, want in zip(rows, pinned):
        assert got.keys() == want.keys() and all(_same(got[k], want[k]) for k in want), \
            f"{key(want)}: {got} != {want}"


if __name__ == "__main__":
    import sys
    build = sys.argv[1] if len(sys.argv) > 1 else "build/fmus"
    PINNED.write_text(json.dumps(json.loads(Comparison(build_dir=build).run_all().as_json()), indent=1))
    print(f"written: {PINNED}")
