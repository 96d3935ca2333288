"""The identification of a stage outside the paper's model class (docs/identification.md,
"Structure selection"): the first Bouc-Wen fit (CMTPDE, as the paper), then structure
selection over the extended plant's parts with stable output-error fits (structure.py), the
adequacy report (adequacy.py), and an inverse that carries the identified asymmetry.

`fit_extended(model, sine, head, sweep, seeds)` fills the estimator's attributes: bw_, extended_
(the optional parts' PmpPlant values), fn_, zeta_, linear_, structure_, candidates_,
linear_candidates_, adequacy_, fit_ (method, costs, bounds hit).
"""
import numpy as np

from fmus.pmp_model.bouc_wen import InverseBoucWen
from fmus.pmp_model.linear import LinearBlock

from . import adequacy, plantsim, structure
from .fitness import PARAMETER_NAMES
from .outputs import bw_output
from .params import EXTENDED

METHOD = ("structure selection (held-out output error over creep/asymmetry/order/delay), "
          "scipy.optimize.least_squares (trf) of every parameter of the chosen structure jointly")


def fit_extended(model, sine, head, sweep, seeds, fit_bouc_wen, wide=None):
    """Structure selection after the first BW fit; see the module docstring (fit_bouc_wen:
    fit.py's, which imports this module). wide: the wide chirp's Recording or None; given, it
    is a third record of every output-error fit and the linear stage's record (the sweep's
    otherwise): it is the one that covers the resonance."""
    model._say(f"Bouc-Wen fit (CMTPDE, {len(head.u)} samples), no linear block")
    res = fit_bouc_wen(head.u, head.y, linear=None, bounds=model.bw_bounds, rng=seeds[0],
                       **model._de())
    model.bw_result_ = res
    records = [(r.u, r.y) for r in (sine, sweep, wide) if r is not None]
    u_lin, y_lin = records[-1]
    rows, final, lin_rows = structure.select(records, res.x, bw_output(res.params, u_lin), y_lin,
                                             model.bw_bounds, sine.dt, model._say)
    st = final["structure"]
    values = st.values(final["x"], final["names"])
    model.structure_ = st
    model.candidates_ = [candidate_row(r) for r in rows]
    model.linear_candidates_ = [{k: r[k] for k in ("poles", "delay", "held_out_rms_um",
                                                   "estimation_rms_um")} for r in lin_rows]
    model.bw_ = {k: values[k] for k in PARAMETER_NAMES}
    model.extended_ = {k: values[k] for k in EXTENDED if k in values}
    model.fn_, model.zeta_ = values["fn"], values["zeta"]
    model.linear_ = LinearBlock.plant(values["fn"], values["zeta"], values.get("fp1", 0.0),
                                      values.get("fp2", 0.0), st.delay, sine.dt)
    model.rounds_ = [{"bouc_wen": res.params, "fitness": float(res.fun), "nfev": int(res.nfev)}]
    model.fit_.update({"method": METHOD, "structure": st.label,
                       "cost_before_um": final["cost_before_um"], "cost_after_um": final["rms_um"],
                       "held_out_rms_um": final["held_out_rms_um"], "nfev": final["nfev"]})
    for r in rows:
        if r is not final and structure.pinned(r):
            model._say(f"candidate '{r['structure'].label}' ended on a bound of "
                       f"{', '.join(r['at_bound'])}: not chosen")
    if final["at_bound"]:
        model.warnings_.append(
            f"the chosen structure ({st.label}) ended on a bound of "
            f"{', '.join(final['at_bound'])}: that part is not supported by the data; the "
            "adequacy report says what is missing")
    sims = [plantsim.simulate(values, u, sine.dt) for u, _ in records[:2]]
    model.adequacy_ = adequacy.report(sine.y, sims[0] - sine.y, sims[1] - sweep.y, sine.u)
    model.fit_.update({"noise_um": model.adequacy_["noise_um"],
                       "residual_rms_um": model.adequacy_["residual_rms_um"],
                       "residual_to_noise": model.adequacy_["ratio"]})
    return model


def candidate_row(r):
    st = r["structure"]
    return {"structure": st.label, "creep": st.creep, "asymmetry": st.asymmetry,
            "order": 2 + st.poles, "delay": st.delay, "n_parameters": r["n_parameters"],
            "estimation_rms_um": r["estimation_rms_um"], "held_out_rms_um": r["held_out_rms_um"],
            "at_bound": list(r["at_bound"])}


def inverse_asymmetry(ibw, r, u):
    """(d', d2') of the inverse u = d' r + d2' r^2 - H'(r) by linear least squares, H' from the
    fitted (alpha', beta', gamma') over the inverse's input r (the smoothed measured y): the
    two enter linearly, H' does not depend on them (docs/model.md, "Asymmetry")."""
    r = np.asarray(r, float)
    H = -InverseBoucWen(0.0, ibw["alpha"], ibw["beta"], ibw["gamma"], v0=float(r[0])).simulate(r)
    A = np.column_stack([r, r * r])
    (d, d2), *_ = np.linalg.lstsq(A, np.asarray(u, float) + H, rcond=None)
    return float(d), float(d2)
