"""The paper's controllers and ours (docs/model.md, "Equations"), sample by sample.

    mode 0  icc       ICC: IBW feed-forward only                       u = IBW(r)
    mode 1  ibw_pid   IBW + PID                                        u = IBW(r + PID(r - y))
    mode 2  ipi_pid   inverse PI + PID                                 u = PI^-1(r + PID(r - y))
    mode 3  ibw_mrac  IBW + MRAC (the paper's method, eqs. 14-21)      u = IBW(kc * r)
    mode 4  rdi_pid   rate-dependent inverse + PID                     u = IBW(G^-1{r} + PID(r - y))
    mode 5  rdi_mrac  rate-dependent inverse + MRAC                    u = IBW(kc * G^-1{r})

With identified creep (creep_gain > 0) the hysteresis inverse's input v passes the inverse creep
first: IBW(v) becomes IBW(C^-1{v}), C^-1 solving w[k] + c[k+1] = v[k] with the creep modes run on
w (`creep_inverse_step`, docs/model.md "Creep compensation"); likewise PI^-1.

MRAC (MIT rule, eq. 20): ym = km*Gm{r}, e = ym - y, kc[k] = kc[k-1] + mu*tau*e[k]*ym[k], kc kept
within [kc_min, kc_max]. With the rate-dependent inverse the compensated platform is ideally the
identity, so its reference model is ym = km*r.

Kernel form (docs/model.md): `pid_step`, `mrac_step`, `rdi_step`, `creep_inverse_step` and
`controller_step` are the
per-sample equations as plain functions of floats, indexable states (the blocks' own lists here,
float64 arrays under numba) and parameter tuples; the classes hold the state and delegate.
"""
from functools import partial

import numpy as np

from ._check import finite, non_negative, positive
from .bouc_wen import IBW_DEFAULTS, InverseBoucWen, bw_step
from .linear import DT, FN_DEFAULT, ZETA_DEFAULT, LinearBlock, df2t_step
from .creep import CREEP_DEFAULTS, CreepInverse, creep_inverse_step
from .plant import AMPLIFIER
from .prandtl_ishlinskii import (PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS, PrandtlIshlinskii,
                                 pi_step)

MODES = {"icc": 0, "ibw_pid": 1, "ipi_pid": 2, "ibw_mrac": 3, "rdi_pid": 4, "rdi_mrac": 5}
MODE_NAMES = {v: k for k, v in MODES.items()}
MODE_LABELS = {"icc": "ICC", "ibw_pid": "IBW+PID", "ipi_pid": "IPI+PID", "ibw_mrac": "IBW+MRAC",
               "rdi_pid": "RDI+PID", "rdi_mrac": "RDI+MRAC"}
PID_DEFAULTS = {"kp": 0.0, "ki": 0.0, "kd": 0.0, "tf": 1e-3, "limit": 10.0}
MRAC_DEFAULTS = {"mu": 0.0, "km": 1.0, "kc0": 1.0, "kc_min": 0.5, "kc_max": 2.0}


def mode_number(mode):
    """Accept a mode as its number or its name; ValueError lists what is accepted."""
    if isinstance(mode, str):
        if mode in MODES:
            return MODES[mode]
    elif isinstance(mode, float) and mode.is_integer() and int(mode) in MODE_NAMES:
        return int(mode)
    elif isinstance(mode, int) and not isinstance(mode, bool) and mode in MODE_NAMES:
        return mode
    raise ValueError(f"parameter mode = {mode!r}: unknown; accepted: "
                     + ", ".join(f"{v} ({k})" for k, v in MODES.items()))


# ---- kernels --------------------------------------------------------------------------------
def pid_step(s, p, e):
    """One PID sample on e = r - y; s = [I, D, e_prev, saturated], p = (kp, ki, kd, tf, limit, dt).

    Backward-Euler integrator that holds while the output sits at a limit and e pushes further
    into it (saturated = +1/-1, also set by the amplifier clamp of controller_step), derivative
    through a first-order lag of time constant tf, output clamped to +-limit.
    """
    kp, ki, kd, tf, limit, dt = p
    sat = s[3]
    if not (sat > 0.0 and e > 0.0) and not (sat < 0.0 and e < 0.0):
        s[0] += ki * dt * e
    s[1] = (tf * s[1] + kd * (e - s[2])) / (tf + dt)
    s[2] = e
    out = kp * e + s[0] + s[1]
    if out > limit:
        out = limit
        s[3] = 1.0
    elif out < -limit:
        out = -limit
        s[3] = -1.0
    else:
        s[3] = 0.0
    return out


