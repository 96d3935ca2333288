"""Parameter checks shared by every model block: one wording for every error."""
import math


def shown(value):
    """A value as a message shows it: a numpy scalar as the Python number it holds (0.1, not
    np.float64(0.1)), anything else by repr."""
    item = getattr(value, "item", None)
    if callable(item) and getattr(value, "shape", None) == ():
        value = item()
    return repr(value)


def finite(name, value):
    """Return value as float, or raise ValueError naming the parameter."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name} = {shown(value)}: must be a real number") from None
    if not math.isfinite(x):
        raise ValueError(f"parameter {name} = {shown(value)}: must be finite (not NaN or infinite)")
    return x


def positive(name, value):
    x = finite(name, value)
    if x <= 0.0:
        raise ValueError(f"parameter {name} = {shown(value)}: must be > 0")
    return x


def non_negative(name, value):
    x = finite(name, value)
    if x < 0.0:
        raise ValueError(f"parameter {name} = {shown(value)}: must be >= 0")
    return x
