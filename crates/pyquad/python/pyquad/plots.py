"""Figures of a flight: a scenario log, a SIL flight, or a :class:`pyquad.sim.SimResult`.

    from pyquad import plots
    flight = plots.load("results/logs/payload_obstacle_sensors.mcap")   # or a SIL report dir, a Log, a SimResult
    fig = plots.tracking(flight, vehicle=0)                      # a matplotlib Figure
    for name, title, fig in plots.figures(flight): ...           # every figure the data allows

Needs matplotlib (``pip install "pyquad[plots]"``); figures are made without a display (the
functions never call ``pyplot.show``; :mod:`pyquad.report` uses the Agg backend).

The figures (the thesis' figures they follow in brackets):

* :func:`tracking` -- position x, y, z and yaw against the setpoint, per vehicle (Fig. 4.17)
* :func:`pwm` -- the four motors' PWM [%] (Fig. 4.18)
* :func:`attitude` -- roll, pitch, yaw against their references (Fig. 4.19)
* :func:`inputs` -- collective thrust and the body torques with their bounds (Fig. 4.20)
* :func:`formation` -- formation snapshots in x-y and the pair distances over time (Figs 4.2-4.4)
* :func:`arrival` -- each vehicle's distance to its target set, with the times of arrival (Fig. 4.6)
* :func:`xy_paths` -- x-y paths with the obstacles' critical and limit regions (Figs 4.12-4.15)
* :func:`payload` -- tether tensions, the payload's position and tilt error
* :func:`loop_timing` -- a SIL vehicle's loop jitter, wake-up latency and deadline misses
* :func:`delay_sweep` -- formation error and TOA against the delay t_z (Figs 4.5, 4.6), from
  ``cargo xtask thesis``'s ``delay_sweep.csv``

Every plotted line holds the log's own arrays (the time axis is a message's flight time ``t``,
else its ``log_time``), so ``line.get_xdata()`` / ``get_ydata()`` are the logged values;
derived quantities (distances, errors) are computed from them with numpy.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator, Sequence, Union

import numpy as np

from . import log as _log

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .sim import SimResult

__all__ = [
    "Flight",
    "Track",
    "Vehicle",
    "arrival",
    "attitude",
    "delay_sweep",
    "figures",
    "formation",
    "inputs",
    "load",
    "loop_timing",
    "payload",
    "pwm",
    "tracking",
    "xy_paths",
]

#: One quantity group over time: ``t`` [s] and named arrays of the same length.
Track = dict[str, np.ndarray]
Source = Union[str, "os.PathLike[str]", "_log.Log", "Sequence[_log.Log]", "SimResult", "Flight"]

#: Topics of a SIL vehicle log that the figures use.
SIL_TOPICS = ("state_estimate", "control_target", "pwm_command", "loop_timing")


def _pyplot() -> Any:
    try:
        import matplotlib.pyplot as plt
    except ModuleNotFoundError as e:  # pragma: no cover - depends on the environment
        raise ModuleNotFoundError('pyquad.plots needs matplotlib: pip install "pyquad[plots]"') from e
    return plt


@dataclass
class Vehicle:
    """One vehicle's series; a series the source lacks is None.

    Keys: ``truth`` and ``estimate`` (t, x, y, z, roll, pitch, yaw), ``setpoint`` (t, x, y, z,
    yaw and, from a log, roll, pitch), ``pwm`` (t, m1..m4), ``inputs`` (t, thrust and, when
    known, torque_roll, torque_pitch, torque_yaw, torque_limit_roll_pitch, torque_limit_yaw),
    ``loop_timing`` (the SIL table, with its ``loop`` names). ``sources`` says which topic
    each came from.
    """

    index: int
    truth: Track | None = None
    estimate: Track | None = None
    setpoint: Track | None = None
    pwm: Track | None = None
    inputs: Track | None = None
    loop_timing: Track | None = None
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def position(self) -> Track | None:
        """The best position series: the true state in simulation, else the estimate."""
        return self.truth if self.truth is not None else self.estimate

    @property
    def label(self) -> str:
        return f"vehicle {self.index}"


@dataclass
class Flight:
    """What the figures draw from: vehicles, payload, obstacles and metrics of one flight."""

    title: str
    #: "scenario" (a ``flight sim`` log), "sil" (``flight sil`` logs) or "sim" (a SimResult).
    kind: str
    vehicles: list[Vehicle]
    #: Payload series (t, x, y, z, roll, pitch, yaw, x_ref, ..., tensions (K, N)) or None.
    payload: Track | None = None
    #: Obstacle centres (k, 2) [m], critical radius r_obs and limit radius r_obs_lim [m].
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    r_obs: float | None = None
    r_obs_lim: float | None = None
    #: The run's metrics (``metrics`` metadata of a scenario log, ``SimResult.metrics``).
    metrics: dict | None = None
    #: Desired pair distances (N, N) [m] of a ``[formation]`` scenario, else None.
    formation_distances: np.ndarray | None = None
    #: The logs read, with their end state (a SIL logger killed mid-flight leaves a truncated one).
    logs: list[_log.Log] = field(default_factory=list)

    def vehicle(self, index: int) -> Vehicle:
        for v in self.vehicles:
            if v.index == index:
                return v
        raise ValueError(f"{self.title}: no vehicle {index} (vehicles {[v.index for v in self.vehicles]})")


# =============================================================================================
# Loading


def _track(table: dict[str, np.ndarray], columns: dict[str, str], time: str | None = None) -> Track | None:
    """The columns of ``table`` renamed (name -> column); those missing are left out. The time
    axis is ``time``, else the messages' ``t``, else ``log_time``."""
    if table is None or len(table.get("log_time", ())) == 0:
        return None
    t = table[time] if time else table["t"] if "t" in table else table["log_time"]
    track: Track = {"t": t}
    for name, column in columns.items():
        if column in table:
            track[name] = table[column]
    return track


