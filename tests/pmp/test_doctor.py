"""`pmp doctor`: the environment a C host needs for the pythonfmu FMUs; its printed lines, set as
they are, run PmpPlant.fmu in fmusim."""
import os
import shlex
import subprocess
import sys

from pmp.cli import main
from pmp.doctor import diagnose, find_libpython

VARS = ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")


def _exports(text):
    env = {}
    for line in text.splitlines():
        if line.startswith("export "):
            key, value = line[len("export "):].split("=", 1)
            env[key] = shlex.split(value)[0]
    return env


def test_printed_lines_run_the_plant_in_fmusim(fmusim, fmu_dir, tmp_path, capsys):
    assert main(["doctor", "--env-only", "--host-tool", str(fmusim)]) == 0
    lines = _exports(capsys.readouterr().out)
    assert sorted(lines) == sorted(VARS)
    env = {k: v for k, v in os.environ.items() if k not in VARS and not k.startswith("PYTHON")}
    env.update(lines)
    out = tmp_path / "plant.csv"
    proc = subprocess.run([str(fmusim), "--interface-type", "cs", "--stop-time", "0.1",
                           "--output-interval", "1e-4", "--output-file", str(out),
                           str(fmu_dir / "PmpPlant.fmu")], env=env, capture_output=True,
                          text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert len(out.read_text().splitlines()) == 1 + 1001  # header + t = 0 .. 0.1 s


def test_report_names_this_python(capsys):
    assert main(["doctor"]) == 0
    out = capsys.readouterr().out
    lib = find_libpython()
    assert lib is not None and lib.is_file() and f"{sys.version_info[0]}.{sys.version_info[1]}" in lib.name
    assert f"export LD_PRELOAD={lib}" in out
    assert f"export PYTHONHOME={sys.base_prefix}" in out
    assert "FAIL" not in out and out.count("ok ") >= 4


def test_a_missing_host_tool_fails_the_check(capsys):
    assert main(["doctor", "--host-tool", "no-such-fmi-tool"]) == 1
    out = capsys.readouterr().out
    assert "FAIL host tool no-such-fmi-tool: not found" in out
    assert not diagnose("no-such-fmi-tool").ok


def test_a_host_tool_that_is_no_program_fails_the_check(capsys, tmp_path):
    """`doctor --host-tool /etc/passwd` said ok (issue 20.8): a tool must be an executable
    program, a binary or a script."""
    assert main(["doctor", "--host-tool", "/etc/passwd"]) == 1
    out = capsys.readouterr().out
    assert "FAIL host tool /etc/passwd: /etc/passwd is not executable (mode 0644): not a program" \
        in out
    fake = tmp_path / "tool"
    fake.write_text("just text\n")
    fake.chmod(0o755)
    assert not diagnose(str(fake)).ok
    assert main(["doctor", "--host-tool", "/bin/sh"]) in (0, 1)
    assert "host tool /bin/sh: an executable program" in capsys.readouterr().out


def test_a_wrong_pythonhome_is_pythons_own_fatal_error_and_the_doctor_names_it(tmp_path):
    """A known limit (docs/reliability.md): with PYTHONHOME wrong the interpreter dies in its own
    start-up, before any code of pmp runs, so no message of ours can be given; Python's dump
    names PYTHONHOME first. Run with -E (which ignores it), the doctor says it is set and wrong."""
    env = {**os.environ, "PYTHONHOME": str(tmp_path / "no-python-here")}
    proc = subprocess.run([sys.executable, "-m", "pmp.cli", "doctor"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and proc.stdout == ""
    assert f"PYTHONHOME = '{tmp_path / 'no-python-here'}'" in proc.stderr.splitlines()[1]
    assert "Fatal Python error: init_fs_encoding" in proc.stderr
    proc = subprocess.run([sys.executable, "-E", "-m", "pmp.cli", "doctor"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert (f"FAIL PYTHONHOME is set in this environment to {tmp_path / 'no-python-here'}, not "
            f"this Python's base prefix {sys.base_prefix} (this one ignores it: -E)") in proc.stdout
