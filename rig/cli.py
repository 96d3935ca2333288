"""`pmp rig serve` and `pmp rig describe` (docs/rig.md).

    pmp rig serve --backend sim|replay|nidaqmx [--host 127.0.0.1] [--port 8080] [--config rig.toml]
                  [--set NAME=VALUE ...] [--parameters identified.toml] [--watchdog-ms MS]
                  [--log-dir DIR] [--duration S] [--late-burst N] [--cpu C] [--rt-priority P]
    pmp rig describe [--host H] [--port P] [--config rig.toml] -o rig.xml
"""
import argparse
import ipaddress
import socket
import sys
from pathlib import Path

from fmus.pmp_dcp import PMP_RIG_UUID, slave_description
from fmus.pmp_model.files import check_output_file, write_text_atomic

from .backends import make_backend
from .config import BACKENDS, load_config, rig_options
from .log import LogError
from .server import BackendError, RigServer, install_signal_handlers


def _say(text):
    print(f"pmp rig: {text}", file=sys.stderr, flush=True)


def serve(args):
    cfg = rig_options(args, load_config(args.config))
    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration {args.duration!r}: seconds > 0")
    if not is_loopback(cfg.host):  # DCP over UDP has no authentication: the network drives it
        risk = (f"--host {cfg.host} listens beyond this machine: anyone who can reach udp "
                f"{cfg.host}:{cfg.port} can drive the rig's output ({cfg.u_min:g}..{cfg.u_max:g} "
                "V; DCP has no authentication)")
        if not getattr(args, "allow_remote", False):
            raise ValueError(f"{risk}; serve on 127.0.0.1, or pass --allow-remote on a network "
                             "you trust")
        _say(f"warning: {risk}")
    backend = make_backend(cfg)
    try:
        server = RigServer(cfg, backend, say=_say)
    except BaseException:
        backend.close()
        raise
    arm = getattr(backend, "arm_watchdog", None)  # a hardware watchdog (or its imitation)
    if arm is not None:
        try:
            _say(arm(cfg.watchdog_ms * 1e-3, cfg.log_dir))
        except BaseException:
            server.close()
            raise
    install_signal_handlers(server)
    _say(f"serving {backend.describe()} as DCP 1.0 slave uuid {PMP_RIG_UUID} on udp "
         f"{cfg.host}:{cfg.port}; u {cfg.u_min:g}..{cfg.u_max:g} V, watchdog {cfg.watchdog_ms:g} ms, "
         f"log dir {cfg.log_dir}")
    try:
        server.serve(args.duration)
    except BackendError as exc:  # a device failing mid-run is no bad input: exit 1, after 0 V
        _say(f"error: {exc}; output 0 V, stopped")
        return 1
    except LogError as exc:  # a full log disk: no bad input either; the log named, after 0 V
        _say(f"error: {exc.filename}: {exc.strerror}; output 0 V, stopped")
        return 74  # an I/O failure during the work (files.WriteError's code)
    c = server.slave.counters
    _say(f"stopped: {server.log.runs} run(s), {c.total_dropped()} datagram(s) dropped {c.dropped or ''}, "
         f"{sum(c.nacked.values())} NACKed, {server.watchdog_fired} watchdog trip(s)")
    return 0


def is_loopback(host):
    """True if every address `host` names is a loopback one (127.0.0.0/8, ::1)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False  # the bind says what is wrong with it
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


def describe(args):
    cfg = rig_options(args, load_config(args.config))  # --host/--port over the config, checked
    xml = slave_description(cfg.host, cfg.port, u_range=(cfg.u_min, cfg.u_max),
                            description="pmp-cosim rig server: u [V] in, y [um] out, 10 kHz")
    out = Path(args.output)
    if not out.parent.exists():
        raise FileNotFoundError(f"-o {args.output}: folder {out.parent} does not exist")
    check_output_file(out)  # a folder, under a file, read-only: one line before writing
    write_text_atomic(out, xml.decode("utf-8"))
    print(f"written: {out}")
    return 0


def add_rig_parser(subparsers):
    p = subparsers.add_parser("rig", help="the rig as a DCP slave: serve it, describe it")
    sub = p.add_subparsers(dest="rig_command", required=True)
    s = sub.add_parser("serve", help="serve the rig (sim, replay or an NI DAQ) as a DCP 1.0 slave")
    s.add_argument("--backend", choices=BACKENDS, default=None, help="default: the config's, else sim")
    s.add_argument("--host", default=None, help="address to listen on (default 127.0.0.1)")
    s.add_argument("--port", type=int, default=None, help="UDP control (and DAT) port (default 8080)")
    s.add_argument("--config", default=None, help="rig.toml (see docs/rig.md)")
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a backend option: a plant parameter (sim), file/column_* (replay), a [nidaqmx] key")
    s.add_argument("--parameters", default=None, help="parameter file whose [plant] table sets the sim plant")
    s.add_argument("--watchdog-ms", dest="watchdog_ms", type=float, default=None,
                   help="master silence that stops the rig while running (default 500)")
    s.add_argument("--log-dir", dest="log_dir", default=None, help="sample log folder (default rig-logs)")
    s.add_argument("--duration", type=float, default=None, help="stop serving after S seconds")
    s.add_argument("--allow-remote", action="store_true",
                   help="serve on an address other than loopback (anyone on that network can "
                        "drive the rig: DCP has no authentication)")
    s.add_argument("--late-burst", dest="late_burst", type=int, default=None,
                   help="target mode: late samples in a row that stop the rig (0 V; default 200)")
    s.add_argument("--cpu", type=int, default=None, help="target mode: pin the loop to this CPU")
    s.add_argument("--rt-priority", dest="rt_priority", type=int, default=None,
                   help="target mode: SCHED_FIFO priority 1..99 (default 0: not asked)")
    s.set_defaults(func=serve)
    d = sub.add_parser("describe", help="write the rig's DCP slave description")
    d.add_argument("--host", default=None, help="the rig's address in the description (default 127.0.0.1)")
    d.add_argument("--port", type=int, default=None, help="its UDP control and DAT port (default 8080)")
    d.add_argument("--config", default=None, help="rig.toml: host, port and u limits from its [rig] table")
    d.add_argument("-o", "--output", required=True, help="the .xml file to write")
    d.set_defaults(func=describe)
    return p


def main(argv=None):
    parser = argparse.ArgumentParser(prog="pmp")
    add_rig_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError) as exc:  # as pmp.cli.main: bad input, named in one line
        print(f"pmp rig: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