STATE_COLUMNS = {k: k for k in ("x", "y", "z", "roll", "pitch", "yaw")}
SETPOINT_COLUMNS = {"x": "x", "y": "y", "z": "z", "yaw": "yaw", "roll": "roll_ref", "pitch": "pitch_ref"}
INPUT_COLUMNS = {
    k: k
    for k in ("thrust", "torque_roll", "torque_pitch", "torque_yaw", "torque_limit_roll_pitch", "torque_limit_yaw")
}


def _scene_obstacles(log: _log.Log) -> tuple[np.ndarray, float | None, float | None]:
    """Obstacle centres and radii from the first ``/scene`` message (its red cylinders)."""
    scene = None
    if "/scene" in log and len(log["/scene"]["log_time"]) and "entities" in log["/scene"]:
        scene = {"entities": json.loads(log["/scene"]["entities"][0])}
    elif "/scene" in log.info.channels and log.info.channels["/scene"].messages:
        scene = _log.messages(log.path, "/scene", limit=1)[0].data
    centres, radii = [], []
    for entity in (scene or {}).get("entities", []):
        if str(entity.get("id", "")).startswith("obstacle") and entity.get("cylinders"):
            p = entity["cylinders"][0]["pose"]["position"]
            centres.append((p["x"], p["y"]))
            radii.append([c["size"]["x"] / 2.0 for c in entity["cylinders"]])
    if not centres:
        return np.zeros((0, 2)), None, None
    r = radii[0]
    return np.array(centres, dtype=float), r[0], (r[1] if len(r) > 1 else None)


def _toml(text: str) -> dict | None:
    try:
        import tomllib  # Python >= 3.11
    except ModuleNotFoundError:  # pragma: no cover - older Pythons go without
        return None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return None


def _formation_distances(scenario: dict | None, n: int) -> np.ndarray | None:
    """Pair distances of the scenario's ``[formation]``: a regular polygon of ``side`` (the
    planner's corner order), or its ``distances`` matrix."""
    spec = (scenario or {}).get("formation")
    if not spec or n < 2:
        return None
    if "distances" in spec:
        d = np.asarray(spec["distances"], dtype=float)
        return d if d.shape == (n, n) else None
    side = spec.get("side")
    if side is None:
        return None
    radius = side / (2.0 * math.sin(math.pi / n))
    corners = np.array([[radius * math.cos(2 * math.pi * k / n), radius * math.sin(2 * math.pi * k / n)] for k in range(n)])
    return np.linalg.norm(corners[:, None, :] - corners[None, :, :], axis=2)


def _scenario_log_flight(log: _log.Log) -> Flight:
    vehicles = []
    i = 0
    while f"/vehicle{i}/state" in log:
        prefix = f"/vehicle{i}"
        v = Vehicle(index=i)
        v.truth = _track(log[f"{prefix}/state"], STATE_COLUMNS)
        v.sources["truth"] = f"{prefix}/state"
        for key, topic, columns in (
            ("estimate", "estimate", STATE_COLUMNS),
            ("setpoint", "setpoint", SETPOINT_COLUMNS),
            ("pwm", "pwm", {m: m for m in ("m1", "m2", "m3", "m4")}),
            ("inputs", "setpoint", INPUT_COLUMNS),
        ):
            if f"{prefix}/{topic}" in log:
                setattr(v, key, _track(log[f"{prefix}/{topic}"], columns))
                v.sources[key] = f"{prefix}/{topic}"
        vehicles.append(v)
        i += 1
    payload = None
    if "/payload/state" in log:
        table = log["/payload/state"]
        payload = _track(table, {k: k for k in table if k not in ("log_time", "t")})
    obstacles, r_obs, r_obs_lim = _scene_obstacles(log)
    scenario = _toml(log.metadata.get("run", {}).get("scenario", ""))
    name = (scenario or {}).get("name") or log.path.stem
    return Flight(
        title=name,
        kind="scenario",
        vehicles=vehicles,
        payload=payload,
        obstacles=obstacles,
        r_obs=r_obs,
        r_obs_lim=r_obs_lim,
        metrics=log.metadata_json("metrics", "metrics"),
        formation_distances=_formation_distances(scenario, len(vehicles)),
        logs=[log],
    )


