"""A ground station for the vehicles' MAVLink 2 ground link, on pymavlink.

    from pyquad import ground
    with ground.Ground("127.0.0.1:14550", passphrase="lab bench") as g:
        ids = g.wait_vehicles(3, timeout=20)          # [1, 2, 3]: system id = vehicle index + 1
        g.arm(1); g.takeoff(1); g.wait_mode(1, "Flying", timeout=20)
        g.goto(1, [0.0, -1.0, 2.0])                   # world frame: x north, y west, z up
        tel = g.telemetry(5.0, system=1)              # numpy arrays per message
        tel.position()                                # (n, 3) world positions
        g.set_param(1, "MPC_MAX_TILT", 12.0)
        g.land(1)

The vehicles speak MAVLink 2 in NED (x north, y east, z down; body FRD); the project's world
frame is NWU (x north, y west, z up; body FLU): a half turn about x. Everything this module takes
or gives in the *world* frame is converted here (:func:`ned_from_world`, :func:`world_from_ned`,
...); the raw messages in :class:`Telemetry` keep their NED fields as sent.

Frames are signed with a 32-byte key (``key=``, bytes or 64 hex digits) or the SHA-256 of a
passphrase (``passphrase=``, MAVProxy's and QGroundControl's convention). The client listens on
``listen`` (the address the vehicles were told with ``flight sil --ground``); it answers to every
vehicle it heard from, and ``peers=`` (the vehicles' ground ports, ``plan.json``'s
``ground.bind``) lets it speak first: a vehicle streams its telemetry to any address that sent it
an authenticated frame, and this client sends a GCS HEARTBEAT every second.

Only pymavlink, numpy and the standard library are used (``pip install pyquad[ground]``).
"""

from __future__ import annotations

import hashlib
import math
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "ALL",
    "MODES",
    "PARAM_ERROR_KNOWN",
    "Ack",
    "CommandRefused",
    "Ground",
    "ParamRefused",
    "Recorder",
    "Telemetry",
    "euler_ned_from_world",
    "key_from_passphrase",
    "ned_from_world",
    "quat_ned_from_world",
    "rates_ned_from_world",
    "world_from_euler_ned",
    "world_from_ned",
    "world_from_quat_ned",
    "world_from_rates_ned",
]

#: ``target_system`` 0: every vehicle.
ALL = 0

#: The failsafe's modes by HEARTBEAT ``custom_mode`` code.
MODES = ("Disarmed", "Armed", "TakeOff", "Flying", "Landing", "Landed")

#: Modes in which the vehicle reports MAV_MODE_FLAG_SAFETY_ARMED.
ARMED_MODES = frozenset({"Armed", "TakeOff", "Flying", "Landing"})

#: Whether the installed pymavlink's common dialect decodes PARAM_ERROR (id 345). Without it a
#: refused PARAM_SET is recognised by the PARAM_VALUE carrying the unchanged value.
PARAM_ERROR_KNOWN = hasattr(mavlink, "MAVLINK_MSG_ID_PARAM_ERROR")

#: MAV_RESULT names by code.
RESULTS = {
    v: k[len("MAV_RESULT_") :]
    for k, v in vars(mavlink).items()
    if k.startswith("MAV_RESULT_") and isinstance(v, int) and k != "MAV_RESULT_ENUM_END"
}

_MAVLINK_EPOCH = 1420070400  # 2015-01-01 UTC: the signing timestamp's origin (10 µs units)
_KILL_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: force (the kill switch)
_GCS_COMPONENT = 190  # MAV_COMP_ID_MISSIONPLANNER, what QGroundControl uses
_EVENT_TYPES = frozenset({"COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE", "PARAM_ERROR", "HEARTBEAT"})
#: SET_POSITION_TARGET_LOCAL_NED: position used; velocity, acceleration and yaw rate ignored.
_POSITION_ONLY = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


# ---------------------------------------------------------------------------------------------
# Frames: world NWU / FLU <-> MAVLink NED / FRD, a half turn about x (M = diag(1, -1, -1)).


