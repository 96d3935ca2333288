"""Build the project's FMUs with pythonfmu and complete their model descriptions.

Each FMU carries the model core (`fmus/pmp_model`, as the top-level package `pmp_model`) and the
FMI glue in its resources: on the host it needs Python with numpy and scipy, nothing of this
project. pythonfmu writes neither units nor ModelStructure dependencies nor InitialUnknowns
(FMI-NOTES: issue #131); `complete_model_description` adds them from the scripts' own `SPECS` and
`DEPENDENCIES`, so `fmpy validate` reports no problem.
"""
import hashlib
import importlib
import json
import os
import shutil
import sys
import tempfile
import zipfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from xml.etree import ElementTree as ET

from . import pythonfmu_patch, start_values
from .pmp_model import MODES
from .pmp_model.files import atomic_open, check_output_dir

HERE = Path(__file__).resolve().parent
CORE = HERE / "pmp_model"
WRAPPERS = HERE / "wrappers"
GLUE = WRAPPERS / "pmp_fmi_glue.py"

# name -> (script, build options). Script module names are unique (pythonfmu issue #228).
FMUS = {
    "PmpPlant": (WRAPPERS / "pmp_plant_fmu.py", {"canHandleVariableCommunicationStepSize": True}),
    "PmpController": (WRAPPERS / "pmp_controller_fmu.py",
                      {"canHandleVariableCommunicationStepSize": False}),
    "PmpDaq": (WRAPPERS / "pmp_daq_fmu.py", {"canHandleVariableCommunicationStepSize": True}),
    # a bridge to hardware cannot restore an earlier state of the rig: it declares none
    "PmpBridge": (WRAPPERS / "pmp_bridge_fmu.py", {"canHandleVariableCommunicationStepSize": True,
                                                   "canGetAndSetFMUstate": False,
                                                   "canSerializeFMUstate": False}),
}
# packages an FMU ships beside the model core: the DCP codec is the bridge's alone (docs/rig.md)
EXTRA_PACKAGES = {"PmpBridge": ("pmp_dcp",)}

# Unit definitions in SI base-unit exponents (FMI 2.0 section 2.2.2). "um" is the ASCII spelling
# Modelica and most FMI tools use for micrometre.
UNITS = {
    "V": dict(kg=1, m=2, s=-3, A=-1),
    "um": dict(m=1, factor=1e-6),
    "s": dict(s=1),
    "Hz": dict(s=-1),
    "1": dict(),
    "1/s": dict(s=-1),
    "1/V": dict(kg=-1, m=-2, s=3, A=1),
    "um/V": dict(kg=-1, m=-1, s=3, A=1, factor=1e-6),
    "V/um": dict(kg=1, m=1, s=-3, A=-1, factor=1e6),
    "1/um": dict(m=-1, factor=1e6),
    "1/(um2.s)": dict(m=-2, s=-1, factor=1e12),
    "um/V2": dict(kg=-2, m=-3, s=6, A=2, factor=1e-6),
    "V/um2": dict(kg=1, s=-3, A=-1, factor=1e12),
}


# min/max written into the model description (FMI 2.0 2.2.7; cosim.ranges warns from them): the
# bounds the model core itself enforces (docs/model.md), not tighter; max of mode = the last mode
_NONNEG = {n: (0, None) for n in ("fn", "zeta", "beta")}
RANGES = {
    "PmpPlant": {**_NONNEG, **{n: (0, None) for n in ("noise_std", "adc_lsb", "gain_drift_time",
                                                      "creep_tau", "creep_tau2", "creep_tau3",
                                                      "disturbance_time", "fp1", "fp2")},
                 "delay": (0, 3)},
    "PmpController": {**_NONNEG, "mode": (0, max(MODES.values())),
                      **{n: (0, None) for n in ("tf", "pid_limit", "mu", "km")}},
}


def _wrapper_module(script):
    """Import a wrapper script the way the FMU will (pmp_model and the glue as top-level)."""
    for p in (str(HERE), str(WRAPPERS)):
        if p not in sys.path:
            sys.path.insert(0, p)
    return importlib.import_module(Path(script).stem)


def xs_double(value):
    """A number as an FMI 2.0 attribute (xs:double): repr, but INF/-INF for the infinities (XML
    Schema's spelling: repr's 'inf' is not a valid xs:double, and fmpy's validation refuses it)."""
    if isinstance(value, float) and value in (float("inf"), float("-inf")):
        return "INF" if value > 0 else "-INF"
    return repr(value)


