"""Build the vehicle, write one SSP per manoeuvre, run them in libcosim (and fmpy), save the
results and plots.

    python -m vehicle.run [--vehicle models/vehicles/hmmwv.toml] [--dist dist/vehicle]
                          [--out out/vehicle] [--engine libcosim|fmpy|both] [manoeuvre ...]

What `./run vehicle` calls. Results: out/vehicle/<manoeuvre>_<engine>.csv (every recorded
variable), out/vehicle/<manoeuvre>.png (chassis motion, tyre loads, the joint forces of the
front-left corner, steering), out/vehicle/summary.json (real-time factors, peaks).
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import engines, ssp
from .build import build_vehicle
from .data import CORNERS
from .system import MANOEUVRES, system

ROOT = Path(__file__).resolve().parents[2]

CHASSIS_OUTPUTS = ["cg.pos.x", "cg.pos.y", "cg.pos.z", "roll", "pitch", "yaw", "speed", "yaw_rate",
                   "lateral_acc", "longitudinal_acc", "cg.acc.z"]
TYRE_OUTPUTS = ["tyre.Fx", "tyre.Fy", "tyre.Fz", "tyre.Mz", "tyre.slip_long", "tyre.slip_angle",
                "wheel.spin", "road.z"]
CORNER_OUTPUTS = ["travel", "travel_rate", "chassis.force.x", "chassis.force.y", "chassis.force.z",
                  "chassis.moment.x", "chassis.moment.y", "chassis.moment.z", "spring.force",
                  "damper.force", "camber", "toe"]
DRIVER_OUTPUTS = ["steering.rack", "fl.drive_torque", "fl.brake_torque", "rl.brake_torque"]


def joint_outputs(fmu):
    """Every `<joint>.force/moment.*` output of a corner FMU (its model description)."""
    interface = ssp.read_fmu_interface(fmu)
    return [v.name for v in interface.variables.values()
            if v.causality == "output" and (".force." in v.name or ".moment." in v.name)
            and not v.name.startswith(("chassis.", "wheel_load."))]


def recorded(build):
    """{component: [variables]} a manoeuvre records."""
    out = {"chassis": CHASSIS_OUTPUTS, "driver": DRIVER_OUTPUTS}
    for c in CORNERS:
        out[c] = CORNER_OUTPUTS + (joint_outputs(build.fmus[c]) if c == "fl" else [])
        if c in ("fl", "fr"):
            out[c] = out[c] + ["steering.rack_force"]
        out[f"tyre_{c}"] = TYRE_OUTPUTS
    return out


def write_systems(build, dist, names, step_size=1e-3):
    """{manoeuvre: .ssp path} for the manoeuvres `names`."""
    paths = {}
    for name in names:
        path = Path(dist) / f"{build.vehicle.name}_{name}.ssp"
        ssp.write_ssp(system(build, MANOEUVRES[name], step_size), path)
        paths[name] = path
    return paths


def run(path, engine, outputs, step_size=None, stop_time=None, algorithm="jacobi"):
    if engine == "libcosim":
        return engines.run_libcosim(path, stop_time=stop_time, step_size=step_size, outputs=outputs)
    return engines.run_fmpy(path, stop_time=stop_time, step_size=step_size, outputs=outputs,
                            algorithm=algorithm)


def save_csv(result, path):
    columns = result.columns()
    header = ",".join(["time"] + [f"{c}.{v}" for c, v in columns])
    data = np.column_stack([result.time, result.array()])
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.12g")


def plot(result, path, title):
    """Chassis motion, tyre loads, the front-left corner's joint forces, steering."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.time
    fig, ax = plt.subplots(2, 2, figsize=(13, 8), sharex=True)
    a = ax[0, 0]
    a.plot(t, (result["chassis", "cg.pos.z"] - result["chassis", "cg.pos.z"][0]) * 1e3, label="heave (mm)")
    a.plot(t, np.degrees(result["chassis", "roll"]) * 10, label="roll (0.1 deg)")
    a.plot(t, np.degrees(result["chassis", "pitch"]) * 10, label="pitch (0.1 deg)")
    a.plot(t, result["chassis", "speed"], label="speed (m/s)")
    a.plot(t, result["chassis", "lateral_acc"], label="lateral acc (m/s2)")
    a.set_title("chassis")
    a.legend(fontsize=8)
    a = ax[0, 1]
    for c in CORNERS:
        a.plot(t, result[f"tyre_{c}", "tyre.Fz"], label=f"{c} Fz")
    a.set_title("tyre loads (N)")
    a.legend(fontsize=8)
    a = ax[1, 0]
    for v in sorted(result.values["fl"]):
        if (".force." in v and not v.startswith("chassis.")) and np.ptp(result["fl", v]) > 0:
            a.plot(t, result["fl", v], lw=0.8, label=v)
    a.set_title("front-left joint forces (N, chassis axes, on the joint's body)")
    a.legend(fontsize=6, ncol=3)
    a.set_xlabel("time (s)")
    a = ax[1, 1]
    a.plot(t, result["driver", "steering.rack"] * 1e3, label="rack (mm)")
    a.plot(t, np.degrees(result["fl", "toe"]), label="fl toe (deg)")
    a.plot(t, np.degrees(result["fr", "toe"]), label="fr toe (deg)")
    a.plot(t, result["fl", "steering.rack_force"] / 1e3, label="fl rack force (kN)")
    a.set_title("steering")
    a.legend(fontsize=8)
    a.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("manoeuvres", nargs="*", default=list(MANOEUVRES), help=f"of {list(MANOEUVRES)}")
    parser.add_argument("--vehicle", type=Path, default=ROOT / "models/vehicles/hmmwv.toml")
    parser.add_argument("--dist", type=Path, help="default dist/vehicle (dist/vehicle_native with --runtime native)")
    parser.add_argument("--out", type=Path, help="default out/vehicle (out/vehicle_native with --runtime native)")
    parser.add_argument("--runtime", choices=("python", "native"), default="python",
                        help="the corners' FMUs: python (default) or the Python-free native ones")
    parser.add_argument("--engine", choices=("libcosim", "fmpy", "both"), default="libcosim")
    args = parser.parse_args(argv)
    unknown = [m for m in args.manoeuvres if m not in MANOEUVRES]
    if unknown:
        parser.error(f"unknown manoeuvre(s) {unknown}: choose from {list(MANOEUVRES)}")
    suffix = "_native" if args.runtime == "native" else ""
    args.dist = args.dist or ROOT / f"dist/vehicle{suffix}"
    args.out = args.out or ROOT / f"out/vehicle{suffix}"
    build = build_vehicle(args.vehicle, args.dist, runtime=args.runtime)
    paths = write_systems(build, args.dist, args.manoeuvres)
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {"statics": build.statics, "runs": {}}
    outputs = recorded(build)
    chosen = ["libcosim", "fmpy"] if args.engine == "both" else [args.engine]
    for name, path in paths.items():
        for engine in chosen:
            print(f"== {name}: {engine} ({MANOEUVRES[name].description})", flush=True)
            t0 = time.perf_counter()
            result = run(path, engine, outputs)
            print(f"   {result.summary()}  [{time.perf_counter() - t0:.1f} s]", flush=True)
            save_csv(result, args.out / f"{name}_{engine}.csv")
            if engine == chosen[0]:
                plot(result, args.out / f"{name}.png", f"{build.vehicle.name}: {MANOEUVRES[name].description} ({engine})")
            summary["runs"][f"{name}_{engine}"] = {"real_time_factor": result.real_time_factor,
                                                   "wall_time": result.wall_time}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
