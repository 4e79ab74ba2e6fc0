"""Build FMI 2.0 co-simulation FMUs from suspension model files.

    python build_fmu.py                          # every models/*.toml into dist/
    python build_fmu.py models/hmmwv_front.toml  # one model
    python build_fmu.py --mirror models/hmmwv_front.toml   # its right-hand corner, hmmwv_front_right.fmu
    python build_fmu.py --vehicle models/vehicles/hmmwv.toml  # the whole vehicle's FMUs and one SSP
                                                 # per manoeuvre into dist/vehicle/ (./run vehicle runs them)
"""

import argparse
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT / "fmu_src"))

from suspension.quantities import ModelError  # noqa: E402
from suspension_fmu.build import build_fmu  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="*", type=pathlib.Path, help="model files (default: models/*.toml)")
    parser.add_argument("--dist", type=pathlib.Path, default=ROOT / "dist", help="output folder")
    parser.add_argument("--mirror", action="store_true",
                        help="build the right-hand corner of each (left-hand) model: <name>_right.fmu")
    parser.add_argument("--vehicle", type=pathlib.Path, metavar="FILE",
                        help="a vehicle data file (models/vehicles/): build its corner, chassis, tyre and "
                        "driver FMUs and write one SSP per manoeuvre into <dist>/vehicle")
    args = parser.parse_args(argv)
    if args.vehicle:
        return build_vehicle_systems(args.vehicle, args.dist / "vehicle")
    models = args.models or sorted((ROOT / "models").glob("*.toml"))
    for path in models:
        try:
            build_fmu(path, args.dist, mirrored=args.mirror)
        except ModelError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    return 0


def build_vehicle_systems(path, dist):
    from vehicle.build import build_vehicle
    from vehicle.run import write_systems
    from vehicle.system import MANOEUVRES
    try:
        build = build_vehicle(path, dist)
    except (ModelError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    for name, ssp_path in write_systems(build, dist, list(MANOEUVRES)).items():
        print(f"{name}: wrote {ssp_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
