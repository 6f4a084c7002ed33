"""Figures of `cargo xtask thesis` from results/thesis/delay_sweep.csv (Figs 4.5 and 4.6)."""

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(directory: Path) -> None:
    rows = list(csv.DictReader(open(directory / "delay_sweep.csv")))
    tz = [int(r["t_z"]) for r in rows]
    variants = [k[4:] for k in rows[0] if k.startswith("e_f ")]
    for metric, label, name in [("e_f", "formation error e_f [m]", "fig_4_5_formation_error.png"),
                                ("toa", "time of arrival [s]", "fig_4_6_toa.png")]:
        fig, ax = plt.subplots(figsize=(6, 4))
        for v in variants:
            ax.plot(tz, [float(r[f"{metric} {v}"]) for r in rows], marker="o", label=v)
        ax.set_xlabel("communication delay t_z [control steps]")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(directory / name, dpi=120)
        plt.close(fig)
        print(directory / name)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
