"""Fixtures: the swarmcore release binary run against a fake fleet.

Why here: every wire assertion needs the same plumbing (free ports, a
generated config, the binary started and always stopped, bounded waits), and
the config format is the commander's, so it is written in one place
(``commander_config``) to follow it when it changes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from fake_fleet import (  # noqa: E402
    BASE_ORIGIN,
    FakeFleet,
    Geodetic,
    VehicleSpec,
    free_tcp_port,
    free_udp_port,
)

REPO = HERE.parent.parent.parent


def swarmcore_bin() -> Path:
    """The release binary: SWARMCORE_BIN (set by tests/loopback/harness.rs) or target/release."""
    env = os.environ.get("SWARMCORE_BIN")
    p = Path(env) if env else REPO / "target" / "release" / "swarmcore"
    if not p.exists():
        pytest.fail(f"swarmcore binary not found at {p}: build it with `cargo build --release` or set SWARMCORE_BIN")
    return p


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML for {v!r}")


@dataclass
class MissionSpec:
    """What a harness run asks the commander to fly (mission frame metres)."""

    target: Sequence[float] = (0.0, 60.0)
    cruise_alt_m: float = 10.0
    rate_hz: float = 10.0
    link_timeout_s: float = 3.0
    geofence: Sequence[Sequence[float]] = ((-50.0, -50.0), (-50.0, 150.0), (150.0, 150.0), (150.0, -50.0))
    rejoin: str = "auto"
    signing_passphrase: Optional[str] = None
    on_arrival: str = "hold"
    extra_toml: str = ""


def commander_config(mission: MissionSpec, vehicles: Sequence[VehicleSpec], api_port: int, out_dir: Path) -> str:
    """A `swarmcore run` config for these fakes (the commander's format).

    Every vehicle gets its own udpin endpoint on its own port: the fake sends
    first (udpout), as ArduPilot SITL's udpclient does.
    """
    lines: List[str] = []
    o = BASE_ORIGIN
    lines.append("[mission]")
    lines.append('name = "harness"')
    lines.append(f"origin = [{o.lat_deg!r}, {o.lon_deg!r}, {o.alt_m!r}]")
    lines.append(f"rate_hz = {mission.rate_hz!r}")
    lines.append(f"on_arrival = {toml_value(mission.on_arrival)}")
    lines.append("connect_timeout_s = 30.0")
    lines.append("")
    lines.append("[api]")
    lines.append(f'bind = "127.0.0.1:{api_port}"')
    lines.append("")
    lines.append("[safety]")
    lines.append(f"geofence = {toml_value([list(p) for p in mission.geofence])}")
    lines.append(f"link_timeout_s = {mission.link_timeout_s!r}")
    lines.append(f"rejoin = {toml_value(mission.rejoin)}")
    lines.append("")
    if mission.signing_passphrase is not None:
        lines.append("[signing]")
        lines.append(f"passphrase = {toml_value(mission.signing_passphrase)}")
        lines.append("")
    lines.append("[[groups]]")
    lines.append("id = 0")
    lines.append(f"target = {toml_value([float(x) for x in mission.target])}")
    lines.append(f"cruise_alt_m = {mission.cruise_alt_m!r}")
    lines.append("")
    for v in vehicles:
        lines.append("[[vehicles]]")
        lines.append(f"sysid = {v.sysid}")
        lines.append(f'endpoint = "udpin:127.0.0.1:{v.port}"')
        lines.append("group = 0")
        lines.append("")
    lines.append(mission.extra_toml)
    return "\n".join(lines) + "\n"


class Commander:
    """A running `swarmcore run`, always stopped (SIGINT, then SIGKILL)."""

    def __init__(self, config_text: str, workdir: Path, api_port: int, extra_args: Sequence[str] = ()):
        self.workdir = workdir
        self.api_port = api_port
        self.config_path = workdir / "mission.toml"
        self.config_path.write_text(config_text)
        self.out_dir = workdir / "run"
        self.stdout_path = workdir / "swarmcore.stdout"
        self.stderr_path = workdir / "swarmcore.stderr"
        self.args = [str(swarmcore_bin()), "run", "--config", str(self.config_path), "--out", str(self.out_dir), *extra_args]
        self.proc: Optional[subprocess.Popen] = None
        self.t_start = 0.0

    def start(self) -> "Commander":
        self._out = open(self.stdout_path, "wb")
        self._err = open(self.stderr_path, "wb")
        env = dict(os.environ)
        env.setdefault("RUST_LOG", "info")
        self.proc = subprocess.Popen(self.args, stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL, env=env, cwd=self.workdir)
        self.t_start = time.monotonic()
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def logs(self, n: int = 60) -> str:
        out = []
        for p in (self.stderr_path, self.stdout_path):
            try:
                lines = p.read_text(errors="replace").splitlines()
            except OSError:
                lines = []
            out.append(f"--- {p.name} (last {n} lines)\n" + "\n".join(lines[-n:]))
        return "\n".join(out)

    def stop(self, timeout_s: float = 15.0) -> Optional[int]:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        for f in (self._out, self._err):
            f.close()
        return self.proc.returncode

    # --- the HTTP API (standard library only)

    def api(self, method: str, path: str, body: Optional[dict] = None, timeout_s: float = 2.0):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(f"http://127.0.0.1:{self.api_port}{path}", data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        try:
            with urllib.request.urlopen(req, timeout=timeout_s) as r:
                raw = r.read()
                return r.status, (json.loads(raw) if raw else None)
        except urllib.error.HTTPError as e:
            raw = e.read()
            try:
                return e.code, json.loads(raw)
            except ValueError:
                return e.code, raw.decode(errors="replace")

    def status(self) -> Optional[dict]:
        try:
            code, body = self.api("GET", "/v1/status")
        except (OSError, ValueError):
            return None
        return body if code == 200 and isinstance(body, dict) else None

    def wait_status(self, pred, timeout_s: float) -> Optional[dict]:
        deadline = time.monotonic() + timeout_s
        st = None
        while time.monotonic() < deadline and self.alive():
            st = self.status()
            if st is not None and pred(st):
                return st
            time.sleep(0.2)
        return None


@dataclass
class Run:
    """A fleet and a commander flying together; what tests receive."""

    fleet: FakeFleet
    commander: Commander
    mission: MissionSpec
    specs: List[VehicleSpec] = field(default_factory=list)

    def fail(self, why: str) -> None:
        pytest.fail(f"{why}\n{self.commander.logs()}")


def start_run(tmp: Path, specs: List[VehicleSpec], mission: MissionSpec, extra_args: Sequence[str] = ()) -> Run:
    """Start the fakes, then the commander; the caller stops both (finally)."""
    api_port = free_tcp_port()
    fleet = FakeFleet(specs)
    cfg = commander_config(mission, specs, api_port, tmp / "run")
    cmd = Commander(cfg, tmp, api_port, extra_args)
    cmd.start()
    # the fakes send to the commander's udpin ports: start them once it has
    # had a moment to bind (a datagram before that is only lost, not fatal)
    time.sleep(0.3)
    fleet.start()
    return Run(fleet, cmd, mission, list(specs))


def side_by_side_specs(
    n: int = 3, origin_spacing_m: float = 40.0, spacing_m: float = 5.0, prompt_heartbeat: bool = False
) -> List[VehicleSpec]:
    """N fakes whose EKF origins are ``origin_spacing_m`` apart east, yet who
    stand ``spacing_m`` apart in the mission frame (a row of pads).

    Each one's local start is (mission position - its origin offset): local
    frames differ by the origin offset, the mission frame does not.

    ``prompt_heartbeat`` makes the fakes send a HEARTBEAT at once when armed
    or mode changes, which a real ArduCopter does not; the default is the
    faithful 1 Hz (see test_takeoff.py for the bug that timing exposed).
    """
    port_list = [free_udp_port() for _ in range(n)]
    specs = []
    for i in range(n):
        origin_east = i * origin_spacing_m
        origin = BASE_ORIGIN.ned_to_geodetic((0.0, origin_east, 0.0))
        mission_east = i * spacing_m
        start = (0.0, mission_east - origin_east, 0.0)
        specs.append(
            VehicleSpec(
                sysid=i + 1,
                port=port_list[i],
                origin=origin,
                start_ned=start,
                takeoff_spoolup_s=0.5,
                heartbeat_on_change=prompt_heartbeat,
            )
        )
    return specs


@pytest.fixture
def make_run(tmp_path):
    """Factory: ``make_run(specs, mission)``; everything is stopped afterwards."""
    runs: List[Run] = []

    def factory(specs: List[VehicleSpec], mission: Optional[MissionSpec] = None, extra_args: Sequence[str] = ()) -> Run:
        sub = tmp_path / f"run{len(runs)}"
        sub.mkdir()
        r = start_run(sub, specs, mission or MissionSpec(), extra_args)
        runs.append(r)
        return r

    yield factory
    for r in runs:
        r.commander.stop()
        r.fleet.stop()


def geodetic_of(spec: VehicleSpec, local_ned) -> Geodetic:
    return spec.origin.ned_to_geodetic(local_ned)


def to_mission(spec: VehicleSpec, local_ned):
    """A vehicle-local NED point in the mission frame (about BASE_ORIGIN)."""
    return BASE_ORIGIN.geodetic_to_ned(spec.origin.ned_to_geodetic(local_ned))
