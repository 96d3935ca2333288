"""`pmp doctor [--host-tool NAME]`: can another FMI tool run the project's FMUs here?

The FMUs are pythonfmu FMUs: their binary is linked against no libpython and runs the wrapper
script in whatever Python the host process holds. A Python host (fmpy, the master) holds one
already; a C host (fmusim, OMSimulator, Simulink, ...) must be given one:
- LD_PRELOAD: the shared libpython of a Python whose minor version the FMUs' packages fit
  (this Python's: for a pyenv or venv Python, the shared library of its base installation);
- PYTHONHOME: that Python's base prefix, so the embedded interpreter finds its standard library
  whatever the host's own path (needed as soon as the libpython is not the system one);
- PYTHONPATH: the folders holding numpy and scipy for that Python (the model core imports them;
  pythonfmu itself ships inside the FMU's resources).

The doctor finds these for the Python it runs in, checks each (the library exists and is of this
Python's version, numpy/scipy import in a fresh interpreter given exactly those lines) and prints
the lines to set. Exit status 0 when every check passed, 1 otherwise (docs/export.md).
"""
from __future__ import annotations

import ctypes.util
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
from dataclasses import dataclass, field
from pathlib import Path

PACKAGES = ("numpy", "scipy")


@dataclass
class Report:
    env: dict = field(default_factory=dict)  # the lines to set, in order
    checks: list = field(default_factory=list)  # (ok, text)

    def check(self, ok, text):
        self.checks.append((bool(ok), text))
        return ok

    @property
    def ok(self):
        return all(ok for ok, _ in self.checks)


def find_libpython():
    """The shared libpython of this Python's base installation, or None (a static build)."""
    names = [sysconfig.get_config_var(k) for k in ("INSTSONAME", "LDLIBRARY")]
    names = [n for n in names if n and (".so" in n or n.endswith(".dylib"))]
    dirs = [sysconfig.get_config_var("LIBDIR"), os.path.join(sys.base_prefix, "lib"),
            sysconfig.get_config_var("LIBPL")]
    multiarch = sysconfig.get_config_var("MULTIARCH")
    if multiarch:
        dirs.append(f"/usr/lib/{multiarch}")
    for d in filter(None, dirs):
        for n in names:
            p = Path(d) / n
            if p.is_file():
                return p.resolve()
    found = ctypes.util.find_library(f"python{sys.version_info[0]}.{sys.version_info[1]}")
    return Path(found) if found and Path(found).is_file() else None


def package_dirs(packages=PACKAGES):
    """{package: the folder to put on PYTHONPATH (its parent)} for this Python."""
    out = {}
    for name in packages:
        try:
            mod = __import__(name)
        except ImportError:
            out[name] = None
            continue
        out[name] = Path(mod.__file__).resolve().parent.parent
    return out


def probe(env: dict, executable=None) -> tuple[bool, str]:
    """Import the packages in a fresh interpreter of the base installation given only `env`
    (plus PATH): what an embedded interpreter in a host with those lines sees."""
    exe = executable or getattr(sys, "_base_executable", None) or sys.executable
    code = ("import sys, numpy, scipy; print(sys.version.split()[0], numpy.__version__, "
            "scipy.__version__, sys.prefix)")
    clean = {"PATH": os.environ.get("PATH", "/usr/bin:/bin")}
    clean.update({k: v for k, v in env.items() if k != "LD_PRELOAD"})
    try:
        done = subprocess.run([exe, "-s", "-c", code], env=clean, capture_output=True,
                              text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as e:
        return False, f"{exe}: {e}"
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return False, last
    return True, done.stdout.strip()


def diagnose(host_tool=None) -> Report:
    rep = Report()
    v = f"{sys.version_info[0]}.{sys.version_info[1]}"
    lib = find_libpython()
    missing = ("not found: this Python is a static build; rebuild it shared (pyenv: "
               "PYTHON_CONFIGURE_OPTS=--enable-shared pyenv install) or use a system python")
    if rep.check(lib is not None, f"libpython{v} (shared) of {sys.base_prefix}: "
                 f"{lib or missing}"):
        rep.check(v in lib.name, f"its version matches this Python ({sys.version.split()[0]})")
        rep.env["LD_PRELOAD"] = str(lib)
    rep.env["PYTHONHOME"] = sys.base_prefix
    dirs = package_dirs()
    for name, d in dirs.items():
        rep.check(d is not None, f"{name} for this Python: {d or 'not installed'}")
    rep.env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(str(d) for d in dirs.values() if d))
    ok, text = probe(rep.env)
    rep.check(ok, f"numpy and scipy import with these lines (Python, numpy, scipy, prefix): {text}")
    if host_tool:
        _check_tool(rep, host_tool)
    _check_own_home(rep)
    return rep


