"""Reference generators: their documented forms, sampled on t[k] = k*h, and their errors."""
import math

import numpy as np
import pytest
from scipy.signal import chirp

from cosim.references import (Chirp, Constant, CsvTrajectory, DampedSine, DampedTriangle,
                              ParameterError, Sine, Step, Triangle, make_reference)

H = 1e-4


def test_sine_is_the_papers_form():
    r = Sine(amplitude=18, frequency=1).sample(10000, H)
    t = np.arange(10000) * H
    np.testing.assert_allclose(r, 18 * np.sin(2 * np.pi * t - np.pi / 2) + 18, atol=1e-12)
    assert r[0] == 0.0 and math.isclose(r.max(), 36.0) and math.isclose(r[2500], 18.0)
    # an explicit offset and phase
    r = Sine(amplitude=2, frequency=10, offset=5, phase=0.0).sample(100, H)
    np.testing.assert_allclose(r, 5 + 2 * np.sin(2 * np.pi * 10 * np.arange(100) * H),
                               atol=1e-12)


def test_triangle_is_piecewise_linear_in_phase_with_the_sine():
    tri = Triangle(amplitude=18, frequency=1)
    r = tri.sample(10001, H)
    assert r[0] == pytest.approx(0.0, abs=1e-9)
    assert r[2500] == pytest.approx(18.0) and r[5000] == pytest.approx(36.0)
    assert r[10000] == pytest.approx(0.0, abs=1e-9)
    slope = np.diff(r[:5000]) / H
    np.testing.assert_allclose(slope, 72.0, rtol=1e-6)  # 36 µm in half a second
    assert tri.period == 1.0


def test_damped_stays_in_range_and_decays():
    for cls in (DampedSine, DampedTriangle):
        ref = cls(amplitude=18, amplitude_end=4.5, frequency=2, frequency_end=10)
        r = ref.sample(20000, H, duration=2.0)
        assert r[0] == pytest.approx(0.0, abs=1e-9)
        assert r.min() >= -1e-9 and r.max() <= 36 + 1e-9
        first, last = r[:5000], r[-1000:]
        assert first.max() - first.min() > 30
        assert last.max() - last.min() < 2 * 4.5 * 1.2 + 1e-9  # swing near 2*A1 at the end
        # f = 2 -> 10 Hz linearly over 2 s: 4 cycles in the first second, 8 in the second
        c = np.diff(np.sign(r - 18)) != 0
        assert (c[:10000].sum(), c[10000:].sum()) == (8, 16)
    lin = DampedSine(amplitude=18, amplitude_end=0, frequency=1, frequency_end=1, decay="linear")
    assert np.abs(lin.sample(10001, H, duration=1.0)[-1] - 18) < 1e-9
    with pytest.raises(ParameterError, match="amplitude_end: must be > 0 for decay"):
        DampedSine(amplitude=18, amplitude_end=0, frequency=1, frequency_end=2)


def test_chirp_matches_scipy():
    T = 2.0
    t = np.arange(20000) * H
    for method, scipy_method in (("linear", "linear"), ("log", "logarithmic")):
        r = Chirp(amplitude=18, frequency=1, frequency_end=100, method=method).sample(
            20000, H, duration=T)
        expect = 18 - 18 * chirp(t, f0=1, t1=T, f1=100, method=scipy_method)
        np.testing.assert_allclose(r, expect, atol=1e-6)


def test_step_and_constant():
    r = Step(final=10, time=3e-4).sample(6, H)
    np.testing.assert_array_equal(r, [0, 0, 0, 10, 10, 10])
    assert Step(final=1).period == 0.0
    np.testing.assert_array_equal(Constant(value=2.5).sample(3, H), [2.5] * 3)


def test_csv_trajectory(tmp_path):
    f = tmp_path / "traj.csv"
    f.write_text("# a comment\nt,y,r\n0,9,0\n0.001,9,10\n0.002,9,10\n")
    ref = CsvTrajectory(file=f)
    r = ref.sample(21, H)
    np.testing.assert_allclose(r[:11], np.linspace(0, 10, 11))
    np.testing.assert_allclose(r[11:], 10.0)
    ref.check_duration(0.002)
    with pytest.raises(ParameterError, match=r"traj.csv: covers t = 0..0.002 s, the run needs "
                                             r"0..0.01 s"):
        ref.check_duration(0.01)
    CsvTrajectory(file=f, extrapolate="hold").check_duration(0.01)
    other = CsvTrajectory(file=f, value_column="y")
    assert other.sample(3, H).tolist() == [9, 9, 9]


