"""Build FMI 2.0 co-simulation FMUs from suspension model files.

    python build_fmu.py                          # every models/*.toml into dist/
    python build_fmu.py models/hmmwv_front.toml  # one model
    python build_fmu.py --mirror models/hmmwv_front.toml   # its right-hand corner, hmmwv_front_right.fmu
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
    args = parser.parse_args(argv)
    models = args.models or sorted((ROOT / "models").glob("*.toml"))
    for path in models:
        try:
            build_fmu(path, args.dist, mirrored=args.mirror)
        except ModelError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