def _thrust_torque_from_pwm(pwm: Track) -> Track:
    """Thrust and torques (3.9) from PWM with the default parameters (a SIL log has no torque
    command: this is what the motors' PWM gives)."""
    from . import Params, model

    params = Params.default()
    k = len(pwm["t"])
    out = np.full((k, 4), np.nan)
    p = np.column_stack([pwm[m] for m in ("m1", "m2", "m3", "m4")])
    for row in range(k):
        if np.all(np.isfinite(p[row])):
            out[row] = model.thrust_torque(p[row], params)
    return {"t": pwm["t"], "thrust": out[:, 0], "torque_roll": out[:, 1], "torque_pitch": out[:, 2], "torque_yaw": out[:, 3]}


def _sil_vehicle(log: _log.Log, index: int) -> Vehicle:
    v = Vehicle(index=index)
    if "state_estimate" in log:
        v.estimate = _track(
            log["state_estimate"],
            {
                "x": "position.x",
                "y": "position.y",
                "z": "position.z",
                "roll": "attitude.roll",
                "pitch": "attitude.pitch",
                "yaw": "attitude.yaw",
            },
        )
        v.sources["estimate"] = "state_estimate"
    if "control_target" in log:
        v.setpoint = _track(
            log["control_target"],
            {
                "x": "position.x",
                "y": "position.y",
                "z": "position.z",
                "yaw": "yaw",
                "roll": "attitude.roll",
                "pitch": "attitude.pitch",
            },
        )
        v.sources["setpoint"] = "control_target"
    if "pwm_command" in log:
        v.pwm = _track(log["pwm_command"], {m: f"pwm.{m}" for m in ("m1", "m2", "m3", "m4")})
        v.sources["pwm"] = "pwm_command"
        if v.pwm is not None:
            v.inputs = _thrust_torque_from_pwm(v.pwm)
            v.sources["inputs"] = "pwm_command through the mixer model (3.9), default Params"
            if "control_target" in log and v.setpoint is not None and "thrust" in log["control_target"]:
                v.inputs["commanded_t"] = log.time("control_target")
                v.inputs["commanded_thrust"] = log["control_target"]["thrust"]
    if "loop_timing" in log and len(log["loop_timing"]["log_time"]):
        v.loop_timing = _track(log["loop_timing"], {k: k for k in log["loop_timing"] if k not in ("t",)})
        v.sources["loop_timing"] = "loop_timing"
    return v


def _sil_flight(logs: Sequence[_log.Log], title: str | None = None) -> Flight:
    vehicles = []
    scenario = None
    for position, log in enumerate(logs):
        run = log.metadata.get("run", {})
        index = int(run["vehicle"]) if run.get("vehicle", "").isdigit() else position
        vehicles.append(_sil_vehicle(log, index))
        if scenario is None:
            plan = log.metadata_json("run", "plan") or {}
            path = plan.get("scenario_path")
            if path and Path(path).is_file():
                scenario = _toml(Path(path).read_text())
    vehicles.sort(key=lambda v: v.index)
    name = title or (logs[0].metadata.get("run", {}).get("scenario") if logs else None) or "sil"
    obstacles = np.array([o["position"][:2] for o in (scenario or {}).get("obstacles", [])], dtype=float).reshape(-1, 2)
    planner = (scenario or {}).get("planner", {})
    return Flight(
        title=f"{name} (SIL)",
        kind="sil",
        vehicles=vehicles,
        obstacles=obstacles,
        r_obs=planner.get("r_obs", 0.5) if len(obstacles) else None,
        r_obs_lim=planner.get("r_obs_lim", 0.8) if len(obstacles) else None,
        formation_distances=_formation_distances(scenario, len(vehicles)),
        logs=list(logs),
    )