@pytest.mark.parametrize("text, match", [
    ("t,x\n0,1\n1,2\n", r"value_column: .*traj.csv: no column 'r' \(columns: t, x\)"),
    ("t,r\n0,1\n0.5,abc\n", r"traj.csv: row 3: column 'r': 'abc' is not a number"),
    ("t,r\n0,1\n0.5,2\n0.5,3\n", r"traj.csv: row 4: column 't': t = 0.5 does not increase"),
    ("t,r\n0,1\n", r"needs at least 2 data rows"),
    ("", r"empty file"),
    ("t,r\n0,1\n1,nan\n", r"row 3: column 'r': 'nan' is not finite"),
])
def test_csv_errors_name_file_column_row(tmp_path, text, match):
    f = tmp_path / "traj.csv"
    f.write_text(text)
    with pytest.raises(ParameterError, match=match):
        CsvTrajectory(file=f)


def test_make_reference_checks_parameters(tmp_path):
    assert isinstance(make_reference("swept_sine", {"amplitude": 1, "frequency": 1,
                                                    "frequency_end": 2}), Chirp)
    with pytest.raises(ParameterError, match="kind: unknown kind 'sin'"):
        make_reference("sin", {})
    with pytest.raises(ParameterError, match="frequency: missing: kind 'sine' needs amplitude, "
                                             "frequency"):
        make_reference("sine", {"amplitude": 1})
    with pytest.raises(ParameterError, match="amplitude: '18' is not a number"):
        make_reference("sine", {"amplitude": "18", "frequency": 1})
    with pytest.raises(ParameterError, match="method: 'cubic' is not one of 'linear', 'log'"):
        make_reference("chirp", {"amplitude": 1, "frequency": 1, "frequency_end": 2,
                                 "method": "cubic"})
    (tmp_path / "a.csv").write_text("t,r\n0,0\n1,1\n")
    ref = make_reference("csv", {"file": "a.csv"}, base_dir=tmp_path)
    assert ref.file == tmp_path / "a.csv"
    assert ref.describe() == {"kind": "csv", "file": str(tmp_path / "a.csv"), "time_column": "t",
                              "value_column": "r", "extrapolate": "error"}


@pytest.mark.parametrize("ref", [
    Sine(amplitude=18, frequency=100), Triangle(amplitude=18, frequency=50),
    DampedSine(amplitude=18, frequency=1, amplitude_end=2, frequency_end=100),
    DampedTriangle(amplitude=18, frequency=1, amplitude_end=2, frequency_end=100),
    Chirp(amplitude=18, frequency=1, frequency_end=3000), Step(final=10, time=0.7),
    Constant(value=2.5)], ids=lambda r: r.kind)
def test_a_reference_sampled_in_parts_is_sampled_whole_to_the_bit(ref):
    # cut as a long run's feed cuts it (engine/feed.py), and elsewhere
    n, cuts = 450_001, [0, 1, 199_999, 200_000, 377_777, 450_001]
    whole = ref.sample(n, H, 45.0)
    parts = np.concatenate([ref.sample_range(a, b, H, 45.0) for a, b in zip(cuts, cuts[1:])])
    assert parts.dtype == whole.dtype and np.array_equal(parts, whole)


def test_a_csv_trajectory_sampled_in_parts_is_sampled_whole(tmp_path):
    f = tmp_path / "traj.csv"
    f.write_text("t,r\n" + "".join(f"{k * 0.37:.6g},{(k * 7919) % 31}\n" for k in range(100)))
    ref = CsvTrajectory(file=f)
    whole = ref.sample(300_001, H)
    parts = np.concatenate([ref.sample_range(a, b, H) for a, b in [(0, 12_345), (12_345, 300_001)]])
    assert np.array_equal(parts, whole)
