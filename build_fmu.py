"""Build FMI 2.0 co-simulation FMUs from suspension model files.

    python build_fmu.py                          # every models/*.toml into dist/
    python build_fmu.py models/hmmwv_front.toml  # one model
    python build_fmu.py --mirror models/hmmwv_front.toml   # its right-hand corner, hmmwv_front_right.fmu
    python build_fmu.py --runtime native         # the Python-free FMUs into dist/native/ (C only;
                                                 # hardpoints and masses fixed at build)
    python build_fmu.py --vehicle models/vehicles/hmmwv.toml  # the whole vehicle's FMUs and one SSP
                                                 # per manoeuvre into dist/vehicle/ (./run vehicle runs them)

The same as `suspension-fmu build` (suspension_fmu/cli.py), which this script calls.
"""

import argparse
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT / "fmu_src"))

from suspension_fmu import cli  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_build_arguments(parser)
    return cli.run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
