"""Energy and constraints along simulated motion, measured with the exact mechanism."""

import numpy as np

from conftest import corner, model
from suspension_fmu.physics_checks import energy_drift


def test_energy_is_conserved_without_damping(model_name):
    e = energy_drift(model(model_name), corner(model_name).tables, release=0.01, duration=5.0)
    assert e["clean"], "the tyre lifted or a stop was touched: the test is not of a pure spring system"
    assert e["drift"] < 1e-6, f"energy drift {e['drift']:.3g} of the released energy"
    # It really moved: the oscillation is still there (nothing dissipates it).
    assert e["moving"]


def rough_road(seed, duration, dt, amplitude):
    """Band-limited random road heights at dt, RMS `amplitude`, zero mean."""
    rng = np.random.default_rng(seed)
    n = int(round(duration / dt)) + 1
    white = rng.standard_normal(n)
    kernel = np.exp(-0.5 * (np.arange(-40, 41) / 12.0) ** 2)
    z = np.convolve(white, kernel / kernel.sum(), mode="same")
    return amplitude * z / z.std()


def test_constraints_hold_over_a_rough_road(model_name):
    c = corner(model_name)
    mech = c.tables.mech
    dt = 1e-3
    road = rough_road(2, 60.0, dt, 0.01)
    worst = 0.0
    for k in range(len(road) - 1):
        c.set_input("road_z", road[k])
        c.set_input("road_dz", (road[k + 1] - road[k]) / dt)
        c.advance((k + 1) * dt)
        if k % 10 == 0:
            pose_r, pose_R = c.tables.r(c.s), c.tables.R(c.s)
            from suspension.constraints import Pose
            err = np.abs(mech.residual(Pose(pose_r, pose_R), with_driver=False)).max()
            worst = max(worst, err)
    travel = c.evaluate()["travel"]
    assert worst < 1e-9, f"worst joint position error {worst:.3g} m"
    assert np.isfinite(travel)
