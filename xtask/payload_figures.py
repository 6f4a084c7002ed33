"""Figures of the tethered-payload runs: `python xtask/payload_figures.py results/payload`.

For each `<run>.mcap` written by `cargo xtask payload`: tether tensions, the payload's distance
from its reference and its tilt over time, and the x-y paths of the payload and the vehicles
(with obstacles), as `<run>.png`; a run flown on estimates adds each vehicle's estimated x and z
against the truth.
"""

import json
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from mcap.reader import make_reader  # noqa: E402


def read(path):
    topics = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic in ("/scene", "/tf", "/log") or channel.topic.endswith("/pose"):
                continue
            topics.setdefault(channel.topic, []).append(json.loads(message.data))
    return topics


def obstacles(path):
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=["/scene"]):
            scene = json.loads(message.data)
            return [
                e["cylinders"][0]["pose"]["position"]
                for e in scene["entities"]
                if e["id"].startswith("obstacle") and e["cylinders"]
            ]
    return []


def tilt(s):
    # Angle of the plate's normal from its reference's normal (small-angle roll/pitch difference).
    return math.degrees(math.hypot(s["roll"] - s["roll_ref"], s["pitch"] - s["pitch_ref"]))


def figure(path):
    topics = read(path)
    payload = topics.get("/payload/state", [])
    if not payload:
        return None
    t = [s["t"] for s in payload]
    estimated = "/vehicle0/estimate" in topics
    fig, axes = plt.subplots(1, 4 if estimated else 3, figsize=(20 if estimated else 15, 4.2))
    tensions = list(zip(*[s["tensions"] for s in payload]))
    for i, series in enumerate(tensions):
        axes[0].plot(t, series, label=f"tether {i + 1}")
    axes[0].set(xlabel="t [s]", ylabel="tension [N]", title="tether tensions")
    axes[0].legend()
    error = [
        math.dist((s["x"], s["y"], s["z"]), (s["x_ref"], s["y_ref"], s["z_ref"])) for s in payload
    ]
    axes[1].plot(t, error, label="position error [m]")
    ax2 = axes[1].twinx()
    ax2.plot(t, [tilt(s) for s in payload], color="tab:red", label="tilt error [°]")
    axes[1].set(xlabel="t [s]", ylabel="payload position error [m]", title="payload error")
    ax2.set_ylabel("tilt error [°]", color="tab:red")
    axes[2].plot([s["x"] for s in payload], [s["y"] for s in payload], "k", lw=2, label="payload")
    v = 0
    while f"/vehicle{v}/state" in topics:
        states = topics[f"/vehicle{v}/state"]
        axes[2].plot([s["x"] for s in states], [s["y"] for s in states], label=f"vehicle {v + 1}")
        v += 1
    for o in obstacles(path):
        axes[2].add_patch(plt.Circle((o["x"], o["y"]), 0.5, color="tab:red", alpha=0.5))
    axes[2].set(xlabel="x [m]", ylabel="y [m]", title="x-y paths", aspect="equal")
    axes[2].legend(fontsize=8)
    if estimated:
        v = 0
        while f"/vehicle{v}/estimate" in topics:
            truth, estimate = topics[f"/vehicle{v}/state"], topics[f"/vehicle{v}/estimate"]
            line = axes[3].plot([s["t"] for s in truth], [s["z"] for s in truth], label=f"z {v + 1} true")
            colour = line[0].get_color()
            axes[3].plot(
                [s["t"] for s in estimate], [s["z"] for s in estimate], "--", color=colour,
                label=f"z {v + 1} estimate",
            )
            v += 1
        twin = axes[3].twinx()
        truth, estimate = topics["/vehicle0/state"], topics["/vehicle0/estimate"]
        twin.plot([s["t"] for s in truth], [s["x"] for s in truth], color="k", label="x 1 true")
        twin.plot([s["t"] for s in estimate], [s["x"] for s in estimate], "k--", label="x 1 estimate")
        twin.set_ylabel("x of vehicle 1 [m]")
        axes[3].set(xlabel="t [s]", ylabel="z [m]", title="estimate (dashed) against truth")
        axes[3].legend(fontsize=7, loc="lower left")
        twin.legend(fontsize=7, loc="lower right")
    fig.suptitle(path.stem)
    fig.tight_layout()
    out = path.with_suffix(".png")
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def main():
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "results/payload")
    for path in sorted(folder.glob("*.mcap")):
        out = figure(path)
        print(f"{path.name}: {out if out else 'no payload'}")


if __name__ == "__main__":
    main()
