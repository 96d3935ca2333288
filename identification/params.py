"""The identification's parameter file: TOML tables of the identified values, read and written.

Layout (docs/identification.md, "Metrics and the parameter file"):

    [identification]      when, how, from which recordings
    [bouc_wen]            d, alpha, beta, gamma                 the static BW (CMTPDE)
    [linear]              fn, zeta, b, a, dt                    the linear block G
    [inverse_bouc_wen]    d, alpha, beta, gamma                 the IBW (CMTPDE)
    [prandtl_ishlinskii]  thresholds, weights                   the PI model (NNLS)
    [fit]                 every fit figure: <block>_rms_um, <block>_max_percent, ..., the
                          output-error refinement (method, costs, iterations) and G's response
    [plant], [controller] the same values under the parameter names of PmpPlant.fmu and
                          PmpController.fmu (`fmu_parameters`), for a scenario's parameter_file

The master applies only the tables named after an FMU ([plant], [controller]); [fit] is none.
Files of the older layout, with the fit figures inside the block tables, still load.
Written with the project's one TOML writer and atomic write (fmus/pmp_model/files.py).
"""
import datetime
import math
import os
import tomllib
from pathlib import Path

from fmus.pmp_model._check import shown  # numpy scalars as numbers in messages
from fmus.pmp_model.bouc_wen import check_bw_parameters
from fmus.pmp_model.creep import CREEP_NAMES
from fmus.pmp_model.files import dumps_toml, write_text_atomic
from fmus.pmp_model.linear import LinearBlock
from fmus.pmp_model.plant import RBWPlant
from fmus.pmp_model.prandtl_ishlinskii import PI_DEFAULT_THRESHOLDS, PrandtlIshlinskii

BW_NAMES = ("d", "alpha", "beta", "gamma")

# PmpController.fmu's PI operators: scalar parameters pi_r[1..N], pi_w[1..N], N the length of the
# core's default thresholds (fmus/wrappers/pmp_controller_fmu.py N_PI; a test checks the names)
CONTROLLER_PI_OPERATORS = len(PI_DEFAULT_THRESHOLDS)
FMU_TABLES = ("plant", "controller")
FIT_TABLE = "fit"

# the fit figures of each block, as they are kept in model.quality_ and, prefixed with the block's
# name, in [fit] (older files: inside the block's own table)
QUALITY_KEYS = {"bouc_wen": ("rms_um", "max_percent", "fitness"),
                "linear": ("rms_um", "max_percent"),
                "inverse_bouc_wen": ("rms_um", "max_percent", "rms_v"),
                "prandtl_ishlinskii": ("rms_um", "max_percent")}

HEADER = (
    "pmp-cosim identified parameters (identification/params.py, docs/identification.md)\n"
    "[fit]: the fit figures, first period skipped: bouc_wen_* = static BW vs y on the 1 Hz sine;\n"
    "linear_* = RBW vs y on the sweep; inverse_bouc_wen_* = BW(IBW(y)) vs y; prandtl_ishlinskii_*\n"
    "= PI vs y on the 1 Hz sine. [plant], [controller]: the values under the FMUs' names")


def fmu_tables(bw, fn, zeta, ibw, pi_thresholds, pi_weights, extended=None):
    """{"plant": {...}, "controller": {...}}: identified values under the FMUs' parameter names.

    PmpPlant.fmu: the static BW (d, alpha, beta, gamma), fn, zeta, and the extended parts the
    structure selection chose (`extended`: d2, fp1, fp2, delay, creep_*; docs/model.md).
    PmpController.fmu: the inverse BW (with its d2 where identified), fn, zeta, the PI
    operators "pi_r[i]", "pi_w[i]" (i from 1) and the identified creep modes under the plant's
    names (creep_*: its inverse creep feed-forward, docs/model.md "Creep compensation").
    """
    lin = {"fn": float(fn), "zeta": float(zeta)}
    ctrl = {**{k: float(ibw[k]) for k in BW_NAMES + (("d2",) if "d2" in ibw else ())}, **lin}
    ctrl.update({f"pi_r[{i}]": float(r) for i, r in enumerate(pi_thresholds, 1)})
    ctrl.update({f"pi_w[{i}]": float(w) for i, w in enumerate(pi_weights, 1)})
    ext = {k: (int(v) if k == "delay" else float(v)) for k, v in (extended or {}).items()}
    ctrl.update({k: v for k, v in ext.items() if k in CONTROLLER_CREEP})
    return {"plant": {**{k: float(bw[k]) for k in BW_NAMES}, **lin, **ext}, "controller": ctrl}