def _check_own_home(rep):
    """PYTHONHOME left set in the shell (an `eval` of the lines above outside a subshell): a
    Python it does not fit dies in its own start-up, before any of its code runs (`Fatal Python
    error: init_fs_encoding ... No module named 'encodings'`); nothing of pmp can say so then."""
    home = os.environ.get("PYTHONHOME")
    if home is None:
        return
    fits = os.path.realpath(home) == os.path.realpath(sys.base_prefix)
    rep.check(fits, f"PYTHONHOME is set in this environment to {home}"
              + (": this Python's base prefix, but every other Python started from here takes "
                 "its standard library from there too" if fits else
                 f", not this Python's base prefix {sys.base_prefix}"
                 + (" (this one ignores it: -E)" if sys.flags.ignore_environment else ""))
              + "; a Python it does not fit dies at start with `Fatal Python error: "
              "init_fs_encoding`: set it in the FMI tool's environment only (a subshell)")


def _check_tool(rep, name):
    """The tool must be found; a tool linked against a libpython of its own gets that one."""
    path = shutil.which(name) or (name if os.path.isfile(name) else None)
    if not rep.check(path is not None, f"host tool {name}: {path or 'not found on PATH'}"):
        return
    why = _not_a_program(path)
    if not rep.check(why is None, f"host tool {name}: {why}" if why else
                     f"host tool {name}: an executable program"):
        return
    ldd = shutil.which("ldd")
    if ldd:
        out = subprocess.run([ldd, path], capture_output=True, text=True, timeout=30).stdout
        own = {line.split()[0] for line in out.splitlines() if "libpython" in line}
        preload = Path(rep.env.get("LD_PRELOAD", "")).name
        rep.check(own <= {preload}, f"host tool links {', '.join(sorted(own))} itself: the FMUs "
                  f"get that one, not {preload}" if own - {preload} else
                  "host tool links no other libpython (the preloaded one serves the FMUs)")


def _not_a_program(path):
    """Why `path` is no program an FMI tool could be (None if it is one): it must be executable
    and start as one (an ELF binary, or a script's #!)."""
    if not os.access(path, os.X_OK):
        return f"{path} is not executable (mode {os.stat(path).st_mode & 0o777:04o}): not a program"
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        return f"{path}: cannot read it ({e.strerror})"
    if head != b"\x7fELF" and not head.startswith(b"#!"):
        return f"{path} is neither a binary (ELF) nor a script (#!): not a program"
    return None


def env_lines(env: dict):
    return [f"export {k}={shlex.quote(v)}" for k, v in env.items()]


def example(host_tool):
    name = Path(host_tool).name if host_tool else ""
    if name == "fmusim":
        return (f"{host_tool} --interface-type cs --stop-time 0.1 --output-interval 1e-4 "
                "--output-file out.csv PmpPlant.fmu")
    return None


def _doctor(args):
    rep = diagnose(args.host_tool)
    if not args.env_only:
        for ok, text in rep.checks:
            print(f"{'ok  ' if ok else 'FAIL'} {text}")
        print("\n# set these in the environment of the tool that runs the FMUs:")
    for line in env_lines(rep.env):
        print(line)
    cmd = example(args.host_tool)
    if cmd and not args.env_only:
        print(f"# then, e.g.:\n{cmd}")
    return 0 if rep.ok else 1


def add_doctor_parser(subparsers):
    p = subparsers.add_parser(
        "doctor", help="check this environment for running the FMUs in another FMI tool",
        description="Find and check what a C host needs to run the project's pythonfmu FMUs "
                    "(libpython to preload, PYTHONHOME, numpy/scipy on PYTHONPATH) and print "
                    "the exact environment lines. Exit 0 when every check passed, else 1.")
    p.add_argument("--host-tool", metavar="NAME", default=None,
                   help="the tool that will run the FMUs (name on PATH or path), e.g. fmusim")
    p.add_argument("--env-only", action="store_true",
                   help="print only the `export NAME=value` lines (for eval in a shell)")
    p.set_defaults(func=_doctor)
    return p
