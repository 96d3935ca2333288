"""`pmp export SCENARIO -o Loop.fmu | loop.ssp | DIR/OspSystemStructure.xml`: a scenario's closed
loop for other FMI tools.

The loop is the scenario's FMUs, connections and parameter values plus its reference as a small
FMU of its own (PmpReference, `pmp.reference_source`, built with pythonfmu from the master's
samples), so neither export needs an input file:

- `.fmu`: one FMI 2.0 co-simulation FMU, fmpy's maintained container (`fmpy.container_fmu`, its
  Rust binary: no master of ours in C). Every component is stepped with the scenario's step at
  the container's own time, then every connection is copied: Jacobi order (docs/export.md).
- `.ssp`: an SSP 1.0 package (SystemStructure.ssd, resources/*.fmu) written by `cosim.ssp`.
- `OspSystemStructure.xml`: the OSP system structure libcosim reads natively (`cosim.osp`), with
  the FMUs copied beside it.

All three equal `pmp run` of the scenario with algorithm = "jacobi" (tests/pmp/test_export.py).
"""
from __future__ import annotations

import dataclasses
import shutil
import tempfile
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import attrs  # fmpy's model variables are attrs classes (attrs.evolve copies one)
from fmpy import read_model_description
from fmpy.container_fmu.cli import create_container_fmu
from fmpy.container_fmu.config import Component, Configuration, Connection
from fmpy.model_description import (CoSimulation, DefaultExperiment, ModelDescription,
                                    ModelVariable, Unit, Unknown)

from cosim import osp, ssp
from cosim.plan import Plan
from cosim.scenario import Scenario, default_build_dir
from fmus import pythonfmu_patch
from fmus.build import CORE, GLUE, _rewrite_zip, _wrapper_module
from fmus.pmp_model.files import atomic_open, check_output_file

REFERENCE_INSTANCE = "reference_source"  # "reference" is reserved for the master's own signal
REFERENCE_SCRIPT = Path(__file__).with_name("reference_source.py")
SUFFIXES = (".fmu", ".ssp")  # and osp.FILENAME, by its name
CONTAINER_TYPES = {"Real": "Float64", "Integer": "Int32"}


@dataclass
class Loop:
    """The exported loop: components (instance -> FMU file), connections ("a.y", "b.u") and the
    values every component gets (instance -> {variable: value})."""
    scenario: Scenario
    components: dict = field(default_factory=dict)
    connections: list = field(default_factory=list)
    parameters: dict = field(default_factory=dict)


def jacobi(sc: Scenario) -> Scenario:
    """The scenario as the exported loop runs it: every FMU reads the previous step's outputs."""
    return dataclasses.replace(sc, algorithm="jacobi")


