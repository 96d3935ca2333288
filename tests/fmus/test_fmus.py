"""PmpPlant.fmu and PmpController.fmu through fmpy: equal to the model core, proper FMI 2.0."""
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from fmus.pmp_model import DT, MODES, Controller, RBWPlant

H = DT


def sine(f=1.0, T=1.0, amp=18.0):
    t = np.arange(int(round(T / DT)) + 1) * DT
    return amp * np.sin(2 * np.pi * f * t - np.pi / 2) + amp


def run_plant(f, u):
    y = np.empty(len(u)); w = np.empty(len(u))
    for k, uk in enumerate(u):
        y[k] = f.get("y")[0]
        f.set(u=uk)
        f.s.doStep(k * H, H)
        w[k] = f.get("w")[0]
    return y, w


def test_both_fmus_validate(fmu_dir):
    for name in ("PmpPlant", "PmpController"):
        assert validate_fmu(str(fmu_dir / f"{name}.fmu")) == []


def test_model_description_declares_units_structure_and_state(fmu_dir):
    root = ET.fromstring(zipfile.ZipFile(fmu_dir / "PmpPlant.fmu").read("modelDescription.xml"))
    units = {sv.get("name"): sv.find("Real").get("unit") for sv in root.iter("ScalarVariable")
             if sv.find("Real") is not None}
    assert units["u"] == "V" and units["y"] == "um" and units["fn"] == "Hz" and units["beta"] == "1/V"
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"
    names = [sv.get("name") for sv in root.iter("ScalarVariable")]
    deps = {names[int(u.get("index")) - 1]: u.get("dependencies")
            for u in root.find("ModelStructure/Outputs")}
    assert deps["y"] == "" and deps["w"] == str(names.index("u") + 1)
    assert len(root.find("ModelStructure/InitialUnknowns")) == 2
    starts = {sv.get("name"): sv.find("Real").get("start") for sv in root.iter("ScalarVariable")
              if sv.find("Real") is not None}
    assert float(starts["d"]) == 1.0988 and float(starts["gamma"]) == -0.2077


def test_plant_fmu_equals_model_core_over_1s_sine(fmu_dir, open_fmu):
    u = 18 * np.sin(2 * np.pi * np.arange(10000) * DT + 1.5 * np.pi) + 18
    f = open_fmu(fmu_dir / "PmpPlant.fmu").init(noise_std=0.01, noise_seed=3)
    y_fmu, w_fmu = run_plant(f, u)
    y_lib, w_lib = RBWPlant.from_parameters(noise_std=0.01, noise_seed=3).simulate(u)
    assert np.max(np.abs(y_fmu - y_lib)) < 1e-12
    assert np.max(np.abs(w_fmu - w_lib)) < 1e-12
    assert np.ptp(y_lib) > 35


def test_extended_plant_fmu_equals_model_core(fmu_dir, open_fmu):
    """Asymmetry, extra poles, delay and three creep modes are FMU parameters (docs/model.md)."""
    ext = dict(d2=0.004, fp1=2500.0, fp2=6000.0, delay=3, creep_gain=0.03, creep_tau=0.05,
               creep_gain2=0.02, creep_tau2=0.01, creep_gain3=0.01, creep_tau3=0.002,
               noise_std=0.005, noise_seed=2)
    u = 18 * np.sin(2 * np.pi * np.arange(3000) * DT * 20 + 1.5 * np.pi) + 18
    y_fmu, w_fmu = run_plant(open_fmu(fmu_dir / "PmpPlant.fmu", "x").init(**ext), u)
    y_lib, w_lib = RBWPlant.from_parameters(**ext).simulate(u)
    assert np.max(np.abs(y_fmu - y_lib)) < 1e-12 and np.max(np.abs(w_fmu - w_lib)) < 1e-12
    y_sym, _ = RBWPlant.from_parameters(noise_std=0.005, noise_seed=2).simulate(u)
    assert np.max(np.abs(y_lib - y_sym)) > 1.0  # the parts are really on


@pytest.mark.parametrize("mode", sorted(MODES.values()))
def test_controller_fmu_equals_model_core_over_1s_sine(fmu_dir, open_fmu, mode):
    r = sine(1.0, 1.0)
    y_meas = 0.98 * np.roll(r, 3) + 0.05 * np.sin(np.arange(len(r)))  # any measured signal
    params = dict(mode=mode, kp=0.3, ki=300.0, kd=1e-4, mu=0.05)
    c = open_fmu(fmu_dir / "PmpController.fmu", f"c{mode}").init(**params)
    lib = Controller.from_parameters(**params)
    out = np.empty((len(r) - 1, 4)); ref = np.empty_like(out)
    for k in range(len(r) - 1):
        c.set(r=r[k], y=y_meas[k], r_next=r[k + 1])
        c.s.doStep(k * H, H)
        out[k] = c.get("u", "ym", "kc", "e")
        ref[k] = [lib.step(r[k], y_meas[k], r[k + 1]), lib.ym, lib.kc, lib.e]
    assert np.max(np.abs(out - ref)) < 1e-12
    assert np.ptp(out[:, 0]) > 10


