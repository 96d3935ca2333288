"""The Modelica Association's Reference FMUs (0.0.39, FMI 2.0: VanDerPol, BouncingBall,
Dahlquist, Stair), built from the shared kit's sources (tests/hosts.py) with CMake, as foreign
FMUs for the master: C FMUs that no part of this project wrote."""
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from tests.hosts import SHARED_HOSTS

SOURCE = SHARED_HOSTS / "reference-fmus-0.0.39"
MODELS = ("VanDerPol", "BouncingBall", "Dahlquist", "Stair")
CACHE = (Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pmp-cosim"
         / "reference-fmus-0.0.39")


def build(out=CACHE):
    """{model: path of its .fmu}, built once into `out` (a complete build is renamed into place,
    so concurrent sessions never see half of one); RuntimeError naming the step that failed."""
    out = Path(out)
    fmus = {m: out / f"{m}.fmu" for m in MODELS}
    if all(p.is_file() for p in fmus.values()):
        return fmus
    if not (SOURCE / "CMakeLists.txt").is_file():
        raise RuntimeError(f"{SOURCE}: no Reference FMUs sources")
    for tool in ("cmake", "make", "cc"):
        if shutil.which(tool) is None:
            raise RuntimeError(f"{tool}: not found (the Reference FMUs build with CMake and a C "
                               "compiler)")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".reference-fmus-", dir=out.parent) as tmp:
        src, build_dir = Path(tmp) / "src", Path(tmp) / "build"
        shutil.copytree(SOURCE, src)
        for path in [src, *src.rglob("*")]:  # the shared kit is read-only
            path.chmod(path.stat().st_mode | 0o200)
        steps = (["cmake", "-S", str(src), "-B", str(build_dir), "-DFMI_VERSION=2",
                  "-DCMAKE_BUILD_TYPE=Release"],
                 ["make", "-C", str(build_dir), "-j2", *MODELS])
        for cmd in steps:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            if proc.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd[:2])}: exit {proc.returncode}: "
                                   f"{(proc.stdout + proc.stderr).strip()[-300:]}")
        done = Path(tmp) / "fmus"
        done.mkdir()
        for m in MODELS:
            shutil.copy2(build_dir / "fmus" / f"{m}.fmu", done / f"{m}.fmu")
        try:
            os.replace(done, out)
        except OSError:  # another session put its build there first
            if not all(p.is_file() for p in fmus.values()):
                raise
    return fmus
