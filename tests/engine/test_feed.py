"""A long fast run's inputs drawn beside its loop (engine/feed.py): the samples are those drawn up
front, to the bit; a reference that turns non-finite stops the run with the master's one line;
Ctrl-C keeps the samples so far and leaves no thread behind."""
import math
import os
import signal
import threading

import numpy as np
import pytest

from cosim import Interrupted, Scenario
from cosim.errors import ScenarioError
from engine import fast, feed, models

from .test_fast import SCENARIOS


def _up_front(monkeypatch, sc, **kw):
    with monkeypatch.context() as m:
        m.setattr(fast, "FEED_STEPS", math.inf)
        return fast.run(sc, **kw)


def _feeds():
    return [t for t in threading.enumerate() if t.name == "pmp-feed"]


@pytest.mark.parametrize("name, duration", [("sine_100hz_ibw_mrac", 45.0),
                                            ("triangle_10hz_icc", 20.0013)])
def test_the_samples_are_those_drawn_up_front(fmu_dir, monkeypatch, name, duration):
    sc = Scenario.load(SCENARIOS / "tracking" / f"{name}.toml", build_dir=fmu_dir)
    sc = sc.with_duration(duration)  # 2.25 and 1.0 chunks (loopgen.CHUNK): a part-filled last
    assert sc.n_steps > fast.FEED_STEPS
    got, want = fast.run(sc), _up_front(monkeypatch, sc)
    assert got.names == want.names and np.array_equal(got.data, want.data)
    assert got.complete and not _feeds()


def test_the_noise_is_the_plants_to_the_bit():
    f = feed.Feed(450_003)
    out = f.noise(12345, 450_002)
    f.start()
    assert f.wait(450_003) >= 0.0
    f.close()
    assert np.array_equal(out, models.noise(12345, 450_002))


def test_a_reference_that_is_not_finite_late_stops_the_run_in_one_line(fmu_dir):
    text = (SCENARIOS / "tracking" / "sine_100hz_ibw_mrac.toml").read_text()
    # its swing grows to 1.7e308 about a centre of 1e307: past t = 44.9 s of 45 s the sum
    # overflows, found by the feed in the run's last chunk (an up-front run refuses it at once)
    damped = 'kind = "damped_sine"\namplitude_end = 1.7e308\nfrequency_end = 100.0'
    text = text.replace('kind = "sine"', damped) \
        .replace("amplitude = 18.0", "amplitude = 1e307") \
        .replace("duration = 0.06", "duration = 45")
    sc = Scenario.from_text(text, source="late.toml", build_dir=fmu_dir)
    assert sc.n_steps > 2 * fast.FEED_STEPS
    with pytest.raises(ScenarioError) as e:
        fast.run(sc)
    said = str(e.value)
    assert said.startswith("late.toml: reference: not finite at t = 44.9") and "\n" not in said
    assert not _feeds()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_keeps_the_samples_so_far_and_stops_the_feed(fmu_dir, monkeypatch, signum):
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_ibw_mrac.toml", build_dir=fmu_dir)
    sc = sc.with_duration(65.0)
    whole = _up_front(monkeypatch, sc)
    real = fast._prepare

    def prepare(sc, record, feed=None):  # the layout's loop, signalling after its first chunk
        lay, args, buf, rec_sc, fmus = real(sc, record, feed)
        inner = lay.loop

        class Loop:
            def __call__(self, buf, k0, k1, *a):
                out = inner(buf, k0, k1, *a)
                if k1 == fast.loopgen.CHUNK:
                    os.kill(os.getpid(), signum)
                return out
        lay = type("Lay", (), {**vars(lay), "loop": Loop()})()
        return lay, args, buf, rec_sc, fmus

    monkeypatch.setattr(fast, "_prepare", prepare)
    with pytest.raises(Interrupted) as got:
        fast.run(sc)
    res = got.value.result
    assert not res.complete and res.n == fast.loopgen.CHUNK
    assert np.array_equal(res.data, whole.data[:res.n])
    assert not _feeds()