def _sim_result_flight(res: SimResult) -> Flight:
    vehicles = []
    t = res.t
    for i in range(res.x.shape[0]):
        x = res.x[i]
        v = Vehicle(index=i)
        v.truth = {
            "t": t,
            "x": x[:, 0],
            "y": x[:, 1],
            "z": x[:, 2],
            "roll": x[:, 6],
            "pitch": x[:, 7],
            "yaw": x[:, 8],
        }
        v.setpoint = {"t": t, "x": res.refs[i, :, 0], "y": res.refs[i, :, 1], "z": res.refs[i, :, 2], "yaw": res.refs[i, :, 3]}
        v.pwm = {"t": t, **{f"m{j + 1}": res.pwm[i, :, j] for j in range(4)}}
        v.sources = {"truth": "SimResult.x", "setpoint": "SimResult.refs", "pwm": "SimResult.pwm"}
        vehicles.append(v)
    payload = None
    if res.payload_pose is not None and res.payload_reference is not None and res.tensions is not None:
        p, r = res.payload_pose, res.payload_reference
        names = ("x", "y", "z", "roll", "pitch", "yaw")
        payload = {"t": t, **{n: p[:, j] for j, n in enumerate(names)}, **{f"{n}_ref": r[:, j] for j, n in enumerate(names)}}
        payload["tensions"] = res.tensions.T  # (K, N), sample x tether as from a log
    scenario = None
    for s in _scenario_list():
        if s["name"] == res.scenario and Path(s["path"]).is_file():
            scenario = _toml(Path(s["path"]).read_text())
    obstacles = np.array([o["position"][:2] for o in (scenario or {}).get("obstacles", [])], dtype=float).reshape(-1, 2)
    planner = (scenario or {}).get("planner", {})
    return Flight(
        title=res.scenario,
        kind="sim",
        vehicles=vehicles,
        payload=payload,
        obstacles=obstacles,
        r_obs=planner.get("r_obs", 0.5) if len(obstacles) else None,
        r_obs_lim=planner.get("r_obs_lim", 0.8) if len(obstacles) else None,
        metrics=res.metrics,
        formation_distances=_formation_distances(scenario, len(vehicles)),
    )


def _scenario_list() -> list[dict]:
    from . import sim

    return sim.scenarios()


def _is_sil_log(log: _log.Log) -> bool:
    return "state_estimate" in log.info.channels or "plan" in log.metadata.get("run", {})


def _read(path: Path) -> _log.Log:
    info = _log.info(path)
    if "state_estimate" in info.channels:
        return _log.read(path, [t for t in SIL_TOPICS if t in info.channels])
    # A scenario log: everything but the scene (its first message gives the obstacles).
    return _log.read(path, [t for t in info.channels if t not in ("/scene", "/tf") and not t.endswith("/pose")])


def sil_logs(directory: str | os.PathLike[str]) -> list[Path]:
    """The vehicle logs ``v<i>.mcap`` of a ``flight sil`` report directory, by vehicle."""
    found = []
    for p in Path(directory).glob("v*.mcap"):
        m = re.fullmatch(r"v(\d+)\.mcap", p.name)
        if m:
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def load(source: Source) -> Flight:
    """The :class:`Flight` of ``source``: a ``.mcap`` path (scenario or SIL vehicle log), a
    ``flight sil`` report directory (its ``v<i>.mcap``), a :class:`pyquad.log.Log`, a list of
    SIL vehicle Logs, a :class:`pyquad.sim.SimResult`, or a Flight (returned as is)."""
    from .sim import SimResult

    if isinstance(source, Flight):
        return source
    if isinstance(source, SimResult):
        return _sim_result_flight(source)
    if isinstance(source, _log.Log):
        return _sil_flight([source]) if _is_sil_log(source) else _scenario_log_flight(source)
    if isinstance(source, (list, tuple)):
        if not source or not all(isinstance(s, _log.Log) for s in source):
            raise TypeError("a list source must hold pyquad.log.Log objects of one SIL flight")
        return _sil_flight(source)
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if path.is_dir():
            logs = sil_logs(path)
            if not logs:
                raise ValueError(f"{path}: no SIL vehicle logs (v<i>.mcap) in this directory")
            return _sil_flight([_read(p) for p in logs], title=None)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such log")
        log = _read(path)
        return _sil_flight([log]) if _is_sil_log(log) else _scenario_log_flight(log)
    raise TypeError(f"cannot plot a {type(source).__name__}: give a log path, a SIL directory, a Log or a SimResult")


# =============================================================================================
# Figures


def _figure(rows: int, cols: int = 1, *, height: float = 2.2, width: float = 9.0, sharex: bool = True) -> tuple[Figure, np.ndarray]:
    plt = _pyplot()
    fig, axes = plt.subplots(rows, cols, figsize=(width, 0.6 + height * rows), sharex=sharex, squeeze=False)
    return fig, axes


def _finish(fig: Figure, title: str, xlabel: str | None = "t [s]", note: str | None = None) -> Figure:
    """Labels, grid, legends and the title (``note``: a smaller line under it, e.g. the source)."""
    if xlabel:
        for ax in fig.axes[-1:]:
            ax.set_xlabel(xlabel)
    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    fig.suptitle(title if not note else f"{title}\n{note}", fontsize=11 if not note else 10)
    fig.tight_layout()
    return fig


def _need(track: Track | None, what: str, flight: Flight, vehicle: Vehicle) -> Track:
    if track is None:
        raise ValueError(f"{flight.title}: {vehicle.label} has no {what} series")
    return track


