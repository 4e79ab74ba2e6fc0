"""Plot an fmpy result file of a suspension FMU: road and travel, loads, joint forces, angles.

    python tools/plot_result.py out/double_wishbone_bump_50mm.csv [--input cases/bump_50mm.csv]

Writes the PNG beside the CSV.
"""

import argparse
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from fmpy.util import read_csv  # noqa: E402


def joints(names):
    return sorted({n.split(".")[0] for n in names if n.endswith(".force.x") and not n.startswith("chassis")})


def plot(result_path, input_path=None):
    r = read_csv(result_path)
    t = r["time"]
    fig, ax = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    title = pathlib.Path(result_path).stem
    fig.suptitle(title)
    if input_path:
        road = read_csv(input_path)
        ax[0].plot(road["time"], road["road.z"] * 1e3, "k--", label="road.z")
    ax[0].plot(t, r["travel"] * 1e3, label="travel")
    ax[0].set_ylabel("mm")
    ax[1].plot(t, r["tyre.force.z"] * 1e-3, label="tyre.force.z")
    ax[1].plot(t, r["chassis.force.z"] * 1e-3, label="chassis.force.z")
    for name in r.dtype.names:
        if name.endswith(".force") and not name.startswith("tyre"):
            ax[1].plot(t, r[name] * 1e-3, label=name)
    ax[1].set_ylabel("kN")
    for j in joints(r.dtype.names):
        magnitude = np.sqrt(sum(r[f"{j}.force.{c}"] ** 2 for c in "xyz"))
        ax[2].plot(t, magnitude * 1e-3, label=f"|{j}.force|")
    ax[2].set_ylabel("kN (on the joint's body)")
    ax[3].plot(t, np.degrees(r["camber"]), label="camber")
    ax[3].plot(t, np.degrees(r["toe"]), label="toe")
    ax[3].set_ylabel("deg")
    ax[3].set_xlabel("time (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=7, ncol=3)
    fig.tight_layout()
    out = pathlib.Path(result_path).with_suffix(".png")
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("result", type=pathlib.Path)
    parser.add_argument("--input", type=pathlib.Path)
    args = parser.parse_args()
    print(plot(args.result, args.input))


if __name__ == "__main__":
    main()
