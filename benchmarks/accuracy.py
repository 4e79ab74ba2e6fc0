"""Print the accuracy figures that the tests bound: each model against its references.

    python benchmarks/accuracy.py

Over the 50 mm bump of tests/test_convergence.py: joint forces of the corner against DOP853 at
rtol 1e-10 on 4x finer tables (in travel) with exact reactions, and the change when the internal
step is halved; for the double wishbone also against the absolute-coordinate DAE of
tests/test_dae_reference.py (its fixed-chassis case). All as fractions of each force component's
peak. Then the energy drift of tests/test_conservation.py, the heave-only regression against
revision b8e4168 (tests/test_chassis_motion.py) and, for the steered corners, the tables
against the exact analysis over the travel x rack box (tests/test_steering.py).
"""

import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))

import test_chassis_motion as motion  # noqa: E402
import test_conservation as cons  # noqa: E402
import test_convergence as conv  # noqa: E402
import test_dae_reference as dae  # noqa: E402
import test_steering as steering  # noqa: E402
from conftest import corner, model  # noqa: E402


def convergence(name):
    times = np.round(np.arange(0.0, conv.DURATION + conv.H / 2, conv.H), 12)
    z, dz = conv.road_holds(times)
    ref, states = conv.run_reference(name, times, z, dz)
    exact = conv.exact_joint_forces(name, ref, times, z, dz, states)
    m = model(name)
    got = conv.joint_rows(conv.run_corner(corner(name), times, z, dz), m)
    half = conv.joint_rows(conv.run_corner(corner(name, max_step=5e-4), times, z, dz), m)
    return conv.relative_error(got, exact), conv.relative_error(half, got), np.abs(exact).max()


def dae_error(name):
    """tests/test_dae_reference.py's fixed-chassis comparison: joint forces over its bump."""
    m = model(name)
    c = corner(name)
    expected = dae.old_reference(name)[0]
    times = np.round(np.arange(0.0, dae.DURATION + dae.H / 2, dae.H), 12)
    z = dae.bump(times)
    got = []
    for k in range(len(times) - 1):
        c.set_inputs({"road_z": z[k], "road_dz": (z[k + 1] - z[k]) / dae.H})
        out = c.evaluate()
        got.append([out[f"{j}.force.{q}"] for j in m.joints for q in "xyz"])
        c.advance(times[k + 1])
    return dae.peak_error(np.array(got), expected)


def energy_drift(name):
    """Largest energy change over 5 s without damping, as a fraction of the released energy."""
    from suspension.corner import Corner
    from suspension.forces import SpringLaw
    from suspension.mechanism import Mechanism
    m = cons.undamped(model(name))
    c = Corner(m, tables=corner(name).tables)
    mech, laws = Mechanism(m), [SpringLaw(s) for s in m.springs.values()]
    c.set_state(travel=0.01, rate=0.0)
    e_eq, e0 = cons.energy(mech, c, 0.0, 0.0, laws), cons.energy(mech, c, 0.01, 0.0, laws)
    worst = 0.0
    for k in range(50):
        for _ in range(100):
            c.advance(c.t + 1e-3)
        worst = max(worst, abs(cons.energy(mech, c, c.s, c.sd, laws) - e0) / (e0 - e_eq))
    return worst


def constraint_error(name):
    """Worst joint position error (m) of the interpolated poses over 60 s of rough road."""
    from suspension.constraints import Pose
    c = corner(name)
    mech = c.tables.mech
    road = cons.rough_road(2, 60.0, 1e-3, 0.01)
    worst = 0.0
    for k in range(len(road) - 1):
        c.set_input("road_z", road[k])
        c.set_input("road_dz", (road[k + 1] - road[k]) / 1e-3)
        c.advance((k + 1) * 1e-3)
        if k % 10 == 0:
            pose = Pose(c.tables.r(c.s), c.tables.R(c.s))
            worst = max(worst, np.abs(mech.residual(pose, with_driver=False)).max())
    return worst


def main():
    print(f"{'model':16} {'vs DOP853+exact':>16} {'half step change':>17} {'peak force':>11}")
    for name in ("swing_arm", "double_wishbone", "hmmwv_front"):
        err, change, peak = convergence(name)
        print(f"{name:16} {err:16.2e} {change:17.2e} {peak:9.0f} N", flush=True)
    print(f"\ndouble_wishbone against the absolute-coordinate DAE: {dae_error('double_wishbone'):.2e} of peak")
    for name in ("swing_arm", "double_wishbone", "hmmwv_front"):
        print(f"{name}: energy drift over 5 s without damping {energy_drift(name):.2e} of the released "
              f"energy; worst joint position error over 60 s of rough road {constraint_error(name):.2e} m")
    print()
    for name in ("swing_arm", "double_wishbone", "hmmwv_front"):
        err, worst = motion.heave_regression(name)[:2]
        print(f"{name}: heave-only outputs off revision b8e4168 by {err:.2e} of peak (worst: {worst})")
    for name in steering.STEERED:
        print()
        print("\n".join(steering.table_errors(name)[1]))


if __name__ == "__main__":
    main()
