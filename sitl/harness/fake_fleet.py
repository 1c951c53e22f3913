"""A fleet of fake ArduCopter vehicles speaking MAVLink through pymavlink.

Why: swarmcore's built-in autopilots are written by the same team as the
commander, so they can share its mistakes. These fakes are written only
against pymavlink (the reference implementation ArduPilot's own tools use)
and the ArduCopter behaviour documented in docs/PROTOCOL.md, and they record every
frame they receive so tests can assert on the wire.

Each fake vehicle:

* is one pymavlink connection (``udpout:127.0.0.1:PORT`` to a GCS that
  listens, as ArduPilot SITL's ``--serial0 udpclient:...``; or ``udpin`` when
  the GCS sends first) with its own sysid, component 1;
* has its own EKF origin (a geodetic point); LOCAL_POSITION_NED is about it;
* sends HEARTBEAT at 1 Hz (quadrotor, ArduPilot, armed flag, custom_mode),
  SYS_STATUS at 1 Hz, and LOCAL_POSITION_NED / GLOBAL_POSITION_INT only at
  the rates asked with MAV_CMD_SET_MESSAGE_INTERVAL (as a real ArduCopter);
* answers COMMAND_LONG / COMMAND_INT like ArduCopter: SET_MESSAGE_INTERVAL
  (511), REQUEST_MESSAGE (512) for GPS_GLOBAL_ORIGIN (49) and HOME_POSITION
  (242), DO_SET_MODE (176), COMPONENT_ARM_DISARM (400), NAV_TAKEOFF (22),
  NAV_LAND (21), NAV_RETURN_TO_LAUNCH (20); anything else is UNSUPPORTED;
* flies a point mass: hover, a scripted path, or tracking the
  SET_POSITION_TARGET_LOCAL_NED it receives in GUIDED;
* carries a geofence as ArduCopter does: an inclusion polygon uploaded and
  read back over the mission protocol (MAV_MISSION_TYPE_FENCE), the
  FENCE_ENABLE / FENCE_TYPE / FENCE_ACTION / FENCE_ALT_MAX parameters set by
  PARAM_SET (echoed by PARAM_VALUE), and, when enabled, an RTL or LAND of its
  own with "Fence Breached" when it leaves the polygon or climbs too high;
* can be hurt on purpose: withhold the ack (and the effect) of a command a
  number of times, go silent (link cut both ways), switch itself to LOITER as
  a pilot on RC would.

Only the standard library and pymavlink are used. Every loop is bounded by
the vehicle's stop flag; every wait helper takes a timeout.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set first)
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

# --- MAVLink constants (numbers, so a reader can check them against the spec)

MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_FRAME_LOCAL_NED = 1

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_GPS_GLOBAL_ORIGIN = 49
MSG_HOME_POSITION = 242

# ArduCopter custom modes.
STABILIZE = 0
AUTO = 3
GUIDED = 4
LOITER = 5
RTL = 6
LAND = 9
POSHOLD = 16
BRAKE = 17
COPTER_MODES = {STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND, POSHOLD, BRAKE}

# The fence: mission protocol and parameters (ArduCopter's).
MAV_MISSION_TYPE_FENCE = 1
MAV_MISSION_TYPE_ALL = 255
MAV_MISSION_ACCEPTED = 0
MAV_MISSION_UNSUPPORTED = 3
MAV_MISSION_NO_SPACE = 4
MAV_MISSION_INVALID_PARAM1 = 6
MAV_MISSION_INVALID_SEQUENCE = 13
MAV_MISSION_OPERATION_CANCELLED = 15
CMD_NAV_FENCE_RETURN_POINT = 5000
CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
CMD_NAV_FENCE_CIRCLE_INCLUSION = 5003
CMD_NAV_FENCE_CIRCLE_EXCLUSION = 5004
MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_REAL32 = 9
MAV_SEVERITY_CRITICAL = 2
#: name -> (its own type, ArduCopter's default): disabled, 7 = alt + circle + polygon, 1 = RTL.
FENCE_PARAMS = {
    "FENCE_ENABLE": (MAV_PARAM_TYPE_INT8, 0.0),
    "FENCE_TYPE": (MAV_PARAM_TYPE_INT8, 7.0),
    "FENCE_ACTION": (MAV_PARAM_TYPE_INT8, 1.0),
    "FENCE_ALT_MAX": (MAV_PARAM_TYPE_REAL32, 100.0),
}
#: An upload waiting this long for an item asks again; this long silent, it
#: is cancelled (ArduPilot's MissionItemProtocol: 1 s and 8 s).
FENCE_REREQUEST_S = 1.0
FENCE_UPLOAD_TIMEOUT_S = 8.0
FENCE_MAX_ITEMS = 255

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED: a set bit means IGNORE.
IGNORE_PX, IGNORE_PY, IGNORE_PZ = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_POS = IGNORE_PX | IGNORE_PY | IGNORE_PZ
IGNORE_VEL = IGNORE_VX | IGNORE_VY | IGNORE_VZ

# --- WGS84 geodesy (exact, through ECEF), so a fake's GLOBAL_POSITION_INT and
# its LOCAL_POSITION_NED agree to the millimetre whatever the commander uses.

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


@dataclass(frozen=True)
class Geodetic:
    """A WGS84 point: degrees and metres above mean sea level (taken as the
    ellipsoid, as the built-in autopilots do; only differences matter)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def to_ecef(self) -> Tuple[float, float, float]:
        lat = math.radians(self.lat_deg)
        lon = math.radians(self.lon_deg)
        n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * math.sin(lat) ** 2)
        x = (n + self.alt_m) * math.cos(lat) * math.cos(lon)
        y = (n + self.alt_m) * math.cos(lat) * math.sin(lon)
        z = (n * (1.0 - WGS84_E2) + self.alt_m) * math.sin(lat)
        return x, y, z

    @staticmethod
    def from_ecef(x: float, y: float, z: float) -> "Geodetic":
        lon = math.atan2(y, x)
        p = math.hypot(x, y)
        lat = math.atan2(z, p * (1.0 - WGS84_E2))
        alt = 0.0
        for _ in range(8):  # Bowring-style fixed point, converges in a few steps
            n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * math.sin(lat) ** 2)
            alt = p / math.cos(lat) - n
            lat = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
        return Geodetic(math.degrees(lat), math.degrees(lon), alt)

    def ned_to_geodetic(self, ned: Sequence[float]) -> "Geodetic":
        """The point ``ned`` metres (north, east, down) from this one."""
        lat = math.radians(self.lat_deg)
        lon = math.radians(self.lon_deg)
        sl, cl = math.sin(lat), math.cos(lat)
        so, co = math.sin(lon), math.cos(lon)
        n, e, d = ned
        dx = -sl * co * n - so * e - cl * co * d
        dy = -sl * so * n + co * e - cl * so * d
        dz = cl * n - sl * d
        x0, y0, z0 = self.to_ecef()
        return Geodetic.from_ecef(x0 + dx, y0 + dy, z0 + dz)

    def geodetic_to_ned(self, other: "Geodetic") -> Tuple[float, float, float]:
        """``other`` in metres (north, east, down) from this point."""
        lat = math.radians(self.lat_deg)
        lon = math.radians(self.lon_deg)
        sl, cl = math.sin(lat), math.cos(lat)
        so, co = math.sin(lon), math.cos(lon)
        x0, y0, z0 = self.to_ecef()
        x1, y1, z1 = other.to_ecef()
        dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
        n = -sl * co * dx - sl * so * dy + cl * dz
        e = -so * dx + co * dy
        d = -cl * co * dx - cl * so * dy - sl * dz
        return n, e, d


