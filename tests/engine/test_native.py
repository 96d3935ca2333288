"""The compiled loop as a native library (engine/native.py): the same samples as numba's
dispatcher to the bit, an exception still raised as numba raises it, and a run whose library is
cached imports neither numba nor scipy."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim import Scenario
from engine import fast, loopgen, native

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"

pytestmark = pytest.mark.skipif(not native.enabled(), reason="no C compiler or not Linux")


def _fresh(args, buf):
    return buf.copy(order="K"), [a.copy() if isinstance(a, np.ndarray) else a for a in args]


@pytest.mark.parametrize("scenario", ["tracking/sine_100hz_ibw_mrac.toml",
                                      "tracking/sine_10hz_ipi_pid.toml"])
def test_the_library_gives_the_dispatchers_samples_to_the_bit(fmu_dir, tmp_path, scenario):
    sc = Scenario.load(SCENARIOS / scenario, build_dir=fmu_dir).with_duration(0.2)
    lay, args, buf, _, _ = fast._prepare(sc, "all")
    kinds = native.kinds(buf, args)
    assert kinds[0] == "F" and "a" in kinds and "i" in kinds  # arrays, tuples, the mode
    path = tmp_path / "loop.so"
    native.build(lay.loop.dispatcher, kinds, path)
    lib = native.Library(path, kinds)
    (b1, a1), (b2, a2) = _fresh(args, buf), _fresh(args, buf)
    k = 0
    while k < sc.n_steps:  # in chunks, as fast.run steps it
        k1 = min(sc.n_steps, k + 500)
        assert lib(b1, k, k1, *a1) == k1
        assert lay.loop.dispatcher(b2, k, k1, *a2) == k1
        k = k1
    assert np.array_equal(b1.view(np.int64), b2.view(np.int64))
    for x, y in zip(a1, a2):  # the state arrays end the same too
        if isinstance(x, np.ndarray):
            assert np.array_equal(x.view(np.int64), y.view(np.int64))


def test_what_the_library_cannot_raise_numba_raises_on_a_replay(tmp_path):
    text = loopgen.source([["buf[k + 1, 0] = buf[k + 1, 1] / a0"]], 1)
    loop = loopgen.Loop(text)
    buf = np.ones((4, 2), order="F")
    buf[2, 1] = 0.0
    kinds = native.kinds(buf, (0.0,))
    native.build(loop.dispatcher, kinds, tmp_path / "div.so")
    loop._libraries[kinds] = native.Library(tmp_path / "div.so", kinds)
    assert loop._libraries[kinds](buf, 0, 1, 2.0) == 1 and buf[1, 0] == 0.5
    with pytest.raises(loopgen.Replay):
        loop(buf, 0, 2, 0.0)  # 1 / 0: the library returns -1
    with pytest.raises(ZeroDivisionError):  # now numba's dispatcher, as without the library
        loop(buf, 0, 2, 0.0)


def test_a_run_that_replays_gives_the_same_result(fmu_dir, monkeypatch):
    sc = Scenario.load(SCENARIOS / "tracking/sine_100hz_ibw_mrac.toml", build_dir=fmu_dir)
    want = fast.run(sc)
    real, calls = loopgen.Loop.__call__, []

    def once_failing(self, buf, k0, k1, *args):
        calls.append(k1)
        if len(calls) == 1:  # the first stepping call (the layout is warm): as if it raised
            raise loopgen.Replay("test")
        return real(self, buf, k0, k1, *args)

    monkeypatch.setattr(loopgen.Loop, "__call__", once_failing)
    got = fast.run(sc)
    assert np.array_equal(got.data, want.data) and calls == [600, 600]


def test_kinds_refuse_what_the_entry_does_not_take():
    buf = np.zeros((3, 2), order="F")
    assert native.kinds(buf, (np.zeros(2), (1.0, 2.0), 3, 0.5)) == ("F", "a", 2, "i", "f")
    assert native.kinds(np.zeros((3, 2)), ()) == ("C",)
    assert native.kinds(buf, (np.zeros(2, dtype=np.float32),)) is None
    assert native.kinds(buf, ((1.0, 2),),) is None  # an int in a tuple: numba's type differs
    assert native.kinds(buf, (True,)) is None
    assert native.kinds(np.zeros((3, 4))[:, ::2], ()) is None


def test_a_cached_run_imports_neither_numba_nor_scipy(fmu_dir):
    code = ("import sys\nfrom pmp.cli import main\n"
            f"main(['run', {str(SCENARIOS / 'tracking/sine_100hz_ibw_mrac.toml')!r}, '--engine', "
            f"'fast', '--no-write', '-q', '--build-dir', {str(fmu_dir)!r}])\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'scipy'))[:3])")
    env = {k: v for k, v in os.environ.items() if k != native.ENV}
    for _ in range(2):  # the first may build the library
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env=env, cwd=ROOT, check=True).stdout
    assert "MAX 6.346 %" in out and out.strip().endswith("[]"), out


def test_a_build_that_fails_is_numbas_and_not_tried_again(tmp_path, monkeypatch):
    monkeypatch.setenv("PMP_ENGINE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(loopgen, "builds_here", lambda: True)
    calls = []

    def refused(*a):
        calls.append(a)
        raise RuntimeError("cc failed: no such thing")

    monkeypatch.setattr(native, "build", refused)
    text = loopgen.source([["buf[k + 1, 0] = buf[k + 1, 1] * a0"]], 1)
    buf = np.ones((4, 2), order="F")
    assert loopgen.Loop(text)(buf, 0, 2, 3.0) == 2 and buf[1, 0] == 3.0  # numba's dispatcher
    marker = next((tmp_path / "cache").glob("native_*.so.failed"))
    assert marker.read_text() == "cc failed: no such thing\n"
    assert loopgen.Loop(text)(buf, 0, 2, 3.0) == 2 and len(calls) == 1  # not tried again
