"""The vehicles' MAVLink 2 ground link, from Python.

Without a vehicle: the world (NWU) <-> NED conversions of ``pyquad.ground``, its argument checks,
and its protocol logic against a scripted loopback peer. Then one ``flight sil --scenario
sil_takeoff --ground-start`` session (module-scoped, steps in order): a raw pymavlink client
nobody here wrote (telemetry rates, commands, position targets, parameters), then
``pyquad.ground``, then the link's security (unsigned, wrong-key and replayed frames do nothing and
are counted), and finally the counters of ``outcome.json``.

The flight binary is ``$FLIGHT_BIN`` (default ``target/debug/flight``); without it the SIL tests
fail (``cargo build -p flight``).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before mavutil: MAVLink 2 framing

import json
import math
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from pyquad import ground

REPO = Path(__file__).resolve().parents[3]
FLIGHT = Path(os.environ.get("FLIGHT_BIN", str(REPO / "target" / "debug" / "flight")))
#: Flight length: every step below fits with margin (about 95 s of steps on a loaded 2-core machine).
DURATION = 140.0
VEHICLES = (1, 2, 3)
RATES = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "ATTITUDE": 20.0,
    "ATTITUDE_QUATERNION": 20.0,
    "LOCAL_POSITION_NED": 20.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "ATTITUDE_TARGET": 10.0,
    "SERVO_OUTPUT_RAW": 10.0,
}
MODE = {name: code for code, name in enumerate(ground.MODES)}
M = np.diag([1.0, -1.0, -1.0])


# =============================================================================================
# Frames, without a vehicle.


def rot_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def euler_zyx(r: np.ndarray) -> np.ndarray:
    return np.array([math.atan2(r[2, 1], r[2, 2]), -math.asin(r[2, 0]), math.atan2(r[1, 0], r[0, 0])])


def rot_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_world_motion_is_north_west_up_in_ned_terms():
    # +x (north), +y (west), +z (up) in the world are +N, -E, -D.
    np.testing.assert_array_equal(ground.ned_from_world([1.0, 0, 0]), [1, 0, 0])
    np.testing.assert_array_equal(ground.ned_from_world([0, 1.0, 0]), [0, -1, 0])
    np.testing.assert_array_equal(ground.ned_from_world([0, 0, 1.0]), [0, 0, -1])
    np.testing.assert_array_equal(ground.ned_from_world([1.0, 1.0, 1.0]), [1, -1, -1])
    # A vehicle 2 m up is at NED z = -2; NED (3, 4, -2) is 3 m north, 4 m east = -4 m west.
    np.testing.assert_array_equal(ground.world_from_ned([3.0, 4.0, -2.0]), [3, -4, 2])


def test_conversions_round_trip_and_agree_with_rotations():
    rng = np.random.default_rng(7)
    p = rng.normal(size=(50, 3))
    np.testing.assert_allclose(ground.world_from_ned(ground.ned_from_world(p)), p)
    np.testing.assert_allclose(ground.ned_from_world(p), p @ M.T)
    e = rng.uniform([-1.0, -1.2, -3.0], [1.0, 1.2, 3.0], size=(50, 3))
    np.testing.assert_allclose(ground.world_from_euler_ned(ground.euler_ned_from_world(e)), e)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose(ground.world_from_quat_ned(ground.quat_ned_from_world(q)), q)
    w = rng.normal(size=(50, 3))
    np.testing.assert_allclose(ground.world_from_rates_ned(ground.rates_ned_from_world(w)), w)
    for i in range(50):
        r_world = rot_zyx(*e[i])
        r_ned = M @ r_world @ M  # world/FLU -> NED/FRD
        np.testing.assert_allclose(euler_zyx(r_ned), ground.euler_ned_from_world(e[i]), atol=1e-9)
        np.testing.assert_allclose(rot_quat(ground.quat_ned_from_world(q[i])), M @ rot_quat(q[i]) @ M, atol=1e-12)
        # Body rates: a body vector, FLU -> FRD is M; the world velocity of a body point agrees.
        np.testing.assert_allclose(ground.rates_ned_from_world(w[i]), M @ w[i])
        arm = rng.normal(size=3)
        v_world = r_world @ np.cross(w[i], arm)
        v_ned = r_ned @ np.cross(ground.rates_ned_from_world(w[i]), M @ arm)
        np.testing.assert_allclose(ground.ned_from_world(v_world), v_ned, atol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        ground.ned_from_world([1.0, 2.0])
    with pytest.raises(ValueError, match="shape"):
        ground.quat_ned_from_world([1.0, 0.0, 0.0])


def test_import_pyquad_needs_no_pymavlink():
    code = (
        "import sys; sys.modules['pymavlink'] = None\n"
        "import pyquad\n"
        "assert 'pyquad.ground' not in sys.modules\n"
        "try:\n    pyquad.ground\nexcept ImportError:\n    pass\nelse:\n    raise SystemExit('imported')\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=60)


def test_bad_arguments_are_refused():
    key = os.urandom(32)
    with pytest.raises(ValueError, match="32 bytes"):
        ground.Ground("127.0.0.1:0", key=b"short")
    with pytest.raises(ValueError, match="hex"):
        ground.Ground("127.0.0.1:0", key="zz" * 32)
    with pytest.raises(ValueError, match="either"):
        ground.Ground("127.0.0.1:0", key=key, passphrase="x")
    with pytest.raises(ValueError, match="key or passphrase"):
        ground.Ground("127.0.0.1:0")
    with pytest.raises(ValueError, match="host:port"):
        ground.Ground("14550", key=key)
    with pytest.raises(ValueError, match="source_system"):
        ground.Ground("127.0.0.1:0", key=key, source_system=0)
    assert ground.key_from_passphrase("lab bench") == __import__("hashlib").sha256(b"lab bench").digest()
    with ground.Ground("127.0.0.1:0", key=key.hex()) as g:
        assert g.address.startswith("127.0.0.1:") and not g.address.endswith(":0")
        for bad in ([0, 0, float("nan")], [0, float("inf"), 1], [1, 2]):
            with pytest.raises(ValueError, match="position_world"):
                g.goto(1, bad)
        with pytest.raises(ValueError, match="yaw"):
            g.goto(1, [0, 0, 1], yaw=float("nan"))
        with pytest.raises(ValueError, match="unknown mode"):
            g.wait_mode(1, "Hovering", timeout=0.1)
        with pytest.raises(ValueError, match="system"):
            g.arm(0)
        with pytest.raises(ValueError, match="finite"):
            g.set_param(1, "MASS", float("nan"))
        with pytest.raises(ValueError, match="16"):
            g.set_param(1, "A_VERY_LONG_PARAMETER_NAME", 1.0)
        with pytest.raises(ValueError, match="unknown message"):
            g.set_message_interval(1, "NO_SUCH_MESSAGE", 1000)
        with pytest.raises(TimeoutError, match="0 of 1 vehicles"):
            g.wait_vehicles(1, timeout=0.2)
        with pytest.raises(LookupError):
            g.mode(1)


class ScriptedVehicle:
    """A loopback peer speaking the ground-link contract just enough to exercise the client."""

    PARAMS = {"MASS": 0.4234, "GRAVITY": 9.81, "POS_Q0": 750.0, "MPC_MAX_TILT": 10.0, "MPC_KI": 0.3}

    def __init__(self, key: bytes, ground_address: str, sysid: int = 7):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        host, port = ground_address.rsplit(":", 1)
        self.ground = (host, int(port))
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = 2
        self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.values = dict(self.PARAMS)
        self.listed = 0
        self.received: list[Any] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.ground)
        self.mav.seq = (self.mav.seq + 1) % 256

    def param_value(self, name: str) -> Any:
        names = list(self.values)
        return self.mav.param_value_encode(name.encode(), self.values[name], 9, len(names), names.index(name))

    def run(self) -> None:
        next_beat = 0.0
        while not self.stop.is_set():
            if time.monotonic() > next_beat:
                next_beat = time.monotonic() + 0.2
                self.send(self.mav.heartbeat_encode(2, 0, 1, MODE["Landed"], 3))
                self.send(self.mav.local_position_ned_encode(0, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3))
            try:
                data, _ = self.sock.recvfrom(4096)
            except socket.timeout:
                continue
            for m in self.mav.parse_buffer(data) or []:
                self.received.append(m)
                self.answer(m)

    def answer(self, m: Any) -> None:
        kind = m.get_type()
        if kind == "COMMAND_LONG":
            if m.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                self.send(self.mav.statustext_encode(4, b"take-off refused: mode Landed"))
                self.send(self.mav.command_ack_encode(m.command, mavlink.MAV_RESULT_DENIED, 0, 1, 255, 190))
            elif m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                self.send(self.mav.command_ack_encode(m.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 255, 190))
            else:
                self.send(self.mav.command_ack_encode(m.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0, 255, 190))
        elif kind == "PARAM_REQUEST_LIST":
            self.listed += 1
            for i, name in enumerate(self.values):
                if not (self.listed == 1 and i == 3):  # the first listing loses one
                    self.send(self.param_value(name))
        elif kind == "PARAM_REQUEST_READ":
            names = list(self.values)
            name = m.param_id if m.param_index < 0 else names[m.param_index]
            if name in self.values:
                self.send(self.param_value(name))
            else:
                self.send(self.mav.param_error_encode(255, 190, name.encode(), -1, 1))
        elif kind == "PARAM_SET":
            name, value = m.param_id, m.param_value
            if name not in self.values:
                self.send(self.mav.param_error_encode(255, 190, name.encode(), -1, 1))
                self.send(self.mav.statustext_encode(4, f"{name}: no such parameter".encode()))
            elif not math.isfinite(value) or value <= 0:
                self.send(self.mav.param_error_encode(255, 190, name.encode(), -1, 2))
                self.send(self.param_value(name))
                self.send(self.mav.statustext_encode(4, f"{name} = {value}: must be positive".encode()))
            else:
                self.values[name] = value
                self.send(self.param_value(name))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.sock.close()


def test_client_logic_against_a_scripted_peer():
    key = os.urandom(32)
    with ground.Ground("127.0.0.1:0", key=key, heartbeat_period=0.2) as g:
        peer = ScriptedVehicle(key, g.address)
        try:
            assert g.wait_vehicles(1, timeout=5) == [7]
            assert g.mode(7) == "Landed" and not g.armed(7)
            g.wait_message(7, "LOCAL_POSITION_NED", timeout=2)
            np.testing.assert_allclose(g.position(7), [1, -2, 3], atol=1e-6)
            np.testing.assert_allclose(g.velocity(7), [0.1, -0.2, 0.3], atol=1e-6)
            tel = g.telemetry(0.5, system=7)
            assert tel.position().shape[1] == 3 and np.allclose(tel.position(), [1, -2, 3], atol=1e-6)
            assert set(tel["LOCAL_POSITION_NED"]) >= {"t", "system", "x", "vz"}
            assert tel.modes() and set(tel.modes()) == {"Landed"}
            assert g.arm(7).accepted
            with pytest.raises(ground.CommandRefused) as refused:
                g.takeoff(7)
            assert refused.value.result == mavlink.MAV_RESULT_DENIED and refused.value.result_param2 == 1
            assert "Landed" in refused.value.reason
            assert g.takeoff(7, check=False).result_name == "DENIED"
            with pytest.raises(ground.CommandRefused, match="UNSUPPORTED"):
                g.command(7, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
            assert g.command_all(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[7].accepted
            assert g.params(7, timeout=6) == pytest.approx(ScriptedVehicle.PARAMS, rel=1e-6)
            assert peer.listed >= 1 and any(
                m.get_type() == "PARAM_REQUEST_READ" and m.param_index == 3 for m in peer.received
            ), "the missing index was not asked for"
            assert g.param(7, "MPC_MAX_TILT") == 10.0
            assert g.set_param(7, "MPC_MAX_TILT", 12.0) == 12.0
            with pytest.raises(ground.ParamRefused) as bad:
                g.set_param(7, "MASS", -1.0)
            assert bad.value.current == pytest.approx(0.4234) and "positive" in bad.value.reason
            assert bad.value.error == (2 if ground.PARAM_ERROR_KNOWN else None)
            if ground.PARAM_ERROR_KNOWN:
                with pytest.raises(KeyError):
                    g.param(7, "NO_SUCH_PARAM")
            g.goto(7, [1.0, 2.0, 3.0], yaw=0.5)
            deadline = time.monotonic() + 2
            while not any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in peer.received):
                assert time.monotonic() < deadline, "no SET_POSITION_TARGET_LOCAL_NED arrived"
                time.sleep(0.02)
            sp = next(m for m in peer.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
            assert (sp.x, sp.y, sp.z, sp.yaw) == pytest.approx((1.0, -2.0, -3.0, -0.5))
            assert sp.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and sp.type_mask & 0b111 == 0
            assert sp.type_mask & 0b1_1111_1000 == 0b1_1111_1000 and not sp.type_mask & 1024
            assert all(m.get_signed() for m in peer.received), "the client sent unsigned frames"
            assert any(m.get_type() == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_GCS for m in peer.received)
        finally:
            peer.close()


# =============================================================================================
# One SIL session.


class Raw:
    """The raw pymavlink client: mavutil's udpin, signed; every frame it sends is kept."""

    def __init__(self, key: bytes):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="common")
        self.conn.setup_signing(key, sign_outgoing=True, link_id=1)
        self.port = self.conn.port.getsockname()[1]
        self.sent: list[bytes] = []
        self.bad: list[str] = []
        self.last: list[Any] = []
        write = self.conn.write

        def keep(buf: bytes) -> None:
            self.sent.append(bytes(buf))
            write(buf)

        self.conn.write = keep

    def read(self, seconds: float, until: Callable[[Any], bool] | None = None) -> list[Any]:
        """Messages for ``seconds`` (or until ``until(msg)``), each stamped ``_rx`` (monotonic)."""
        out: list[Any] = []
        self.last = out  # what the latest read() got, also when it returned early
        deadline = time.monotonic() + seconds
        while True:
            m = self.conn.recv_msg()
            if m is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return out
                select.select([self.conn.port], [], [], min(left, 0.05))
                continue
            if m.get_type() == "BAD_DATA":
                self.bad.append(str(getattr(m, "reason", m)))
                continue
            m._rx = time.monotonic()
            out.append(m)
            if until is not None and until(m):
                return out

    def drain(self) -> None:
        self.read(0.0)

    def command(self, target: int, command: int, *params: float) -> bytes:
        """COMMAND_LONG to ``target`` (0: all); the signed frame as sent."""
        self.drain()
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(target, 0 if target == 0 else 1, command, 0, *p)
        return self.sent[-1]

    def acks(self, command: int, systems: tuple[int, ...], seconds: float = 3.0) -> tuple[dict[int, Any], list[Any]]:
        got: dict[int, Any] = {}

        def until(m: Any) -> bool:
            if m.get_type() == "COMMAND_ACK" and m.command == command and m.get_srcSystem() in systems:
                got.setdefault(m.get_srcSystem(), m)
            return set(got) >= set(systems)

        return got, self.read(seconds, until)

    def wait_modes(self, want: dict[int, str], seconds: float) -> dict[int, Any]:
        got: dict[int, Any] = {}

        def until(m: Any) -> bool:
            s = m.get_srcSystem()
            if m.get_type() == "HEARTBEAT" and s in want and m.custom_mode == MODE[want[s]]:
                got.setdefault(s, m)
            return set(got) >= set(want)

        self.read(seconds, until)
        return got

    def latest(self, system: int, kind: str, seconds: float = 3.0) -> Any:
        msgs = self.read(seconds, lambda m: m.get_type() == kind and m.get_srcSystem() == system)
        hit = [m for m in msgs if m.get_type() == kind and m.get_srcSystem() == system]
        assert hit, f"no {kind} from system {system} within {seconds} s"
        return hit[-1]

    def texts(self, msgs: list[Any], system: int) -> list[str]:
        return [m.text for m in msgs if m.get_type() == "STATUSTEXT" and m.get_srcSystem() == system]