def mrac_step(s, p, x, y, adapt):
    """One MIT-rule sample (eq. 20) on the reference model's input x = Gm{r} (or r): s = [kc, ym, e],
    p = (mu, km, kc_min, kc_max, tau); ym = km*x, e = ym - y, kc adapts when adapt; returns kc."""
    mu, km, kc_min, kc_max, tau = p
    ym = km * x
    e = ym - y
    kc = s[0] + mu * tau * e * ym if adapt else s[0]
    kc = kc_max if kc > kc_max else (kc_min if kc < kc_min else kc)
    s[0] = kc
    s[1] = ym
    s[2] = e
    return kc


def rdi_step(b, a, rh, wh, r, r_next):
    """One sample of the rate-dependent inverse (LinearInverse): desired w[k] from r[k] (pushed into
    rh = [r[k], ..., r[k+1-n]]) and the preview r[k+1]; wh = [w[k-1], ..., w[k+1-n]] advances."""
    n = len(rh)
    for i in range(n - 1, 0, -1):
        rh[i] = rh[i - 1]
    rh[0] = r  # n >= 1: the block has one sample of delay
    acc = r_next
    for i in range(1, n + 1):
        acc += a[i] * rh[i - 1]
    m = len(wh)
    if m > 0:  # (the guards spare the Python path an empty loop per sample)
        for j in range(2, n + 1):
            acc -= b[j] * wh[j - 2]
    w = acc / b[1]
    if m > 1:
        for j in range(m - 1, 0, -1):
            wh[j] = wh[j - 1]
    if m > 0:
        wh[0] = w
    return w


def controller_step(mode, bw_s, bw_p, pid_s, pid_p, mrac_s, mrac_p, b, a, zm, rh, wh, pi_z, pi_r,
                    pi_w, cr_s, cr_p, u_min, u_max, r, y, r_next):
    """u[k] of the controller in `mode` from r[k], y[k] and the preview r[k+1]; returns
    (u, e, ym, kc). States advance in place: bw_s (IBW), pid_s, mrac_s, zm (Gm's DF2T state; empty
    under the rate-dependent inverse, whose reference model is ym = km*r), rh and wh (the
    rate-dependent inverse's histories), pi_z (the inverse PI's operators), cr_s (the inverse
    creep's modes; cr_p's first gain 0: none). b, a: the linear block (Gm and the inverse). The
    amplifier clamp [u_min, u_max] reports to the PID (anti-windup)."""
    # the reference model runs in every mode (ym is always on offer); kc adapts under MRAC only
    x = r if mode >= 4 else df2t_step(b, a, zm, r)
    kc = mrac_step(mrac_s, mrac_p, x, y, mode == 3 or mode == 5)
    # v: the desired static output (the hysteresis inverse's input), then the inverse creep
    if mode == 0:
        v = r
        e = r - y
    elif mode == 3:
        v = kc * r
        e = mrac_s[2]
    elif mode == 1 or mode == 2:
        e = r - y
        v = r + pid_step(pid_s, pid_p, e)
    else:
        wd = rdi_step(b, a, rh, wh, r, r_next)
        if mode == 4:
            e = r - y
            v = wd + pid_step(pid_s, pid_p, e)
        else:
            e = mrac_s[2]
            v = kc * wd
    if cr_p[0] != 0.0:  # a branch: without creep the samples are the paper's to the bit
        v = creep_inverse_step(cr_s, cr_p, v)
    u = pi_step(pi_z, pi_r, pi_w, v) if mode == 2 else bw_step(bw_s, bw_p, v)
    # the amplifier's range: report it to the PID so that its integrator does not wind up
    if u > u_max:
        u = u_max
        pid_s[3] = 1.0
    elif u < u_min:
        u = u_min
        pid_s[3] = -1.0
    return u, e, mrac_s[1], kc