def test_closed_loop_state_save_restore_repeats_exactly(fmu_dir, open_fmu):
    r = sine(20.0, 1.0)
    p = open_fmu(fmu_dir / "PmpPlant.fmu", "p").init(noise_std=0.02, noise_seed=11, creep_gain=0.02)
    c = open_fmu(fmu_dir / "PmpController.fmu", "c").init(mode=MODES["rdi_mrac"], mu=0.05)

    def run(k0, k1):
        rec = []
        for k in range(k0, k1):
            y = p.get("y")[0]
            c.set(r=r[k], y=y, r_next=r[k + 1]); c.s.doStep(k * H, H)
            u, kc = c.get("u", "kc")
            p.set(u=u); p.s.doStep(k * H, H)
            rec.append((y, u, kc))
        return np.array(rec)

    run(0, 5000)
    sp, sc = p.s.getFMUstate(), c.s.getFMUstate()
    # and through serialisation, as a tool that stores the state in a file would
    bp = p.s.serializeFMUstate(sp)
    first = run(5000, 10000)
    p.s.setFMUstate(sp); c.s.setFMUstate(sc)
    second = run(5000, 10000)
    assert np.array_equal(first, second)
    p.s.setFMUstate(p.s.deSerializeFMUstate(bp)); c.s.setFMUstate(sc)
    third = run(5000, 10000)
    assert np.array_equal(first, third)
    assert np.ptp(first[:, 2]) > 0  # kc moved: the adaptive state was really carried


def test_reset_returns_to_start_state(fmu_dir, open_fmu):
    u = 18 * np.sin(2 * np.pi * 5 * np.arange(2000) * DT + 1.5 * np.pi) + 18
    f = open_fmu(fmu_dir / "PmpPlant.fmu").init(alpha=-0.4)
    first = run_plant(f, u)
    f.s.reset()
    assert f.get("y", "w", "alpha") == [0.0, 0.0, -0.5257]  # start values again
    f.init(alpha=-0.4)
    second = run_plant(f, u)
    assert np.array_equal(first[0], second[0]) and np.array_equal(first[1], second[1])


def test_two_instances_in_one_process_are_independent(fmu_dir, open_fmu):
    u = 18 * np.sin(2 * np.pi * 10 * np.arange(3000) * DT + 1.5 * np.pi) + 18
    a = open_fmu(fmu_dir / "PmpPlant.fmu", "a").init()
    b = open_fmu(fmu_dir / "PmpPlant.fmu", "b").init(d=1.2, fn=800.0)
    ya, yb = [], []
    for k, uk in enumerate(u):  # interleaved, with different inputs
        a.set(u=uk); a.s.doStep(k * H, H); ya.append(a.get("y")[0])
        b.set(u=0.5 * uk); b.s.doStep(k * H, H); yb.append(b.get("y")[0])
    ref_a = RBWPlant().simulate(u)[0]
    ref_b = RBWPlant.from_parameters(d=1.2, fn=800.0).simulate(0.5 * u)[0]
    assert np.max(np.abs(np.array(ya[:-1]) - ref_a[1:])) < 1e-12
    assert np.max(np.abs(np.array(yb[:-1]) - ref_b[1:])) < 1e-12


def test_communication_step_of_whole_samples_is_subdivided(fmu_dir, open_fmu):
    f = open_fmu(fmu_dir / "PmpPlant.fmu").init()
    f.set(u=20.0)
    f.s.doStep(0.0, 10 * H)
    lib = RBWPlant()
    for _ in range(10):
        lib.step(20.0)
    assert abs(f.get("y")[0] - lib.output()) < 1e-12
    with pytest.raises(FMICallException) as exc:
        f.s.doStep(10 * H, 0.5 * H)
    assert "whole number" in " ".join(m for _, m in f.messages)


PLANT_BAD = [
    (dict(beta=0.1, gamma=-0.2), "beta"), (dict(fn=0.0), "fn"), (dict(fn=-3.0), "fn"),
    (dict(zeta=0.0), "zeta"), (dict(d=float("nan")), "d"), (dict(alpha=float("inf")), "alpha"),
    (dict(u_min=100.0, u_max=50.0), "u_min"), (dict(noise_std=-0.1), "noise_std"),
]
CONTROLLER_BAD = [
    (dict(mode=9), "mode"), (dict(beta=0.1, gamma=0.15), "beta"), (dict(fn=0.0), "fn"),
    (dict(zeta=float("nan")), "zeta"), (dict(u_min=10.0, u_max=0.0), "u_min"),
    (dict(mu=float("inf")), "mu"),
]


@pytest.mark.parametrize("name,params,key", [("PmpPlant", p, k) for p, k in PLANT_BAD]
                         + [("PmpController", p, k) for p, k in CONTROLLER_BAD])
def test_bad_parameter_fails_initialisation_with_a_message_naming_it(fmu_dir, open_fmu, name, params, key):
    f = open_fmu(fmu_dir / f"{name}.fmu")
    with pytest.raises(FMICallException) as exc:
        f.init(**params)
    # pythonfmu turns any Python exception into fmi2Fatal (its handle_py_exception); the error
    # message is logged first with fmi2Error and names the parameter
    assert exc.value.status >= 3
    errors = [m for status, m in f.messages if status == 3]
    assert errors and any(f"parameter {key} " in m or f"parameters {key} " in m for m in errors), f.messages
    f.close = lambda: None  # the instance is gone after fmi2Fatal