@dataclass
class Sil:
    proc: subprocess.Popen
    key: bytes
    dir: Path
    log: Path
    raw: Raw
    tap: socket.socket
    started: float
    plan: dict = field(default_factory=dict)
    binds: list[tuple[str, int]] = field(default_factory=list)
    done: set[str] = field(default_factory=set)
    state: dict[str, Any] = field(default_factory=dict)

    def status(self) -> str:
        alive = "running" if self.proc.poll() is None else f"exited {self.proc.returncode}"
        try:
            tail = self.log.read_text(errors="replace").splitlines()[-25:]
        except OSError:
            tail = []
        return f"[flight sil {alive}, {time.monotonic() - self.started:.0f} s; log tail:]\n" + "\n".join(tail)

    def require(self, *steps: str) -> None:
        missing = [s for s in steps if s not in self.done]
        if missing:
            pytest.skip(f"needs the earlier step(s) {missing}, which failed")


@pytest.fixture(scope="module")
def sil(tmp_path_factory: pytest.TempPathFactory):
    if not FLIGHT.exists():
        pytest.fail(f"the flight binary {FLIGHT} does not exist: `cargo build -p flight` (or set FLIGHT_BIN)")
    key = os.urandom(32)
    report = tmp_path_factory.mktemp("ground_sil")
    raw = Raw(key)
    tap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a second --ground address
    tap.bind(("127.0.0.1", 0))
    tap.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    tap.setblocking(False)
    log = report / "flight.log"
    cmd = [
        str(FLIGHT), "sil", "--scenario", "sil_takeoff", "--ground-start", "--duration", str(DURATION),
        "--report-dir", str(report),
        "--ground", f"127.0.0.1:{raw.port}", "--ground", "127.0.0.1:%d" % tap.getsockname()[1],
        "--ground-key", key.hex(),
    ]  # fmt: skip
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    s = Sil(proc, key, report, log, raw, tap, time.monotonic())
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not s.plan:
            try:
                s.plan = json.loads((report / "plan.json").read_text())
            except (OSError, ValueError):
                if proc.poll() is not None:
                    break
                time.sleep(0.2)
        if s.plan.get("ground", {}).get("bind"):
            s.binds = [(a.rsplit(":", 1)[0], int(a.rsplit(":", 1)[1])) for a in s.plan["ground"]["bind"]]
        yield s
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        raw.conn.close()
        tap.close()


