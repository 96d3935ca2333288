"""`pmp pipeline`: the whole paper from one command, on the virtual platform as the rig.

1. record: the rig (PmpPlant.fmu with 10 nm sensor noise, any parameter changed by --rig) is
   driven through the master by the identification sine u = 18 sin(2 pi t + 1.5 pi) + 18 V (3 s)
   and by a 1..100 Hz swept sine (5 s); the recordings are written as CSV (t, u, y);
2. identify: BW by CMTPDE, the linear block by RLS, IBW by CMTPDE, PI by NNLS (params.toml);
3. build the controllers from the result: IBW, linear block and PI in the controller FMU, and
   the feedback gains by the same tuning procedure (pmp.tuning), now on the identified model;
4. compare: Tables 1-3, Fig. 15 and robustness with the rig as the platform, the identified model
   in Table 1 and the identified controllers everywhere.
"""
import sys
from pathlib import Path


def _rig_scenario(kind_lines, duration, rig):
    params = {"noise_std": 0.01, "noise_seed": 5, **rig}
    body = "\n".join(f"{k} = {v!r}" for k, v in params.items())
    return f'''name = "rig_recording"
duration = {duration}
record = ["plant.u", "plant.y"]

[[fmu]]
name = "plant"
path = "PmpPlant.fmu"
[fmu.parameters]
{body}

[reference]
{kind_lines}
to = "plant.u"
'''


def record(out_dir, build_dir, rig):
    """The two excitation recordings from the rig, as CSV files t, u, y; returns their paths."""
    from cosim import Scenario, run
    from fmus.pmp_model.recording import write_csv
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = {
        "sine_1hz": ('kind = "sine"\namplitude = 18.0\nfrequency = 1.0', 3.0),
        "sweep_1_100hz": ('kind = "chirp"\namplitude = 18.0\nfrequency = 1.0\nfrequency_end = 100.0', 5.0),
    }
    paths = []
    for name, (ref, dur) in runs.items():
        sc = Scenario.from_text(_rig_scenario(ref, dur, rig), source=f"<pipeline {name}>",
                                base_dir=".", build_dir=build_dir, default_name=name)
        res = run(sc, progress=False)
        path = out_dir / f"{name}.csv"
        tmp = path.with_suffix(".csv.tmp")
        write_csv(tmp, res.t, res.signals["plant.u"], res.signals["plant.y"])
        tmp.replace(path)
        paths.append(path)
    return paths


def controller_parameters(ident):
    """FMU parameters of PmpController from a fitted identification."""
    p = {f"controller.{k}": v for k, v in ident.ibw_.items()}
    p["controller.fn"], p["controller.zeta"] = ident.fn_, ident.zeta_
    for i, (r, w) in enumerate(zip(ident.pi_thresholds_, ident.pi_weights_), start=1):
        p[f"controller.pi_r[{i}]"], p[f"controller.pi_w[{i}]"] = float(r), float(w)
    return p


def pipeline(out_dir="pipeline", build_dir="build/fmus", rig=None, as_json=False, stream=sys.stdout):
    from identification.fit import identify
    from pmp.paper import Comparison, ensure_fmus, report
    from pmp.tuning import tune_all, write_gains

    rig = rig or {}
    out = Path(out_dir)
    ensure_fmus(build_dir)
    print(f"1/4 recording the rig's excitation responses ({', '.join(f'{k}={v}' for k, v in rig.items()) or 'default rig'}) ...", file=stream)
    sine, sweep = record(out / "recordings", build_dir, rig)
    print("2/4 identifying ...", file=stream)
    ident = identify(sine, sweep)
    ident.write(out / "params.toml")
    print(ident.summary(), file=stream)
    print("3/4 tuning the feedback gains on the identified model ...", file=stream)
    ctrl = controller_parameters(ident)
    model = {"d": ident.bw_["d"], "alpha": ident.bw_["alpha"], "beta": ident.bw_["beta"],
             "gamma": ident.bw_["gamma"], "fn": ident.fn_, "zeta": ident.zeta_}
    ctrl_core = {k.split(".", 1)[1]: v for k, v in ctrl.items() if "[" not in k}
    ctrl_core["pi_r"] = [float(x) for x in ident.pi_thresholds_]
    ctrl_core["pi_w"] = [float(x) for x in ident.pi_weights_]
    gains = tune_all(plant_params=model, controller_params=ctrl_core)
    write_gains(gains, out / "gains.toml", note="(tuned on the identified model by pmp pipeline)")
    print("4/4 comparing on the rig ...", file=stream)
    params = {**ctrl, **{f"model.{k}": v for k, v in model.items()},
              **{f"platform.{k}": v for k, v in rig.items()}, **{f"plant.{k}": v for k, v in rig.items()}}
    cmp = Comparison(build_dir, parameters=params,
                     gains={m: {k: v for k, v in g.items() if not k.startswith("tuning")}
                            for m, g in gains.items()}).run_all()
    report(cmp, out, as_json, stream, also_written=(out / "params.toml", out / "gains.toml"))
    return cmp


def _assignment(text):
    name, sep, value = text.partition("=")
    if not sep:
        raise ValueError(f"--rig {text!r}: expected NAME=VALUE (a PmpPlant parameter)")
    try:
        v = float(value)
    except ValueError:
        raise ValueError(f"--rig {text!r}: {value!r} is not a number") from None
    return name.strip(), int(v) if name.strip() == "noise_seed" else v


def add_pipeline_arguments(p):
    p.add_argument("-o", "--out", default="pipeline", help="output folder (default pipeline/)")
    p.add_argument("--build-dir", default="build/fmus")
    p.add_argument("--rig", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the virtual rig, e.g. --rig d=1.15 --rig fn=1200")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=lambda a: pipeline(a.out, a.build_dir, dict(map(_assignment, a.rig)),
                                           a.json) and 0)
