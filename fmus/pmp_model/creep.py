"""Creep compensation: the inverse creep feed-forward (docs/model.md, "Creep compensation").

The plant's creep (plant.py, docs/model.md "Extended plant") is up to three first-order modes
driven by the static block's output w and added to y:

    c_i[k+1] = c_i[k] + dt/tau_i (g_i w[k] - c_i[k]),    y = G{w} + c_1 + c_2 + c_3

so that y[k+1] ~ w[k] + c[k+1] below the resonance. The inverse (Croft, Shed and Devasia 2001;
Rakotondrabe, Clevy and Lutz 2010) runs the identified modes on the controller's own desired
static output w and takes them off the hysteresis inverse's input: it solves w[k] + c[k+1] = v[k]
for w[k], which is linear in w[k] (c[k+1] depends on w[k] through one known coefficient a_i g_i).
`creep_inverse_step` is the kernel (plain floats, an indexable state, a parameter tuple, as the
other kernels: engine/jit.py compiles it as it stands); `CreepInverse` holds its state.
"""
import numpy as np

from ._check import positive
from .linear import DT
from .plant import PlatformExtras

# the plant's names and defaults (PlatformExtras): the identified values carry over as they are
CREEP_NAMES = ("creep_gain", "creep_tau", "creep_gain2", "creep_tau2", "creep_gain3", "creep_tau3")
CREEP_DEFAULTS = {n: getattr(PlatformExtras, n) for n in CREEP_NAMES}


def creep_inverse_step(cs, cp, v):
    """One sample of the inverse creep feed-forward (docs/model.md, "Creep compensation"): the
    static block's desired input w[k] such that w[k] + c[k+1] = v[k], c the identified creep
    modes (plant_step's: c_i[k+1] = c_i[k] + dt/tau_i (g_i w[k] - c_i[k])) run on this w; the
    states cs = [c1, c2, c3] advance as the plant's do. cp = (g1, tau1, g2, tau2, g3, tau3, dt);
    a mode with gain 0 ends them (as in the plant, a mode needs the one before it)."""
    g1, t1, g2, t2, g3, t3, dt = cp
    a1 = dt / t1
    num = v - (1.0 - a1) * cs[0]  # c1[k+1] = (1 - a1) c1[k] + a1 g1 w[k]: linear in w[k]
    den = 1.0 + a1 * g1
    if g2 != 0.0:
        a2 = dt / t2
        num -= (1.0 - a2) * cs[1]
        den += a2 * g2
        if g3 != 0.0:
            a3 = dt / t3
            num -= (1.0 - a3) * cs[2]
            den += a3 * g3
    w = num / den
    cs[0] += a1 * (g1 * w - cs[0])  # the plant's own update, dt / tau_i as a_i above
    if g2 != 0.0:
        cs[1] += a2 * (g2 * w - cs[1])
        if g3 != 0.0:
            cs[2] += a3 * (g3 * w - cs[2])
    return w


class CreepInverse:
    """The inverse creep feed-forward (`creep_inverse_step`, docs/model.md "Creep compensation"):
    the identified creep modes, under the plant's names, run on the controller's own desired
    static output and taken off it. Gains all 0 (the default): none, the samples unchanged."""

    def __init__(self, creep_gain=CREEP_DEFAULTS["creep_gain"],
                 creep_tau=CREEP_DEFAULTS["creep_tau"], creep_gain2=CREEP_DEFAULTS["creep_gain2"],
                 creep_tau2=CREEP_DEFAULTS["creep_tau2"],
                 creep_gain3=CREEP_DEFAULTS["creep_gain3"],
                 creep_tau3=CREEP_DEFAULTS["creep_tau3"], dt=DT):  # the plant's defaults
        values = dict(zip(CREEP_NAMES, (creep_gain, creep_tau, creep_gain2, creep_tau2,
                                        creep_gain3, creep_tau3)))
        x = PlatformExtras(**values)  # the plant's own checks: finite, tau > 0, modes in order
        self.dt = positive("dt", dt)
        self.p = tuple(float(getattr(x, n)) for n in CREEP_NAMES) + (self.dt,)
        poles = self.poles()
        if any(abs(z) >= 1.0 for z in poles):
            shown = ", ".join(f"{n} = {values[n]!r}" for n in CREEP_NAMES[0::2] if values[n])
            raise ValueError(f"parameters {shown}: the inverse creep would be unstable (pole |z| = "
                             f"{max(abs(z) for z in poles):.4f} >= 1): creep gains summing to -1 or "
                             "below cannot be inverted; set them 0 to leave creep to the feedback")
        self.s = [0.0, 0.0, 0.0]

    @property
    def active(self):
        return self.p[0] != 0.0

    def modes(self):
        """[(g_i, a_i = dt/tau_i)] of the modes the kernel runs (those before the first gain 0)."""
        out = []
        for g, tau in zip(self.p[0:6:2], self.p[1:6:2]):
            if g == 0.0:
                break
            out.append((g, self.dt / tau))
        return out

    def poles(self):
        """The inverse's poles: w (1 + z C(z)) = v with C(z) = sum a_i g_i / (z - (1 - a_i)), so
        the zeros of prod (z - p_i) + sum a_i g_i z prod_{j != i} (z - p_j), p_i = 1 - a_i."""
        m = self.modes()
        num = np.poly([1.0 - a for _, a in m])
        for i, (g, a) in enumerate(m):
            others = np.poly([1.0 - aj for j, (_, aj) in enumerate(m) if j != i])
            num = num + np.polymul([a * g, 0.0], others)
        return np.roots(num) if m else np.array([])

    def reset(self):
        self.s[:] = [0.0, 0.0, 0.0]

    def step(self, v):
        return creep_inverse_step(self.s, self.p, v) if self.active else v

    def get_state(self):
        return list(self.s)

    def set_state(self, s):
        self.s[:] = [float(x) for x in s]
