"""Energy and constraints along simulated motion, measured with the exact mechanism."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import quad

from conftest import corner, model
from suspension.corner import Corner
from suspension.forces import SpringLaw
from suspension.mechanism import Mechanism


def undamped(m):
    dampers = {k: dataclasses.replace(d, bump=0.0, rebound=0.0) for k, d in m.dampers.items()}
    return m.replace(dampers=dampers, tyre=dataclasses.replace(m.tyre, damping=0.0))


def energy(mech, c, s, sd, laws):
    """Kinetic + gravity + spring + tyre energy at (s, sd), from the exact analysis at s."""
    st = mech.analyse(s)
    v = st.jv * sd
    w = st.jw * sd
    kinetic = 0.5 * sum(mech.mass[i] * v[i] @ v[i] + w[i] @ st.inertia[i] @ w[i] for i in range(mech.n))
    gravity = c.g * float(mech.mass @ st.pose.r[:-1, 2])
    springs = 0.0
    for el, law in zip(mech.elements, laws):
        length = st.element_geometry(el)[3]
        lo, hi = sorted((law.free_length, length))
        kinks = [law.free_length - x for x in (law.curve.x if law.curve else ())]
        kinks += [stop.length for stop in (law.bump, law.rebound) if stop is not None]
        points = [k for k in kinks if lo < k < hi] or None
        sign = 1.0 if length >= law.free_length else -1.0
        springs -= sign * quad(law, lo, hi, points=points, epsabs=1e-12, epsrel=1e-13, limit=200)[0]
    # road and chassis-origin heights are world Z (level chassis at rest: chassis Z = world Z)
    pen = c.inputs["road_z"] - (c.inputs["pos_z"] + c.z_wc0 + s - c.radius)
    tyre = 0.5 * c.k_t * pen * pen if pen > 0 else 0.0
    return kinetic + gravity + springs + tyre


def test_energy_is_conserved_without_damping(model_name):
    m = undamped(model(model_name))
    c = Corner(m, tables=corner(model_name).tables)
    mech = Mechanism(m)
    laws = [SpringLaw(s) for s in m.springs.values()]
    release = 0.01  # m above equilibrium: tyre stays loaded, stops stay clear
    c.set_state(travel=release, rate=0.0)
    e_eq = energy(mech, c, 0.0, 0.0, laws)
    e0 = energy(mech, c, release, 0.0, laws)
    drift = []
    for k in range(1, 51):  # 5 s, energy read every 0.1 s
        for j in range(100):
            c.advance(c.t + 1e-3)
            out = c.evaluate()
            assert out["tyre.force.z"] > 0.0
            for name in m.springs:
                regime = c.springs[0].regime(out[f"{name}.length"])
                assert not any(regime), "a stop was touched: the test is not of a pure spring system"
        drift.append(abs(energy(mech, c, c.s, c.sd, laws) - e0) / (e0 - e_eq))
    assert max(drift) < 1e-6, f"energy drift {max(drift):.3g} of the released energy"
    # It really moved: the oscillation is still there (nothing dissipates it).
    assert abs(c.s) > 1e-4 or abs(c.sd) > 1e-3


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