def _add_unit_definitions(root, used_units):
    """UnitDefinitions for the units used, right after CoSimulation (the schema fixes the order of
    elements)."""
    units_el = ET.Element("UnitDefinitions")
    for u in used_units:
        unit_el = ET.SubElement(units_el, "Unit", name=u)
        base = UNITS[u]
        if base:
            ET.SubElement(unit_el, "BaseUnit", {k: repr(v) if k == "factor" else str(v)
                                                for k, v in base.items()})
    cs_pos = [i for i, c in enumerate(root) if c.tag == "CoSimulation"][0]
    root.insert(cs_pos + 1, units_el)


def complete_model_description(xml_bytes, specs, dependencies, starts=None, ranges=None):
    """Units, UnitDefinitions, ModelStructure/Outputs dependencies and InitialUnknowns; `starts`
    ({name: value}, fmus/start_values.py) replace the start values pythonfmu read; `ranges`
    ({name: (min, max)}, None for no bound) add min/max."""
    root = ET.fromstring(xml_bytes)
    for sv in root.find("ModelVariables").findall("ScalarVariable"):
        if sv.get("name") in (starts or {}):
            sv[0].set("start", xs_double(starts[sv.get("name")]))
        for attr, bound in zip(("min", "max"), (ranges or {}).get(sv.get("name"), ())):
            if bound is not None:
                sv[0].set(attr, xs_double(bound))
    spec_by_name = {s.name: s for s in specs}
    variables = root.find("ModelVariables")
    index = {}
    used_units = []
    for i, sv in enumerate(variables.findall("ScalarVariable"), start=1):
        name = sv.get("name")
        index[name] = i
        spec = spec_by_name.get(name)
        real = sv.find("Real")
        if spec is not None and spec.unit and real is not None:
            real.set("unit", spec.unit)
            if spec.unit not in used_units:
                used_units.append(spec.unit)
    unknown = sorted(set(used_units) - set(UNITS))
    if unknown:
        raise ValueError(f"units without a definition in fmus/build.py UNITS: {unknown}")

    _add_unit_definitions(root, used_units)
    old = root.find("ModelStructure")
    if old is not None:
        root.remove(old)
    ms = ET.SubElement(root, "ModelStructure")
    outputs = [s.name for s in specs if s.causality == "output"]
    missing = set(outputs) ^ set(dependencies)
    if missing:
        raise ValueError(f"DEPENDENCIES and the outputs differ: {sorted(missing)}")
    outs = ET.SubElement(ms, "Outputs")
    for name in outputs:
        deps = " ".join(str(index[d]) for d in dependencies[name])
        attrib = {"index": str(index[name]), "dependencies": deps}
        if deps:
            attrib["dependenciesKind"] = " ".join("dependent" for _ in dependencies[name])
        ET.SubElement(outs, "Unknown", attrib)
    # every output is initial="calculated" (the default), so each is an initial unknown; it
    # depends on the parameters and inputs that are known at initialisation: say so
    # by omitting "dependencies" (FMI 2.0: depends on all of them)
    inits = ET.SubElement(ms, "InitialUnknowns")
    for name in outputs:
        ET.SubElement(inits, "Unknown", index=str(index[name]))
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _rewrite_zip(fmu_path, replace, dest=None):
    """Write the FMU with the members of `replace` ({name: function(old bytes) -> new bytes}) to
    dest (default: over itself) in one step (files.atomic_open): no half-written FMU is left."""
    with zipfile.ZipFile(fmu_path) as zin, atomic_open(dest or fmu_path) as fh, \
            zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            zout.writestr(item, replace[item.filename](data) if item.filename in replace else data)


def _patch_library(data):
    try:
        return pythonfmu_patch.patch(data)
    except pythonfmu_patch.UnknownBinary as exc:
        print(f"warning: fmus/pythonfmu_patch.py: {exc}: the FMU's Linux library is left as "
              "pythonfmu built it (it may crash its host at exit)", file=sys.stderr)
        return data