def tracking(source: Source, vehicle: int = 0) -> Figure:
    """Position x, y, z [m] and yaw [rad] of one vehicle against its setpoint (Fig. 4.17).

    Lines per axis: ``state`` (the true state, in simulation), ``estimate`` (the observer's)
    and ``setpoint`` (the target the MPC flew to; a SimResult: the scenario reference)."""
    flight = load(source)
    v = flight.vehicle(vehicle)
    if v.position is None:
        raise ValueError(f"{flight.title}: {v.label} has no state or estimate")
    fig, axes = _figure(4)
    for ax, key, unit in zip(axes[:, 0], ("x", "y", "z", "yaw"), ("m", "m", "m", "rad")):
        for name, track, style in (("state", v.truth, "-"), ("estimate", v.estimate, "-"), ("setpoint", v.setpoint, "--")):
            if track is not None and key in track:
                ax.plot(track["t"], track[key], style, label=name, lw=1.2)
        ax.set_ylabel(f"{key} [{unit}]")
    return _finish(fig, f"{flight.title}: {v.label}, position and yaw against the setpoint")


def pwm(source: Source, vehicle: int = 0) -> Figure:
    """The four motors' PWM [%] of one vehicle (Fig. 4.18); lines ``m1`` ... ``m4``."""
    flight = load(source)
    v = flight.vehicle(vehicle)
    track = _need(v.pwm, "PWM", flight, v)
    fig, axes = _figure(1, height=3.2)
    ax = axes[0, 0]
    for m in ("m1", "m2", "m3", "m4"):
        ax.plot(track["t"], track[m], label=m, lw=1.0)
    ax.set_ylabel("PWM [%]")
    ax.set_ylim(-2, 102)
    return _finish(fig, f"{flight.title}: {v.label}, motor PWM", note=f"from {v.sources.get('pwm', '?')}")


def attitude(source: Source, vehicle: int = 0) -> Figure:
    """Roll, pitch and yaw [rad] of one vehicle against the attitude references (Fig. 4.19);
    lines ``state``, ``estimate`` and ``reference``."""
    flight = load(source)
    v = flight.vehicle(vehicle)
    if v.position is None:
        raise ValueError(f"{flight.title}: {v.label} has no state or estimate")
    fig, axes = _figure(3)
    for ax, key in zip(axes[:, 0], ("roll", "pitch", "yaw")):
        for name, track, style in (("state", v.truth, "-"), ("estimate", v.estimate, "-"), ("reference", v.setpoint, "--")):
            if track is not None and key in track:
                ax.plot(track["t"], track[key], style, label=name, lw=1.2)
        ax.set_ylabel(f"{key} [rad]")
    return _finish(fig, f"{flight.title}: {v.label}, attitude against its reference")


def inputs(source: Source, vehicle: int = 0) -> Figure:
    """Collective thrust [N] and the roll, pitch and yaw torques [N m] of one vehicle with the
    torque bounds the MPC respected, when logged (Fig. 4.20). A SIL log has no torque
    command: thrust and torques are then those of the commanded PWM through the mixer model
    (3.9) with the default parameters, beside the control task's commanded thrust."""
    flight = load(source)
    v = flight.vehicle(vehicle)
    track = _need(v.inputs, "thrust and torque", flight, v)
    fig, axes = _figure(4)
    axes[0, 0].plot(track["t"], track["thrust"], label="thrust", lw=1.2)
    if "commanded_thrust" in track:
        axes[0, 0].plot(track["commanded_t"], track["commanded_thrust"], "--", label="commanded thrust", lw=1.0)
    axes[0, 0].set_ylabel("T [N]")
    limits = {"torque_roll": "torque_limit_roll_pitch", "torque_pitch": "torque_limit_roll_pitch", "torque_yaw": "torque_limit_yaw"}
    for ax, key in zip(axes[1:, 0], ("torque_roll", "torque_pitch", "torque_yaw")):
        if key in track:
            ax.plot(track["t"], track[key], label=key.replace("_", " "), lw=1.2)
        limit = limits[key]
        if limit in track:
            ax.plot(track["t"], track[limit], ":", color="tab:red", label="bound", lw=1.0)
            ax.plot(track["t"], -track[limit], ":", color="tab:red", lw=1.0)
        ax.set_ylabel(f"{key.split('_')[1]} τ [N m]")
    return _finish(fig, f"{flight.title}: {v.label}, thrust and torques", note=f"from {v.sources.get('inputs', '?')}")


