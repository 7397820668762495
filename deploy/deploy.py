"""deploy/up, down, swap, status, systemd and extras: the INS's processes under supervisord.

Each service runs as its own process, supervised by supervisord (restarted
when it dies, logs in ``<run dir>/logs``).  The run dir is ``.run`` in the
checkout, or ``$INS_RUN_DIR``.  A profile (``deploy/profiles/NAME.toml``)
names the services to start and configures each of them in its own table;
the generated config (profile plus command-line choices) is written to
``<run dir>/config.toml`` and handed to every service with ``--config``.

Navigators (``dr`` and ``smoother``) always start with ``--standby``: a
navigator stays silent until its core is ready, then claims the nav key
(``shared.navigator``).  The profile's navigator is started by ``up``; the
other one is defined but not started, and ``swap nav NAME`` starts it, waits
until it publishes ``nav``, then stops the old one.

Who may write (``shared/security.py``): a profile's ``[security]`` table
(``auth``, ``role``, ``credentials_dir``, ``tls_dir``, ``tls_mutual``,
``hmi_operators``) and ``--credentials DIR``, ``--tls DIR``, ``--mtls`` make
``up`` generate the bus users (once, kept in the credentials folder: the run
dir's ``credentials/`` unless named), the routers' ACL and the HMI's
operators, and put the paths in the generated config's ``[bus]`` and
``[hmi]`` tables.  ``certs DIR --host H...`` makes the TLS certificates.
A profile with ``requires_uplink`` (the ground station) runs its own router,
which connects to the vehicle's (``--uplink ENDPOINT``).

``extras PROFILE`` prints the pyproject extras the profile's services need
beyond the base install (``services.profile_extras``), comma-separated.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import time
import xmlrpc.client
from pathlib import Path

from shared import profile

REPO = Path(__file__).resolve().parents[1]
PROFILES = profile.PROFILES
PYTHON = REPO / ".venv" / "bin" / "python"
NAVIGATORS = ("dr", "smoother")
KNOWN_SERVICES = ("router", "sim", "acquisition", "mavlink", "attitude", "heading", "dr",
                  "smoother", "recorder", "hmi", "foxglove_bridge")
# Lower starts first; supervisord stops in the reverse order.  The recorder
# starts right after the router and stops just before it: it sees everything.
PRIORITY = {"router": 10, "recorder": 15, "sim": 20, "acquisition": 30, "mavlink": 30,
            "attitude": 40, "heading": 50, "dr": 60, "smoother": 60, "hmi": 80,
            "foxglove_bridge": 85}


class DeployError(RuntimeError):
    pass


def run_dir() -> Path:
    return Path(os.environ.get("INS_RUN_DIR", REPO / ".run")).resolve()


def local_endpoint(router: str) -> str:
    """The endpoint local clients connect to when the router listens on every interface."""
    return router.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")


def load_profile(name: str) -> dict:
    try:
        return profile.load_profile(name)
    except profile.ProfileError as exc:
        raise DeployError(str(exc)) from None


dump_toml = profile.dump_toml


def _tls_endpoint(endpoint: str) -> str:
    return "tls/" + endpoint.split("/", 1)[1] if endpoint.startswith("tcp/") else endpoint


def apply_security(profile_name: str, sec: dict, doc: dict, services: list[str]) -> dict:
    """Write the credentials, ACL and HMI operators ``sec`` asks for; fill [bus], [hmi].

    Returns what ``up`` tells the user: the credentials folder, the HMI
    operators' password files.
    """
    from shared import security

    bus = doc["bus"]
    unknown = sorted(set(sec) - {"auth", "role", "credentials_dir", "tls_dir", "tls_mutual",
                                 "hmi_operators"})
    if unknown:
        raise DeployError(f"profile {profile_name}: unknown [security] settings {unknown}")
    told: dict = {}
    folder = Path(sec.get("credentials_dir") or run_dir() / "credentials").resolve()
    tls_dir = sec.get("tls_dir")
    if tls_dir is not None:
        files = security.tls_files(tls_dir)
        bus["router"] = _tls_endpoint(bus["router"])
        bus["uplink"] = [_tls_endpoint(u) for u in bus.get("uplink", [])]
        bus["tls_ca_file"] = files["ca"]
        if "router" in services:
            bus |= {"tls_listen_cert_file": files["router"],
                    "tls_listen_key_file": files["router_key"]}
        if sec.get("tls_mutual"):
            bus |= {"tls_mutual": True, "tls_cert_file": files["client"],
                    "tls_key_file": files["client_key"]}
    if sec.get("auth"):
        role = sec.get("role", "vehicle")
        if role not in security.SERVICE_ROLES:
            raise DeployError(f"[security] role must be one of {security.SERVICE_ROLES}")
        creds = security.make_credentials(folder)
        bus["credentials_file"] = str(creds[role])
        if "router" in services:
            uplink_cn = None
            if bus.get("uplink"):
                if tls_dir is None:
                    raise DeployError(
                        "a router with access control knows its uplink only by the other "
                        "router's certificate: give --tls DIR (made by deploy/certs)")
                uplink_cn = security.ROUTER_CN
            bus["users_file"] = str(folder / "users.txt")
            run_dir().mkdir(parents=True, exist_ok=True)
            bus["acl_file"] = str(security.write_acl(run_dir() / "acl.json", bus["vid"],
                                                     uplink_cn))
        told["credentials"] = folder
    names = sec.get("hmi_operators", [])
    if names and "hmi" in services:
        from services.hmi.login import make_operators
        try:
            hmi = doc.setdefault("hmi", {})
            hmi.setdefault("operators_file", str(make_operators(folder, list(names))))
        except ValueError as exc:
            raise DeployError(f"[security] hmi_operators: {exc}") from None
        hmi.setdefault("nav_swap", True)
        told["operators"] = {n: folder / f"hmi-{n}.password" for n in names}
    return told


def plan(args) -> dict:
    """What to run: services, the navigator, the generated config, endpoints."""
    prof = load_profile(args.profile)
    meta = prof.get("profile", {})
    services = [s for s in meta.get("services", []) if s not in args.without]
    unknown = sorted(set(services) - set(KNOWN_SERVICES))
    if unknown:
        raise DeployError(f"profile {args.profile}: unknown services {unknown}")
    check_installed(services, args.profile)  # before anything else is asked of the user
    doc = profile.config_doc(prof)
    sec = dict(prof.get("security", {}))
    bus = doc.setdefault("bus", {})
    if args.router:
        bus["router"] = args.router
    elif meta.get("requires_router"):
        raise DeployError(f"profile {args.profile} needs --router ENDPOINT (the vehicle's router)")
    if args.uplink:
        bus["uplink"] = [args.uplink]
    elif meta.get("requires_uplink"):
        raise DeployError(f"profile {args.profile} needs --uplink ENDPOINT (the vehicle's "
                          "router)")
    if args.credentials:
        sec["credentials_dir"] = args.credentials
    if args.tls:
        sec["tls_dir"] = args.tls
    if args.mtls:
        sec["tls_mutual"] = True
    if args.vid:
        bus["vid"] = args.vid
    if args.mavlink:
        if "mavlink" not in services:
            raise DeployError(f"profile {args.profile} runs no mavlink service (--mavlink)")
        doc.setdefault("mavlink", {})["connection"] = args.mavlink
    if args.hmi:
        host, _, port = args.hmi.rpartition(":")
        if not host or not port.isdigit():
            raise DeployError(f"--hmi wants HOST:PORT, got {args.hmi!r}")
        doc.setdefault("hmi", {}).update(http_host=host, http_port=int(port))
    bus.setdefault("router", "tcp/127.0.0.1:7447")
    bus.setdefault("vid", "uav0")
    rd = run_dir()
    if "heading" in services:  # the magnetometer calibration outlives a deploy/down
        doc.setdefault("heading", {}).setdefault(
            "calib_path", str(rd / "mag_calib-{vid}-{sensor_id}.json"))
    for name in ("attitude", "dr", "smoother"):  # restarts resume from them (shared.state)
        if name in services or name in NAVIGATORS:
            doc.setdefault(name, {}).setdefault("state", {}).setdefault(
                "path", str(rd / "state" / "{service}-{vid}-{sensor_id}.json"))
    if "recorder" in services:
        doc.setdefault("recorder", {}).setdefault("folder", str(rd / "recordings"))
    links = {"imu": args.imu_port, "gps": args.gps_port}
    if meta.get("requires_ports") and "acquisition" in services and not all(links.values()):
        raise DeployError(f"profile {args.profile} reads real ports: give --imu-port and "
                          "--gps-port")
    if "sim" in services and all(links.values()):
        services.remove("sim")  # both links are real: nothing to simulate
    for name in links:
        if links[name] is None:
            links[name] = str(rd / f"{name}.pty")
    told = apply_security(args.profile, sec, doc, services)
    navigator = meta.get("navigator", "dr")
    if navigator not in services:
        navigator = next((s for s in services if s in NAVIGATORS), None)
    # One navigator runs; the other is defined, stopped, for deploy/swap.
    services = [s for s in services if s not in NAVIGATORS or s == navigator]
    standby = [] if navigator is None else \
        [n for n in NAVIGATORS if n != navigator and n not in args.without]
    return {"profile": args.profile, "services": services, "navigator": navigator,
            "standby": standby, "doc": doc, "router": bus["router"],
            "connect": local_endpoint(bus["router"]), "vid": bus["vid"], "links": links,
            "told": told}


def command(p: dict, name: str) -> list[str]:
    rd = run_dir()
    base = [str(PYTHON), "-m", f"services.{name}", "--config", str(rd / "config.toml"),
            "--router", p["router"] if name == "router" else p["connect"], "--vid", p["vid"]]
    if name == "sim":
        return base + ["--imu-link", p["links"]["imu"], "--gps-link", p["links"]["gps"]]
    if name == "acquisition":
        return base + ["--imu-port", p["links"]["imu"], "--gps-port", p["links"]["gps"]]
    if name in NAVIGATORS:
        return base + ["--standby"]
    return base


def supervisord_conf(p: dict) -> str:
    rd = run_dir()
    logs = rd / "logs"
    lines = [
        "[unix_http_server]", f"file={rd / 'supervisor.sock'}", "",
        "[supervisord]", f"logfile={logs / 'supervisord.log'}", f"pidfile={rd / 'supervisord.pid'}",
        f"directory={REPO}", "logfile_maxbytes=10MB", "", "[rpcinterface:supervisor]",
        "supervisor.rpcinterface_factory = supervisor.rpcinterface:make_main_rpcinterface", "",
        "[supervisorctl]", f"serverurl=unix://{rd / 'supervisor.sock'}", "",
    ]
    for name in p["services"] + p["standby"]:
        autostart = name in p["services"]
        lines += [
            f"[program:{name}]",
            "command=" + " ".join(shlex.quote(c) for c in command(p, name)),
            f"directory={REPO}", f"priority={PRIORITY[name]}",
            f"autostart={'true' if autostart else 'false'}", "autorestart=true", "startsecs=1",
            "startretries=100", "stopsignal=TERM", "stopwaitsecs=10", "stopasgroup=true",
            "killasgroup=true", "redirect_stderr=true", f"stdout_logfile={logs / name}.log",
            "stdout_logfile_maxbytes=10MB", "environment=PYTHONUNBUFFERED=\"1\"", "",
        ]
    return "\n".join(lines)


def rpc():
    from supervisor.xmlrpc import SupervisorTransport
    sock = run_dir() / "supervisor.sock"
    return xmlrpc.client.ServerProxy(
        "http://127.0.0.1", transport=SupervisorTransport(None, None, f"unix://{sock}"))


def supervisord_pid() -> int | None:
    try:
        pid = int((run_dir() / "supervisord.pid").read_text().strip())
        os.kill(pid, 0)
        return pid
    except (OSError, ValueError):
        return None


def read_state() -> dict:
    try:
        return json.loads((run_dir() / "state.json").read_text())
    except (OSError, ValueError):
        return {}


def write_state(state: dict):
    (run_dir() / "state.json").write_text(json.dumps(state, indent=1))


def bus_settings(connect: str, vid: str):
    """How deploy's own sessions join: the generated config's [bus], at ``connect``."""
    from shared.config import load_toml, section
    from shared.runtime import BusSettings
    path = run_dir() / "config.toml"
    table = dict(load_toml(path if path.is_file() else None).get("bus", {}))
    table |= {"router": connect, "vid": vid, "mode": "client"}
    return section({"bus": table}, "bus", BusSettings)


def alive_services(connect: str, vid: str) -> set[str]:
    from shared import keys
    from shared.runtime import open_session
    session = open_session(bus_settings(connect, vid), timeout_s=1.0)
    try:
        return {str(r.ok.key_expr).rsplit("/", 1)[-1]
                for r in session.liveliness().get(keys.alive(vid, "*"), timeout=1.0)
                if r.ok is not None}
    finally:
        session.close()


def wait_alive(connect: str, vid: str, names: set[str], timeout_s: float) -> set[str]:
    deadline = time.monotonic() + timeout_s
    alive: set[str] = set()
    while time.monotonic() < deadline:
        try:
            alive = alive_services(connect, vid)
        except Exception:  # noqa: BLE001 - router not up yet
            alive = set()
        if names <= alive:
            return alive
        time.sleep(0.3)
    raise DeployError(f"not alive after {timeout_s:.0f} s: {sorted(names - alive)} "
                      f"(logs in {run_dir() / 'logs'})")


def check_installed(services: list[str], profile: str):
    """Each of ``services`` has its extra installed (``deploy/setup PROFILE``)."""
    from services import EXTRAS, missing
    lacking = {EXTRAS[s][0]: missing(s) for s in services if missing(s)}
    if lacking:
        what = "; ".join(f"'{extra}' ({', '.join(mods)})" for extra, mods in lacking.items())
        raise DeployError(f"{' '.join(services)} of profile {profile} need(s) the extra(s) "
                          f"{what}: run deploy/setup (everything) or pip install the extra")


def cmd_up(args) -> int:
    p = plan(args)
    rd = run_dir()
    if supervisord_pid():
        raise DeployError(f"already running (run dir {rd}); deploy/down first")
    (rd / "logs").mkdir(parents=True, exist_ok=True)
    (rd / "config.toml").write_text(dump_toml(p["doc"]))
    (rd / "supervisord.conf").write_text(supervisord_conf(p))
    subprocess.run([str(REPO / ".venv" / "bin" / "supervisord"), "-c",
                    str(rd / "supervisord.conf")], check=True)
    write_state({"profile": p["profile"], "navigator": p["navigator"], "router": p["router"],
                 "connect": p["connect"], "vid": p["vid"], "services": p["services"]})
    try:
        wait_alive(p["connect"], p["vid"], set(p["services"]), args.timeout)
    except DeployError:
        cmd_down(args)
        raise
    print(f"router: {p['router']}")
    if "hmi" in p["services"]:
        from services.hmi.settings import HmiSettings
        from shared.config import section
        print(f"hmi: {section(p['doc'], 'hmi', HmiSettings).url}")
    else:
        print("hmi: none in this profile")
    print(f"services: {' '.join(p['services'])}")
    print(f"navigator: {p['navigator']}")
    if "credentials" in p["told"]:
        print(f"bus credentials: {p['told']['credentials']} (a laptop joins with laptop.cred)")
    for name, path in p["told"].get("operators", {}).items():
        print(f"hmi operator {name}: password in {path}")
    print(f"logs: {rd / 'logs'}")
    return 0


def cmd_down(args) -> int:
    pid = supervisord_pid()
    if pid is None:
        print("nothing running")
        return 0
    try:
        rpc().supervisor.shutdown()
    except (OSError, xmlrpc.client.Fault):
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + 30
    while supervisord_pid() and time.monotonic() < deadline:
        time.sleep(0.1)
    if supervisord_pid():
        raise DeployError(f"supervisord {pid} did not stop")
    print("stopped")
    return 0


def cmd_swap(args) -> int:
    if args.what != "nav" or args.to not in NAVIGATORS:
        raise DeployError("usage: deploy/swap nav dr|smoother")
    state = read_state()
    if not supervisord_pid():
        raise DeployError("nothing running: deploy/up first")
    old = state.get("navigator")
    if old == args.to:
        print(f"{args.to} is already the navigator")
        return 0
    check_installed([args.to], state.get("profile", "?"))
    from shared import keys, messages
    from shared.runtime import open_session
    session = open_session(bus_settings(state["connect"], state["vid"]))
    seen = []
    sub = session.declare_subscriber(
        keys.nav(state["vid"]), lambda s: seen.append(s.payload.to_bytes()))
    try:
        server = rpc().supervisor
        server.startProcess(args.to, True)
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            if any(messages.unpack(b).get("source") == args.to for b in list(seen)):
                break
            time.sleep(0.05)
        else:
            server.stopProcess(args.to, True)
            raise DeployError(f"{args.to} did not take over nav within {args.timeout:.0f} s "
                              f"(log: {run_dir() / 'logs' / args.to}.log); {old} stays")
        if old:
            server.stopProcess(old, True)
    finally:
        sub.undeclare()
        session.close()
    state["navigator"] = args.to
    write_state(state)
    print(f"navigator: {args.to} (was {old})")
    return 0


def cmd_status(args) -> int:
    if not supervisord_pid():
        print("nothing running")
        return 1
    state = read_state()
    for info in rpc().supervisor.getAllProcessInfo():
        print(f"{info['name']:<14}{info['statename']:<10}pid {info['pid']:<8}{info['description']}")
    print(f"navigator: {state.get('navigator')}")
    from shared import cli
    return cli.main(["status", "--config", str(run_dir() / "config.toml"), "--router",
                     state["connect"], "--vid", state["vid"]])


def cmd_systemd(args) -> int:
    """Write systemd units for a profile (the real-vehicle install path)."""
    p = plan(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rd = run_dir()
    (out / "ins-config.toml").write_text(dump_toml(p["doc"]))
    units = []
    for name in p["services"] + p["standby"]:
        cmd = command(p, name)
        cmd = [str(out / "ins-config.toml") if c == str(rd / "config.toml") else c for c in cmd]
        after = "" if name == "router" or "router" not in p["services"] else \
            "After=ins-router.service\nWants=ins-router.service\n"
        unit = (f"[Unit]\nDescription=INS {name}\nPartOf=ins.target\n{after}\n"
                f"[Service]\nWorkingDirectory={REPO}\nEnvironment=PYTHONUNBUFFERED=1\n"
                f"ExecStart={' '.join(shlex.quote(c) for c in cmd)}\nRestart=always\n"
                "RestartSec=1\nKillSignal=SIGTERM\nTimeoutStopSec=10\n\n"
                "[Install]\nWantedBy=ins.target\n")
        (out / f"ins-{name}.service").write_text(unit)
        if name in p["services"]:
            units.append(f"ins-{name}.service")
    (out / "ins.target").write_text(
        f"[Unit]\nDescription=INS profile {p['profile']}\nWants={' '.join(units)}\n\n"
        "[Install]\nWantedBy=multi-user.target\n")
    print(f"wrote {len(units)} units and ins.target to {out}")
    return 0


def cmd_certs(args) -> int:
    """The TLS certificates of a deployment (``shared.security.make_certs``)."""
    from shared import security
    paths = security.make_certs(args.dir, args.host, days=args.days)
    print(f"CA {paths['ca']} (its key ca.key: keep it off the vehicle)")
    print(f"router certificate {paths['router']} for localhost and {', '.join(args.host) or '-'}")
    print(f"client certificate {paths['client']} (mutual TLS)")
    print(f"deploy/up PROFILE --tls {args.dir}; ins tap --tls-ca {paths['ca']} ...")
    return 0


def cmd_extras(args) -> int:
    from services import profile_extras
    load_profile(args.profile)  # an unknown profile is an error naming the profiles
    print(",".join(profile_extras(args.profile)))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="deploy")
    sub = ap.add_subparsers(dest="cmd", required=True)

    def profile_opts(p):
        p.add_argument("profile", nargs="?", default="default")
        p.add_argument("--imu-port", help="device path or pyserial URL of the sensor board")
        p.add_argument("--gps-port", help="device path or pyserial URL of the GPS")
        p.add_argument("--without", action="append", default=[], metavar="SERVICE",
                       help="leave a service out (repeatable)")
        p.add_argument("--vid", help="vehicle id (default uav0)")
        p.add_argument("--router", help="router endpoint (default tcp/127.0.0.1:7447)")
        p.add_argument("--hmi", metavar="HOST:PORT",
                       help="where the HMI serves its page (default 127.0.0.1:8080)")
        p.add_argument("--uplink", metavar="ENDPOINT",
                       help="the vehicle's router, for a profile with its own router that "
                            "links to it (ground)")
        p.add_argument("--credentials", metavar="DIR",
                       help="bus credentials folder (made if absent; default RUN_DIR/"
                            "credentials)")
        p.add_argument("--tls", metavar="DIR", help="TLS on the routers: certificates made by "
                                                    "deploy/certs DIR")
        p.add_argument("--mtls", action="store_true",
                       help="mutual TLS: every client shows the deployment's client certificate")
        p.add_argument("--mavlink", metavar="CONNECTION",
                       help="pymavlink connection string of the flight controller "
                            "(udpin:0.0.0.0:14550, /dev/ttyACM0,57600, ...; mavlink profile)")

    up = sub.add_parser("up")
    profile_opts(up)
    up.add_argument("--timeout", type=float, default=60.0)
    up.set_defaults(func=cmd_up)
    sub.add_parser("down").set_defaults(func=cmd_down)
    sw = sub.add_parser("swap")
    sw.add_argument("what")
    sw.add_argument("to")
    sw.add_argument("--timeout", type=float, default=30.0)
    sw.set_defaults(func=cmd_swap)
    sub.add_parser("status").set_defaults(func=cmd_status)
    ce = sub.add_parser("certs", help="make a CA, router and client certificates")
    ce.add_argument("dir")
    ce.add_argument("--host", action="append", default=[],
                    help="a name or address the routers are reached at (repeatable)")
    ce.add_argument("--days", type=int, default=825)
    ce.set_defaults(func=cmd_certs)
    sd = sub.add_parser("systemd")
    profile_opts(sd)
    sd.add_argument("--out", required=True, help="folder for the unit files")
    sd.set_defaults(func=cmd_systemd)
    ex = sub.add_parser("extras")
    ex.add_argument("profile", nargs="?", default="default")
    ex.set_defaults(func=cmd_extras)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    try:
        return args.func(args)
    except (DeployError, subprocess.CalledProcessError, xmlrpc.client.Fault, OSError) as exc:
        print(f"deploy {args.cmd}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