@pytest.fixture(scope="module")
def g(sil: Sil):
    """pyquad.ground on a port no --ground names: it speaks first, to plan.json's ground.bind."""
    if not sil.binds:
        pytest.fail(f"plan.json has no ground.bind list: {sil.plan.get('ground')!r}\n{sil.status()}")
    client = ground.Ground("127.0.0.1:0", key=sil.key, link_id=3, peers=[f"{h}:{p}" for h, p in sil.binds])
    yield client
    client.close()


# -- raw pymavlink ------------------------------------------------------------------------------


def test_sil_heartbeats_from_three_vehicles(sil: Sil):
    seen: dict[int, Any] = {}

    def until(m: Any) -> bool:
        if m.get_type() == "HEARTBEAT":
            seen.setdefault(m.get_srcSystem(), m)
        return set(seen) >= set(VEHICLES)

    sil.raw.read(25.0, until)
    assert set(seen) == set(VEHICLES), f"HEARTBEATs from {sorted(seen)}; bad frames {sil.raw.bad[:3]}\n{sil.status()}"
    for s, hb in seen.items():
        assert hb.get_srcComponent() == 1 and hb.get_signed() and hb.get_link_id() == 2, (s, hb)
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC, hb
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hb
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, hb
        assert hb.custom_mode == MODE["Disarmed"] and hb.system_status == mavlink.MAV_STATE_STANDBY, hb
    assert len(sil.binds) == 3, f"plan.json ground: {sil.plan.get('ground')!r}"
    sil.done.add("heartbeats")


