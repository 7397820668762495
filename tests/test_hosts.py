"""Vehicle, ground station and laptop on separate hosts: three network namespaces.

The test makes (and removes) three namespaces on this machine, joined by
two veth pairs (vehicle -- ground -- laptop), and runs in them what a real
deployment would: ``deploy/up`` of the vehicle's services from the
simulated board (router, recorder, sim, acquisition, attitude, heading,
dr); ``deploy/up ground`` (its own router linked to the vehicle's over TLS,
smoother, recorder, HMI); an ``ins tap`` on the laptop,
joined to the ground's router with the laptop's credentials.  Then it cuts
the vehicle-ground link for 10 s and restores it, and moves the heading
service from the vehicle to the ground while everything runs.

Needs root and ``ip netns``; skipped, saying so, otherwise.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest

from shared import keys
from shared.messages import unpack
from shared.profile import dump_toml
from shared.recording import read_recording
from tests.conftest import REPO, wait_for

pytestmark = [pytest.mark.timeout(600), pytest.mark.cost_s(55)]

VEHICLE_IP, GROUND_UP_IP, GROUND_LAN_IP, LAPTOP_IP = "10.231.1.1", "10.231.1.2", "10.231.2.1", \
    "10.231.2.2"
PORT = 7447
VID = "uav0"


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def _netns_usable() -> str | None:
    if os.geteuid() != 0:
        return "not root: making network namespaces needs root"
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    probe = f"ins-probe-{secrets.token_hex(3)}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"ip netns add fails here: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


@pytest.fixture(scope="module")
def hosts():
    reason = _netns_usable()
    if reason:
        pytest.skip(reason)
    tag = secrets.token_hex(2)
    ns = {h: f"ins-{h}-{tag}" for h in ("veh", "gnd", "lap")}
    links = {"up": (f"iv{tag}", f"ig{tag}"), "lan": (f"jg{tag}", f"jl{tag}")}
    try:
        for name in ns.values():
            _ip("netns", "add", name)
            _ip("-n", name, "link", "set", "lo", "up")
        for (a, b), (na, nb), (ipa, ipb) in (
                (links["up"], (ns["veh"], ns["gnd"]), (VEHICLE_IP, GROUND_UP_IP)),
                (links["lan"], (ns["gnd"], ns["lap"]), (GROUND_LAN_IP, LAPTOP_IP))):
            _ip("link", "add", a, "type", "veth", "peer", "name", b)
            _ip("link", "set", a, "netns", na)
            _ip("link", "set", b, "netns", nb)
            _ip("-n", na, "addr", "add", f"{ipa}/24", "dev", a)
            _ip("-n", nb, "addr", "add", f"{ipb}/24", "dev", b)
            _ip("-n", na, "link", "set", a, "up")
            _ip("-n", nb, "link", "set", b, "up")
        yield {"ns": ns, "uplink_dev": links["up"][0]}
    finally:
        for name in ns.values():
            _ip("netns", "del", name, check=False)  # removes the veth pairs with them


def _in(ns: str, args: list[str], env: dict, **kw):
    return subprocess.run(["ip", "netns", "exec", ns, *args], env=env, cwd=REPO,
                          capture_output=True, text=True, **kw)


def _spawn(ns: str, args: list[str], env: dict, **kw) -> subprocess.Popen:
    return subprocess.Popen(["ip", "netns", "exec", ns, *args], env=env, cwd=REPO, **kw)


class Tap:
    """``ins tap --json`` on a host: arrival time, key and message of every sample."""

    def __init__(self, ns: str, env: dict, args: list[str]):
        self.samples: list[tuple[float, str, dict]] = []
        self.proc = _spawn(ns, [sys.executable, "-m", "shared.cli", "tap", *args, "--json"], env,
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            s = json.loads(line)
            self.samples.append((time.monotonic(), s["key"], s["msg"] or {}))

    def of(self, key: str, after: float = 0.0) -> list[tuple[float, dict]]:
        return [(t, m) for t, k, m in list(self.samples) if k == key and t > after]

    def stop(self):
        self.proc.terminate()
        self.proc.wait(timeout=10)


def _pids(ns: str, env: dict, run_dir: Path) -> dict[str, str]:
    """Each running service's pid, from the host's supervisor."""
    out = _in(ns, [str(REPO / ".venv" / "bin" / "supervisorctl"), "-c",
                   str(run_dir / "supervisord.conf"), "status"], env, timeout=60).stdout
    return {line.split()[0]: line.split()[3] for line in out.splitlines() if "RUNNING" in line}


def _logs(run_dir: Path) -> str:
    """The last lines of every service's log: what a failed deploy says."""
    return "".join(f"\n== {p.name}\n" + "\n".join(p.read_text().splitlines()[-15:])
                   for p in sorted((run_dir / "logs").glob("*.log")))