#: Mission origin used by the tests (a field near Canberra, as ArduPilot SITL).
BASE_ORIGIN = Geodetic(-35.363261, 149.165230, 584.0)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 nobody is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 nobody listens on right now (for the API)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Received:
    """One frame a fake vehicle received, with when (monotonic seconds)."""

    t: float
    msg: object
    raw: bytes
    silent: bool  # received while the fake was silent (link cut): ignored
    #: The vehicle's own local NED position and custom mode when it arrived.
    pos: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    mode: int = 0

    @property
    def type(self) -> str:
        return self.msg.get_type()


@dataclass
class VehicleSpec:
    """How one fake vehicle is set up."""

    sysid: int
    #: Where it sends (udpout, the GCS listens) or listens (udpin).
    port: int
    mode: str = "udpout"
    #: Its EKF origin (= home): LOCAL_POSITION_NED is about this point.
    origin: Geodetic = BASE_ORIGIN
    #: Where it starts, NED metres about its own origin (on the ground: z = 0).
    start_ned: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_speed_mps: float = 8.0
    climb_speed_mps: float = 2.5
    #: Position-tracking gain of the point mass (1/s).
    gain_per_s: float = 1.5
    #: Refuse to arm for this long after start (ArduPilot's EKF settling).
    arm_refuse_s: float = 0.0
    #: A setpoint during this spool-up after NAV_TAKEOFF cancels the takeoff
    #: (docs/PROTOCOL.md: observed on a real ArduCopter).
    takeoff_spoolup_s: float = 0.5
    #: Disarm if armed and landed with no takeoff for this long.
    auto_disarm_s: float = 10.0
    #: Scripted path: list of (t_s, (n, e, d)) about its own origin; when set,
    #: the vehicle follows it (linear interpolation) whatever it is told.
    path: Optional[List[Tuple[float, Tuple[float, float, float]]]] = None
    #: Start already airborne (hover at start_ned, armed, in GUIDED).
    airborne: bool = False
    #: Withhold the ack (and the effect) of command id -> this many times.
    withhold_acks: Dict[int, int] = field(default_factory=dict)
    #: Sign outgoing frames with this key (32 bytes) when set.
    signing_key: Optional[bytes] = None
    #: Send a HEARTBEAT at once when mode or armed state changes. A real
    #: ArduCopter does not (1 Hz only, so its climb can start before the GCS
    #: sees it armed); False is the faithful setting.
    heartbeat_on_change: bool = False


#: A reply of the fence: called with the connection's ``mav`` to send it.
Reply = Callable[[object], None]

#: One stored fence item, the MISSION_ITEM_INT fields after the targets:
#: (seq, frame, command, current, autocontinue, param1..4, x, y, z).
FenceItem = Tuple[int, int, int, int, int, float, float, float, float, int, int, float]