def _common_positions(flight: Flight) -> tuple[np.ndarray, np.ndarray]:
    """x-y positions of every vehicle on the first vehicle's time base: (K,) and (V, K, 2)
    (vehicles logged at other times, in SIL, interpolated)."""
    tracks = [v.position for v in flight.vehicles if v.position is not None]
    if not tracks or len(tracks) < len(flight.vehicles):
        raise ValueError(f"{flight.title}: a vehicle has no position series")
    t = tracks[0]["t"]
    xy = np.empty((len(tracks), len(t), 2))
    for i, track in enumerate(tracks):
        for j, key in enumerate(("x", "y")):
            same = track["t"].shape == t.shape and np.array_equal(track["t"], t)
            xy[i, :, j] = track[key] if same else np.interp(t, track["t"], track[key], left=np.nan, right=np.nan)
    return t, xy


def formation(source: Source, snapshots: int = 6) -> Figure:
    """Formation snapshots in x-y (the vehicles' polygon at ``snapshots`` instants, over their
    paths) and every pair's x-y distance over time against the scenario's desired distance
    (Figs 4.2-4.4). Needs two vehicles or more."""
    flight = load(source)
    if len(flight.vehicles) < 2:
        raise ValueError(f"{flight.title}: a formation needs two vehicles or more, the flight has {len(flight.vehicles)}")
    t, xy = _common_positions(flight)
    plt = _pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 9), gridspec_kw={"height_ratios": [3, 2]})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, v in enumerate(flight.vehicles):
        top.plot(xy[i, :, 0], xy[i, :, 1], color=colours[i % len(colours)], lw=1.0, label=v.label)
    finite = np.all(np.isfinite(xy), axis=(0, 2))
    instants = np.flatnonzero(finite)
    if len(instants):
        # Instants evenly spread in time over the samples where every vehicle has a position.
        times = np.linspace(t[instants[0]], t[instants[-1]], max(2, snapshots))
        picks = instants[np.searchsorted(t[instants], times).clip(0, len(instants) - 1)]
        for n, k in enumerate(picks):
            polygon = np.vstack([xy[:, k, :], xy[:1, k, :]])
            top.plot(polygon[:, 0], polygon[:, 1], "k-", alpha=0.25 + 0.6 * n / max(1, snapshots - 1), lw=0.8)
            top.annotate(f"{t[k]:.1f} s", xy[:, k, :].mean(axis=0), fontsize=7, ha="center")
    top.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title="paths and formation snapshots")
    for a in range(len(flight.vehicles)):
        for b in range(a + 1, len(flight.vehicles)):
            distance = np.linalg.norm(xy[a] - xy[b], axis=1)
            line = bottom.plot(t, distance, lw=1.0, label=f"d({flight.vehicles[a].index},{flight.vehicles[b].index})")[0]
            if flight.formation_distances is not None:
                bottom.axhline(flight.formation_distances[a, b], color=line.get_color(), ls="--", lw=0.8)
    bottom.set(xlabel="t [s]", ylabel="pair distance x-y [m]", title="pair distances (dashed: desired)")
    return _finish(fig, f"{flight.title}: formation", xlabel=None)


def _target_sets(flight: Flight) -> tuple[list[float], list[float | None]]:
    metrics = flight.metrics or {}
    return list(metrics.get("target_sets") or []), list(metrics.get("toa") or [])


def arrival(source: Source) -> Figure:
    """Each vehicle's x-y distance to the target of the current target set [m, log scale], with
    the sets' start (dotted) and the times of arrival (TOA, dashed) of the run's metrics and
    the vicinity that counts as arrived (Fig. 4.6, per run).

    The target of a set is its last setpoint before the next set begins (the ramped setpoint
    reaches the set's target on arrival); a SimResult's references are the targets themselves.
    """
    flight = load(source)
    starts, toa = _target_sets(flight)
    if not starts:
        raise ValueError(f"{flight.title}: the run's metrics have no target sets (no metrics, or a SIL flight)")
    fig, axes = _figure(1, height=4.0)
    ax = axes[0, 0]
    for v in flight.vehicles:
        position, setpoint = v.position, v.setpoint
        if position is None or setpoint is None:
            continue
        t = position["t"]
        target = np.full((len(t), 2), np.nan)
        bounds = [*starts, math.inf]
        for s in range(len(starts)):
            in_set = (setpoint["t"] >= bounds[s]) & (setpoint["t"] < bounds[s + 1])
            if not np.any(in_set):
                continue
            last = np.flatnonzero(in_set)[-1]
            rows = (t >= bounds[s]) & (t < bounds[s + 1])
            if flight.kind == "sim":
                target[rows] = np.column_stack([setpoint["x"][rows], setpoint["y"][rows]])
            else:
                target[rows] = (setpoint["x"][last], setpoint["y"][last])
        distance = np.hypot(position["x"] - target[:, 0], position["y"] - target[:, 1])
        ax.semilogy(t, distance, lw=1.0, label=v.label)
    vicinity = (flight.metrics or {}).get("toa_vicinity")
    if vicinity:
        ax.axhline(vicinity, color="k", ls=":", lw=0.8, label=f"vicinity {vicinity} m")
    for s, start in enumerate(starts):
        ax.axvline(start, color="grey", ls=":", lw=0.8)
        arrived_after = toa[s] if s < len(toa) else None
        if arrived_after is not None:
            ax.axvline(start + arrived_after, color="tab:red", ls="--", lw=0.8, label="arrival" if s == 0 else None)
    ax.set_ylabel("distance to target x-y [m]")
    final = (flight.metrics or {}).get("toa_final")
    title = f"{flight.title}: time of arrival" + (f" (final set reached at {final:.2f} s)" if final is not None else "")
    return _finish(fig, title)


