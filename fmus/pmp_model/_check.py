"""Parameter checks shared by every model block: one wording for every error."""
import math


def finite(name, value):
    """Return value as float, or raise ValueError naming the parameter."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name} = {value!r}: must be a real number") from None
    if not math.isfinite(x):
        raise ValueError(f"parameter {name} = {value!r}: must be finite (not NaN or infinite)")
    return x


def positive(name, value):
    x = finite(name, value)
    if x <= 0.0:
        raise ValueError(f"parameter {name} = {value!r}: must be > 0")
    return x


def non_negative(name, value):
    x = finite(name, value)
    if x < 0.0:
        raise ValueError(f"parameter {name} = {value!r}: must be >= 0")
    return x