def _array(v: Any, name: str, last: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 0 or a.shape[-1] != last:
        raise ValueError(f"{name}: expected shape (..., {last}), got {a.shape}")
    return a


def ned_from_world(v: Any) -> np.ndarray:
    """World (x north, y west, z up) position or velocity, shape (..., 3), to NED."""
    return _array(v, "v", 3) * np.array([1.0, -1.0, -1.0])


def world_from_ned(v: Any) -> np.ndarray:
    """NED position or velocity, shape (..., 3), to the world frame (its own inverse)."""
    return _array(v, "v", 3) * np.array([1.0, -1.0, -1.0])


def euler_ned_from_world(rpy: Any) -> np.ndarray:
    """Z-Y-X Euler angles (roll, pitch, yaw) of a world/FLU attitude to NED/FRD: (r, -p, -y)."""
    return _array(rpy, "rpy", 3) * np.array([1.0, -1.0, -1.0])


def world_from_euler_ned(rpy: Any) -> np.ndarray:
    """Z-Y-X Euler angles of a NED/FRD attitude to the world/FLU frame: (r, -p, -y)."""
    return _array(rpy, "rpy", 3) * np.array([1.0, -1.0, -1.0])


def rates_ned_from_world(pqr: Any) -> np.ndarray:
    """Body rates FLU (p, q, r) to FRD: (p, -q, -r)."""
    return _array(pqr, "pqr", 3) * np.array([1.0, -1.0, -1.0])


def world_from_rates_ned(pqr: Any) -> np.ndarray:
    """Body rates FRD to FLU: (p, -q, -r)."""
    return _array(pqr, "pqr", 3) * np.array([1.0, -1.0, -1.0])


def quat_ned_from_world(q: Any) -> np.ndarray:
    """Attitude quaternion [w, x, y, z] world/FLU to NED/FRD (R_ned = M R_world M): (w, x, -y, -z)."""
    return _array(q, "q", 4) * np.array([1.0, 1.0, -1.0, -1.0])


def world_from_quat_ned(q: Any) -> np.ndarray:
    """Attitude quaternion [w, x, y, z] NED/FRD to world/FLU: (w, x, -y, -z)."""
    return _array(q, "q", 4) * np.array([1.0, 1.0, -1.0, -1.0])


# ---------------------------------------------------------------------------------------------
# Keys, answers, errors.


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key of a passphrase: SHA-256 of its UTF-8 bytes (MAVProxy, QGC)."""
    if not isinstance(passphrase, str) or not passphrase:
        raise ValueError("passphrase: a non-empty string is needed")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def _key(key: bytes | bytearray | str | None, passphrase: str | None) -> bytes | None:
    if key is not None and passphrase is not None:
        raise ValueError("give either key or passphrase, not both")
    if passphrase is not None:
        return key_from_passphrase(passphrase)
    if key is None:
        return None
    if isinstance(key, str):
        try:
            raw = bytes.fromhex(key)
        except ValueError:
            raise ValueError("key: a hex string must be 64 hex digits") from None
    elif isinstance(key, (bytes, bytearray)):
        raw = bytes(key)
    else:
        raise ValueError(f"key: bytes or a hex string, not {type(key).__name__}")
    if len(raw) != 32:
        raise ValueError(f"key: a MAVLink 2 signing key is 32 bytes, got {len(raw)}")
    return raw


def _address(text: str, name: str) -> tuple[str, int]:
    host, sep, port = str(text).rpartition(":")
    if not sep or not host:
        raise ValueError(f"{name}: expected host:port, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{name}: bad port in {text!r}") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"{name}: port {p} out of range")
    return host, p


def _byte(value: int, name: str, low: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= 255:
        raise ValueError(f"{name}: an integer in {low}..255, got {value!r}")
    return int(value)


def _system(system: int) -> int:
    return _byte(system, "system", low=1)


def _mode_name(mode: str) -> str:
    for m in MODES:
        if isinstance(mode, str) and m.lower() == mode.lower():
            return m
    raise ValueError(f"unknown mode {mode!r}: one of {', '.join(MODES)}")


def _param_id(name: str) -> str:
    if not isinstance(name, str) or not 1 <= len(name) <= 16 or not name.isascii() or not name.isprintable():
        raise ValueError(f"parameter name: 1 to 16 printable ASCII characters, got {name!r}")
    return name


def _f32(x: float) -> float:
    return float(np.float32(x))


def mode_name(custom_mode: int) -> str:
    """The failsafe mode name of a HEARTBEAT ``custom_mode`` code."""
    return MODES[custom_mode] if 0 <= custom_mode < len(MODES) else f"unknown({custom_mode})"


@dataclass(frozen=True)
class Ack:
    """A COMMAND_ACK from ``system``."""

    system: int
    command: int
    result: int
    result_param2: int
    #: The STATUSTEXT the vehicle sent with a refusal (empty if none).
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        return RESULTS.get(self.result, str(self.result))


class CommandRefused(RuntimeError):
    """A command answered with anything but MAV_RESULT_ACCEPTED (DENIED, FAILED, UNSUPPORTED...)."""

    def __init__(self, ack: Ack):
        self.ack = ack
        self.system = ack.system
        self.command = ack.command
        self.result = ack.result
        self.result_param2 = ack.result_param2
        self.reason = ack.reason
        why = {1: "not allowed in this mode", 2: "not ready"}.get(ack.result_param2, "")
        super().__init__(
            f"system {ack.system}: command {ack.command} {ack.result_name}"
            + (f" ({why})" if why and ack.result == mavlink.MAV_RESULT_DENIED else "")
            + (f": {ack.reason}" if ack.reason else "")
        )


class ParamRefused(RuntimeError):
    """A PARAM_SET the vehicle refused; ``current`` is the value it kept."""

    def __init__(self, system: int, name: str, value: float, current: float | None, error: int | None, reason: str):
        self.system = system
        self.name = name
        self.value = value
        self.current = current
        #: MAV_PARAM_ERROR code from PARAM_ERROR (None if none arrived or pymavlink lacks it).
        self.error = error
        self.reason = reason
        super().__init__(
            f"system {system}: {name} = {value!r} refused"
            + (f" (error {error})" if error is not None else "")
            + (f", kept {current!r}" if current is not None else "")
            + (f": {reason}" if reason else "")
        )


# ---------------------------------------------------------------------------------------------
# Telemetry: messages as numpy columns.


class Telemetry(dict):
    """Recorded messages: ``tel[name][field]`` is a numpy array, one entry per message.

    Every message name maps to its fields plus ``t`` (receive time, ``time.monotonic()`` s) and
    ``system`` (sender). Array fields (``q`` of ATTITUDE_TARGET) are (n, k). The helpers return
    world-frame (NWU) arrays of one system (``system=`` may be omitted when only one was recorded).
    """

    def of(self, name: str, system: int | None = None) -> dict[str, np.ndarray]:
        """The columns of ``name``, restricted to ``system`` (all if None and only one sent it)."""
        if name not in self:
            raise KeyError(f"no {name} recorded (recorded: {', '.join(sorted(self)) or 'nothing'})")
        cols = self[name]
        systems = np.unique(cols["system"])
        if system is None:
            if len(systems) > 1:
                raise ValueError(f"{name} from systems {systems.tolist()}: pass system=")
            return cols
        keep = cols["system"] == system
        if not keep.any():
            raise KeyError(f"no {name} from system {system} (from {systems.tolist()})")
        return {k: v[keep] for k, v in cols.items()}

    def times(self, name: str, system: int | None = None) -> np.ndarray:
        return self.of(name, system)["t"]

    def rate(self, name: str, system: int | None = None) -> float:
        """Mean rate of ``name`` [Hz]: (n - 1) / (last - first receive time)."""
        t = self.times(name, system)
        return (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0

    def position(self, system: int | None = None) -> np.ndarray:
        """(n, 3) world positions [m] from LOCAL_POSITION_NED."""
        c = self.of("LOCAL_POSITION_NED", system)
        return world_from_ned(np.column_stack([c["x"], c["y"], c["z"]]))

    def velocity(self, system: int | None = None) -> np.ndarray:
        """(n, 3) world velocities [m/s] from LOCAL_POSITION_NED."""
        c = self.of("LOCAL_POSITION_NED", system)
        return world_from_ned(np.column_stack([c["vx"], c["vy"], c["vz"]]))

    def attitude(self, system: int | None = None) -> np.ndarray:
        """(n, 3) world Z-Y-X Euler angles (roll, pitch, yaw) [rad] from ATTITUDE."""
        c = self.of("ATTITUDE", system)
        return world_from_euler_ned(np.column_stack([c["roll"], c["pitch"], c["yaw"]]))

    def rates(self, system: int | None = None) -> np.ndarray:
        """(n, 3) FLU body rates (p, q, r) [rad/s] from ATTITUDE."""
        c = self.of("ATTITUDE", system)
        return world_from_rates_ned(np.column_stack([c["rollspeed"], c["pitchspeed"], c["yawspeed"]]))

    def quaternion(self, system: int | None = None) -> np.ndarray:
        """(n, 4) world attitude quaternions [w, x, y, z] from ATTITUDE_QUATERNION."""
        c = self.of("ATTITUDE_QUATERNION", system)
        return world_from_quat_ned(np.column_stack([c["q1"], c["q2"], c["q3"], c["q4"]]))

    def target(self, system: int | None = None) -> np.ndarray:
        """(n, 3) world position references [m] from POSITION_TARGET_LOCAL_NED."""
        c = self.of("POSITION_TARGET_LOCAL_NED", system)
        return world_from_ned(np.column_stack([c["x"], c["y"], c["z"]]))

    def pwm(self, system: int | None = None) -> np.ndarray:
        """(n, 4) motor PWM [%] from SERVO_OUTPUT_RAW (1000 + 10 x percent µs)."""
        c = self.of("SERVO_OUTPUT_RAW", system)
        raw = np.column_stack([c[f"servo{i}_raw"] for i in range(1, 5)]).astype(float)
        return (raw - 1000.0) / 10.0

    def modes(self, system: int | None = None) -> list[str]:
        """Mode names of the recorded HEARTBEATs."""
        return [mode_name(int(m)) for m in self.of("HEARTBEAT", system)["custom_mode"]]


class Recorder:
    """Collects messages from :meth:`Ground.record` until closed; :meth:`telemetry` any time."""

    def __init__(self, system: int | None, messages: set[str] | None):
        self.system = system
        self.messages = messages
        self._rows: list[tuple[float, int, Any]] = []
        self._lock = threading.Lock()

    def _add(self, t: float, system: int, msg: Any) -> None:
        if (self.system is None or system == self.system) and (
            self.messages is None or msg.get_type() in self.messages
        ):
            with self._lock:
                self._rows.append((t, system, msg))

    def telemetry(self) -> Telemetry:
        with self._lock:
            rows = list(self._rows)
        grouped: dict[str, list[tuple[float, int, Any]]] = {}
        for row in rows:
            grouped.setdefault(row[2].get_type(), []).append(row)
        tel = Telemetry()
        for name, group in grouped.items():
            cols: dict[str, np.ndarray] = {
                "t": np.array([r[0] for r in group]),
                "system": np.array([r[1] for r in group], dtype=int),
            }
            for f in group[0][2].get_fieldnames():
                values = [getattr(r[2], f) for r in group]
                cols[f] = np.array(values)
            tel[name] = cols
        return tel


# ---------------------------------------------------------------------------------------------
# The client.


@dataclass
class _Vehicle:
    address: tuple[str, int] | None = None
    latest: dict[str, tuple[float, Any]] = field(default_factory=dict)
    params: dict[int, tuple[str, float, float]] = field(default_factory=dict)  # index -> id, value, t
    param_count: int | None = None
    chunks: dict[int, list[str]] = field(default_factory=dict)


class Ground:
    """A ground station on UDP ``listen`` ("host:port"; port 0 picks a free one, see ``address``).

    ``key`` (32 bytes or 64 hex digits) or ``passphrase`` signs what is sent and checks what is
    received; without either, ``allow_unsigned=True`` is required (lab bench: the vehicle must run
    with ``--ground-unsigned``). With a key, ``allow_unsigned`` also accepts unsigned frames in.
    ``peers``: vehicle addresses ("host:port") to speak to before hearing them. A receive thread
    keeps the latest state of every vehicle; methods block until their answer or ``timeout``.
    """

    def __init__(
        self,
        listen: str = "127.0.0.1:14550",
        *,
        key: bytes | str | None = None,
        passphrase: str | None = None,
        allow_unsigned: bool = False,
        source_system: int = 255,
        source_component: int = _GCS_COMPONENT,
        link_id: int = 0,
        peers: Iterable[str] = (),
        heartbeat_period: float | None = 1.0,
    ):
        self._key = _key(key, passphrase)
        if self._key is None and not allow_unsigned:
            raise ValueError("a key or passphrase is needed (allow_unsigned=True for an unsigned lab link)")
        self.source_system = _byte(source_system, "source_system", low=1)
        self.source_component = _byte(source_component, "source_component")
        link_id = _byte(link_id, "link_id")
        self._peers = [_address(p, "peers") for p in peers]
        bind = _address(listen, "listen")
        if heartbeat_period is not None and not (math.isfinite(heartbeat_period) and heartbeat_period > 0):
            raise ValueError(f"heartbeat_period: positive seconds or None, got {heartbeat_period!r}")
        self._heartbeat_period = heartbeat_period

        self._mav = mavlink.MAVLink(None, srcSystem=self.source_system, srcComponent=self.source_component)
        self._mav.robust_parsing = True
        if self._key is not None:
            self._mav.signing.secret_key = self._key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = link_id
            self._mav.signing.timestamp = self._now_stamp()
            if allow_unsigned:
                self._mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: True

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind(bind)
        except OSError as e:
            self._sock.close()
            raise OSError(f"cannot listen on {listen}: {e}") from e
        self._sock.setblocking(False)
        self.address: str = "%s:%d" % self._sock.getsockname()[:2]

        self._mav_lock = threading.Lock()  # the codec: parser state, sequence, signing timestamp
        self._cond = threading.Condition()  # everything below
        self._vehicles: dict[int, _Vehicle] = {}
        self._heard: set[int] = set()
        self._events: list[tuple[int, float, int, str, Any]] = []  # numbered _events_base + 1, ...
        self._events_base = 0
        self._n = 0
        self._recorders: list[Recorder] = []
        #: Frames refused by the codec (bad signature, CRC, unknown id...), and the last reason.
        self.rejected = 0
        self.last_rejection = ""
        self.received = 0
        #: Called with every frame as sent (bytes), e.g. to log or to test replay protection.
        self.on_send: Callable[[bytes], None] | None = None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"ground {self.address}", daemon=True)
        self._thread.start()

    # -- lifetime -------------------------------------------------------------------------------

    def __enter__(self) -> "Ground":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Stops the receive thread and closes the socket (idempotent)."""
        if not self._closed.is_set():
            self._closed.set()
            self._thread.join(timeout=2.0)
            self._sock.close()

    # -- the receive thread ---------------------------------------------------------------------

    @staticmethod
    def _now_stamp() -> int:
        return int((time.time() - _MAVLINK_EPOCH) * 100_000)

    def _run(self) -> None:
        next_heartbeat = time.monotonic()
        while not self._closed.is_set():
            try:
                ready, _, _ = select.select([self._sock], [], [], 0.05)
            except (OSError, ValueError):
                return
            if ready:
                self._drain()
            if self._heartbeat_period is not None and time.monotonic() >= next_heartbeat:
                next_heartbeat = time.monotonic() + self._heartbeat_period
                try:
                    self._send(
                        self._mav.heartbeat_encode(
                            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
                        ),
                        ALL,
                    )
                except OSError:
                    pass

    def _drain(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            t = time.monotonic()
            with self._mav_lock:
                try:
                    msgs = self._mav.parse_buffer(data) or []
                except Exception as e:  # a frame pymavlink cannot even frame
                    msgs = []
                    self.rejected += 1
                    self.last_rejection = str(e)
                # One datagram, whole frames: nothing carries over to the next.
                self._mav.buf = bytearray()
                self._mav.buf_index = 0
                self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            for m in msgs:
                self._handle(m, addr, t)

    def _handle(self, m: Any, addr: tuple[str, int], t: float) -> None:
        name = m.get_type()
        if name == "BAD_DATA":
            self.rejected += 1
            self.last_rejection = str(getattr(m, "reason", "bad data"))
            return
        sysid = m.get_srcSystem()
        if sysid == self.source_system:
            return  # another ground client on our system id
        self.received += 1
        with self._cond:
            v = self._vehicles.setdefault(sysid, _Vehicle())
            v.address = addr
            v.latest[name] = (t, m)
            if name == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS:
                self._heard.add(sysid)
            elif name == "PARAM_VALUE":
                v.params[m.param_index] = (m.param_id, float(m.param_value), t)
                v.param_count = m.param_count
            if name == "STATUSTEXT":
                text = self._statustext(v, m)
                if text is not None:
                    self._event(t, sysid, name, (m.severity, text))
            elif name in _EVENT_TYPES:
                self._event(t, sysid, name, m)
            recorders = list(self._recorders)
            self._cond.notify_all()
        for r in recorders:
            r._add(t, sysid, m)

    def _event(self, t: float, sysid: int, name: str, payload: Any) -> None:
        self._n += 1
        self._events.append((self._n, t, sysid, name, payload))
        if len(self._events) > 50_000:  # keep the newest half: no waiter looks that far back
            del self._events[:25_000]
            self._events_base += 25_000

    @staticmethod
    def _statustext(v: _Vehicle, m: Any) -> str | None:
        text = m.text if isinstance(m.text, str) else bytes(m.text).decode("utf-8", "replace")
        text = text.split("\0", 1)[0]
        chunk_id = getattr(m, "id", 0)
        if not chunk_id:
            return text
        parts = v.chunks.setdefault(chunk_id, [])
        parts.append(text)
        if len(text) < 50 or len(parts) > 20:
            del v.chunks[chunk_id]
            return "".join(parts)
        return None

    # -- sending --------------------------------------------------------------------------------

    def _destinations(self, target: int) -> list[tuple[str, int]]:
        with self._cond:
            known = {s: v.address for s, v in self._vehicles.items() if v.address and s in self._heard}
        if target != ALL and target in known:
            return [known[target]]  # type: ignore[list-item]
        return list(dict.fromkeys([*known.values(), *self._peers]))  # type: ignore[list-item]

    def _send(self, msg: Any, target: int) -> None:
        dest = self._destinations(target)
        with self._mav_lock:
            if self._key is not None:
                self._mav.signing.timestamp = max(self._mav.signing.timestamp, self._now_stamp())
            buf = bytes(msg.pack(self._mav))
            self._mav.seq = (self._mav.seq + 1) % 256
        if self.on_send is not None:
            self.on_send(buf)
        for addr in dest:
            try:
                self._sock.sendto(buf, addr)
            except OSError:
                pass

    def send(self, msg: Any, target: int = ALL) -> None:
        """Sends any pymavlink message (``g.mav.xxx_encode(...)``) to ``target``'s address."""
        self._send(msg, target)

    @property
    def mav(self) -> Any:
        """The pymavlink codec, for ``*_encode`` of messages this class has no method for."""
        return self._mav

    # -- waiting --------------------------------------------------------------------------------

    def _mark(self) -> int:
        with self._cond:
            return self._n

    def _wait(self, predicate: Callable[[], Any], timeout: float) -> Any:
        """Waits (holding the condition) until ``predicate()`` is truthy; returns it, or None."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                got = predicate()
                if got:
                    return got
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.1))

    def _since(self, after: int) -> list[tuple[int, float, int, str, Any]]:
        """The events numbered after ``after`` (call with the condition held)."""
        return self._events[max(0, after - self._events_base) :]

    def _find(self, after: int, system: int | None, name: str, match: Callable[[Any], bool] = lambda m: True) -> Any:
        """The first event ``name`` from ``system`` after ``after`` that ``match``es: (n, t, system, msg)."""
        for n, t, s, kind, m in self._since(after):
            if kind == name and (system is None or s == system) and match(m):
                return (n, t, s, m)
        return None

    def _texts_after(self, after: int, system: int) -> list[str]:
        return [m[1] for n, t, s, kind, m in self._since(after) if s == system and kind == "STATUSTEXT"]

    def statustexts(self, system: int | None = None) -> list[tuple[float, int, int, str]]:
        """Every STATUSTEXT kept so far: (receive time, system, severity, text)."""
        with self._cond:
            return [
                (t, s, m[0], m[1])
                for n, t, s, kind, m in self._since(0)
                if kind == "STATUSTEXT" and (system is None or s == system)
            ]

    # -- vehicles and their state ---------------------------------------------------------------

    def vehicles(self) -> list[int]:
        """System ids heard in a (non-GCS) HEARTBEAT so far, sorted."""
        with self._cond:
            return sorted(self._heard)

    def wait_vehicles(self, n: int, timeout: float = 20.0) -> list[int]:
        """Waits until ``n`` vehicles sent a HEARTBEAT; their system ids, sorted."""
        if n < 1:
            raise ValueError(f"n: at least 1, got {n}")
        if self._wait(lambda: len(self._heard) >= n, timeout) is None:
            raise TimeoutError(
                f"{len(self._heard)} of {n} vehicles heard on {self.address} within {timeout} s "
                f"(heard {sorted(self._heard)}; {self.received} frames accepted, {self.rejected} rejected"
                + (f", last: {self.last_rejection}" if self.rejected else "")
                + ")"
            )
        return self.vehicles()

    def latest(self, system: int, name: str) -> Any:
        """The latest ``name`` message (pymavlink object) from ``system``; LookupError if none."""
        system = _system(system)
        with self._cond:
            v = self._vehicles.get(system)
            if v is None or name not in v.latest:
                raise LookupError(f"no {name} from system {system} yet")
            return v.latest[name][1]

    def heartbeat(self, system: int) -> Any:
        return self.latest(system, "HEARTBEAT")

    def mode(self, system: int) -> str:
        """The mode name of ``system``'s latest HEARTBEAT (one of :data:`MODES`)."""
        return mode_name(self.heartbeat(system).custom_mode)

    def armed(self, system: int) -> bool:
        """Whether ``system``'s latest HEARTBEAT has MAV_MODE_FLAG_SAFETY_ARMED."""
        return bool(self.heartbeat(system).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def wait_mode(self, system: int, mode: str, timeout: float = 20.0) -> float:
        """Waits for a HEARTBEAT received from now on that reports ``mode``; its receive time."""
        system, want = _system(system), _mode_name(mode)
        mark = self._mark()
        found = self._wait(
            lambda: self._find(mark, system, "HEARTBEAT", lambda m: mode_name(m.custom_mode) == want), timeout
        )
        if found is None:
            try:
                now = self.mode(system)
            except LookupError:
                now = "no HEARTBEAT"
            raise TimeoutError(f"system {system} not {want} within {timeout} s (now {now})")
        return found[1]

    def position(self, system: int) -> np.ndarray:
        """Latest world position (3,) [m] of ``system``."""
        m = self.latest(system, "LOCAL_POSITION_NED")
        return world_from_ned([m.x, m.y, m.z])

    def velocity(self, system: int) -> np.ndarray:
        """Latest world velocity (3,) [m/s] of ``system``."""
        m = self.latest(system, "LOCAL_POSITION_NED")
        return world_from_ned([m.vx, m.vy, m.vz])

    def target(self, system: int) -> np.ndarray:
        """Latest world position reference (3,) [m] the controller of ``system`` flies."""
        m = self.latest(system, "POSITION_TARGET_LOCAL_NED")
        return world_from_ned([m.x, m.y, m.z])

    def wait_message(self, system: int, name: str, timeout: float = 3.0) -> Any:
        """The next ``name`` message from ``system`` received from now on."""
        system = _system(system)
        t0 = time.monotonic()

        def fresh() -> Any:
            v = self._vehicles.get(system)
            got = v.latest.get(name) if v else None
            return got[1] if got and got[0] >= t0 else None

        m = self._wait(fresh, timeout)
        if m is None:
            raise TimeoutError(f"no {name} from system {system} within {timeout} s")
        return m

    def link_errors(self, system: int, fresh: bool = False) -> dict[str, float]:
        """Ground-link drop counters of ``system``'s latest SYS_STATUS (``fresh``: of the next
        one): ``dropped`` (all), ``unsigned``, ``bad_signature``, ``replayed`` (or stale),
        ``other`` (CRC, malformed, unknown id...), ``drop_rate_percent``."""
        m = self.wait_message(system, "SYS_STATUS") if fresh else self.latest(system, "SYS_STATUS")
        return {
            "dropped": m.errors_comm,
            "unsigned": m.errors_count1,
            "bad_signature": m.errors_count2,
            "replayed": m.errors_count3,
            "other": m.errors_count4,
            "drop_rate_percent": m.drop_rate_comm / 100.0,
        }

    # -- telemetry ------------------------------------------------------------------------------

    @contextmanager
    def record(self, system: int | None = None, messages: Iterable[str] | None = None) -> Iterator[Recorder]:
        """Records every message received inside the ``with`` (of ``system``, of ``messages``)."""
        rec = Recorder(None if system is None else _system(system), None if messages is None else set(messages))
        with self._cond:
            self._recorders.append(rec)
        try:
            yield rec
        finally:
            with self._cond:
                self._recorders.remove(rec)

    def telemetry(self, seconds: float, system: int | None = None, messages: Iterable[str] | None = None) -> Telemetry:
        """Records for ``seconds`` and returns the messages as numpy columns (:class:`Telemetry`)."""
        if not (math.isfinite(seconds) and seconds > 0):
            raise ValueError(f"seconds: positive and finite, got {seconds!r}")
        with self.record(system, messages) as rec:
            time.sleep(seconds)
        return rec.telemetry()

    # -- commands -------------------------------------------------------------------------------

    def _command_long(self, target: int, command: int, params: Sequence[float], component: int) -> None:
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG has 7 parameters, got {len(params)}")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if any(math.isinf(x) for x in p):
            raise ValueError(f"command parameters must be finite or NaN, got {p}")
        self._send(self._mav.command_long_encode(target, component, int(command), 0, *p), target)

    def _collect_ack(self, mark: int, system: int, command: int, timeout: float) -> Ack | None:
        ours = (self.source_system, 0)
        found = self._wait(
            lambda: self._find(mark, system, "COMMAND_ACK", lambda m: m.command == command and m.target_system in ours),
            timeout,
        )
        if found is None:
            return None
        m = found[3]
        reason = ""
        if m.result != mavlink.MAV_RESULT_ACCEPTED:
            texts = self._wait(lambda: self._texts_after(mark, system), 0.5)
            reason = "; ".join(texts or [])
        return Ack(system, m.command, m.result, getattr(m, "result_param2", 0), reason)

    def command(self, system: int, command: int, *params: float, timeout: float = 2.0, check: bool = True) -> Ack:
        """Sends COMMAND_LONG ``command`` (params 1-7) to ``system``; its COMMAND_ACK.

        Raises :class:`CommandRefused` unless accepted (``check=False``: returns the Ack), and
        TimeoutError without an answer (not resent: commands like arm are not idempotent).
        """
        system = _system(system)
        mark = self._mark()
        self._command_long(system, command, params, 1)
        ack = self._collect_ack(mark, system, int(command), timeout)
        if ack is None:
            raise TimeoutError(f"no COMMAND_ACK for command {command} from system {system} within {timeout} s")
        if check and not ack.accepted:
            raise CommandRefused(ack)
        return ack

    def command_all(
        self, command: int, *params: float, timeout: float = 2.0, check: bool = True, systems: Iterable[int] | None = None
    ) -> dict[int, Ack]:
        """Sends one COMMAND_LONG with ``target_system`` 0; the acks of ``systems`` (default: every
        vehicle heard). Raises CommandRefused for the first refusal (all acks in ``.acks``)."""
        expect = sorted(_system(s) for s in systems) if systems is not None else self.vehicles()
        if not expect:
            raise LookupError("no vehicle heard yet: wait_vehicles() first")
        mark = self._mark()
        self._command_long(ALL, command, params, 0)
        deadline = time.monotonic() + timeout
        acks: dict[int, Ack] = {}
        for s in expect:
            ack = self._collect_ack(mark, s, int(command), max(0.0, deadline - time.monotonic()))
            if ack is not None:
                acks[s] = ack
        missing = [s for s in expect if s not in acks]
        if missing:
            raise TimeoutError(f"no COMMAND_ACK for command {command} from systems {missing} within {timeout} s")
        refused = [a for a in acks.values() if not a.accepted]
        if check and refused:
            err = CommandRefused(refused[0])
            err.acks = acks  # type: ignore[attr-defined]
            raise err
        return acks

    def arm(self, system: int, **kw: Any) -> Ack:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1 (Disarmed or Landed -> Armed)."""
        return self.command(system, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, **kw)

    def disarm(self, system: int, **kw: Any) -> Ack:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (Armed or Landed -> Disarmed)."""
        return self.command(system, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, **kw)

    def kill(self, system: int, **kw: Any) -> Ack:
        """The kill switch: ARM_DISARM param1 = 0, param2 = 21196 (motors off in any mode)."""
        return self.command(system, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, _KILL_MAGIC, **kw)

    def terminate(self, system: int, **kw: Any) -> Ack:
        """MAV_CMD_DO_FLIGHTTERMINATION param1 = 1: motors off at once."""
        return self.command(system, mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1, **kw)

    def takeoff(self, system: int, **kw: Any) -> Ack:
        """MAV_CMD_NAV_TAKEOFF (Armed -> TakeOff; Flying at 1 m)."""
        return self.command(system, mavlink.MAV_CMD_NAV_TAKEOFF, **kw)

    def land(self, system: int, **kw: Any) -> Ack:
        """MAV_CMD_NAV_LAND (Flying -> Landing; Landed on the ground)."""
        return self.command(system, mavlink.MAV_CMD_NAV_LAND, **kw)

    def save_params(self, system: int, **kw: Any) -> Ack:
        """MAV_CMD_PREFLIGHT_STORAGE param1 = 1: the vehicle writes its parameter files."""
        return self.command(system, mavlink.MAV_CMD_PREFLIGHT_STORAGE, 1, **kw)

    def arm_until_ready(self, system: int, timeout: float = 15.0, retry: float = 1.0) -> Ack:
        """Arms, retrying while the vehicle is not ready yet: DENIED "not ready" (estimator
        calibrating, no fix), FAILED (its sensor task not answering yet, at start-up) or
        TEMPORARILY_REJECTED. Raises CommandRefused for any other refusal or at ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            ack = self.arm(system, check=False)
            transient = (ack.result == mavlink.MAV_RESULT_DENIED and ack.result_param2 == 2) or ack.result in (
                mavlink.MAV_RESULT_FAILED,
                mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
            )
            if ack.accepted:
                return ack
            if not transient or time.monotonic() + retry > deadline:
                raise CommandRefused(ack)
            time.sleep(retry)

    def set_message_interval(self, system: int, message: int | str, interval_us: float, **kw: Any) -> Ack:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``message`` (id or name) every ``interval_us`` µs; -1 stops
        it, 0 restores its default rate."""
        if isinstance(message, str):
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{message.upper()}", None)
            if msg_id is None:
                raise ValueError(f"unknown message {message!r}")
        else:
            msg_id = int(message)
        if not (math.isfinite(interval_us) and (interval_us >= 0 or interval_us == -1)):
            raise ValueError(f"interval_us: >= 0, or -1 to stop, got {interval_us!r}")
        return self.command(system, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, **kw)

    def goto(self, system: int, position_world: Any, yaw: float | None = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: fly ``system`` to a world position [m] (yaw [rad], world,
        about z up; None keeps the current one). No answer (MAVLink convention): watch
        :meth:`target`; the vehicle refuses an invalid target with a STATUSTEXT."""
        system = _system(system)
        p = np.asarray(position_world, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position_world: 3 finite numbers, got {position_world!r}")
        if yaw is not None and not math.isfinite(yaw):
            raise ValueError(f"yaw: finite radians or None, got {yaw!r}")
        n, e, d = ned_from_world(p)
        mask = _POSITION_ONLY | (mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE if yaw is None else 0)
        self._send(
            self._mav.set_position_target_local_ned_encode(
                0, system, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
                float(n), float(e), float(d), 0, 0, 0, 0, 0, 0, 0.0 if yaw is None else -float(yaw), 0,
            ),
            system,
        )

    # -- parameters -----------------------------------------------------------------------------

    def params(self, system: int, timeout: float = 15.0) -> dict[str, float]:
        """Every parameter of ``system`` (PARAM_REQUEST_LIST, then PARAM_REQUEST_READ of the
        indices that did not arrive), in index order."""
        system = _system(system)
        t0 = time.monotonic()
        deadline = t0 + timeout
        with self._cond:
            self._vehicles.setdefault(system, _Vehicle()).param_count = None
        self._send(self._mav.param_request_list_encode(system, 1), system)

        def missing() -> list[int] | None:
            v = self._vehicles[system]
            if v.param_count is None:
                return None
            return [i for i in range(v.param_count) if i not in v.params or v.params[i][2] < t0]

        last_count = -1
        while time.monotonic() < deadline:
            done = self._wait(lambda: missing() == [], min(1.0, max(0.0, deadline - time.monotonic())))
            if done:
                break
            with self._cond:
                gaps = missing()
                got = sum(1 for x in self._vehicles[system].params.values() if x[2] >= t0)
            if gaps is None:
                self._send(self._mav.param_request_list_encode(system, 1), system)
            elif got == last_count:  # the list stopped: ask for the holes
                for i in gaps[:50]:
                    self._send(self._mav.param_request_read_encode(system, 1, b"", i), system)
            last_count = got
        with self._cond:
            gaps = missing()
            v = self._vehicles[system]
            if gaps is None or gaps:
                raise TimeoutError(
                    f"system {system}: parameters incomplete after {timeout} s "
                    f"(count {v.param_count}, missing {gaps if gaps is not None else 'all'})"
                )
            return {v.params[i][0]: v.params[i][1] for i in range(v.param_count or 0)}

    def param(self, system: int, name: str, timeout: float = 3.0) -> float:
        """One parameter by name (PARAM_REQUEST_READ). KeyError if the vehicle does not know it."""
        system, name = _system(system), _param_id(name)
        mark = self._mark()
        self._send(self._mav.param_request_read_encode(system, 1, name.encode("ascii"), -1), system)

        def answer() -> Any:
            return self._find(mark, system, "PARAM_VALUE", lambda m: m.param_id == name) or (
                self._find(mark, system, "PARAM_ERROR", lambda m: m.param_id == name) if PARAM_ERROR_KNOWN else None
            )

        found = self._wait(answer, timeout / 2)
        if found is None:  # one resend: a request is idempotent
            self._send(self._mav.param_request_read_encode(system, 1, name.encode("ascii"), -1), system)
            found = self._wait(answer, timeout / 2)
        if found is None:
            raise TimeoutError(f"system {system}: no PARAM_VALUE for {name} within {timeout} s")
        m = found[3]
        if m.get_type() == "PARAM_ERROR":
            raise KeyError(f"system {system}: no parameter {name} (PARAM_ERROR {m.error})")
        return float(m.param_value)

    def set_param(self, system: int, name: str, value: float, timeout: float = 3.0) -> float:
        """PARAM_SET; the value the vehicle reports back. Raises :class:`ParamRefused` (with the
        value kept and the vehicle's reason) when refused, KeyError-like refusals included."""
        system, name = _system(system), _param_id(name)
        value = float(value)
        if not math.isfinite(value) or abs(value) > float(np.finfo(np.float32).max):
            raise ValueError(f"{name}: a finite float32 value is needed, got {value!r}")
        want = _f32(value)
        mark = self._mark()
        self._send(
            self._mav.param_set_encode(system, 1, name.encode("ascii"), value, mavlink.MAV_PARAM_TYPE_REAL32), system
        )

        def look() -> tuple[Any, Any, Any, list[str]]:  # new value, PARAM_ERROR, other value, texts
            same = self._find(mark, system, "PARAM_VALUE", lambda m: m.param_id == name and _f32(m.param_value) == want)
            err = self._find(mark, system, "PARAM_ERROR", lambda m: m.param_id == name) if PARAM_ERROR_KNOWN else None
            other = self._find(mark, system, "PARAM_VALUE", lambda m: m.param_id == name and _f32(m.param_value) != want)
            return same, err, other, self._texts_after(mark, system)

        def answered() -> Any:
            s = look()
            return s if (s[0] or s[1] or s[2]) else None

        def complete() -> Any:  # accepted, or the whole refusal: PARAM_ERROR, old value, reason
            s = look()
            if s[0] and not s[1]:
                return s
            return s if (s[1] or not PARAM_ERROR_KNOWN) and s[2] and s[3] else None

        if self._wait(answered, timeout) is None:
            raise TimeoutError(f"system {system}: no answer to PARAM_SET {name} within {timeout} s")
        # A refusal comes in pieces (and an old value may still be on its way): wait for the set.
        self._wait(complete, 0.5)
        with self._cond:
            same, err, other, texts = look()
        if same and not err:
            return float(same[3].param_value)
        raise ParamRefused(
            system,
            name,
            value,
            float(other[3].param_value) if other else (float(same[3].param_value) if same else None),
            None if err is None else int(err[3].error),
            "; ".join(texts),
        )
