"""A stage's identified model, for the workflow after `pmp identify` (docs/pipeline.md): the
tuning inputs, the stability check before any closed-loop run, and the controller FMU baked for
the stage.

The identified values are identification's `fmu_parameters()` tables, whatever the model's
structure: every entry of [plant] is the identified model (PmpPlant's, RBWPlant.from_parameters
names), every entry of [controller] the controller's (PmpController's; the PI operators as
pi_r[i], pi_w[i]). Nothing here names a model parameter, so a new one flows through untouched.
"""
from fmus.build import build_all
from fmus.start_values import core_arguments
from pmp.stability import TEST_SECONDS, loop_figures, unstable
from pmp.tuning import MAX_EVALUATIONS, gains_only, tune_all


def read_identified(path):
    """The fitted identification of a parameter file (`pmp identify`'s); ValueError in one line
    naming the file."""
    from identification import load_parameters  # numba: loaded only when a stage is read
    return load_parameters(path)


def tuning_inputs(ident):
    """(plant, controller) parameters for pmp.tuning and the stability check: the identified
    model as RBWPlant.from_parameters takes it, the controller as Controller.from_parameters."""
    tables = ident.fmu_parameters()
    return dict(tables["plant"]), core_arguments(tables["controller"])


def controller_parameters(ident):
    """PmpController's FMU parameters ("controller.<name>") from a fitted identification."""
    return {f"controller.{k}": v for k, v in ident.fmu_parameters()["controller"].items()}


def tune_identified(path, max_evaluations=MAX_EVALUATIONS):
    """pmp.tuning.tune_all (the one procedure) on the identified model of a parameter file, no
    loop accepted that tracks the comparison's references worse than ICC there (against_icc)."""
    model, ctrl = tuning_inputs(read_identified(path))
    return tune_all(plant_params=model, controller_params=ctrl, max_evaluations=max_evaluations,
                    against_icc=True)


def check_loops(gains, model, ctrl):
    """{mode: (loop's RMS, ICC's RMS) [um]} of each tuned controller on the identified model
    (pmp.stability's test tone, no noise); ValueError in one line naming the first whose loop
    is unstable there (a limit cycle: stability.unstable), before any run on the plant."""
    out = {}
    for mode, values in gains_only(gains).items():
        rms, base = loop_figures({**ctrl, **values, "mode": mode}, model)
        if unstable(rms, base):
            shown = ", ".join(f"{k} = {v:g}" for k, v in values.items())
            raise ValueError(f"{mode} ({shown}): the loop tuned on the identified model is "
                             f"unstable on it (r - y RMS {rms:.2f} um on a 23 Hz test tone of "
                             f"{TEST_SECONDS:g} s, {base:.2f} um without feedback); nothing was "
                             "run on the plant: retune (pmp tune --parameters FILE) or "
                             "re-identify")
        out[mode] = (rms, base)
    return out


def bake_controller(out_dir, parameter_file, gains_file=None, mode=None):
    """PmpController.fmu for the stage into out_dir: the identified inverse, model and PI
    weights of the parameter file's [controller] table as start values, and the gains of
    `gains_file` (of the controller `mode`, if given) over the frozen ones; its path."""
    return build_all(out_dir, ["PmpController"], parameters=parameter_file, gains=gains_file,
                     mode=mode)["PmpController"]