def fmu_parameters(model):
    """The FMU tables of a fitted (or read) identification `model` (see fmu_tables).

    ValueError if the PI fit has not exactly the controller's CONTROLLER_PI_OPERATORS operators.
    """
    n = len(model.pi_weights_)
    if n != CONTROLLER_PI_OPERATORS or len(model.pi_thresholds_) != n:
        raise ValueError(
            f"the [controller] table needs exactly {CONTROLLER_PI_OPERATORS} PI operators "
            f"(PmpController.fmu's pi_r[1..{CONTROLLER_PI_OPERATORS}], "
            f"pi_w[1..{CONTROLLER_PI_OPERATORS}]); this fit has {len(model.pi_thresholds_)} "
            f"thresholds and {n} weights (pi_thresholds)")
    return fmu_tables(model.bw_, model.fn_, model.zeta_, model.ibw_, model.pi_thresholds_,
                      model.pi_weights_, getattr(model, "extended_", None))


# ---- writing ---------------------------------------------------------------------------------
def fit_table(model):
    """[fit]: the block figures of model.quality_ prefixed with the block, then model.fit_."""
    out = {}
    for block, figures in getattr(model, "quality_", {}).items():
        out.update({f"{block}_{k}": v for k, v in figures.items()})
    out.update(getattr(model, "fit_", {}))
    return out


def to_dict(model, created=None):
    """The parameter file of a fitted model as {table: {key: value}}."""
    created = created or datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    meta = {"created": created,
            "method": "CMTPDE (BW, IBW), RLS/IV ARX(2,2,1) (linear), NNLS (PI); "
                      "see docs/identification.md"}
    for k, v in getattr(model, "sources_", {}).items():
        meta[f"{k}_recording"] = v
    lin = model.linear_
    d = {"identification": meta,
         "bouc_wen": dict(model.bw_),
         "linear": {"fn": model.fn_, "zeta": model.zeta_, "b": [float(x) for x in lin.b],
                    "a": [float(x) for x in lin.a], "dt": float(lin.dt)},
         "inverse_bouc_wen": dict(model.ibw_),
         "prandtl_ishlinskii": {"thresholds": list(model.pi_thresholds_),
                                "weights": list(model.pi_weights_)}}
    st = getattr(model, "structure_", None)
    if st is not None:  # what structure selection chose (docs/identification.md)
        d["structure"] = {"chosen": st.label, "creep_modes": st.creep,
                          "asymmetry": st.asymmetry, "order": 2 + st.poles, "delay": st.delay,
                          **getattr(model, "extended_", {})}
    fit = fit_table(model)
    if fit:
        d[FIT_TABLE] = fit
    return {**d, **fmu_parameters(model)}


def dumps(model, created=None):
    return dumps_toml(to_dict(model, created), header=HEADER)


def write(model, path, created=None):
    """Write the parameter file atomically (a reader never sees half of it), in a folder made
    if missing (files.check_output_file, run before the fit, accepts a new one); returns the path."""
    text = dumps(model, created)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text)
    return path


# ---- reading ---------------------------------------------------------------------------------
def _table(d, name, keys, source):
    if name not in d or not isinstance(d[name], dict):
        raise ValueError(f"{source}: missing table [{name}]")
    t = d[name]
    missing = [k for k in keys if k not in t]
    if missing:
        raise ValueError(f"{source}: table [{name}] lacks {', '.join(missing)}")
    return t


def _read_quality(d):
    """Fit figures from [fit] (this layout) or from the block tables (the older one)."""
    fit = d.get(FIT_TABLE) if isinstance(d.get(FIT_TABLE), dict) else {}
    quality = {}
    for block, keys in QUALITY_KEYS.items():
        old = d.get(block, {})
        q = {k: float(fit[f"{block}_{k}"]) if f"{block}_{k}" in fit else float(old[k])
             for k in keys if f"{block}_{k}" in fit or k in old}
        if q:
            quality[block] = q
    taken = {f"{b}_{k}" for b, keys in QUALITY_KEYS.items() for k in keys}
    return quality, {k: v for k, v in fit.items() if k not in taken}


