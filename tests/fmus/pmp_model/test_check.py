"""Messages show numbers as numbers: a numpy scalar given as a parameter is `0.1` in the error,
not `np.float64(0.1)` (issue 20.8)."""
import numpy as np
import pytest

from fmus.pmp_model.plant import PlatformExtras
from fmus.pmp_model._check import positive, shown


def test_numpy_scalars_are_shown_as_python_numbers():
    assert shown(np.float64(0.1)) == "0.1" and shown(np.int64(3)) == "3"
    assert shown("a") == "'a'" and shown(0.25) == "0.25"
    with pytest.raises(ValueError, match=r"^parameter tau = -0\.1: must be > 0$"):
        positive("tau", np.float64(-0.1))
    with pytest.raises(ValueError) as e:
        PlatformExtras(noise_seed=np.float64(1.5))
    assert str(e.value) == "parameter noise_seed = 1.5: must be a whole number"
