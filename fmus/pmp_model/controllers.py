"""The paper's controllers and ours (DESIGN.md, "Controllers"), sample by sample.

    mode 0  icc       ICC: IBW feed-forward only                       u = IBW(r)
    mode 1  ibw_pid   IBW + PID                                        u = IBW(r + PID(r - y))
    mode 2  ipi_pid   inverse PI + PID                                 u = PI^-1(r + PID(r - y))
    mode 3  ibw_mrac  IBW + MRAC (the paper's method, eqs. 14-21)      u = IBW(kc * r)
    mode 4  rdi_pid   rate-dependent inverse + PID                     u = IBW(G^-1{r} + PID(r - y))
    mode 5  rdi_mrac  rate-dependent inverse + MRAC                    u = IBW(kc * G^-1{r})

MRAC (MIT rule, eq. 20): ym = km*Gm{r}, e = ym - y, kc[k] = kc[k-1] + mu*tau*e[k]*ym[k], kc kept
within [kc_min, kc_max]. With the rate-dependent inverse the compensated platform is ideally the
identity, so its reference model is ym = km*r.
"""
import numpy as np

from ._check import finite, non_negative, positive
from .bouc_wen import IBW_DEFAULTS, InverseBoucWen
from .linear import DT, FN_DEFAULT, ZETA_DEFAULT, LinearBlock
from .prandtl_ishlinskii import PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS, PrandtlIshlinskii

MODES = {"icc": 0, "ibw_pid": 1, "ipi_pid": 2, "ibw_mrac": 3, "rdi_pid": 4, "rdi_mrac": 5}
MODE_NAMES = {v: k for k, v in MODES.items()}
MODE_LABELS = {"icc": "ICC", "ibw_pid": "IBW+PID", "ipi_pid": "IPI+PID", "ibw_mrac": "IBW+MRAC",
               "rdi_pid": "RDI+PID", "rdi_mrac": "RDI+MRAC"}


def mode_number(mode):
    """Accept a mode as its number or its name; ValueError lists what is accepted."""
    if isinstance(mode, str):
        if mode in MODES:
            return MODES[mode]
        raise ValueError(f"parameter mode = {mode!r}: unknown; accepted: "
                         + ", ".join(f"{v} ({k})" for k, v in MODES.items()))
    if isinstance(mode, float) and mode.is_integer():
        mode = int(mode)
    if isinstance(mode, int) and mode in MODE_NAMES:
        return mode
    raise ValueError(f"parameter mode = {mode!r}: unknown; accepted: "
                     + ", ".join(f"{v} ({k})" for k, v in MODES.items()))


class PID:
    """Discrete PID on e = r - y: backward-Euler integrator with anti-windup by clamping
    (the integrator holds while the output is at a limit and e pushes further into it), and a
    derivative filtered by a first-order lag of time constant tf."""

    def __init__(self, kp=0.0, ki=0.0, kd=0.0, tf=1e-3, limit=10.0, dt=DT):
        self.kp = finite("kp", kp)
        self.ki = finite("ki", ki)
        self.kd = finite("kd", kd)
        self.tf = positive("tf", tf)
        self.limit = positive("pid_limit", limit)
        self.dt = positive("dt", dt)
        self.reset()

    def reset(self):
        self.I = 0.0
        self.D = 0.0
        self.e_prev = 0.0
        self.saturated = 0  # +1 / -1 while the output sits at a limit (or the actuator does)

    def step(self, e):
        # conditional integration: no winding up further into a limit
        if not (self.saturated > 0 and e > 0.0) and not (self.saturated < 0 and e < 0.0):
            self.I += self.ki * self.dt * e
        self.D = (self.tf * self.D + self.kd * (e - self.e_prev)) / (self.tf + self.dt)
        self.e_prev = e
        out = self.kp * e + self.I + self.D
        lim = self.limit
        if out > lim:
            out, self.saturated = lim, 1
        elif out < -lim:
            out, self.saturated = -lim, -1
        else:
            self.saturated = 0
        return out

    def get_state(self):
        return {"I": self.I, "D": self.D, "e_prev": self.e_prev, "saturated": self.saturated}

    def set_state(self, s):
        self.I, self.D, self.e_prev = float(s["I"]), float(s["D"]), float(s["e_prev"])
        self.saturated = int(s["saturated"])


class MRAC:
    """MIT-rule adaptive gain (eq. 20) with the reference model ym = km*Gm{r} (eq. 14)."""

    def __init__(self, mu=0.0, km=1.0, kc0=1.0, kc_min=0.5, kc_max=2.0, reference_model=None,
                 dt=DT):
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
        self.reset()

    def reset(self):
        self.kc = self.kc0
        self.ym = 0.0
        self.e = 0.0
        if self.Gm is not None:
            self.Gm.reset()

    def step(self, r, y, adapt=True):
        """ym[k], e[k] and kc[k] from r[k], y[k]; returns kc[k] (held when adapt is False)."""
        ym = self.km * (self.Gm.step(r) if self.Gm is not None else r)
        e = ym - y
        kc = self.kc + self.mu * self.tau * e * ym if adapt else self.kc
        self.kc = self.kc_max if kc > self.kc_max else (self.kc_min if kc < self.kc_min else kc)
        self.ym, self.e = ym, e
        return self.kc

    def get_state(self):
        return {"kc": self.kc, "ym": self.ym, "e": self.e,
                "Gm": self.Gm.get_state() if self.Gm is not None else None}

    def set_state(self, s):
        self.kc, self.ym, self.e = float(s["kc"]), float(s["ym"]), float(s["e"])
        if self.Gm is not None:
            self.Gm.set_state(s["Gm"])