def from_dict(d, into, source="<dict>"):
    """Fill the fitted attributes of `into` (an RBWIdentification) from a parameter file's tables."""
    bw = _table(d, "bouc_wen", BW_NAMES, source)
    ibw = _table(d, "inverse_bouc_wen", BW_NAMES, source)
    lin = _table(d, "linear", ("b", "a", "dt"), source)
    pi = _table(d, "prandtl_ishlinskii", ("thresholds", "weights"), source)
    try:  # the core's checks name the parameter; the file is named here
        into.bw_ = {k: float(bw[k]) for k in BW_NAMES}
        into.ibw_ = {k: float(ibw[k]) for k in BW_NAMES}
        check_bw_parameters(**into.bw_, prefix="bouc_wen.")
        check_bw_parameters(**into.ibw_, prefix="inverse_bouc_wen.")
        if "d2" in ibw:
            into.ibw_["d2"] = float(ibw["d2"])
        into.extended_ = read_extended(d.get("structure", {}))
        into.linear_ = LinearBlock(lin["b"], lin["a"], lin["dt"])
        fn, zeta = into.linear_.natural_frequency_and_damping()
        into.fn_ = float(lin.get("fn", fn))
        into.zeta_ = float(lin.get("zeta", zeta))
        PrandtlIshlinskii(pi["thresholds"], pi["weights"], prefix="prandtl_ishlinskii.")
        into.pi_thresholds_ = [float(x) for x in pi["thresholds"]]
        into.pi_weights_ = [float(x) for x in pi["weights"]]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: {exc}") from None
    into.quality_, into.fit_ = _read_quality(d)
    meta = d.get("identification", {})
    into.sources_ = {k[:-len("_recording")]: v for k, v in meta.items()
                     if k.endswith("_recording")}
    check_fmu_tables(into, d, source)
    return into


EXTENDED = ("d2", "fp1", "fp2", "delay") + CREEP_NAMES
# the creep modes [controller] repeats (PmpController's inverse creep, docs/model.md)
CONTROLLER_CREEP = CREEP_NAMES


def read_extended(table):
    """The extended plant's values of a [structure] table (none in files of the paper's class),
    checked by the core (RBWPlant.from_parameters names a bad one)."""
    if not isinstance(table, dict):
        raise ValueError("[structure] is not a table")
    ext = {k: (int(table[k]) if k == "delay" else float(table[k])) for k in EXTENDED
           if k in table}
    RBWPlant.from_parameters(**{f"{k}": v for k, v in ext.items()})
    return ext


def check_fmu_tables(model, d, source):
    """[plant] and [controller] (optional: older files lack them) must repeat the fitted
    values exactly: the FMUs get those tables, the estimator reads the others. Further names
    (other FMU parameters a user adds, e.g. noise_std) are left to the scenario loader."""
    want = fmu_tables(model.bw_, model.fn_, model.zeta_, model.ibw_, model.pi_thresholds_,
                      model.pi_weights_, getattr(model, "extended_", None))
    for name in FMU_TABLES:
        if name not in d:
            continue
        t = d[name]
        if not isinstance(t, dict):
            raise ValueError(f"{source}: [{name}] is not a table")
        for k, ref in want[name].items():
            v = t.get(k)
            if v is None and name == "controller" and k in CONTROLLER_CREEP:
                continue  # a file from before the controller took the creep: the model has it
            if v is None:
                raise ValueError(f"{source}: table [{name}] lacks {k} (the FMU would use its "
                                 "default, not the identified value)")
            same = (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and (float(v) == ref or (math.isnan(v) and math.isnan(ref))))
            if not same:
                raise ValueError(f"{source}: [{name}] {k} = {shown(v)} differs from the identified "
                                 f"value {shown(ref)} (the other tables); [{name}] is the copy for "
                                 "the FMU: change both, or remove the table")


def read(path, into):
    """Read a parameter file into `into`; ValueError naming the file for a missing, unreadable
    or broken one (the whole file: files.read_fmu_tables reads only the FMU tables' scalars)."""
    try:
        with open(path, "rb") as fh:
            d = tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: not a valid TOML parameter file ({exc})") from None
    return from_dict(d, into, source=os.fspath(path))