# ---- classes --------------------------------------------------------------------------------
class PID:
    """Discrete PID on e = r - y (`pid_step`): backward-Euler integrator with anti-windup by
    clamping, and a derivative filtered by a first-order lag of time constant tf."""

    def __init__(self, kp=PID_DEFAULTS["kp"], ki=PID_DEFAULTS["ki"], kd=PID_DEFAULTS["kd"],
                 tf=PID_DEFAULTS["tf"], limit=PID_DEFAULTS["limit"], dt=DT):
        self.kp = finite("kp", kp)
        self.ki = finite("ki", ki)
        self.kd = finite("kd", kd)
        self.tf = positive("tf", tf)
        self.limit = positive("pid_limit", limit)
        self.dt = positive("dt", dt)
        self.p = (self.kp, self.ki, self.kd, self.tf, self.limit, self.dt)
        self.s = [0.0, 0.0, 0.0, 0.0]  # I, D, e_prev, saturated (+1 / -1 while at a limit)

    I = property(lambda self: self.s[0])
    D = property(lambda self: self.s[1])
    e_prev = property(lambda self: self.s[2])
    saturated = property(lambda self: int(self.s[3]))

    def reset(self):
        self.s[:] = [0.0, 0.0, 0.0, 0.0]

    def step(self, e):
        return pid_step(self.s, self.p, e)

    def get_state(self):
        return {"I": self.s[0], "D": self.s[1], "e_prev": self.s[2], "saturated": int(self.s[3])}

    def set_state(self, s):
        self.s[:] = [float(s["I"]), float(s["D"]), float(s["e_prev"]), float(int(s["saturated"]))]


class MRAC:
    """MIT-rule adaptive gain (eq. 20, `mrac_step`) with the reference model ym = km*Gm{r} (eq. 14)."""

    def __init__(self, mu=MRAC_DEFAULTS["mu"], km=MRAC_DEFAULTS["km"], kc0=MRAC_DEFAULTS["kc0"],
                 kc_min=MRAC_DEFAULTS["kc_min"], kc_max=MRAC_DEFAULTS["kc_max"],
                 reference_model=None, dt=DT):
        self.mu = non_negative("mu", mu)
        self.km = positive("km", km)
        self.kc_min = finite("kc_min", kc_min)
        self.kc_max = finite("kc_max", kc_max)
        if not self.kc_min < self.kc_max:
            raise ValueError(f"parameters kc_min = {kc_min!r}, kc_max = {kc_max!r}: kc_min must be < kc_max")
        self.kc0 = finite("kc0", kc0)
        if not self.kc_min <= self.kc0 <= self.kc_max:
            raise ValueError(f"parameter kc0 = {kc0!r}: must lie within [kc_min, kc_max] = "
                             f"[{kc_min!r}, {kc_max!r}]")
        self.Gm = reference_model  # None: ym = km*r
        self.tau = positive("dt", dt)
        self.p = (self.mu, self.km, self.kc_min, self.kc_max, self.tau)
        self.s = [self.kc0, 0.0, 0.0]  # kc, ym, e

    kc = property(lambda self: self.s[0])
    ym = property(lambda self: self.s[1])
    e = property(lambda self: self.s[2])

    def reset(self):
        self.s[:] = [self.kc0, 0.0, 0.0]
        if self.Gm is not None:
            self.Gm.reset()

    def step(self, r, y, adapt=True):
        """ym[k], e[k] and kc[k] from r[k], y[k]; returns kc[k] (held when adapt is False)."""
        return mrac_step(self.s, self.p, self.Gm.step(r) if self.Gm is not None else r, y, adapt)

    def get_state(self):
        return {"kc": self.s[0], "ym": self.s[1], "e": self.s[2],
                "Gm": self.Gm.get_state() if self.Gm is not None else None}

    def set_state(self, s):
        self.s[:] = [float(s["kc"]), float(s["ym"]), float(s["e"])]
        if self.Gm is not None:
            self.Gm.set_state(s["Gm"])


