"""pyquad.plots and ``python -m pyquad.report``: the figure set of a scenario log and of a SIL
flight (whose vehicle-1 logger was killed mid-flight), non-trivial PNGs, an index listing them,
and figures whose plotted lines hold the log's own arrays."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

import pyquad  # noqa: E402
from pyquad import log as qlog  # noqa: E402
from pyquad import plots  # noqa: E402
from test_log import run_sil_once  # noqa: E402  (the one SIL flight of the session)

PER_VEHICLE = ("tracking", "attitude", "pwm", "inputs")


@pytest.fixture(scope="module")
def scenario_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("plots") / "payload_obstacle.mcap"
    pyquad.sim.run("payload_obstacle", duration=8.0, log_path=str(path))
    return path


@pytest.fixture(scope="module")
def sil_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_sil_once(tmp_path_factory)


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def lines(ax) -> dict[str, object]:
    """The labelled lines of an axes, by label."""
    return {line.get_label(): line for line in ax.get_lines() if not line.get_label().startswith("_")}


def same(a, b) -> bool:
    """Exactly the same numbers (NaN where the other has NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


def assert_png_is_a_figure(path: Path) -> None:
    assert path.stat().st_size > 15_000, f"{path.name}: {path.stat().st_size} bytes"
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 500, f"{path.name}: {image.shape}"
    pixels = image[..., :3].reshape(-1, 3)
    background = np.all(pixels > 0.98, axis=1)
    assert 0.02 < 1.0 - background.mean() < 0.9, f"{path.name}: {1 - background.mean():.3f} of it is drawn"
    colours = np.unique((pixels * 255).astype(np.uint8), axis=0)
    assert len(colours) > 30, f"{path.name}: {len(colours)} colours"


def run_report(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pyquad.report", *args], capture_output=True, text=True, timeout=300)


def assert_index_lists(out: Path, folder: Path, names: set[str]) -> None:
    pngs = {p.stem for p in folder.glob("*.png")}
    assert pngs == names, f"missing {sorted(names - pngs)}, unexpected {sorted(pngs - names)}"
    for png in folder.glob("*.png"):
        assert_png_is_a_figure(png)
    index_md = (out / "index.md").read_text()
    index_html = (out / "index.html").read_text()
    for png in folder.glob("*.png"):
        relative = png.relative_to(out).as_posix()
        assert f"]({relative})" in index_md, relative
        assert f'src="{relative}"' in index_html, relative


# =============================================================================================
# python -m pyquad.report


def test_the_report_of_a_scenario_log_has_every_figure(scenario_log: Path, tmp_path: Path):
    out = tmp_path / "report"
    done = run_report(str(scenario_log), "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(out / "index.md")
    names = {f"{f}_v{i}" for f in PER_VEHICLE for i in range(3)} | {"xy_paths", "formation", "arrival", "payload"}
    assert_index_lists(out, out / "payload_obstacle", names)
    assert "payload_obstacle.mcap: complete" in (out / "index.md").read_text()


def test_the_report_of_a_sil_flight_has_every_figure_and_names_the_cut_log(sil_flight: Path, tmp_path: Path):
    out = tmp_path / "report"
    done = run_report(str(sil_flight), "--out", str(out))
    assert done.returncode == 0, done.stderr
    names = {f"{f}_v{i}" for f in (*PER_VEHICLE, "loop_timing") for i in range(3)} | {"xy_paths", "formation"}
    assert_index_lists(out, out / sil_flight.name, names)
    index = (out / "index.md").read_text()
    assert "v0.mcap: complete" in index and "v2.mcap: complete" in index
    assert "v1.mcap: CUT SHORT" in index, index
    # One vehicle's log alone, the one whose logger was killed, by the default output directory.
    done = run_report(str(sil_flight / "v1.mcap"))
    assert done.returncode == 0, done.stderr
    default_out = sil_flight / "v1_report"
    assert done.stdout.strip() == str(default_out / "index.md")
    assert_index_lists(default_out, default_out / "v1", {f"{f}_v1" for f in (*PER_VEHICLE, "loop_timing")} | {"xy_paths"})


def test_a_results_directory_gives_a_section_per_log_and_sweep(scenario_log: Path, tmp_path: Path):
    results = tmp_path / "results"
    (results / "logs").mkdir(parents=True)
    (results / "thesis").mkdir()
    (results / "logs" / "flagship.mcap").write_bytes(scenario_log.read_bytes())
    pyquad.sim.run("x_step", duration=2.0, log_path=str(results / "logs" / "x_step.mcap"))
    (results / "thesis" / "delay_sweep.csv").write_text(SWEEP_CSV)
    done = run_report(str(results))
    assert done.returncode == 0, done.stderr
    out = results / "report"
    assert {p.name for p in out.iterdir() if p.is_dir()} == {"logs_flagship", "logs_x_step", "thesis_delay_sweep"}
    assert_index_lists(out, out / "thesis_delay_sweep", {"sweep_formation_error", "sweep_toa"})
    assert_index_lists(out, out / "logs_x_step", {f"{f}_v0" for f in PER_VEHICLE} | {"xy_paths", "arrival"})
    # A second report over the same directory leaves its own output out.
    assert run_report(str(results)).returncode == 0
    assert not (out / "report").exists() and not (out / "logs_report").exists()


def test_the_report_refuses_what_it_cannot_draw(tmp_path: Path):
    done = run_report(str(tmp_path / "missing.mcap"))
    assert done.returncode == 2 and "missing.mcap: no such file or directory" in done.stderr
    (tmp_path / "empty").mkdir()
    done = run_report(str(tmp_path / "empty"))
    assert done.returncode == 2 and "nothing to plot" in done.stderr
    notes = tmp_path / "notes.mcap"
    notes.write_text("not a log")
    done = run_report(str(notes))
    assert done.returncode != 0 and "not an MCAP file" in done.stderr


# =============================================================================================
# The figures hold the log's arrays


def test_plotted_lines_are_the_scenario_logs_arrays(scenario_log: Path):
    log = qlog.read(scenario_log)
    state, setpoint, pwm = log["/vehicle1/state"], log["/vehicle1/setpoint"], log["/vehicle1/pwm"]
    fig = plots.tracking(log, vehicle=1)
    for ax, key in zip(fig.axes, ("x", "y", "z", "yaw")):
        drawn = lines(ax)
        assert set(drawn) == {"state", "setpoint"}, key
        assert same(drawn["state"].get_xdata(), state["t"]) and same(drawn["state"].get_ydata(), state[key]), key
        assert same(drawn["setpoint"].get_xdata(), setpoint["t"]) and same(drawn["setpoint"].get_ydata(), setpoint[key])
    fig = plots.pwm(log, vehicle=1)
    drawn = lines(fig.axes[0])
    for m in ("m1", "m2", "m3", "m4"):
        assert same(drawn[m].get_xdata(), pwm["t"]) and same(drawn[m].get_ydata(), pwm[m]), m
    fig = plots.attitude(log, vehicle=1)
    for ax, key in zip(fig.axes, ("roll", "pitch", "yaw")):
        drawn = lines(ax)
        assert same(drawn["state"].get_ydata(), state[key])
        assert same(drawn["reference"].get_ydata(), setpoint[key if key == "yaw" else f"{key}_ref"])
    fig = plots.inputs(log, vehicle=1)
    assert same(lines(fig.axes[0])["thrust"].get_ydata(), setpoint["thrust"])
    for ax, key in zip(fig.axes[1:], ("torque_roll", "torque_pitch", "torque_yaw")):
        drawn = lines(ax)
        assert same(drawn[key.replace("_", " ")].get_ydata(), setpoint[key])
        limit = "torque_limit_yaw" if key == "torque_yaw" else "torque_limit_roll_pitch"
        assert same(drawn["bound"].get_ydata(), setpoint[limit])
    fig = plots.payload(log)
    tensions = log["/payload/state"]["tensions"]
    drawn = lines(fig.axes[0])
    for j in range(3):
        assert same(drawn[f"tether {j + 1}"].get_ydata(), tensions[:, j])
    error = lines(fig.axes[1])["position error"].get_ydata()
    p = log["/payload/state"]
    assert np.allclose(error, np.sqrt((p["x"] - p["x_ref"]) ** 2 + (p["y"] - p["y_ref"]) ** 2 + (p["z"] - p["z_ref"]) ** 2))


def test_the_xy_paths_show_the_paths_and_the_obstacle(scenario_log: Path):
    log = qlog.read(scenario_log)
    fig = plots.xy_paths(scenario_log)  # from the path: the obstacle comes from the scene
    drawn = lines(fig.axes[0])
    for i in range(3):
        state = log[f"/vehicle{i}/state"]
        assert same(drawn[f"vehicle {i}"].get_xdata(), state["x"]) and same(drawn[f"vehicle {i}"].get_ydata(), state["y"])
    assert same(drawn["payload"].get_xdata(), log["/payload/state"]["x"])
    circles = sorted((c.center, c.radius) for c in fig.axes[0].patches if isinstance(c, Circle))
    # scenarios/payload_obstacle.toml: one obstacle at (3.0, 2.1), r_obs 0.5, r_obs_lim 0.8.
    assert [r for _, r in circles] == [0.5, 0.8] and all(np.allclose(c, (3.0, 2.1)) for c, _ in circles)
    fig = plots.formation(log)
    pairs = lines(fig.axes[1])
    a, b = log["/vehicle0/state"], log["/vehicle2/state"]
    assert np.allclose(pairs["d(0,2)"].get_ydata(), np.hypot(a["x"] - b["x"], a["y"] - b["y"]))
    # scenarios/payload_obstacle.toml has no [formation]: no desired distance is drawn.
    assert not [line for line in fig.axes[1].get_lines() if line.get_linestyle() == "--"]


def test_plotted_lines_are_the_sil_logs_arrays(sil_flight: Path):
    logs = [qlog.read(p) for p in plots.sil_logs(sil_flight)]
    assert [log.metadata["run"]["vehicle"] for log in logs] == ["0", "1", "2"]
    flight = plots.load(logs)
    assert flight.kind == "sil" and [v.index for v in flight.vehicles] == [0, 1, 2]
    estimate = logs[2]["state_estimate"]
    fig = plots.tracking(flight, vehicle=2)
    for ax, key in zip(fig.axes, ("x", "y", "z", "yaw")):
        drawn = lines(ax)
        column = f"position.{key}" if key != "yaw" else "attitude.yaw"
        assert same(drawn["estimate"].get_xdata(), estimate["t"]) and same(drawn["estimate"].get_ydata(), estimate[column])
        target = logs[2]["control_target"]
        assert same(drawn["setpoint"].get_ydata(), target[f"position.{key}" if key != "yaw" else "yaw"])
    timing = logs[0]["loop_timing"]
    fig = plots.loop_timing(flight, vehicle=0)
    drawn = lines(fig.axes[0])
    for name in set(timing["loop"]):
        rows = timing["loop"] == name
        assert same(drawn[f"{name} p99"].get_xdata(), timing["t"][rows])
        assert same(drawn[f"{name} p99"].get_ydata(), timing["jitter_p99_ns"][rows] * 1e-3)
    assert {"SensorFusion", "Control"} <= set(timing["loop"])
    # The desired pair distance of sil_formation's [formation] side = 3.4641 is drawn.
    fig = plots.formation(flight)
    desired = [line.get_ydata()[0] for line in fig.axes[1].get_lines() if line.get_linestyle() == "--"]
    assert np.allclose(desired, 3.4641)
    # Inputs of a SIL vehicle: the PWM through the mixer model, beside the commanded thrust.
    pwm = logs[0]["pwm_command"]
    row = len(pwm["t"]) // 2
    expected = pyquad.model.thrust_torque([pwm[f"pwm.m{j}"][row] for j in range(1, 5)])
    fig = plots.inputs(flight, vehicle=0)
    assert lines(fig.axes[0])["thrust"].get_ydata()[row] == expected[0]
    assert same(lines(fig.axes[0])["commanded thrust"].get_ydata(), logs[0]["control_target"]["thrust"])


def test_a_sim_result_is_plotted_from_its_arrays():
    res = pyquad.sim.run("formation_obstacle", no_log=True, duration=6.0)
    names = [name for name, _, _ in plots.figures(res)]
    assert names == [
        *[f"{f}_v{i}" for i in range(3) for f in ("tracking", "attitude", "pwm")],
        "xy_paths",
        "formation",
        "arrival",
    ]
    fig = plots.tracking(res, vehicle=2)
    drawn = lines(fig.axes[0])
    assert same(drawn["state"].get_xdata(), res.t) and same(drawn["state"].get_ydata(), res.x[2, :, 0])
    assert same(drawn["setpoint"].get_ydata(), res.refs[2, :, 0])
    fig = plots.xy_paths(res)  # the obstacle from scenarios/formation_obstacle.toml
    assert any(isinstance(p, Circle) for p in fig.axes[0].patches)
    fig = plots.formation(res)
    desired = {round(line.get_ydata()[0], 4) for line in fig.axes[1].get_lines() if line.get_linestyle() == "--"}
    assert desired == {3.4641}


SWEEP_CSV = """t_z,e_f decentralized,toa decentralized,e_f distributed p=t_z,toa distributed p=t_z
1,0.0099,37.2,0.00005,36.35
2,0.0199,38.0,0.00013,36.35
5,0.0497,40.1,0.0021,36.5
"""


def test_the_delay_sweep_figures_hold_the_csv(tmp_path: Path):
    path = tmp_path / "delay_sweep.csv"
    path.write_text(SWEEP_CSV)
    (name_e, _, fig_e), (name_toa, _, fig_toa) = plots.delay_sweep(path)
    assert (name_e, name_toa) == ("sweep_formation_error", "sweep_toa")
    drawn = lines(fig_e.axes[0])
    assert same(drawn["decentralized"].get_xdata(), [1, 2, 5])
    assert same(drawn["distributed p=t_z"].get_ydata(), [0.00005, 0.00013, 0.0021])
    assert same(lines(fig_toa.axes[0])["decentralized"].get_ydata(), [37.2, 38.0, 40.1])
    bad = tmp_path / "other.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not a delay sweep"):
        plots.delay_sweep(bad)


def test_bad_sources_and_missing_series_are_refused_naming_them(scenario_log: Path, tmp_path: Path):
    log = qlog.read(scenario_log, ["/vehicle0/state", "/vehicle0/setpoint"])
    with pytest.raises(ValueError, match="no vehicle 5"):
        plots.tracking(log, vehicle=5)
    with pytest.raises(ValueError, match="vehicle 0 has no PWM"):
        plots.pwm(log)
    with pytest.raises(ValueError, match="has no payload"):
        plots.payload(log)
    with pytest.raises(ValueError, match="two vehicles or more"):
        plots.formation(log)
    with pytest.raises(TypeError, match="cannot plot a int"):
        plots.load(42)
    with pytest.raises(FileNotFoundError, match="nowhere.mcap"):
        plots.load(tmp_path / "nowhere.mcap")
    with pytest.raises(ValueError, match="no SIL vehicle logs"):
        plots.load(tmp_path)
