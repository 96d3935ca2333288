"""`pmp rig describe` and `pmp rig serve` on the command line: one-line errors, exit 2."""
import subprocess
import sys
from xml.etree import ElementTree as ET

from pmp.cli import main, make_parser
from rig.backends import make_backend
from rig.config import load_config, rig_options
from rig.server import RigServer

from .conftest import ROOT, free_port


def test_describe_writes_the_slave_description(tmp_path, capsys):
    out = tmp_path / "rig.xml"
    assert main(["rig", "describe", "--host", "127.0.0.1", "--port", "9123", "-o", str(out)]) == 0
    root = ET.parse(out).getroot()
    assert root.get("dcpMajorVersion") == "1" and root.find("OpMode/NonRealTime") is not None
    assert root.find("OpMode/SoftRealTime") is not None
    res = root.find("TimeRes/Resolution")
    assert (res.get("numerator"), res.get("denominator")) == ("1", "10000")
    assert root.find("TransportProtocols/UDP_IPv4/Control").attrib == {"host": "127.0.0.1", "port": "9123"}
    assert root.find("TransportProtocols/UDP_IPv4/DAT_input_output/AvailablePort").get("port") == "9123"
    var = {v.get("name"): v for v in root.iter("Variable")}
    assert var["u"].find("Input/Float64").get("unit") == "V" and var["y"].find("Output/Float64").get("unit") == "um"


def run_serve(*args):
    return subprocess.run([sys.executable, "-m", "pmp.cli", "rig", "serve", "--duration", "0.5", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)


def test_serve_errors_are_one_line_exit_2(tmp_path):
    (tmp_path / "f").write_text("a file, not a folder")
    for args, fragment in ((["--set", "noise=1"], "sim parameter 'noise' is unknown"),
                           (["--port", "0"], "rig.port = 0"),
                           (["--config", str(tmp_path / "none.toml")], "no such file"),
                           (["--backend", "nidaqmx"], "nidaqmx"),
                           (["--host", ""], "rig.host = '': an address to listen on"),
                           (["--log-dir", str(tmp_path / "f" / "logs")], "f/logs: cannot make the log folder")):
        p = run_serve("--log-dir", str(tmp_path / "logs"), *args)
        assert p.returncode == 2, (args, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in p.stderr


def test_serve_refuses_a_port_in_use(tmp_path):
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", free_port()))
        p = run_serve("--port", str(s.getsockname()[1]), "--log-dir", str(tmp_path / "logs"))
    assert p.returncode == 2 and "cannot listen on udp 127.0.0.1" in p.stderr


def test_describe_into_a_folder_is_one_line_exit_2(tmp_path, capsys):
    assert main(["rig", "describe", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"pmp rig: error: {tmp_path}: is a folder; an output file is expected"]
    assert not list(tmp_path.iterdir()), "no temp file left behind"


def test_serve_listens_on_loopback_unless_told(tmp_path):
    args = make_parser().parse_args(["rig", "serve", "--port", str(free_port()), "--log-dir", str(tmp_path)])
    cfg = rig_options(args, load_config(args.config))
    server = RigServer(cfg, make_backend(cfg))
    try:
        assert server.sock.getsockname() == ("127.0.0.1", args.port)
    finally:
        server.close()


def test_describe_errors_name_the_option(tmp_path, capsys):
    assert main(["rig", "describe", "--port", "0", "-o", str(tmp_path / "rig.xml")]) == 2
    assert capsys.readouterr().err.strip() == "pmp rig: error: command line: rig.port = 0: a whole number 1..65535"


def test_a_host_beyond_loopback_needs_allow_remote_and_is_warned_of(tmp_path):
    """--host 0.0.0.0 serves an unauthenticated rig to the network (issue 20.4): refused in one
    line unless --allow-remote, and then a warning naming the risk."""
    from rig.cli import is_loopback
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.1.2.3")
    port = str(free_port())
    p = run_serve("--host", "0.0.0.0", "--port", port, "--log-dir", str(tmp_path / "logs"))
    assert p.returncode == 2 and "Traceback" not in p.stderr
    line = p.stderr.strip()
    assert line.count("\n") == 0 and "--host 0.0.0.0 listens beyond this machine" in line
    assert "(0..150 V; DCP has no authentication)" in line and "--allow-remote" in line
    assert not (tmp_path / "logs").exists()  # refused before anything started
    p = run_serve("--host", "0.0.0.0", "--port", port, "--allow-remote", "--log-dir",
                  str(tmp_path / "logs"))
    assert p.returncode == 0, p.stderr
    assert "pmp rig: warning: --host 0.0.0.0 listens beyond this machine" in p.stderr