def point_in_polygon(poly: Sequence[Tuple[float, float]], lat: float, lon: float) -> bool:
    """Ray casting on (lat, lon) degrees (a fence is small: no distortion that matters)."""
    inside = False
    j = len(poly) - 1
    for i, (yi, xi) in enumerate(poly):
        yj, xj = poly[j]
        if (yi > lat) != (yj > lat) and lon < (xj - xi) * (lat - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


class FakeFence:
    """One fake's geofence: the stored items, the parameters, the upload in
    progress and the breach test. Pure: messages in, ``Reply`` callables out,
    so the vehicle sends them outside its lock."""

    def __init__(self) -> None:
        self.items: List[FenceItem] = []
        self.params: Dict[str, float] = {n: d for n, (_t, d) in FENCE_PARAMS.items()}
        self._upload: Optional[dict] = None
        self._last_upload: Optional[Tuple[Tuple[int, int], int]] = None
        self.breached = False

    # --- parameters

    def param_value(self, name: str) -> List[Reply]:
        if name not in FENCE_PARAMS:
            return []  # unknown: unanswered, as ArduPilot
        ptype = FENCE_PARAMS[name][0]
        value = float(self.params[name])
        index = list(FENCE_PARAMS).index(name)
        count = len(FENCE_PARAMS)
        return [lambda mav: mav.param_value_send(name.encode(), value, ptype, count, index)]

    def param_set(self, name: str, value: float) -> List[Reply]:
        if name not in FENCE_PARAMS or not math.isfinite(value):
            return []
        if FENCE_PARAMS[name][0] == MAV_PARAM_TYPE_INT8:
            # ArduPilot takes the float whatever the type says, rounding it.
            value = float(max(-128, min(127, round(value))))
        self.params[name] = value
        return self.param_value(name)

    # --- the mission protocol

    def on_mission(self, now: float, peer: Tuple[int, int], msg) -> List[Reply]:
        t = msg.get_type()
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype != MAV_MISSION_TYPE_FENCE and not (t == "MISSION_CLEAR_ALL" and mtype == MAV_MISSION_TYPE_ALL):
            if t in ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL"):
                return [_mission_ack(peer, MAV_MISSION_UNSUPPORTED, mtype)]
            return []
        if t == "MISSION_COUNT":
            return self._begin(now, peer, int(msg.count))
        if t == "MISSION_ITEM_INT":
            return self._item(now, peer, msg)
        if t == "MISSION_REQUEST_LIST":
            n = len(self.items)
            return [lambda mav: mav.mission_count_send(peer[0], peer[1], n, MAV_MISSION_TYPE_FENCE)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            # The older request is answered with MISSION_ITEM_INT too, as its
            # deprecation note asks: the stored integers, exactly.
            seq = int(msg.seq)
            if seq >= len(self.items):
                return [_mission_ack(peer, MAV_MISSION_INVALID_SEQUENCE, MAV_MISSION_TYPE_FENCE)]
            it = self.items[seq]
            return [lambda mav: mav.mission_item_int_send(peer[0], peer[1], *it, MAV_MISSION_TYPE_FENCE)]
        if t == "MISSION_CLEAR_ALL":
            self.items, self._upload, self._last_upload = [], None, None
            return [_mission_ack(peer, MAV_MISSION_ACCEPTED, mtype)]
        return []  # the GCS's MISSION_ACK ends a download

    def _begin(self, now: float, peer: Tuple[int, int], count: int) -> List[Reply]:
        self._upload = None
        if count > FENCE_MAX_ITEMS:
            return [_mission_ack(peer, MAV_MISSION_NO_SPACE, MAV_MISSION_TYPE_FENCE)]
        if count == 0:
            self.items = []
            self._last_upload = (peer, 0)
            return [_mission_ack(peer, MAV_MISSION_ACCEPTED, MAV_MISSION_TYPE_FENCE)]
        self._upload = {"peer": peer, "count": count, "items": [], "last_rx": now, "last_req": now}
        return [_mission_request(peer, 0)]

    def _item(self, now: float, peer: Tuple[int, int], msg) -> List[Reply]:
        up = self._upload
        if up is None or up["peer"] != peer:
            # The last item again after the upload ended: our ACK was lost.
            last = self._last_upload
            if up is None and last is not None and last[0] == peer and last[1] > 0 and msg.seq == last[1] - 1:
                return [_mission_ack(peer, MAV_MISSION_ACCEPTED, MAV_MISSION_TYPE_FENCE)]
            return []
        up["last_rx"] = now
        up["last_req"] = now
        if int(msg.seq) != len(up["items"]):
            return [_mission_request(peer, len(up["items"]))]
        up["items"].append(
            (
                int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                int(msg.x), int(msg.y), float(msg.z),
            )
        )
        if len(up["items"]) < up["count"]:
            return [_mission_request(peer, len(up["items"]))]
        self._upload = None
        result = validate_fence(up["items"])
        if result == MAV_MISSION_ACCEPTED:
            self.items = up["items"]
            self._last_upload = (peer, up["count"])
        return [_mission_ack(peer, result, MAV_MISSION_TYPE_FENCE)]

    def poll(self, now: float) -> List[Reply]:
        """An upload's request sent again after a silent second; cancelled after 8 s."""
        up = self._upload
        if up is None:
            return []
        if now - up["last_rx"] > FENCE_UPLOAD_TIMEOUT_S:
            self._upload = None
            return [_mission_ack(up["peer"], MAV_MISSION_OPERATION_CANCELLED, MAV_MISSION_TYPE_FENCE)]
        if now - up["last_req"] > FENCE_REREQUEST_S:
            up["last_req"] = now
            return [_mission_request(up["peer"], len(up["items"]))]
        return []

    # --- enforcement

    def polygons(self) -> List[List[Tuple[float, float]]]:
        """The stored inclusion polygons, (lat, lon) degrees."""
        out: List[List[Tuple[float, float]]] = []
        i = 0
        while i < len(self.items):
            cmd, n = self.items[i][2], max(1, int(self.items[i][5]))
            if cmd in (CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
                run = self.items[i : i + n]
                if cmd == CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION:
                    out.append([(it[9] * 1e-7, it[10] * 1e-7) for it in run])
                i += n
            else:
                i += 1
        return out

    def active(self) -> bool:
        """Whether anything is enforced now (enabled, with a polygon or an altitude limit)."""
        kind = int(self.params["FENCE_TYPE"])
        return bool(self.params["FENCE_ENABLE"]) and bool(kind & 1 or (kind & 4 and self.items))

    def check(self, lat: float, lon: float, alt_m: float, flying: bool) -> Tuple[bool, Optional[int]]:
        """(a new breach now, the mode it switches to: RTL or LAND, None for
        FENCE_ACTION 0, report only). A breach counts once, and again only
        after the vehicle has been back inside."""
        kind = int(self.params["FENCE_TYPE"])
        polys = self.polygons() if kind & 4 else []
        alt_on = bool(kind & 1)
        if not self.active():
            self.breached = False
            return False, None
        out = any(not point_in_polygon(p, lat, lon) for p in polys)
        out = out or (alt_on and alt_m > self.params["FENCE_ALT_MAX"])
        if not out:
            self.breached = False
            return False, None
        if not flying or self.breached:
            return False, None
        self.breached = True
        return True, {0: None, 2: LAND}.get(int(self.params["FENCE_ACTION"]), RTL)


def validate_fence(items: Sequence[FenceItem]) -> int:
    """Polygon vertices in runs of at least 3, each with the run's length in
    param1 (ArduPilot's fence loader); fence item commands only."""
    i = 0
    while i < len(items):
        cmd, n = items[i][2], items[i][5]
        if cmd in (CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
            run = int(n)
            if run != n or run < 3 or i + run > len(items):
                return MAV_MISSION_INVALID_PARAM1
            if any(it[2] != cmd or it[5] != n for it in items[i : i + run]):
                return MAV_MISSION_INVALID_PARAM1
            i += run
        elif cmd in (CMD_NAV_FENCE_RETURN_POINT, CMD_NAV_FENCE_CIRCLE_INCLUSION, CMD_NAV_FENCE_CIRCLE_EXCLUSION):
            i += 1  # stored and read back, not enforced
        else:
            return MAV_MISSION_UNSUPPORTED
    return MAV_MISSION_ACCEPTED


def _mission_ack(peer: Tuple[int, int], result: int, mission_type: int) -> Reply:
    return lambda mav: mav.mission_ack_send(peer[0], peer[1], result, mission_type)


def _mission_request(peer: Tuple[int, int], seq: int) -> Reply:
    return lambda mav: mav.mission_request_int_send(peer[0], peer[1], seq, MAV_MISSION_TYPE_FENCE)


class FakeVehicle:
    """One fake ArduCopter, run on its own thread (start/stop)."""

    def __init__(self, spec: VehicleSpec):
        self.spec = spec
        self.sysid = spec.sysid
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._silent = False
        self.received: List[Received] = []
        self.sent_acks: List[Tuple[float, int, int]] = []  # (t, command, result)
        self.events: List[Tuple[float, str]] = []
        self.errors: List[str] = []
        # vehicle state (guarded by _lock)
        self.pos = list(spec.start_ned)
        self.vel = [0.0, 0.0, 0.0]
        self.custom_mode = GUIDED if spec.airborne else STABILIZE
        self.armed = spec.airborne
        self.landed = not spec.airborne
        self.hold_point: Optional[List[float]] = list(spec.start_ned) if spec.airborne else None
        self.target_pos: Optional[List[float]] = list(spec.start_ned) if spec.airborne else None
        self.target_vel: Optional[List[float]] = None
        self.takeoff_alt_m: Optional[float] = None
        self.takeoff_started: Optional[float] = None
        self.armed_at: Optional[float] = None
        self.intervals_us: Dict[int, int] = {}
        self._next_send: Dict[int, float] = {}
        self._withhold = dict(spec.withhold_acks)
        self._hb_now = False
        #: When the last HEARTBEAT went out (monotonic s), for link-timeout checks.
        self.last_heartbeat_sent = 0.0
        #: Its geofence (guarded by _lock).
        self.fence = FakeFence()
        #: STATUSTEXTs its own logic raised (a fence breach), sent by the loop.
        self._texts: List[str] = []
        self.t0 = time.monotonic()
        self.conn = None

    # --- lifecycle

    def start(self) -> "FakeVehicle":
        url = f"{self.spec.mode}:127.0.0.1:{self.spec.port}"
        self.conn = mavutil.mavlink_connection(
            url,
            source_system=self.sysid,
            source_component=1,
            dialect="ardupilotmega",
            autoreconnect=True,
        )
        if self.spec.signing_key is not None:
            # Sign what we send; accept unsigned too (we only record input).
            self.conn.setup_signing(
                self.spec.signing_key,
                sign_outgoing=True,
                allow_unsigned_callback=lambda _mav, _msgid: True,
            )
        self.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"fake-{self.sysid}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass

    # --- faults a test can inject

    def go_silent(self) -> None:
        """Cut the link both ways: nothing sent, everything received ignored."""
        with self._lock:
            self._silent = True
            self.events.append((time.monotonic(), "silent"))

    def come_back(self) -> None:
        """Restore the link (the vehicle kept flying meanwhile)."""
        with self._lock:
            self._silent = False
            self._next_send.clear()
            self.events.append((time.monotonic(), "back"))

    def pilot_switch(self, mode: int = LOITER) -> None:
        """Change mode on its own, as a pilot on RC: the GCS must not fight it."""
        with self._lock:
            self._set_mode(mode)
            self.events.append((time.monotonic(), f"pilot_mode {mode}"))

    def withhold_ack(self, command: int, times: int) -> None:
        with self._lock:
            self._withhold[command] = times

    # --- reading what happened (thread-safe copies)

    def frames(self, mtype: Optional[str] = None, since: float = 0.0, include_silent: bool = False) -> List[Received]:
        with self._lock:
            return [
                r
                for r in self.received
                if (mtype is None or r.type == mtype) and r.t >= since and (include_silent or not r.silent)
            ]

    def commands(self, command: Optional[int] = None, since: float = 0.0) -> List[Received]:
        out = []
        for r in self.frames(since=since):
            if r.type in ("COMMAND_LONG", "COMMAND_INT") and (command is None or r.msg.command == command):
                out.append(r)
        return out

    def setpoints(self, since: float = 0.0) -> List[Received]:
        return self.frames("SET_POSITION_TARGET_LOCAL_NED", since=since)

    def state(self) -> dict:
        with self._lock:
            return {
                "pos": list(self.pos),
                "vel": list(self.vel),
                "mode": self.custom_mode,
                "armed": self.armed,
                "landed": self.landed,
                "silent": self._silent,
            }

    def mission_ned(self, mission_origin: Geodetic = BASE_ORIGIN) -> Tuple[float, float, float]:
        """Where the vehicle is in the mission frame (NED about mission_origin)."""
        with self._lock:
            pos = list(self.pos)
        return mission_origin.geodetic_to_ned(self.spec.origin.ned_to_geodetic(pos))

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        """Poll ``predicate`` until true or ``timeout_s`` passes (bounded)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(poll_s)
        return bool(predicate())

    # --- the vehicle's own loop

    def _now_ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000.0) & 0xFFFFFFFF

    def _run(self) -> None:
        last = time.monotonic()
        next_hb = last
        deadline_guard = last + 24 * 3600.0  # a fake never runs a day
        while not self._stop.is_set() and time.monotonic() < deadline_guard:
            now = time.monotonic()
            dt = min(now - last, 0.1)
            last = now
            try:
                self._drain(now)
                with self._lock:
                    self._step(now, dt)
                    silent = self._silent
                if not silent:
                    self._fence_timers(now)
                    if now >= next_hb or self._hb_now:
                        self._hb_now = False
                        next_hb = now + 1.0
                        self._send_heartbeat()
                        self._send_sys_status()
                    self._send_streams(now)
            except Exception as exc:  # keep the fake alive; tests read errors
                self.errors.append(f"{type(exc).__name__}: {exc}")
                if len(self.errors) > 1000:
                    del self.errors[:500]
            time.sleep(0.005)

    def _drain(self, now: float) -> None:
        for _ in range(1000):  # bounded: at most 1000 frames per pass
            try:
                msg = self.conn.recv_msg()
            except Exception as exc:  # a malformed frame must not kill the fake
                self.errors.append(f"recv: {exc}")
                continue
            if msg is None:
                return
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                continue
            with self._lock:
                silent = self._silent
                self.received.append(
                    Received(now, msg, bytes(msg.get_msgbuf()), silent, tuple(self.pos), self.custom_mode)
                )
                if silent:
                    continue
            self._handle(now, msg)

    def _handle(self, now: float, msg) -> None:
        mtype = msg.get_type()
        if mtype.startswith("MISSION_") or mtype in ("PARAM_SET", "PARAM_REQUEST_READ"):
            self._handle_fence(now, msg)
        elif mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system not in (0, self.sysid):
                return
            self._handle_command(now, msg)
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system != self.sysid:
                return
            with self._lock:
                self._handle_setpoint(now, msg)
        elif mtype == "SET_MODE":
            if msg.target_system == self.sysid and msg.custom_mode in COPTER_MODES:
                with self._lock:
                    self._set_mode(int(msg.custom_mode))

    def _handle_fence(self, now: float, msg) -> None:
        """The fence's messages for us (component 1 or 0), answered to the sender."""
        if getattr(msg, "target_system", 0) not in (0, self.sysid):
            return
        if getattr(msg, "target_component", 0) not in (0, 1):
            return
        mtype = msg.get_type()
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        with self._lock:
            if mtype == "PARAM_SET":
                replies = self.fence.param_set(msg.param_id, float(msg.param_value))
            elif mtype == "PARAM_REQUEST_READ":
                replies = self.fence.param_value(msg.param_id)
            else:
                replies = self.fence.on_mission(now, peer, msg)
        self._send_replies(replies)

    def _fence_timers(self, now: float) -> None:
        """The upload's re-requests, and the texts the vehicle raised itself."""
        with self._lock:
            replies = self.fence.poll(now)
            texts, self._texts = self._texts, []
        self._send_replies(replies)
        for t in texts:
            self.conn.mav.statustext_send(MAV_SEVERITY_CRITICAL, t.encode())

    def _send_replies(self, replies: List[Reply]) -> None:
        with self._lock:
            if self._silent:
                return
        for r in replies:
            r(self.conn.mav)

    def fence_items(self) -> List[FenceItem]:
        """The fence items it stores (thread-safe copy)."""
        with self._lock:
            return list(self.fence.items)

    def _check_fence(self, now: float) -> None:
        """The breach test (lock held): a new breach in flight switches to RTL
        or LAND on its own, once, as ArduCopter does, but never out of LAND."""
        if not self.armed or not self.fence.active():
            return
        g = self.spec.origin.ned_to_geodetic(self.pos)
        alt = -(self.pos[2] - self.spec.start_ned[2])
        breach, mode = self.fence.check(g.lat_deg, g.lon_deg, alt, not self.landed)
        if not breach:
            return
        if mode is not None and mode != self.custom_mode and self.custom_mode != LAND:
            self._set_mode(mode)
        self._texts.append("Fence Breached")
        self.events.append((now, f"fence breached: mode {self.custom_mode}"))

    def _handle_setpoint(self, now: float, msg) -> None:
        if self.custom_mode != GUIDED or msg.coordinate_frame != MAV_FRAME_LOCAL_NED:
            return
        if self.takeoff_started is not None and now - self.takeoff_started < self.spec.takeoff_spoolup_s:
            # ArduCopter: a target while still on the ground cancels the takeoff.
            self.takeoff_alt_m = None
            self.takeoff_started = None
            self.events.append((now, "takeoff cancelled by early setpoint"))
            return
        if self.landed:
            return
        mask = int(msg.type_mask)
        pos = None if mask & IGNORE_POS == IGNORE_POS else [msg.x, msg.y, msg.z]
        vel = None if mask & IGNORE_VEL == IGNORE_VEL else [msg.vx, msg.vy, msg.vz]
        values = (pos or []) + (vel or [])
        if not all(math.isfinite(v) for v in values):
            self.events.append((now, "non-finite setpoint ignored"))
            return
        self.target_pos = pos
        self.target_vel = vel
        self.takeoff_alt_m = None

    def _ack(self, command: int, result: int, target_system: int, target_component: int) -> None:
        self.sent_acks.append((time.monotonic(), command, result))
        with self._lock:
            if self._silent:
                return
        self.conn.mav.command_ack_send(command, result, 0, 0, target_system, target_component)

    def _handle_command(self, now: float, msg) -> None:
        cmd = int(msg.command)
        with self._lock:
            left = self._withhold.get(cmd, 0)
            if left > 0:
                self._withhold[cmd] = left - 1
                self.events.append((now, f"withheld {cmd}"))
                return
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        p7 = msg.param7 if msg.get_type() == "COMMAND_LONG" else msg.z
        src_sys = msg.get_srcSystem()
        src_comp = msg.get_srcComponent()
        result = MAV_RESULT_UNSUPPORTED
        send_after: List[int] = []
        with self._lock:
            if cmd == CMD_SET_MESSAGE_INTERVAL:
                msg_id, interval = int(p[0]), p[1]
                if interval == -1:
                    self.intervals_us.pop(msg_id, None)
                elif interval == 0:
                    self.intervals_us.pop(msg_id, None)  # default: not streamed
                else:
                    self.intervals_us[msg_id] = int(interval)
                self._next_send.pop(msg_id, None)
                result = MAV_RESULT_ACCEPTED
            elif cmd == CMD_REQUEST_MESSAGE:
                if int(p[0]) in (MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION, MSG_HEARTBEAT, MSG_SYS_STATUS):
                    result = MAV_RESULT_ACCEPTED
                    send_after.append(int(p[0]))
                else:
                    result = MAV_RESULT_UNSUPPORTED
            elif cmd == CMD_DO_SET_MODE:
                mode = int(p[1])
                if int(p[0]) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and mode in COPTER_MODES:
                    self._set_mode(mode)
                    result = MAV_RESULT_ACCEPTED
                else:
                    result = MAV_RESULT_DENIED
            elif cmd == CMD_COMPONENT_ARM_DISARM:
                if p[0] == 1.0:
                    if now - self.t0 < self.spec.arm_refuse_s:
                        result = MAV_RESULT_FAILED
                        self._pending_text = "Arm: Need Position Estimate"
                    elif self.armed:
                        result = MAV_RESULT_ACCEPTED
                    else:
                        self.armed = True
                        self.armed_at = now
                        self._hb_now = self.spec.heartbeat_on_change
                        result = MAV_RESULT_ACCEPTED
                        self.events.append((now, "armed"))
                elif p[0] == 0.0:
                    if self.landed or p[1] == 21196.0:
                        self.armed = False
                        result = MAV_RESULT_ACCEPTED
                    else:
                        result = MAV_RESULT_FAILED
            elif cmd == CMD_NAV_TAKEOFF:
                if self.custom_mode == GUIDED and self.armed and self.landed:
                    self.takeoff_alt_m = float(p7)
                    self.takeoff_started = now
                    result = MAV_RESULT_ACCEPTED
                    self.events.append((now, f"takeoff {p7}"))
                else:
                    result = MAV_RESULT_FAILED
            elif cmd == CMD_NAV_LAND:
                self._set_mode(LAND)
                result = MAV_RESULT_ACCEPTED
            elif cmd == CMD_NAV_RETURN_TO_LAUNCH:
                self._set_mode(RTL)
                result = MAV_RESULT_ACCEPTED
        text = getattr(self, "_pending_text", None)
        if text:
            self._pending_text = None
            self.conn.mav.statustext_send(3, text.encode())
        self._ack(cmd, result, src_sys, src_comp)
        for m in send_after:
            self._send_message(m)

    def _set_mode(self, mode: int) -> None:
        """Enter ``mode`` (lock held). Holds brake where the vehicle is."""
        self.custom_mode = mode
        self._hb_now = self.spec.heartbeat_on_change
        if mode in (LOITER, BRAKE, POSHOLD, GUIDED):
            self.hold_point = list(self.pos)
            self.target_pos = None if mode == GUIDED else self.target_pos
            self.target_vel = None
        if mode != GUIDED:
            self.takeoff_alt_m = None
            self.takeoff_started = None

    # --- physics (lock held)

    def _step(self, now: float, dt: float) -> None:
        sp = self.spec
        if sp.path:
            self._follow_path(now)
            return
        self._check_fence(now)
        goal: Optional[List[float]] = None
        ff = [0.0, 0.0, 0.0]
        climb = False
        if self.armed and self.landed and self.takeoff_alt_m is None:
            if self.armed_at is not None and now - self.armed_at > sp.auto_disarm_s:
                self.armed = False
                self.events.append((now, "auto-disarmed"))
        if not self.armed:
            self.vel = [0.0, 0.0, 0.0]
            return
        if self.custom_mode == GUIDED:
            if self.takeoff_alt_m is not None and self.takeoff_started is not None:
                if now - self.takeoff_started >= sp.takeoff_spoolup_s:
                    goal = [self.pos[0], self.pos[1], -self.takeoff_alt_m]
                    climb = True
                    self.landed = False
                    if abs(self.pos[2] + self.takeoff_alt_m) < 0.1:
                        self.hold_point = list(goal)
                        self.takeoff_alt_m = None
                        self.takeoff_started = None
            elif self.target_pos is not None:
                goal = list(self.target_pos)
                if self.target_vel is not None:
                    ff = list(self.target_vel)
            elif self.target_vel is not None:
                goal = None
                ff = list(self.target_vel)
            else:
                goal = self.hold_point
        elif self.custom_mode in (LOITER, BRAKE, POSHOLD):
            goal = self.hold_point
        elif self.custom_mode == RTL:
            n0, e0, _ = sp.start_ned
            if math.hypot(self.pos[0] - n0, self.pos[1] - e0) > 0.5:
                goal = [n0, e0, min(self.pos[2], -15.0)]
            else:
                goal = [n0, e0, 0.0]
        elif self.custom_mode == LAND:
            goal = [self.pos[0], self.pos[1], 0.0]
        if goal is None and ff == [0.0, 0.0, 0.0]:
            goal = list(self.pos)
        want = list(ff)
        if goal is not None:
            for i in range(3):
                want[i] += sp.gain_per_s * (goal[i] - self.pos[i])
        h = math.hypot(want[0], want[1])
        if h > sp.max_speed_mps:
            want[0] *= sp.max_speed_mps / h
            want[1] *= sp.max_speed_mps / h
        vz_cap = sp.climb_speed_mps if climb or want[2] < 0 else 1.5
        want[2] = max(-vz_cap, min(vz_cap, want[2]))
        self.vel = want
        for i in range(3):
            self.pos[i] += want[i] * dt
        if self.pos[2] >= 0.0 and not climb:
            self.pos[2] = 0.0
            if self.custom_mode in (LAND, RTL) or want[2] > 0:
                if not self.landed:
                    self.landed = True
                    self.events.append((now, "landed"))
                if self.custom_mode in (LAND, RTL):
                    self.armed = False

    def _follow_path(self, now: float) -> None:
        path = self.spec.path or []
        t = now - self.t0
        if t <= path[0][0]:
            p = list(path[0][1])
        elif t >= path[-1][0]:
            p = list(path[-1][1])
        else:
            p = list(path[-1][1])
            for (ta, pa), (tb, pb) in zip(path, path[1:]):
                if ta <= t <= tb:
                    a = (t - ta) / (tb - ta) if tb > ta else 0.0
                    p = [pa[i] + a * (pb[i] - pa[i]) for i in range(3)]
                    break
        self.vel = [0.0, 0.0, 0.0]
        self.pos = p
        self.landed = p[2] >= -0.05

    # --- telemetry

    def _send_heartbeat(self) -> None:
        with self._lock:
            base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            mode = self.custom_mode
            status = MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, status, 3)
        self.last_heartbeat_sent = time.monotonic()

    def _send_sys_status(self) -> None:
        self.conn.mav.sys_status_send(0, 0, 0, 100, 12600, 100, 90, 0, 0, 0, 0, 0, 0)

    def _send_streams(self, now: float) -> None:
        with self._lock:
            due = []
            for msg_id, interval_us in self.intervals_us.items():
                if interval_us <= 0:
                    continue
                nxt = self._next_send.get(msg_id, now)
                if now >= nxt:
                    self._next_send[msg_id] = max(nxt + interval_us / 1e6, now - 0.05)
                    due.append(msg_id)
        for msg_id in due:
            self._send_message(msg_id)

    def _send_message(self, msg_id: int) -> None:
        with self._lock:
            if self._silent:
                return
            pos = list(self.pos)
            vel = list(self.vel)
        o = self.spec.origin
        mav = self.conn.mav
        if msg_id == MSG_LOCAL_POSITION_NED:
            mav.local_position_ned_send(self._now_ms(), pos[0], pos[1], pos[2], vel[0], vel[1], vel[2])
        elif msg_id == MSG_GLOBAL_POSITION_INT:
            g = o.ned_to_geodetic(pos)
            mav.global_position_int_send(
                self._now_ms(),
                int(round(g.lat_deg * 1e7)),
                int(round(g.lon_deg * 1e7)),
                int(round(g.alt_m * 1000.0)),
                int(round(-pos[2] * 1000.0)),
                int(round(vel[0] * 100)),
                int(round(vel[1] * 100)),
                int(round(vel[2] * 100)),
                0,
            )
        elif msg_id == MSG_GPS_GLOBAL_ORIGIN:
            mav.gps_global_origin_send(
                int(round(o.lat_deg * 1e7)),
                int(round(o.lon_deg * 1e7)),
                int(round(o.alt_m * 1000.0)),
                int(time.time() * 1e6),
            )
        elif msg_id == MSG_HOME_POSITION:
            h = o.ned_to_geodetic(self.spec.start_ned)
            mav.home_position_send(
                int(round(h.lat_deg * 1e7)),
                int(round(h.lon_deg * 1e7)),
                int(round(h.alt_m * 1000.0)),
                self.spec.start_ned[0],
                self.spec.start_ned[1],
                self.spec.start_ned[2],
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(time.time() * 1e6),
            )
        elif msg_id == MSG_HEARTBEAT:
            self._send_heartbeat()
        elif msg_id == MSG_SYS_STATUS:
            self._send_sys_status()


class FakeFleet:
    """N fake vehicles; a context manager that stops them all on exit."""

    def __init__(self, specs: Sequence[VehicleSpec]):
        self.vehicles: Dict[int, FakeVehicle] = {s.sysid: FakeVehicle(s) for s in specs}

    def __enter__(self) -> "FakeFleet":
        for v in self.vehicles.values():
            v.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def __getitem__(self, sysid: int) -> FakeVehicle:
        return self.vehicles[sysid]

    def __iter__(self):
        return iter(self.vehicles.values())

    def start(self) -> "FakeFleet":
        return self.__enter__()

    def stop(self) -> None:
        for v in self.vehicles.values():
            v.stop()


def spread_origins(n: int, spacing_m: float = 20.0, base: Geodetic = BASE_ORIGIN) -> List[Geodetic]:
    """N origins ``spacing_m`` apart east of ``base`` (as a row of pads)."""
    return [base.ned_to_geodetic((0.0, i * spacing_m, 0.0)) for i in range(n)]


# --- a GCS-side verifier for MAVLink 2 signatures (pymavlink's own code path)


def verify_signed(raw_frames: Sequence[bytes], key: bytes) -> Tuple[int, int, int]:
    """Decode each raw frame with pymavlink with ``key`` installed.

    Returns (good, bad, unsigned): pymavlink's own signing counters, so the
    check is the reference implementation's, not ours.
    """
    mav = mavlink2.MAVLink(None)
    mav.signing.secret_key = key
    mav.signing.allow_unsigned_callback = None
    good = bad = unsigned = 0
    for raw in raw_frames:
        if len(raw) < 1 or raw[0] != 0xFD or len(raw) < 10 or not (raw[2] & 0x01):
            unsigned += 1
            continue
        try:
            mav.decode(bytearray(raw))
            good += 1
        except mavlink2.MAVError:
            bad += 1
    return good, bad, unsigned


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy derives from a passphrase (SHA-256)."""
    import hashlib

    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run a fake fleet from the command line until Ctrl-C or --duration."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=3)
    ap.add_argument("--port", type=int, default=14550, help="GCS udpin port (all vehicles send there)")
    ap.add_argument("--ports", type=str, default="", help="comma-separated port per vehicle instead")
    ap.add_argument("--first-sysid", type=int, default=1)
    ap.add_argument("--spacing-m", type=float, default=20.0)
    ap.add_argument("--duration", type=float, default=600.0)
    a = ap.parse_args(argv)
    ports = [int(p) for p in a.ports.split(",") if p] or [a.port] * a.vehicles
    origins = spread_origins(a.vehicles, a.spacing_m)
    specs = [VehicleSpec(sysid=a.first_sysid + i, port=ports[i % len(ports)], origin=origins[i]) for i in range(a.vehicles)]
    with FakeFleet(specs) as fleet:
        end = time.monotonic() + a.duration
        try:
            while time.monotonic() < end:
                time.sleep(1.0)
                line = " ".join(
                    f"[{v.sysid} mode={v.state()['mode']} armed={int(v.state()['armed'])} z={v.state()['pos'][2]:.1f}]" for v in fleet
                )
                print(line, flush=True)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
