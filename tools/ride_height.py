"""The vehicle's ride height: its static equilibrium on a level road, and the spring-table scales
that put every corner at design travel (the assumed fix in models/hmmwv_front.toml and
hmmwv_rear.toml).

    python tools/ride_height.py [models/vehicles/hmmwv.toml]

Prints: the equilibrium with Chrono's spring tables unscaled; the scales that put the corners at
design; the equilibrium with the model files as they are (each corner's static travel, its
margin to the travel ends and the spring's to its stops, the tyre loads and their sum against
the weight).
"""

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fmu_src"))

from suspension.mechanism import Mechanism  # noqa: E402
from suspension.tables import Tables  # noqa: E402
from vehicle import equilibrium  # noqa: E402
from vehicle.build import corner_nodes, statics, wheel_load_function  # noqa: E402
from vehicle.data import CORNERS, load_vehicle  # noqa: E402
from vehicle.tyre import Tyre, load_tyre  # noqa: E402


def show(title, eq):
    print(f"\n{title}\n  chassis origin z = {eq.z:.6f} m, roll = {eq.roll:.3e} rad, pitch = "
          f"{eq.pitch:.6e} rad, largest scaled residual {eq.residual:.2e}")
    for name in CORNERS:
        print(f"  {name}: travel {eq.travel[name]:+.6f} m, tyre load {eq.wheel_load[name][2]:9.2f} N")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("vehicle", nargs="?", type=Path, default=ROOT / "models/vehicles/hmmwv.toml")
    parser.add_argument("--cache", type=Path, default=ROOT / "dist/vehicle/.tables")
    args = parser.parse_args(argv)
    vehicle = load_vehicle(args.vehicle)
    t0 = time.perf_counter()
    tables = {n: Tables(Mechanism(c.model), corner_nodes(c.model, args.cache)) for n, c in vehicle.corners.items()}
    print(f"tables ready in {time.perf_counter() - t0:.1f} s")
    tyre = Tyre(load_tyre(vehicle.tyre_path))
    corners = equilibrium.build_corners(vehicle, tables)
    as_filed = {n: c.model for n, c in corners.items()}
    for name, corner in corners.items():  # Chrono's tables, unscaled
        corner.set_force_laws(equilibrium.with_spring_scale(as_filed[name], "spring", 1.0))
    show("Chrono's spring tables unscaled", equilibrium.solve(vehicle, corners, wheel_load_function(tyre)))
    scales, eq = equilibrium.design_spring_scales(vehicle, corners, wheel_load_function(tyre))
    print(f"\nspring-table scales for design travel: front {scales['front']:.6f}, rear {scales['rear']:.6f}")
    show("at those scales", eq)
    for name, corner in corners.items():
        corner.set_force_laws(as_filed[name])
    figures = statics(vehicle, corners, tyre)
    print("\nthe model files as they are:")
    g = next(iter(vehicle.corners.values())).model.gravity
    total = sum(load[2] for load in figures["wheel_load"].values())
    print(f"  chassis origin z = {figures['z']:.6f} m, pitch = {figures['pitch']:.3e} rad, roll = {figures['roll']:.3e} rad")
    print(f"  tyre loads sum {total:.4f} N, weight {figures['total_mass'] * g:.4f} N "
          f"(relative difference {total / (figures['total_mass'] * g) - 1:.2e})")
    for name in CORNERS:
        m = figures["margins"][name]
        print(f"  {name}: static travel {m['travel'] * 1e3:+.3f} mm; to the bump end "
              f"{m['to_bump_end'] * 1e3:.1f} mm, rebound end {m['to_rebound_end'] * 1e3:.1f} mm; "
              f"to the spring's bump stop {m.get('to_bump_stop', float('nan')) * 1e3:.1f} mm, "
              f"rebound stop {m.get('to_rebound_stop', float('nan')) * 1e3:.1f} mm (wheel travel)")


if __name__ == "__main__":
    main()