def test_sil_telemetry_rates_and_frames(sil: Sil):
    sil.require("heartbeats")
    sil.raw.drain()
    window = 10.0
    msgs = sil.raw.read(window)
    bad = list(sil.raw.bad)
    times: dict[tuple[int, str], list[float]] = {}
    for m in msgs:
        times.setdefault((m.get_srcSystem(), m.get_type()), []).append(m._rx)
    problems = []
    for s in VEHICLES:
        for kind, rate in RATES.items():
            t = times.get((s, kind), [])
            got = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
            if not 0.8 * rate <= got <= 1.2 * rate:
                problems.append(f"system {s} {kind}: {got:.2f} Hz ({len(t)} in {window} s), expected {rate} Hz ±20 %")
    assert not problems, "\n".join(problems)
    unsigned = [m for m in msgs if not (m.get_signed() and m.get_link_id() == 2 and m.get_srcComponent() == 1)]
    assert not unsigned and not bad, f"frames not signed on link 2 by component 1: {unsigned[:3]}, bad: {bad[:3]}"
    for s in VEHICLES:
        last = {m.get_type(): m for m in msgs if m.get_srcSystem() == s}
        servo = last["SERVO_OUTPUT_RAW"]
        assert [servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw] == [1000] * 4, servo
        pos = last["LOCAL_POSITION_NED"]
        assert abs(pos.z) < 0.2 and abs(pos.vz) < 0.2, f"system {s} on the ground: {pos}"
        att, quat = last["ATTITUDE"], last["ATTITUDE_QUATERNION"]
        assert abs(att.roll) < 0.1 and abs(att.pitch) < 0.1, att
        e = euler_zyx(rot_quat(np.array([quat.q1, quat.q2, quat.q3, quat.q4])))
        dyaw = (e[2] - att.yaw + math.pi) % (2 * math.pi) - math.pi
        assert abs(e[0] - att.roll) < 0.05 and abs(e[1] - att.pitch) < 0.05 and abs(dyaw) < 0.05, (att, quat)
        st = last["SYS_STATUS"]
        assert st.errors_comm == 0 and st.drop_rate_comm == 0, f"drops before anything was sent: {st}"
    # The second --ground address got the same stream, signed, from the three bound ports.
    tap = mavlink.MAVLink(None, 0, 0)
    tap.robust_parsing = True
    tap.signing.secret_key = sil.key
    senders, systems = set(), set()
    while True:
        try:
            data, addr = sil.tap.recvfrom(65536)
        except BlockingIOError:
            break
        for m in tap.parse_buffer(data) or []:
            if m.get_type() != "BAD_DATA":
                senders.add(addr)
                systems.add(m.get_srcSystem())
    assert systems == set(VEHICLES) and senders == set(sil.binds), (systems, senders, sil.binds)
    sil.done.add("rates")