def xy_paths(source: Source) -> Figure:
    """The vehicles' (and the payload's) x-y paths with start and end marked, the setpoints'
    path dashed, and each obstacle's critical region r_obs (filled) and limit r_obs,lim
    (dashed) (Figs 4.12-4.15); lines labelled by vehicle."""
    flight = load(source)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 7))
    for v in flight.vehicles:
        p = v.position
        if p is None:
            continue
        line = ax.plot(p["x"], p["y"], lw=1.3, label=v.label)[0]
        finite = np.flatnonzero(np.isfinite(p["x"]) & np.isfinite(p["y"]))
        if len(finite):
            ax.plot(p["x"][finite[0]], p["y"][finite[0]], "o", color=line.get_color(), ms=5)
            ax.plot(p["x"][finite[-1]], p["y"][finite[-1]], "s", color=line.get_color(), ms=5)
        if v.setpoint is not None:
            ax.plot(v.setpoint["x"], v.setpoint["y"], "--", color=line.get_color(), lw=0.8, alpha=0.6)
    if flight.payload is not None:
        ax.plot(flight.payload["x"], flight.payload["y"], "k", lw=2.0, label="payload")
    for centre in flight.obstacles:
        if flight.r_obs:
            ax.add_patch(plt.Circle(centre, flight.r_obs, color="tab:red", alpha=0.5))
        if flight.r_obs_lim:
            ax.add_patch(plt.Circle(centre, flight.r_obs_lim, color="tab:red", fill=False, ls="--"))
    _frame_xy(ax, flight)
    return _finish(fig, f"{flight.title}: x-y paths (o start, ■ end, dashed: setpoints)", xlabel=None)


def _frame_xy(ax: Axes, flight: Flight, least_span: float = 1.0) -> None:
    """Equal axes around the paths and obstacles, at least ``least_span`` [m] wide each way (a
    path along one axis would otherwise flatten the figure to a line)."""
    xs, ys = [], []
    for v in flight.vehicles:
        if v.position is not None:
            xs.append(v.position["x"])
            ys.append(v.position["y"])
    radius = max(flight.r_obs_lim or 0.0, flight.r_obs or 0.0)
    for cx, cy in flight.obstacles:
        xs.append(np.array([cx - radius, cx + radius]))
        ys.append(np.array([cy - radius, cy + radius]))
    x, y = np.concatenate(xs or [np.zeros(1)]), np.concatenate(ys or [np.zeros(1)])
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if not len(x) or not len(y):
        return
    limits = []
    for values in (x, y):
        low, high = float(values.min()), float(values.max())
        middle, half = (low + high) / 2, max(high - low, least_span) / 2 * 1.1
        limits.append((middle - half, middle + half))
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set(xlabel="x [m]", ylabel="y [m]")


def payload(source: Source) -> Figure:
    """Tether tensions [N], the payload's distance from its reference [m] and its tilt from the
    reference attitude [°] (the tethered-payload scenarios)."""
    flight = load(source)
    p = flight.payload
    if p is None:
        raise ValueError(f"{flight.title}: the flight has no payload")
    fig, axes = _figure(3)
    tensions = np.atleast_2d(p["tensions"])
    for j in range(tensions.shape[1]):
        axes[0, 0].plot(p["t"], tensions[:, j], lw=1.0, label=f"tether {j + 1}")
    axes[0, 0].set_ylabel("tension [N]")
    error = np.sqrt(sum((p[k] - p[f"{k}_ref"]) ** 2 for k in ("x", "y", "z")))
    axes[1, 0].plot(p["t"], error, lw=1.2, label="position error")
    axes[1, 0].set_ylabel("error [m]")
    tilt = np.degrees(np.hypot(p["roll"] - p["roll_ref"], p["pitch"] - p["pitch_ref"]))
    axes[2, 0].plot(p["t"], tilt, lw=1.2, color="tab:red", label="tilt error")
    axes[2, 0].set_ylabel("tilt [°]")
    return _finish(fig, f"{flight.title}: payload")