class LinearInverse:
    """Inverse of a linear block with one sample of delay, using one sample of preview (`rdi_step`).

    For G = (b1 z^-1 + ... + bn z^-n)/(1 + a1 z^-1 + ... + an z^-n), choosing
        w[k] = (r[k+1] + a1 r[k] + ... + an r[k+1-n] - b2 w[k-1] - ... - bn w[k+1-n]) / b1
    makes y[k+1] = r[k+1]. Stable only if G's zeros lie inside the unit circle (checked).
    """

    def __init__(self, block):
        b, a = list(block._b), list(block._a)
        if block.delay != 1:
            raise ValueError(f"rate-dependent inverse: the linear block must have exactly one sample "
                             f"of delay (has {block.delay})")
        zeros = np.roots(b[1:]) if len(b) > 2 else []
        if any(abs(z) >= 1.0 for z in zeros):
            raise ValueError("rate-dependent inverse: the linear block has a zero outside the unit "
                             "circle; its inverse would be unstable")
        self.b, self.a = b, a
        self.n = len(a) - 1
        self.r_hist = [0.0] * self.n                 # r[k], r[k-1], ..., r[k+1-n]
        self.w_hist = [0.0] * max(self.n - 1, 0)     # w[k-1], ..., w[k+1-n]
        self.reset()

    def reset(self, r0=0.0):
        # at rest: past desired outputs r0 and past inputs at the matching steady state
        self.r_hist[:] = [r0] * self.n
        self.w_hist[:] = [r0 / (sum(self.b) / sum(self.a))] * max(self.n - 1, 0)

    def step(self, r, r_next):
        """Desired w[k] from r[k] (pushed into the history) and the preview r[k+1]."""
        return rdi_step(self.b, self.a, self.r_hist, self.w_hist, r, r_next)

    def get_state(self):
        return {"r_hist": list(self.r_hist), "w_hist": list(self.w_hist)}

    def set_state(self, s):
        self.r_hist[:] = [float(x) for x in s["r_hist"]]
        self.w_hist[:] = [float(x) for x in s["w_hist"]]