def _imu_seqs(folder: Path) -> list[int]:
    """The imu sequence numbers of every recording in ``folder``, in order."""
    return [unpack(p)["seq"] for path in sorted(folder.glob("*.mcap"))
            for k, _, p in read_recording(path, only=keys.imu(VID))]


def _missing(seqs: list[int]) -> int:
    return sum((b - a - 1) % 65536 for a, b in zip(seqs, seqs[1:]))


def test_link_cut_and_service_move_given_three_hosts_when_deployed(hosts, tmp_path):
    ns = hosts["ns"]
    certs, creds = tmp_path / "certs", tmp_path / "credentials"
    made = subprocess.run([str(REPO / "deploy" / "certs"), str(certs), "--host", VEHICLE_IP,
                           "--host", GROUND_UP_IP, "--host", GROUND_LAN_IP], cwd=REPO,
                          capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    # The default profile's services but the ground's (the simulated board stands in
    # for the vehicle's ports), as the vehicle: on every interface, with access control.
    doc = tomllib.loads((REPO / "deploy" / "profiles" / "default.toml").read_text())
    doc["profile"]["services"] = [s for s in doc["profile"]["services"] if s != "hmi"]
    doc["bus"]["router"] = f"tcp/0.0.0.0:{PORT}"
    doc["security"] = {"auth": True, "role": "vehicle"}
    profile = tmp_path / "vehicle-sim.toml"
    profile.write_text(dump_toml(doc))
    base = os.environ | {"PYTHONUNBUFFERED": "1"}
    env = {h: base | {"INS_RUN_DIR": str(tmp_path / f"run-{h}")} for h in ("veh", "gnd")}
    secure = ["--credentials", str(creds), "--tls", str(certs)]
    ca = str(certs / "ca.pem")
    # The vehicle first, then the ground: its smoother (standby) then hears dead
    # reckoning and takes nav over from it.  (Brought up both at once, each
    # navigator started alone, both claimed at the same t, and dead reckoning kept
    # nav with the smoother silenced.)
    # (--timeout: on a loaded host a service may take over a minute to come alive)
    up = _in(ns["veh"], [str(REPO / "deploy" / "up"), str(profile), *secure, "--timeout", "150"],
             env["veh"], timeout=240)
    assert up.returncode == 0, up.stdout + up.stderr + _logs(tmp_path / "run-veh")
    taps: list[Tap] = []
    supervisorctl = [str(REPO / ".venv" / "bin" / "supervisorctl"), "-c"]
    try:
        ground = _in(ns["gnd"], [
            str(REPO / "deploy" / "up"), "ground", "--uplink", f"tcp/{VEHICLE_IP}:{PORT}",
            "--router", f"tcp/0.0.0.0:{PORT}", "--hmi", f"0.0.0.0:{8080}", *secure,
            "--timeout", "150"], env["gnd"], timeout=240)
        assert ground.returncode == 0, ground.stdout + ground.stderr + _logs(tmp_path / "run-gnd")
        # Under access control a subscription names its vehicle: ins/** reaches beyond it.
        # One tap per key: a tap of everything falls behind on a loaded host.
        join = ["--router", f"tls/{GROUND_LAN_IP}:{PORT}", "--credentials",
                str(creds / "laptop.cred"), "--tls-ca", ca]
        imu_key, heading_key, nav_key = keys.imu(VID), keys.heading(VID), keys.nav(VID)
        laptop = {k: Tap(ns["lap"], base, [k, *join]) for k in (imu_key, heading_key, nav_key)}
        taps.extend(laptop.values())
        wait_for(lambda: laptop[imu_key].of(imu_key), timeout_s=60, what="imu on the laptop")
        pids = {h: _pids(ns[h], env[h], tmp_path / f"run-{h}") for h in ("veh", "gnd")}

        # ---- the vehicle-ground link goes down for 10 s ----------------------------------
        # Times are the messages' own t (every host here shares one monotonic clock).
        down_at = time.monotonic()
        _ip("-n", ns["veh"], "link", "set", hosts["uplink_dev"], "down")
        time.sleep(10.0)
        _ip("-n", ns["veh"], "link", "set", hosts["uplink_dev"], "up")
        up_at = time.monotonic()
        imu = lambda: [m for _, m in laptop[imu_key].of(imu_key)]  # noqa: E731
        wait_for(lambda: any(m["t"] > up_at for m in imu()), timeout_s=60,
                 what="imu on the laptop after the link came back")
        wait_for(lambda: any(m["t"] > up_at for _, m in laptop[nav_key].of(nav_key)),
                 timeout_s=60, what="nav on the laptop after the link came back")
        first_back = min(m["t"] for m in imu() if m["t"] > down_at + 1.0)
        seqs = [m["seq"] for m in imu()]
        before = [m["seq"] for m in imu() if m["t"] < down_at]
        lost_on_wire = _missing(seqs) - _missing(before)
        for h in ("veh", "gnd"):
            assert _pids(ns[h], env[h], tmp_path / f"run-{h}") == pids[h], f"{h}: a restart"

        # ---- heading moves from the vehicle to the ground ---------------------------------
        stop = _in(ns["veh"], supervisorctl + [str(tmp_path / "run-veh" / "supervisord.conf"),
                                               "stop", "heading"], env["veh"], timeout=60)
        assert "stopped" in stop.stdout, stop.stdout + stop.stderr
        stopped_at = time.monotonic()
        moved_log = open(tmp_path / "moved-heading.log", "w")
        moved = _spawn(ns["gnd"], [sys.executable, "-m", "services.heading", "--config",
                                   str(tmp_path / "run-gnd" / "config.toml"), "--router",
                                   f"tls/127.0.0.1:{PORT}", "--vid", VID], env["gnd"],
                       stdout=moved_log, stderr=subprocess.STDOUT)
        heading = lambda: sorted(m["t"] for _, m in laptop[heading_key].of(heading_key))  # noqa
        try:
            first_s = wait_for(lambda: [t for t in heading() if t > stopped_at + 1.0],
                               timeout_s=60, what="heading from the ground")[0]
            wait_for(lambda: heading()[-1] > first_s + 3.0, timeout_s=60,
                     what="3 s of heading from the ground")
        finally:
            moved.terminate()
            moved.wait(timeout=20)
            moved_log.close()
        times = [t for t in heading() if t > stopped_at - 5.0]
        gap_s = max(b - a for a, b in zip(times, times[1:]))
        last_s = times[-1]
        rate_after = sum(1 for t in times if t > last_s - 2.0) / 2.0
        # The ground's smoother came up meanwhile, on the vehicle's data over the link.
        wait_for(lambda: any(m.get("source") == "smoother" for _, m in
                             laptop[nav_key].of(nav_key)),
                 timeout_s=120, what="the ground's smoother publishing nav")
        stop = _in(ns["veh"], supervisorctl + [str(tmp_path / "run-veh" / "supervisord.conf"),
                                               "stop", "recorder"], env["veh"], timeout=60)
        assert "stopped" in stop.stdout, stop.stdout + stop.stderr  # its files closed
        vehicle_seqs = _imu_seqs(tmp_path / "run-veh" / "recordings")
        print(f"link down 10.0 s: the first imu the laptop got after it was sampled "
              f"{first_back - up_at:+.2f} s from the link's return; lost on the wire "
              f"{lost_on_wire} imu samples; the vehicle's recording: {len(vehicle_seqs)} imu, "
              f"{_missing(vehicle_seqs)} missing; heading moved vehicle -> ground: gap "
              f"{gap_s:.2f} s in its sample times, then {rate_after:.0f} Hz")
        assert _missing(vehicle_seqs) == 0, "the vehicle's own recording lost samples"
        assert lost_on_wire > 0  # the link really was cut
        assert gap_s < 45.0 and 80.0 < rate_after < 120.0, (gap_s, rate_after,
                                                             moved_log.name)
    finally:
        for tap in taps:
            tap.stop()
        for h in ("gnd", "veh"):
            _in(ns[h], [str(REPO / "deploy" / "down")], env[h], timeout=120)