def test_sil_takeoff_refused_while_disarmed(sil: Sil):
    sil.require("heartbeats")
    sil.raw.command(1, mavlink.MAV_CMD_NAV_TAKEOFF)
    acks, msgs = sil.raw.acks(mavlink.MAV_CMD_NAV_TAKEOFF, (1,))
    assert 1 in acks, f"no COMMAND_ACK for TAKEOFF\n{sil.status()}"
    ack = acks[1]
    assert ack.result == mavlink.MAV_RESULT_DENIED and ack.result_param2 == 1, ack
    assert ack.target_system == 255, ack
    texts = sil.raw.texts(msgs + sil.raw.read(1.0, lambda m: m.get_type() == "STATUSTEXT"), 1)
    assert texts and all(texts), "no STATUSTEXT with the reason"
    sil.state["refusal_text"] = texts[0]
    # Commands the vehicle does not know are UNSUPPORTED.
    sil.raw.command(2, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    acks, _ = sil.raw.acks(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, (2,))
    assert 2 in acks and acks[2].result == mavlink.MAV_RESULT_UNSUPPORTED, acks
    hb = sil.raw.latest(1, "HEARTBEAT")
    assert hb.custom_mode == MODE["Disarmed"], hb
    sil.done.add("refused")


def test_sil_arm_all(sil: Sil):
    sil.require("heartbeats")
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    sil.state["arm_frame"] = sil.raw.command(0, arm, 1)  # kept for the replay below
    acks, msgs = sil.raw.acks(arm, VEHICLES)
    assert set(acks) == set(VEHICLES), f"ACKs from {sorted(acks)} only\n{sil.status()}"
    accepted = {s for s, a in acks.items() if a.result == mavlink.MAV_RESULT_ACCEPTED}
    log = [f"broadcast: {[(s, a.result, a.result_param2) for s, a in sorted(acks.items())]}"]
    deadline = time.monotonic() + 15
    while accepted != set(VEHICLES):
        for s in sorted(set(VEHICLES) - accepted):
            a = acks[s]
            assert a.result == mavlink.MAV_RESULT_DENIED and a.result_param2 == 2, f"system {s}: {a} ({log})"
        assert time.monotonic() < deadline, f"not all armed within 15 s: {log}"
        time.sleep(1.0)
        for s in sorted(set(VEHICLES) - accepted):
            sil.raw.command(s, arm, 1)
            got, _ = sil.raw.acks(arm, (s,))
            assert s in got, f"no ACK to the arm retry of {s}"
            acks[s] = got[s]
            log.append(f"retry {s}: {got[s].result}/{got[s].result_param2}")
            if got[s].result == mavlink.MAV_RESULT_ACCEPTED:
                accepted.add(s)
    assert all(a.target_system == 255 for a in acks.values()), acks
    beats = sil.raw.wait_modes({s: "Armed" for s in VEHICLES}, 5.0)
    assert set(beats) == set(VEHICLES), f"heartbeats Armed from {sorted(beats)}"
    for hb in beats.values():
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_STANDBY, hb
    sil.done.add("armed")


def horizontal_drift(positions_ned: np.ndarray) -> float:
    """Largest horizontal distance from the first position [m]."""
    return float(np.linalg.norm(positions_ned[:, :2] - positions_ned[0, :2], axis=1).max())


def test_sil_takeoff_to_flying(sil: Sil):
    sil.require("armed")
    takeoff = mavlink.MAV_CMD_NAV_TAKEOFF
    sil.raw.command(0, takeoff)
    acks, msgs = sil.raw.acks(takeoff, VEHICLES)
    assert set(acks) == set(VEHICLES) and all(a.result == mavlink.MAV_RESULT_ACCEPTED for a in acks.values()), acks
    beats = sil.raw.wait_modes({s: "Flying" for s in VEHICLES}, 25.0)
    msgs += sil.raw.last
    assert set(beats) == set(VEHICLES), f"Flying: {sorted(beats)}\n{sil.status()}"
    for hb in beats.values():
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE, hb
    for s in VEHICLES:
        servo = sil.raw.latest(s, "SERVO_OUTPUT_RAW")
        assert all(1200 < v < 2000 for v in (servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw))
        assert -sil.raw.latest(s, "LOCAL_POSITION_NED").z > 0.8
    sil.done.add("flying")
    for s in VEHICLES:  # the take-off climbs in place
        ned = np.array([[m.x, m.y, m.z] for m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == s])
        assert horizontal_drift(ned) < 0.5, f"system {s} drifted {horizontal_drift(ned):.2f} m during the take-off"


def test_sil_position_target_moves_vehicle_1(sil: Sil):
    sil.require("flying")
    p0 = sil.raw.latest(1, "LOCAL_POSITION_NED")
    target = (p0.x + 1.0, p0.y + 1.0, -1.5)  # 1 m north, 1 m east (the mission moves only in x)
    mask = ground._POSITION_ONLY | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    conn = sil.raw.conn
    conn.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *target, *[0] * 8)
    # Below the ground: vehicle 2 must refuse it (a STATUSTEXT) and keep its reference.
    conn.mav.set_position_target_local_ned_send(0, 2, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 0.0, 0.0, 1.0, *[0] * 8)
    msgs = sil.raw.read(8.0)
    pos = np.array([[m.x, m.y, m.z] for m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1])
    ref = [m for m in msgs if m.get_type() == "POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() == 1]
    assert len(pos) > 50 and ref, f"{len(pos)} positions, {len(ref)} targets of vehicle 1"
    moved = pos.max(axis=0) - np.array([p0.x, p0.y, p0.z])
    assert moved[0] > 0.5 and moved[1] > 0.5, f"vehicle 1 moved {moved} (NED) toward {target} from {p0}"
    err = [np.abs(np.array([r.x, r.y, r.z]) - target).max() for r in ref]
    assert min(err) < 0.1, f"POSITION_TARGET_LOCAL_NED never reported {target}: last {ref[-1]}"
    assert ref[-1].coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED, ref[-1]
    assert sil.raw.texts(msgs, 2), "no STATUSTEXT from vehicle 2 refusing a target below the ground"
    ref2 = [m for m in msgs if m.get_type() == "POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() == 2]
    assert ref2 and all(r.z < -0.5 for r in ref2), f"vehicle 2's reference went below ground: {ref2[-1:]}"
    sil.done.add("goto")


def test_sil_land_all(sil: Sil):
    sil.require("flying")
    land = mavlink.MAV_CMD_NAV_LAND
    sil.raw.command(0, land)
    acks, _ = sil.raw.acks(land, VEHICLES)
    assert set(acks) == set(VEHICLES) and all(a.result == mavlink.MAV_RESULT_ACCEPTED for a in acks.values()), acks
    landing = sil.raw.wait_modes({s: "Landing" for s in VEHICLES}, 5.0)
    assert set(landing) == set(VEHICLES), f"Landing: {sorted(landing)}"
    landed = sil.raw.wait_modes({s: "Landed" for s in VEHICLES}, 35.0)
    assert set(landed) == set(VEHICLES), f"Landed: {sorted(landed)}\n{sil.status()}"
    sil.done.add("landed")  # the later steps need the vehicles down; the rest is checked next
    problems = []
    msgs = sil.raw.read(2.0)
    for s in VEHICLES:
        z = [m.z for m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == s]
        if not z or max(abs(v) for v in z) > 0.2:
            problems.append(f"system {s} Landed: LOCAL_POSITION_NED z over 2 s in "
                            f"[{min(z, default=math.nan):.2f}, {max(z, default=math.nan):.2f}] m, expected |z| < 0.2")
    for s in VEHICLES:
        hb = landing[s]
        if not (hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE):
            problems.append(f"system {s} Landing (commanded): base_mode {hb.base_mode}, system_status "
                            f"{hb.system_status}; expected SAFETY_ARMED and ACTIVE ({mavlink.MAV_STATE_ACTIVE})")
        hb = landed[s]
        if hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED or hb.system_status != mavlink.MAV_STATE_STANDBY:
            problems.append(f"system {s} Landed: base_mode {hb.base_mode}, system_status {hb.system_status}; "
                            f"expected not armed and STANDBY ({mavlink.MAV_STATE_STANDBY})")
    assert not problems, "\n".join(problems)


def raw_params(sil: Sil, system: int) -> dict[int, Any]:
    conn = sil.raw.conn
    sil.raw.drain()
    conn.mav.param_request_list_send(system, 1)
    values: dict[int, Any] = {}
    count = [None]

    def until(m: Any) -> bool:
        if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == system:
            values[m.param_index] = m
            count[0] = m.param_count
        return count[0] is not None and len(values) >= count[0]

    for _ in range(4):
        sil.raw.read(4.0, until)
        if count[0] is not None and len(values) >= count[0]:
            break
        for i in sorted(set(range(count[0] or 0)) - set(values))[:60]:
            conn.mav.param_request_read_send(system, 1, b"", i)
    return values


def test_sil_parameters_listed_and_read(sil: Sil):
    sil.require("heartbeats")
    lists = {s: raw_params(sil, s) for s in VEHICLES}
    counts = {s: {m.param_count for m in v.values()} for s, v in lists.items()}
    assert all(len(c) == 1 for c in counts.values()) and len({c.pop() for c in counts.values()}) == 1, counts
    n = lists[1][0].param_count
    for s, values in lists.items():
        assert sorted(values) == list(range(n)), f"system {s}: indices {sorted(values)} of {n}"
        assert all(m.param_type == mavlink.MAV_PARAM_TYPE_REAL32 for m in values.values())
        names = [values[i].param_id for i in range(n)]
        assert len(set(names)) == n and all(0 < len(x) <= 16 for x in names), names
        by = {m.param_id: m.param_value for m in values.values()}
        assert by["MASS"] == pytest.approx(0.4234, rel=1e-6) and by["MPC_MAX_TILT"] == pytest.approx(10.0)
        assert "POS_Q0" in by and math.isfinite(by["POS_Q0"])
    sil.state["param_index"] = {m.param_id: i for i, m in lists[1].items()}
    sil.state["params_v1"] = {m.param_id: m.param_value for m in lists[1].values()}
    # PARAM_REQUEST_READ by id and by index.
    got = read_param(sil, 1, "MASS")
    assert got.param_value == pytest.approx(0.4234, rel=1e-6) and got.param_count == n
    i = sil.state["param_index"]["MPC_MAX_TILT"]
    sil.raw.conn.mav.param_request_read_send(1, 1, b"", i)
    msgs = sil.raw.read(3.0, lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == i)
    hit = [m for m in msgs if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == 1 and m.param_index == i]
    assert hit and hit[-1].param_id == "MPC_MAX_TILT", msgs[-3:]
    sil.done.add("params")


def read_param(sil: Sil, system: int, name: str) -> Any:
    sil.raw.drain()
    sil.raw.conn.mav.param_request_read_send(system, 1, name.encode(), -1)
    msgs = sil.raw.read(3.0, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name)
    hit = [m for m in msgs if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == system and m.param_id == name]
    assert hit, f"no PARAM_VALUE {name} from system {system}"
    return hit[-1]


def set_param(sil: Sil, system: int, name: str, value: float, need: set[str]) -> list[Any]:
    """PARAM_SET; what came back (PARAM_VALUE, PARAM_ERROR, STATUSTEXT) once every kind in
    ``need`` arrived (at most 3 s), and 0.3 s more for anything that follows."""
    sil.raw.drain()
    sil.raw.conn.mav.param_set_send(system, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    kinds = ("PARAM_VALUE", "PARAM_ERROR", "STATUSTEXT")
    if not ground.PARAM_ERROR_KNOWN:
        need = need - {"PARAM_ERROR"}
    got: list[Any] = []

    def until(m: Any) -> bool:
        if m.get_srcSystem() == system and m.get_type() in kinds:
            got.append(m)
        return need <= {x.get_type() for x in got}

    sil.raw.read(3.0, until)
    got += [m for m in sil.raw.read(0.3) if m.get_srcSystem() == system and m.get_type() in kinds]
    return got


def test_sil_parameter_set_and_refused(sil: Sil):
    sil.require("params", "landed")
    back = set_param(sil, 1, "MPC_MAX_TILT", 12.0, {"PARAM_VALUE"})
    values = [m for m in back if m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_MAX_TILT"]
    assert values and values[0].param_value == pytest.approx(12.0), back
    assert not [m for m in back if m.get_type() == "PARAM_ERROR"], back
    assert read_param(sil, 1, "MPC_MAX_TILT").param_value == pytest.approx(12.0)
    assert read_param(sil, 2, "MPC_MAX_TILT").param_value == pytest.approx(10.0), "vehicle 2 changed too"
    old = sil.state["params_v1"]
    for name, bad in (("MASS", -1.0), ("POS_Q0", float("nan"))):
        back = set_param(sil, 1, name, bad, {"PARAM_VALUE", "PARAM_ERROR", "STATUSTEXT"})
        values = [m for m in back if m.get_type() == "PARAM_VALUE" and m.param_id == name]
        assert values and values[-1].param_value == pytest.approx(old[name], rel=1e-6), f"{name} = {bad}: {back}"
        if ground.PARAM_ERROR_KNOWN:
            errors = [m for m in back if m.get_type() == "PARAM_ERROR"]
            assert errors and errors[0].param_id == name, f"{name} = {bad}: no PARAM_ERROR in {back}"
            assert errors[0].error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE and errors[0].target_system == 255
        assert [m for m in back if m.get_type() == "STATUSTEXT" and m.text], f"{name} = {bad}: no reason"
        assert read_param(sil, 1, name).param_value == pytest.approx(old[name], rel=1e-6)
    back = set_param(sil, 1, "NO_SUCH_PARAM", 1.0, {"PARAM_ERROR", "STATUSTEXT"})
    if ground.PARAM_ERROR_KNOWN:
        errors = [m for m in back if m.get_type() == "PARAM_ERROR"]
        assert errors and errors[0].error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, back
    assert [m for m in back if m.get_type() == "STATUSTEXT"], back
    sil.done.add("param_set")


def test_sil_save_params_writes_files(sil: Sil):
    sil.require("param_set")
    sil.raw.command(1, mavlink.MAV_CMD_PREFLIGHT_STORAGE, 1)
    acks, _ = sil.raw.acks(mavlink.MAV_CMD_PREFLIGHT_STORAGE, (1,))
    assert 1 in acks and acks[1].result == mavlink.MAV_RESULT_ACCEPTED, acks
    params, controller = sil.dir / "params_v0.toml", sil.dir / "controller_v0.toml"
    deadline = time.monotonic() + 3
    while not (params.exists() and controller.exists()) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert params.exists() and controller.exists(), sorted(p.name for p in sil.dir.iterdir())
    c = tomllib.loads(controller.read_text())
    assert c.get("max_tilt_deg") == pytest.approx(12.0), controller.read_text()[:500]
    p = tomllib.loads(params.read_text())
    assert p.get("mass") == pytest.approx(0.4234), params.read_text()[:500]
    assert not (sil.dir / "params_v1.toml").exists(), "vehicle 2 saved too"


def test_sil_no_legitimate_frame_was_dropped(sil: Sil):
    sil.require("heartbeats")
    for s in VEHICLES:
        st = sil.raw.latest(s, "SYS_STATUS")
        assert (st.errors_comm, st.errors_count1, st.errors_count2, st.errors_count3, st.errors_count4) == (0,) * 5, st


# -- pyquad.ground ------------------------------------------------------------------------------


def test_sil_ground_connects_and_records(sil: Sil, g: ground.Ground):
    sil.require("landed")
    assert g.wait_vehicles(3, timeout=10) == list(VEHICLES), sil.status()
    tel = g.telemetry(2.0)
    sil.state["landed_telemetry"] = tel
    for s in VEHICLES:
        assert g.mode(s) == "Landed" and not g.armed(s)
        p = tel.position(s)
        assert p.shape == (len(tel.times("LOCAL_POSITION_NED", s)), 3) and len(p) > 20
        ned = tel.of("LOCAL_POSITION_NED", s)
        np.testing.assert_allclose(p, np.column_stack([ned["x"], -ned["y"], -ned["z"]]))
        assert tel.rate("LOCAL_POSITION_NED", s) == pytest.approx(20.0, rel=0.2)
        assert np.allclose(tel.pwm(s), 0.0) and tel.attitude(s).shape == (len(tel.times("ATTITUDE", s)), 3)
        assert np.allclose(np.linalg.norm(tel.quaternion(s), axis=1), 1.0, atol=1e-3)
    assert g.rejected == 0, g.last_rejection
    sil.done.add("ground")


def test_sil_ground_landed_vehicles_are_at_z_zero(sil: Sil, g: ground.Ground):
    sil.require("ground")
    tel = sil.state["landed_telemetry"]
    problems = []
    for s in VEHICLES:
        z = tel.position(s)[:, 2]  # world, z up
        if np.abs(z).max() > 0.2:
            problems.append(f"system {s} Landed: world z over 2 s in [{z.min():.2f}, {z.max():.2f}] m, vz down to "
                            f"{tel.velocity(s)[:, 2].min():.2f} m/s; expected |z| < 0.2")
    assert not problems, "\n".join(problems)


def test_sil_ground_parameters(sil: Sil, g: ground.Ground):
    sil.require("ground")
    assert g.param(1, "MPC_MAX_TILT") == pytest.approx(12.0 if "param_set" in sil.done else 10.0)
    assert g.set_param(1, "MPC_MAX_TILT", 11.0) == pytest.approx(11.0)
    assert g.param(1, "MPC_MAX_TILT") == pytest.approx(11.0)
    with pytest.raises(ground.ParamRefused) as refused:
        g.set_param(1, "MASS", -1.0)
    assert refused.value.current == pytest.approx(0.4234, rel=1e-6) and refused.value.reason, refused.value
    if ground.PARAM_ERROR_KNOWN:
        assert refused.value.error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
        with pytest.raises(KeyError):
            g.param(1, "NO_SUCH_PARAM")
    everything = g.params(2)
    assert everything["MASS"] == pytest.approx(0.4234, rel=1e-6) and everything["MPC_MAX_TILT"] == pytest.approx(10.0)
    assert "POS_Q0" in everything


def test_sil_ground_commands_and_message_intervals(sil: Sil, g: ground.Ground):
    sil.require("ground")
    with pytest.raises(ground.CommandRefused) as refused:
        g.takeoff(2)  # Landed: not allowed in this mode
    assert refused.value.result == mavlink.MAV_RESULT_DENIED and refused.value.result_param2 == 1, refused.value
    assert refused.value.reason, "no STATUSTEXT reason"
    with pytest.raises(ground.CommandRefused, match="UNSUPPORTED"):
        g.command(2, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert g.set_message_interval(3, "ATTITUDE", 200_000).accepted  # 5 Hz
    time.sleep(0.5)
    assert g.telemetry(5.0, system=3, messages={"ATTITUDE"}).rate("ATTITUDE") == pytest.approx(5.0, rel=0.2)
    assert g.set_message_interval(3, "ATTITUDE", -1).accepted
    time.sleep(0.5)
    assert "ATTITUDE" not in g.telemetry(2.0, system=3, messages={"ATTITUDE"}), "ATTITUDE not stopped"
    assert g.set_message_interval(3, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0).accepted  # default again
    time.sleep(0.5)
    assert g.telemetry(4.0, system=3, messages={"ATTITUDE"}).rate("ATTITUDE") == pytest.approx(20.0, rel=0.2)


def test_sil_ground_takeoff_again(sil: Sil, g: ground.Ground):
    # All three: a vehicle flying alone while its peers sit Landed loses them (failsafe PeerLost).
    sil.require("ground")
    for s in VEHICLES:
        assert g.arm_until_ready(s).accepted  # Landed -> Armed
    for s in VEHICLES:
        g.wait_mode(s, "Armed", timeout=3)
        assert g.armed(s)
    with g.record(messages={"LOCAL_POSITION_NED"}) as rec:
        sil.state["ground_airborne"] = True  # land them whatever happens next
        for s in VEHICLES:
            assert g.takeoff(s).accepted
        for s in VEHICLES:
            g.wait_mode(s, "Flying", timeout=25)
    sil.done.add("ground_flying")
    tel = g.telemetry(1.0)
    for s in VEHICLES:
        assert np.all(tel.position(s)[:, 2] > 0.5), f"system {s} world z after take-off: {tel.position(s)[:, 2]}"
    problems = []
    climb = rec.telemetry()
    for s in VEHICLES:
        p = climb.position(s)
        if horizontal_drift(p) >= 0.5:
            problems.append(
                f"system {s} drifted {horizontal_drift(p):.1f} m during its take-off after landing: world x, y "
                f"from {np.round(p[0, :2], 2)} to {np.round(p[-1, :2], 2)}"
            )
    assert not problems, "\n".join(problems)


def test_sil_ground_goto_in_world_frame(sil: Sil, g: ground.Ground):
    try:
        sil.require("ground_flying")
        start = g.position(1)
        goal = np.array([start[0], start[1] + 1.0, 1.5])  # 1 m west
        with g.record(system=1, messages={"LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "HEARTBEAT"}) as rec:
            g.goto(1, goal)
            time.sleep(8.0)
        tel = rec.telemetry()
        west = tel.position()[:, 1].max() - start[1]
        texts = [x[3] for x in g.statustexts(1) if x[0] >= tel.times("LOCAL_POSITION_NED")[0] - 2]
        status = set(tel.of("HEARTBEAT")["system_status"].tolist())
        assert west > 0.5, (
            f"moved west by {west:.2f} m toward {goal} from {start}; reference from {np.round(tel.target()[0], 2)} "
            f"to {np.round(tel.target()[-1], 2)}, position to {np.round(tel.position()[-1], 2)}; "
            f"system_status {status}; texts {texts}"
        )
        assert np.abs(tel.target() - goal).max(axis=1).min() < 0.1, f"targets {tel.target()[-1]} vs {goal}"
        np.testing.assert_allclose(g.target(1), goal, atol=0.1)
        assert status == {mavlink.MAV_STATE_ACTIVE}, f"system_status {status} while flying to a target: {texts}"
    finally:
        if sil.state.pop("ground_airborne", False):
            acks = [g.land(s, check=False) for s in VEHICLES]
            for s in VEHICLES:
                g.wait_mode(s, "Landed", timeout=40)
            assert all(a.accepted for a in acks), acks


# -- security -----------------------------------------------------------------------------------


def attacker(key: bytes | None) -> tuple[socket.socket, Any]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)  # posing as the ground station
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5) + 1000
    return sock, mav


def heard(sock: socket.socket) -> int:
    n = 0
    while True:
        try:
            sock.recvfrom(65536)
            n += 1
        except BlockingIOError:
            return n


def test_sil_security_unsigned_and_wrong_key_do_nothing(sil: Sil, g: ground.Ground):
    sil.require("ground")
    victim = 2
    before = g.link_errors(victim, fresh=True)
    mode = g.mode(victim)
    sent = 0
    socks = []
    with g.record(system=victim, messages={"HEARTBEAT", "COMMAND_ACK"}) as rec:
        for key in (None, os.urandom(32)):
            sock, mav = attacker(key)
            socks.append(sock)
            for cmd in [mavlink.MAV_CMD_COMPONENT_ARM_DISARM] * 3 + [mavlink.MAV_CMD_NAV_TAKEOFF] * 2:
                buf = mav.command_long_encode(victim, 1, cmd, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
                mav.seq = (mav.seq + 1) % 256
                sock.sendto(buf, sil.binds[victim - 1])
                time.sleep(0.05)
            sent = 5
        # Not frames at all: a correctly signed frame cut short, and bytes that are no MAVLink.
        sock, mav = attacker(sil.key)
        socks.append(sock)
        mav.srcSystem = 254  # its own stream: nothing of the legitimate clients' is touched
        whole = mav.command_long_encode(victim, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
        for junk in (whole[: len(whole) // 2], whole[:-3], b"\x00not mavlink\xff" * 3):
            sock.sendto(junk, sil.binds[victim - 1])
        junk_sent = 3
        time.sleep(2.5)
    tel = rec.telemetry()
    assert set(tel.modes()) == {mode}, f"vehicle {victim} changed mode: {tel.modes()}"
    assert "COMMAND_ACK" not in tel, "the vehicle answered a forged command"
    for sock in socks:
        assert heard(sock) == 0, "the vehicle sent frames to an unauthenticated address"
        sock.close()
    after = g.link_errors(victim, fresh=True)
    assert after["unsigned"] - before["unsigned"] >= sent, (before, after)
    assert after["bad_signature"] - before["bad_signature"] >= sent, (before, after)
    assert after["other"] - before["other"] >= junk_sent, (before, after)
    assert after["dropped"] - before["dropped"] >= 2 * sent + junk_sent, (before, after)
    assert after["drop_rate_percent"] > 0, after
    sil.state["forged"] = sent
    sil.done.add("forged")


def test_sil_security_replayed_commands_do_nothing(sil: Sil, g: ground.Ground):
    sil.require("ground", "armed")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    before = {s: g.link_errors(s, fresh=True) for s in VEHICLES}
    assert {g.mode(s) for s in VEHICLES} == {"Landed"}, [g.mode(s) for s in VEHICLES]
    # Fresh: vehicle 3 arms and disarms; its ARM, replayed within the timestamp window, is older
    # than the stream's last timestamp.
    frames: list[bytes] = []
    g.on_send = frames.append
    try:
        assert g.arm(3).accepted
        arm_frame = frames[-1]
        assert g.disarm(3).accepted
    finally:
        g.on_send = None
    g.wait_mode(3, "Disarmed", timeout=3)
    fresh = 2
    # Stale: the raw client's ARM (target 0) from the start of the flight, to every vehicle.
    old_frame = sil.state["arm_frame"]
    for frame in (arm_frame, old_frame):
        assert frame[0] == 0xFD and frame[2] & 1, "not a signed MAVLink 2 frame"
    with g.record(messages={"HEARTBEAT", "COMMAND_ACK"}) as rec:
        for _ in range(fresh):
            sock.sendto(arm_frame, sil.binds[2])
            time.sleep(0.1)
        for addr in sil.binds:
            sock.sendto(old_frame, addr)
        time.sleep(2.5)
    tel = rec.telemetry()
    expect = {1: "Landed", 2: "Landed", 3: "Disarmed"}
    for s in VEHICLES:
        assert set(tel.modes(s)) == {expect[s]}, f"vehicle {s} acted on a replay: {tel.modes(s)}"
    acks = tel.get("COMMAND_ACK", {}).get("command", np.array([]))
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in acks, "a replayed ARM was answered"
    assert heard(sock) == 0, "the vehicle sent frames to the replaying address"
    sock.close()
    for s in VEHICLES:
        after = g.link_errors(s, fresh=True)
        grew = after["replayed"] - before[s]["replayed"]
        assert grew >= 1 + (fresh if s == 3 else 0), (s, before[s], after)
    sil.state["replayed"] = fresh
    sil.state["replayed_or_stale"] = fresh + len(VEHICLES)
    sil.done.add("replayed")


def test_sil_outcome_counts_the_drops(sil: Sil):
    sil.require("forged", "replayed")
    left = DURATION + 60 - (time.monotonic() - sil.started)
    try:
        code = sil.proc.wait(max(left, 5))
    except subprocess.TimeoutExpired:
        pytest.fail(f"flight sil still running {DURATION} s after the start\n{sil.status()}")
    assert code == 0, sil.status()
    outcome = json.loads((sil.dir / "outcome.json").read_text())
    comm = [r for r in outcome["reports"] if r.get("task") == "comm"]
    assert sorted(r["vehicle"] for r in comm) == [0, 1, 2], comm
    total: dict[str, int] = {}
    for r in comm:
        for name, value in r["counters"]:
            total[name] = total.get(name, 0) + value
    assert total.get("ground_drop_unsigned", 0) >= sil.state["forged"], total
    assert total.get("ground_drop_bad_signature", 0) >= sil.state["forged"], total
    assert total.get("ground_drop_replayed", 0) >= sil.state["replayed"], total
    stale = total.get("ground_drop_stale", 0)  # if counted apart from replays
    assert total.get("ground_drop_replayed", 0) + stale >= sil.state["replayed_or_stale"], total