class LinearInverse:
    """Inverse of a linear block with one sample of delay, using one sample of preview.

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
        self.reset()

    def reset(self, r0=0.0):
        # at rest: past desired outputs r0 and past inputs at the matching steady state
        self.r_hist = [r0] * self.n            # r[k], r[k-1], ..., r[k+1-n]
        self.w_hist = [r0 / (sum(self.b) / sum(self.a))] * max(self.n - 1, 0)  # w[k-1], ...

    def step(self, r, r_next):
        """Desired w[k] from r[k] (pushed into the history) and the preview r[k+1]."""
        rh = self.r_hist
        rh.insert(0, r)
        rh.pop()
        a, b = self.a, self.b
        acc = r_next
        for i in range(1, self.n + 1):
            acc += a[i] * rh[i - 1]
        wh = self.w_hist
        for j in range(2, self.n + 1):
            acc -= b[j] * wh[j - 2]
        w = acc / b[1]
        if wh:
            wh.insert(0, w)
            wh.pop()
        return w

    def get_state(self):
        return {"r_hist": list(self.r_hist), "w_hist": list(self.w_hist)}

    def set_state(self, s):
        self.r_hist = [float(x) for x in s["r_hist"]]
        self.w_hist = [float(x) for x in s["w_hist"]]


class Controller:
    """All six controllers behind one step(r, y, r_next) -> u; mode picks the structure."""

    def __init__(self, mode="ibw_mrac", ibw=None, linear=None, pi=None, pid=None, mrac=None,
                 u_min=0.0, u_max=150.0, dt=DT):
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
        self.u_min = finite("u_min", u_min)
        self.u_max = finite("u_max", u_max)
        if not self.u_min < self.u_max:
            raise ValueError(f"parameters u_min = {u_min!r}, u_max = {u_max!r}: u_min must be < u_max")
        self.reset()

    @classmethod
    def from_parameters(cls, mode="ibw_mrac", d=IBW_DEFAULTS["d"], alpha=IBW_DEFAULTS["alpha"],
                        beta=IBW_DEFAULTS["beta"], gamma=IBW_DEFAULTS["gamma"], fn=FN_DEFAULT,
                        zeta=ZETA_DEFAULT, pi_r=None, pi_w=None, kp=0.0, ki=0.0, kd=0.0, tf=1e-3,
                        pid_limit=10.0, mu=0.0, km=1.0, kc0=1.0, kc_min=0.5, kc_max=2.0,
                        u_min=0.0, u_max=150.0, dt=DT):
        """The controller from the flat parameter names the FMU uses."""
        pi = PrandtlIshlinskii(pi_r if pi_r is not None else PI_DEFAULT_THRESHOLDS,
                               pi_w if pi_w is not None else PI_DEFAULT_WEIGHTS)
        return cls(mode, InverseBoucWen(d, alpha, beta, gamma),
                   LinearBlock.second_order(fn, zeta, dt), pi,
                   PID(kp, ki, kd, tf, pid_limit, dt), MRAC(mu, km, kc0, kc_min, kc_max, dt=dt),
                   u_min, u_max, dt)

    def reset(self):
        self.ibw.reset()
        self.pi_inv.reset()
        self.pid.reset()
        self.mrac.reset()
        if self.lin_inv is not None:
            self.lin_inv.reset()
        self.u = 0.0
        self.e = 0.0
        self.ym = 0.0
        self.kc = self.mrac.kc

    def step(self, r, y, r_next=None):
        """u[k] from r[k], y[k] and the preview r[k+1] (used by the rate-dependent inverse)."""
        mode = self.mode
        if r_next is None:
            r_next = r
        mrac = self.mrac
        # the reference model runs in every mode (ym is always on offer); kc adapts under MRAC only
        kc = mrac.step(r, y, mode == 3 or mode == 5)
        if mode == 0:
            u = self.ibw.step(r)
            e = r - y
        elif mode == 3:
            u = self.ibw.step(kc * r)
            e = mrac.e
        elif mode == 1 or mode == 2:
            e = r - y
            v = r + self.pid.step(e)
            u = self.ibw.step(v) if mode == 1 else self.pi_inv.step(v)
        else:
            wd = self.lin_inv.step(r, r_next)
            if mode == 4:
                e = r - y
                u = self.ibw.step(wd + self.pid.step(e))
            else:
                e = mrac.e
                u = self.ibw.step(kc * wd)
        # the amplifier's range: report it to the PID so that its integrator does not wind up
        if u > self.u_max:
            u = self.u_max
            self.pid.saturated = 1
        elif u < self.u_min:
            u = self.u_min
            self.pid.saturated = -1
        self.u, self.e, self.ym, self.kc = u, e, mrac.ym, kc
        return u

    def get_state(self):
        return {"ibw": self.ibw.get_state(), "pi_inv": self.pi_inv.get_state(),
                "pid": self.pid.get_state(), "mrac": self.mrac.get_state(),
                "lin_inv": self.lin_inv.get_state() if self.lin_inv is not None else None,
                "out": [self.u, self.e, self.ym, self.kc]}

    def set_state(self, s):
        self.ibw.set_state(s["ibw"])
        self.pi_inv.set_state(s["pi_inv"])
        self.pid.set_state(s["pid"])
        self.mrac.set_state(s["mrac"])
        if self.lin_inv is not None:
            self.lin_inv.set_state(s["lin_inv"])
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