def loop_timing(source: Source, vehicle: int = 0) -> Figure:
    """A SIL vehicle's periodic loops (``loop_timing``): jitter (|period - nominal|, p50, p99
    and max) and wake-up latency (p99, max) [µs], and deadline misses, per loop, since start."""
    flight = load(source)
    v = flight.vehicle(vehicle)
    table = _need(v.loop_timing, "loop timing", flight, v)
    fig, axes = _figure(3)
    names = table["loop"] if "loop" in table else np.array(["loop"] * len(table["t"]), dtype=object)
    colours = _pyplot().rcParams["axes.prop_cycle"].by_key()["color"]
    for n, name in enumerate(sorted(set(names))):
        rows = names == name
        t, colour = table["t"][rows], colours[n % len(colours)]
        for key, style in (("jitter_p99_ns", "-"), ("jitter_max_ns", ":")):
            if key in table:
                axes[0, 0].plot(t, table[key][rows] * 1e-3, style, color=colour, lw=1.0, label=f"{name} {key[7:10]}")
        for key, style in (("latency_p99_ns", "-"), ("latency_max_ns", ":")):
            if key in table:
                axes[1, 0].plot(t, table[key][rows] * 1e-3, style, color=colour, lw=1.0, label=f"{name} {key[8:11]}")
        if "deadline_misses" in table:
            axes[2, 0].step(t, table["deadline_misses"][rows], where="post", color=colour, lw=1.0, label=name)
    axes[0, 0].set_ylabel("jitter [µs]")
    axes[1, 0].set_ylabel("latency [µs]")
    axes[2, 0].set_ylabel("deadline misses")
    return _finish(fig, f"{flight.title}: {v.label}, loop timing")


def delay_sweep(csv_path: str | os.PathLike[str]) -> list[tuple[str, str, Figure]]:
    """Formation error e_f and TOA against the communication delay t_z for each strategy
    (Figs 4.5, 4.6), from ``cargo xtask thesis``'s ``delay_sweep.csv``: two figures as
    ``(name, title, figure)``."""
    rows = list(csv.DictReader(open(csv_path, newline="")))
    if not rows or "t_z" not in rows[0]:
        raise ValueError(f"{csv_path}: not a delay sweep (no t_z column)")
    tz = [int(r["t_z"]) for r in rows]
    variants = [k[4:] for k in rows[0] if k.startswith("e_f ")]
    out = []
    plt = _pyplot()
    for metric, label, name, title in (
        ("e_f", "formation error e_f [m]", "sweep_formation_error", "formation error against delay (Fig. 4.5)"),
        ("toa", "time of arrival [s]", "sweep_toa", "time of arrival against delay (Fig. 4.6)"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for variant in variants:
            values = [float(r[f"{metric} {variant}"]) if r[f"{metric} {variant}"] else math.nan for r in rows]
            ax.plot(tz, values, marker="o", label=variant)
        ax.set(xlabel="communication delay t_z [control steps]", ylabel=label)
        out.append((name, title, _finish(fig, title, xlabel=None)))
    return out


def figures(source: Source) -> Iterator[tuple[str, str, Figure]]:
    """Every figure the flight's data allows, one at a time, as ``(name, title, figure)``:
    per vehicle ``tracking_v<i>``, ``attitude_v<i>``, ``pwm_v<i>``, ``inputs_v<i>`` and (SIL)
    ``loop_timing_v<i>``; then ``xy_paths``, ``formation`` (two vehicles or more), ``arrival``
    (target sets in the metrics) and ``payload``. Close each figure when done with it."""
    flight = load(source)
    plans: list[tuple[str, str, Callable[[], Any]]] = []
    for v in flight.vehicles:
        i = v.index
        if v.position is not None:
            plans.append((f"tracking_v{i}", f"{v.label}: position and yaw against the setpoint", partial(tracking, flight, i)))
            plans.append((f"attitude_v{i}", f"{v.label}: attitude", partial(attitude, flight, i)))
        if v.pwm is not None:
            plans.append((f"pwm_v{i}", f"{v.label}: motor PWM", partial(pwm, flight, i)))
        if v.inputs is not None:
            plans.append((f"inputs_v{i}", f"{v.label}: thrust and torques", partial(inputs, flight, i)))
        if v.loop_timing is not None:
            plans.append((f"loop_timing_v{i}", f"{v.label}: loop timing", partial(loop_timing, flight, i)))
    if any(v.position is not None for v in flight.vehicles):
        plans.append(("xy_paths", "x-y paths and obstacles", lambda: xy_paths(flight)))
    if len(flight.vehicles) >= 2 and all(v.position is not None for v in flight.vehicles):
        plans.append(("formation", "formation snapshots and pair distances", lambda: formation(flight)))
    if _target_sets(flight)[0]:
        plans.append(("arrival", "distance to the target set and time of arrival", lambda: arrival(flight)))
    if flight.payload is not None:
        plans.append(("payload", "payload tensions and errors", lambda: payload(flight)))
    for name, title, make in plans:
        yield name, title, make()