class Controller:
    """All six controllers behind one step(r, y, r_next) -> u (`controller_step`); mode picks the
    structure. The blocks are fixed at construction: the kernel works on their own state lists."""

    def __init__(self, mode="ibw_mrac", ibw=None, linear=None, pi=None, pid=None, mrac=None,
                 u_min=AMPLIFIER["u_min"], u_max=AMPLIFIER["u_max"], dt=DT, creep=None):
        self.mode = mode_number(mode)
        self.ibw = ibw if ibw is not None else InverseBoucWen()
        self.linear = linear if linear is not None else LinearBlock.second_order(dt=dt)
        self.pi_inv = (pi if pi is not None
                       else PrandtlIshlinskii(PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS)).inverse()
        self.pid = pid if pid is not None else PID(dt=dt)
        rdi = self.mode in (4, 5)
        if mrac is None:
            mrac = MRAC(dt=dt)
        mrac.Gm = None if rdi else self.linear.copy()
        self.mrac = mrac
        self.lin_inv = LinearInverse(self.linear) if rdi else None
        self.creep = creep if creep is not None else CreepInverse(dt=dt)
        self.u_min = finite("u_min", u_min)
        self.u_max = finite("u_max", u_max)
        if not self.u_min < self.u_max:
            raise ValueError(f"parameters u_min = {u_min!r}, u_max = {u_max!r}: u_min must be < u_max")
        self.reset()

    @classmethod
    def from_parameters(cls, mode="ibw_mrac", d=IBW_DEFAULTS["d"], alpha=IBW_DEFAULTS["alpha"],
                        beta=IBW_DEFAULTS["beta"], gamma=IBW_DEFAULTS["gamma"], d2=0.0,
                        fn=FN_DEFAULT, zeta=ZETA_DEFAULT, pi_r=None, pi_w=None, kp=PID_DEFAULTS["kp"],
                        ki=PID_DEFAULTS["ki"], kd=PID_DEFAULTS["kd"], tf=PID_DEFAULTS["tf"],
                        pid_limit=PID_DEFAULTS["limit"], mu=MRAC_DEFAULTS["mu"],
                        km=MRAC_DEFAULTS["km"], kc0=MRAC_DEFAULTS["kc0"],
                        kc_min=MRAC_DEFAULTS["kc_min"], kc_max=MRAC_DEFAULTS["kc_max"],
                        u_min=AMPLIFIER["u_min"], u_max=AMPLIFIER["u_max"],
                        creep_gain=CREEP_DEFAULTS["creep_gain"],
                        creep_tau=CREEP_DEFAULTS["creep_tau"],
                        creep_gain2=CREEP_DEFAULTS["creep_gain2"],
                        creep_tau2=CREEP_DEFAULTS["creep_tau2"],
                        creep_gain3=CREEP_DEFAULTS["creep_gain3"],
                        creep_tau3=CREEP_DEFAULTS["creep_tau3"], dt=DT):
        """The controller from the flat parameter names the FMU uses (its variables' defaults:
        the wrapper reads them from this signature). pi_r, pi_w None: the default PI model.
        d2: the inverse's polynomial input term, u = d' r + d2 r^2 - H' (docs/model.md,
        "Asymmetry"), which compensates an identified asymmetric stage. creep_*: the identified
        creep modes under the plant's names, compensated by the inverse creep feed-forward
        (docs/model.md, "Creep compensation"; gains 0: none)."""
        pi = PrandtlIshlinskii(pi_r if pi_r is not None else PI_DEFAULT_THRESHOLDS,
                               pi_w if pi_w is not None else PI_DEFAULT_WEIGHTS)
        return cls(mode, InverseBoucWen(d, alpha, beta, gamma, d2=d2),
                   LinearBlock.second_order(fn, zeta, dt), pi,
                   PID(kp, ki, kd, tf, pid_limit, dt), MRAC(mu, km, kc0, kc_min, kc_max, dt=dt),
                   u_min, u_max, dt, CreepInverse(creep_gain, creep_tau, creep_gain2, creep_tau2,
                                                  creep_gain3, creep_tau3, dt))

    def kernel_arguments(self):
        """controller_step's arguments before (r, y, r_next): the blocks' own states and parameters."""
        lin = self.linear
        li = self.lin_inv
        return (self.mode, self.ibw.s, self.ibw.p, self.pid.s, self.pid.p, self.mrac.s,
                self.mrac.p, lin._b, lin._a, self.mrac.Gm.z if self.mrac.Gm is not None else [],
                li.r_hist if li is not None else [], li.w_hist if li is not None else [],
                self.pi_inv.z, self.pi_inv.r, self.pi_inv.w, self.creep.s, self.creep.p,
                self.u_min, self.u_max)

    def reset(self):
        self.ibw.reset()
        self.pi_inv.reset()
        self.pid.reset()
        self.mrac.reset()
        self.creep.reset()
        if self.lin_inv is not None:
            self.lin_inv.reset()
        self._step = partial(controller_step, *self.kernel_arguments())  # arguments bound, in C
        self.u = 0.0
        self.e = 0.0
        self.ym = 0.0
        self.kc = self.mrac.kc

    def step(self, r, y, r_next=None):
        """u[k] from r[k], y[k] and the preview r[k+1] (used by the rate-dependent inverse)."""
        self.u, self.e, self.ym, self.kc = out = self._step(r, y, r if r_next is None else r_next)
        return out[0]

    def get_state(self):
        return {"ibw": self.ibw.get_state(), "pi_inv": self.pi_inv.get_state(),
                "pid": self.pid.get_state(), "mrac": self.mrac.get_state(),
                "lin_inv": self.lin_inv.get_state() if self.lin_inv is not None else None,
                "creep": self.creep.get_state(), "out": [self.u, self.e, self.ym, self.kc]}

    def set_state(self, s):
        self.ibw.set_state(s["ibw"])
        self.pi_inv.set_state(s["pi_inv"])
        self.pid.set_state(s["pid"])
        self.mrac.set_state(s["mrac"])
        if self.lin_inv is not None:
            self.lin_inv.set_state(s["lin_inv"])
        self.creep.set_state(s.get("creep", [0.0, 0.0, 0.0]))  # a state saved before creep
        self.u, self.e, self.ym, self.kc = (float(x) for x in s["out"])


def simulate_closed_loop(plant, controller, r, r_next=None):
    """The fast simulator: the same step code as the FMUs, without FMI, in sampled-data order.

    Returns a dict of arrays r, y, u, w, e, ym, kc; row k is sample k.
    """
    r = np.asarray(r, dtype=float)
    n = len(r)
    rn = np.append(r[1:], r[-1]) if r_next is None else np.asarray(r_next, dtype=float)
    out = {name: np.empty(n) for name in ("y", "u", "w", "e", "ym", "kc")}
    y_, u_, w_, e_, ym_, kc_ = (out[k] for k in ("y", "u", "w", "e", "ym", "kc"))
    cstep, pstep = controller.step, plant.step
    rl, rnl = r.tolist(), rn.tolist()
    for k in range(n):
        y = plant.output()
        u = cstep(rl[k], y, rnl[k])
        y_[k] = y
        u_[k] = u
        w_[k] = pstep(u)
        e_[k] = controller.e
        ym_[k] = controller.ym
        kc_[k] = controller.kc
    out["r"] = r
    return out