def build_reference_fmu(sc: Scenario, out_dir: Path) -> Path:
    """PmpReference.fmu playing the master's samples r[0..N] (first line: the step size)."""
    # pythonfmu's builder: only an export needs it (and it is heavy to import)
    from pythonfmu.builder import FmuBuilder

    r = Plan(sc).reference_samples()
    # pythonfmu imports the script here, and the script the glue: put the glue (and the core) on
    # sys.path as the FMU will have them, else a fresh `pmp export` (FMUs cached) fails
    _wrapper_module(GLUE)
    with tempfile.TemporaryDirectory(prefix="pmp_export_") as tmp:
        samples = Path(tmp) / "reference.txt"
        samples.write_text("\n".join(repr(float(x)) for x in [sc.step_size, *r]) + "\n",
                           encoding="ascii")
        # the script calls the glue (which imports the core): shipped as in fmus/build.py
        core = shutil.copytree(CORE, Path(tmp) / "pmp_model",
                               ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        fmu = Path(FmuBuilder.build_FMU(REFERENCE_SCRIPT, dest=out_dir,
                                        project_files=[samples, core, GLUE]))
    # pythonfmu 0.7.0's Linux library patched as the project's FMUs are (fmus.pythonfmu_patch:
    # no use-after-free at the host's exit), so a C host running the loop exits 0
    _rewrite_zip(fmu, {"binaries/linux64/PmpReference.so": pythonfmu_patch.patch})
    return fmu


def loop_of(sc: Scenario, work_dir: Path) -> Loop:
    """The scenario's parts; the reference FMU is built into work_dir."""
    loop = Loop(jacobi(sc))
    if sc.reference is not None:
        loop.components[REFERENCE_INSTANCE] = build_reference_fmu(sc, work_dir)
        loop.connections += [(f"{REFERENCE_INSTANCE}.r", t) for t in sc.reference.targets]
        loop.connections += [(f"{REFERENCE_INSTANCE}.r_next", t) for t in sc.reference.ahead]
    for f in sc.fmus:
        loop.components[f.name] = Path(f.path)
        loop.parameters[f.name] = dict(f.parameters)
    loop.connections += [(c.source, c.target) for c in sc.connections]
    return loop


# --- the container FMU ----------------------------------------------------------------------------
def _literal(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    # float(): a numpy float is a float too, and its repr is np.float64(...) (numpy 2)
    return repr(float(value)) if isinstance(value, float) else str(value)


def _container_variables(loop: Loop, models):
    """(container variable, instance, component variable) for every parameter (start = the
    scenario's value, else the FMU's), every unconnected input and every output."""
    driven = {t for _, t in loop.connections}
    out = []
    for inst, md in models.items():
        given = loop.parameters.get(inst, {})
        for v in md.modelVariables:
            name = f"{inst}.{v.name}"
            if v.type not in ("Real", "Integer", "Boolean", "String") or name in driven:
                continue
            if v.causality in ("parameter", "input"):
                start = given.get(v.name, v.start)
                cv = ModelVariable(name=name, type=v.type, causality=v.causality,
                                   variability=v.variability, description=v.description,
                                   start=None if start is None else _literal(start))
            elif v.causality == "output":
                cv = ModelVariable(name=name, type=v.type, causality="output",
                                   variability=v.variability, initial="calculated",
                                   description=v.description)
            else:
                continue
            cv.unit = getattr(v, "unit", None)
            out.append((cv, inst, v))
    return out


def write_container(loop: Loop, out: Path, model_name: str) -> Path:
    """The loop as one co-simulation FMU (fmpy.container_fmu)."""

    sc = loop.scenario
    models = {i: read_model_description(str(p)) for i, p in loop.components.items()}
    comps = {i: Component(name=i, filename=Path(p), modelDescription=models[i])
             for i, p in loop.components.items()}
    var = {i: {v.name: v for v in md.modelVariables} for i, md in models.items()}
    mapped = _container_variables(loop, models)
    time = ModelVariable(name="time", type="Real", causality="independent",
                         variability="continuous")
    units = {}
    for m in models.values():  # every unit the components define, once (by name)
        units.update({u.name: u for u in m.unitDefinitions})
    used = {cv.unit for cv, _, _ in mapped if cv.unit}
    units.update({n: Unit(name=n) for n in used - set(units)})
    md = ModelDescription(
        fmiVersion="2.0", unitDefinitions=list(units.values()), modelName=model_name, description=f"{sc.name}: the closed loop "
        "(Jacobi) as one FMU, exported by pmp-cosim", generationTool="pmp-cosim (pmp export)",
        instantiationToken="{" + str(uuid.uuid5(uuid.NAMESPACE_URL, sc.name + sc.text)) + "}",
        defaultExperiment=DefaultExperiment(startTime="0.0", stopTime=repr(sc.duration),
                                            stepSize=repr(sc.step_size)),
        coSimulation=CoSimulation(modelIdentifier="container_fmu",
                                  canHandleVariableCommunicationStepSize=True,
                                  fixedInternalStepSize=sc.step_size),
        # the container's value reference i + 1 is its variable i: time must come first
        modelVariables=[time] + [cv for cv, _, _ in mapped])
    # ModelStructure (FMI 2.0 sec. 2.2.8, fmusim checks it): the outputs are the components'
    # values after the last container step, so none depends on a container input
    outs = [cv for cv, _, _ in mapped if cv.causality == "output"]
    md.outputs = [Unknown(variable=cv, dependencies=[]) for cv in outs]
    md.initialUnknowns = [Unknown(variable=cv, dependencies=[]) for cv in outs]
    connections = []
    for src, dst in loop.connections:
        (a, x), (b, y) = src.split(".", 1), dst.split(".", 1)
        # fmpy 0.3.32 writes a connection's type as the model description says ("Real"), which
        # its own container binary rejects: it reads FMI 3 names (Float64, Int32)
        start, end = (attrs.evolve(v, type=CONTAINER_TYPES.get(v.type, v.type))
                      for v in (var[a][x], var[b][y]))
        connections.append(Connection(comps[a], [start], comps[b], [end]))
    config = Configuration(parallelDoStep=False, modelDescription=md,
                           components=list(comps.values()), connections=connections,
                           variableMappings={cv: [(comps[i], v)] for cv, i, v in mapped})
    with tempfile.TemporaryDirectory(prefix="pmp_container_") as tmp:
        unzip = Path(tmp) / "unzip"
        unzip.mkdir()
        create_container_fmu(config, unzip, Path(tmp) / "Container.fmu")
        _zip_folder(unzip, out)
    return out


def _zip_folder(folder: Path, out: Path):
    """Zip the unpacked container again without the stray Container.zip fmpy's make_archive
    leaves inside the folder it archives; atomic (atomic_open: no half FMU, even on Ctrl-C)."""
    with atomic_open(out, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(folder.rglob("*")):
            if p.is_file() and p.name != "Container.zip":
                z.write(p, p.relative_to(folder).as_posix())


# --- the command ----------------------------------------------------------------------------------
def check_out(out) -> Path:
    """-o: a writable .fmu or .ssp file, or a file named OspSystemStructure.xml (ValueError, one
    line); pmp/cli.py checks it before building any FMU."""
    out = Path(out)
    if out.suffix.lower() not in SUFFIXES and out.name != osp.FILENAME:
        raise ValueError(f"{out}: -o must end in .fmu (one container FMU) or .ssp (SSP 1.0), or "
                         f"be DIR/{osp.FILENAME} (the OSP system structure, FMUs beside it)")
    return check_output_file(out)


def write_osp(loop: Loop, out: Path) -> Path:
    """OspSystemStructure.xml with the loop's FMUs copied beside it; each file is written beside
    its place and renamed (atomic_open), the XML last, so it never names an FMU not yet there."""
    for path in dict.fromkeys(Path(p) for p in loop.components.values()):
        with atomic_open(out.parent / path.name, "wb") as f, open(path, "rb") as src:
            shutil.copyfileobj(src, f)
    xml = osp.system_structure(loop.scenario, loop.components, loop.connections,
                               loop.parameters)
    with atomic_open(out, "wb") as f:
        f.write(xml)
    return out


def export(scenario_path, out, build_dir=None, duration=None) -> Path:
    """Export a scenario file to `out` (.fmu: container; .ssp: SSP 1.0 package;
    OspSystemStructure.xml: the OSP system structure, FMUs beside it); `duration` (s) replaces
    the scenario's (the reference is sampled for exactly that run)."""
    out = check_out(out)
    # `pmp export` builds the project FMUs the scenario names first (pmp/cli.py's _with_fmus)
    sc = Scenario.load(scenario_path, build_dir=default_build_dir(build_dir))
    if duration is not None:
        sc = sc.with_duration(duration)
    with tempfile.TemporaryDirectory(prefix="pmp_export_") as tmp:
        loop = loop_of(sc, Path(tmp))
        out.parent.mkdir(parents=True, exist_ok=True)  # check_output_file accepts a new folder
        return write(loop, out)


def write(loop: Loop, out: Path) -> Path:
    """The loop in the format `out` names (check_out has accepted it)."""
    if out.name == osp.FILENAME:
        return write_osp(loop, out)
    if out.suffix.lower() == ".fmu":
        return write_container(loop, out, out.stem)
    return ssp.write_ssp(out, loop.scenario, loop.components, loop.connections, loop.parameters)


def _export(args):
    path = export(args.scenario, args.out, args.build_dir, args.duration)
    print(f"written: {path}")
    return 0


def add_export_parser(subparsers):
    p = subparsers.add_parser(
        "export", help="a scenario's closed loop as one FMU (.fmu), an SSP package (.ssp) or "
                       "an OSP system structure (OspSystemStructure.xml)",
        description="Pack a scenario (its FMUs, connections, parameter values and reference) "
                    "into one FMI 2.0 co-simulation FMU (fmpy's container), an SSP 1.0 "
                    "package, or libcosim's OSP system structure with the FMUs beside it; all "
                    "run the loop in Jacobi order (docs/export.md).")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (TOML)")
    p.add_argument("-o", "--out", metavar="FILE", required=True,
                   help="file to write: Loop.fmu (container FMU), loop.ssp (SSP 1.0) or "
                        "DIR/OspSystemStructure.xml (OSP, the FMUs written into DIR)")
    p.add_argument("--duration", metavar="S", type=float, default=None,
                   help="run length in seconds (default: the scenario's); the reference FMU "
                        "holds its last sample beyond it")
    p.add_argument("--build-dir", metavar="DIR", default=None,
                   help="folder of the project FMUs (default: $PMP_BUILD_DIR, else the cache)")
    p.set_defaults(func=_export)
    return p
