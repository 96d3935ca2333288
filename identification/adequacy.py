"""Is the identified model adequate? The noise level from the data, the residual against it, the
residual's autocorrelation, and a hint naming what still looks missing (docs/identification.md,
"Adequacy report").
"""
import math

import numpy as np

ADEQUATE = 1.5  # residual RMS within 1.5x the noise: nothing left that the data can show
LAGS = (1, 10, 100, 1000)  # samples


def noise_estimate(y):
    """The sensor noise RMS [um] of a slow record (the 1 Hz sine): from its second differences,
    robustly (the MAD), as the second difference of white noise has 6 times its variance and a
    1 Hz motion's is 1e-5 um. Coloured (slow) noise is not seen this way: the figure is the
    white part, so residuals above it may also be slow noise (the hint says so)."""
    d2 = np.diff(np.asarray(y, float), 2)
    mad = np.median(np.abs(d2 - np.median(d2)))
    sigma = 1.4826 * mad / math.sqrt(6.0)
    if sigma == 0.0:  # a quantised, noiseless record: the ADC step's own RMS
        steps = np.abs(np.diff(np.asarray(y, float)))
        lsb = float(np.min(steps[steps > 0])) if np.any(steps > 0) else 0.0
        return lsb / math.sqrt(12.0)
    return float(sigma)


def autocorrelation(r, lags=LAGS):
    r = np.asarray(r, float) - np.mean(r)
    var = float(np.dot(r, r))
    return {int(k): (float(np.dot(r[:-k], r[k:]) / var) if var > 0 and k < len(r) else 0.0)
            for k in lags}


def hints(residual_sine, residual_sweep, u_sine, ratio):
    """What the residual's shape says is missing, most telling first."""
    if ratio <= ADEQUATE:
        return ["adequate: the residual is at the noise level"]
    out = []
    n = len(residual_sweep)
    q = max(n // 4, 1)
    early = float(np.sqrt(np.mean(residual_sweep[:q] ** 2)))
    late = float(np.sqrt(np.mean(residual_sweep[-q:] ** 2)))
    if late > 2.0 * early:
        out.append(f"the residual grows with frequency on the sweep ({early * 1e3:.1f} -> "
                   f"{late * 1e3:.1f} nm): dynamics beyond the linear block (an amplifier pole "
                   "before the hysteresis, more poles or delay than 4 / 3) are left")
    # a slow part: the residual smoothed over 20 ms keeps most of its power
    k = 200
    if len(residual_sine) > 4 * k:
        slow = np.convolve(residual_sine, np.ones(k) / k, mode="valid")
        if np.mean(slow ** 2) > 0.5 * np.mean(residual_sine ** 2):
            out.append("the residual is slow (most of it below 50 Hz): creep with time constants "
                       "beyond 0.3-3 s, slow drift, or coloured sensor noise; a longer "
                       "identification sine shows which")
    v = np.asarray(u_sine, float) - np.mean(u_sine)
    even = v * v - np.mean(v * v)
    c = np.corrcoef(even, residual_sine)[0, 1] if np.std(residual_sine) > 0 else 0.0
    if abs(c) > 0.3:
        out.append(f"the residual follows u^2 on the sine (correlation {c:.2f}): an asymmetry "
                   "the quadratic term does not capture")
    return out or [f"the residual is {ratio:.1f}x the noise with no single shape: an effect "
                   "outside the model class (docs/identification.md lists them)"]


def report(y_sine, residual_sine, residual_sweep, u_sine):
    """{noise_um, residual_rms_um, ratio, autocorrelation {lag: rho}, hints [...]}."""
    noise = noise_estimate(y_sine)
    res = np.concatenate([residual_sine, residual_sweep])
    rms = float(np.sqrt(np.mean(res ** 2)))
    ratio = rms / noise if noise > 0 else math.inf
    return {"noise_um": noise, "residual_rms_um": rms, "ratio": ratio,
            "autocorrelation": autocorrelation(res),
            "hints": hints(np.asarray(residual_sine), np.asarray(residual_sweep), u_sine, ratio)}
