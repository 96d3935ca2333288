"""engine/coefficients.py: G's discretisations from the cache folder, the same floats, no scipy."""
import pytest

from engine import coefficients
from fmus.pmp_model import linear


@pytest.fixture
def store(tmp_path):
    s = coefficients.ZohStore(tmp_path / "zoh.json")
    coefficients.install(s)
    yield s
    coefficients.install()


def _fresh(fn, zeta):
    linear._second_order_coefficients.cache_clear()
    return linear.second_order_coefficients(fn, zeta)


def test_a_stored_discretisation_is_the_same_floats_without_scipy(store, monkeypatch):
    linear.set_zoh_store(None)
    want = [_fresh(1234.5, 0.61), _fresh(777.0, 0.33)]
    linear.set_zoh_store(store)
    assert [x.tolist() for p in want for x in p] == \
        [x.tolist() for p in (_fresh(1234.5, 0.61), _fresh(777.0, 0.33)) for x in p]
    assert store.path.is_file()

    def no_scipy():
        raise AssertionError("scipy.signal imported for a stored discretisation")
    monkeypatch.setattr(linear, "_signal", no_scipy)
    linear.set_zoh_store(coefficients.ZohStore(store.path))  # another process: reads the file
    got = [_fresh(1234.5, 0.61), _fresh(777.0, 0.33)]
    assert [x.tolist() for p in got for x in p] == [x.tolist() for p in want for x in p]
    with pytest.raises(AssertionError, match="imported"):  # not stored: scipy is asked
        linear.zoh([1.0], [1.0, 3.0], 1e-3)


def test_a_new_discretisation_asks_scipy(store, monkeypatch):
    monkeypatch.setattr(linear, "_signal", lambda: (_ for _ in ()).throw(RuntimeError("scipy")))
    with pytest.raises(RuntimeError, match="scipy"):
        _fresh(1500.5, 0.7)


def test_a_damaged_or_full_store_only_costs_time(store, monkeypatch):
    store.path.write_text("{not json")
    b, a = _fresh(1400.0, 0.7)
    assert a[0] == 1.0 and len(b) == 3
    monkeypatch.setattr(coefficients, "MAX_ENTRIES", 1)
    _fresh(1401.0, 0.7)  # the store holds one entry already: not kept
    assert len(coefficients.ZohStore(store.path)._read()) == 1


def test_the_file_is_of_this_scipy_and_this_linear_py():
    """Another checkout's linear.py (sharing the cache folder) may discretise differently."""
    import hashlib
    import inspect
    from importlib.metadata import version
    name = coefficients.file_name()
    digest = hashlib.sha256(open(inspect.getsourcefile(linear), "rb").read()).hexdigest()[:12]
    assert name == f"zoh-{version('scipy')}-{digest}.json"