def build_fmu(name, out_dir=None, starts=None):
    """Build one FMU of FMUS into out_dir (default: default_build_dir()) with the start values
    `starts` ({parameter: value}) baked in; returns its path."""
    from pythonfmu.builder import FmuBuilder  # only a build needs pythonfmu's builder

    script, options = FMUS[name]
    module = _wrapper_module(script)
    out_dir = Path(out_dir) if out_dir else default_build_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="pmp_build_") as tmp:
        # copy the core (and the DCP codec, only PmpBridge's) without caches: sources only
        packages = [Path(tmp) / p for p in ("pmp_model",) + EXTRA_PACKAGES.get(name, ())]
        for package in packages:
            shutil.copytree(HERE / package.name, package,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        baked = Path(tmp) / _wrapper_module(GLUE).START_VALUES_FILE
        baked.write_text(json.dumps(starts or {}), encoding="utf-8")
        state = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}  # the model's own state
        # built in the temporary folder: out_dir only ever holds a completed FMU (an interrupted
        # build left pythonfmu's raw one there, newer than the sources, which ensure_fmus took
        # for built)
        raw = FmuBuilder.build_FMU(script, dest=tmp, project_files=packages + [GLUE, baked],
                                   **{**state, **options})
        fmu = out_dir / Path(raw).name
        # the model description completed, and pythonfmu 0.7.0's Linux library patched so that
        # the host does not crash at exit (fmus/pythonfmu_patch.py; docs/fmi-hosts.md, "Unload")
        _rewrite_zip(raw, {
            "modelDescription.xml":
                lambda xml: complete_model_description(xml, module.SPECS, module.DEPENDENCIES,
                                                       starts, RANGES.get(name)),
            f"binaries/linux64/{name}.so": _patch_library,
        }, fmu)
    return fmu


def build_all(out_dir=None, names=None, parameters=None, gains=None, mode=None):
    """Build every FMU (or those named), with the start values of fmus/start_values.py (the
    frozen gains; a parameter file's FMU tables when `parameters` names one; a gains file's
    gains, of the controller `mode` if given, when `gains` names one); {name: path}."""
    names = list(names or FMUS)
    kinds = {n: {s.name: s.kind for s in _wrapper_module(FMUS[n][0]).SPECS
                 if s.causality == "parameter"} for n in names}
    starts = start_values.start_values(names, kinds, parameters, gains, mode)
    return {n: build_fmu(n, out_dir, starts[n]) for n in names}


# ---- the one build folder ---------------------------------------------------------------------
def _sources():
    """What an FMU is made of: every .py under fmus/ (the shipped packages, the wrapper scripts
    and this file) and the frozen gains baked into PmpController (fmus/start_values.py)."""
    return sorted(HERE.rglob("*.py")) + [p for p in [start_values.GAINS_FILE] if p.exists()]


def sources_digest():
    """SHA-256 (hex) of the sources (_sources), names and contents."""
    h = hashlib.sha256()
    for p in _sources():
        h.update(p.relative_to(HERE.parent).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def package_version():
    """The installed pmp-cosim version (pyproject.toml)."""
    try:
        return version("pmp-cosim")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "0+unknown"


def default_build_dir():
    """Where the FMUs are built and looked for: $PMP_BUILD_DIR, else a cache folder in the user's
    home keyed by the package version and the sources' digest,
    ~/.cache/pmp-cosim/fmus-<version>-<digest[:12]> ($XDG_CACHE_HOME in place of ~/.cache).
    It never depends on the current folder."""
    env = os.environ.get("PMP_BUILD_DIR")
    if env:
        return Path(env).expanduser().absolute()
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    key = f"fmus-{package_version()}-{sources_digest()[:12]}"
    return Path(cache).expanduser().absolute() / "pmp-cosim" / key


def ensure_fmus(names=None, build_dir=None, quiet=False):
    """Build those of the FMUs `names` (default: all of FMUS) that are missing from build_dir
    (default: default_build_dir()) or older than their sources; returns the build folder.
    Only the FMUs named are built: a command builds what it runs and nothing else."""
    build_dir = Path(build_dir) if build_dir else default_build_dir()
    names = list(FMUS if names is None else names)
    unknown = [n for n in names if n not in FMUS]
    if unknown:
        raise ValueError(f"unknown FMU {unknown[0]!r}; accepted: {', '.join(FMUS)}")
    newest = max(p.stat().st_mtime for p in _sources())
    stale = [n for n in names if not (build_dir / f"{n}.fmu").exists()
             or (build_dir / f"{n}.fmu").stat().st_mtime < newest]
    if stale:
        check_output_dir(build_dir)  # a file or an unwritable place: one line before any build
        if not quiet:
            print(f"building {', '.join(stale)} into {build_dir} ...", file=sys.stderr, flush=True)
        build_all(build_dir, stale)
    return build_dir
