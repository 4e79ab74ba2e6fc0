"""Heave-only reference of revision b8e4168 (the corner before chassis motion in 6 DOF).

Run at that revision (`git checkout b8e4168 && python tests/data/make_heave_reference.py`); it
writes heave_b8e4168.npz, which tests/test_chassis_motion.py compares today's corner against,
driven by this file's `drive`: a bump under the tyre, a chassis heave motion and a spinning
wheel, outputs every 2 ms.
"""

import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "fmu_src"))
from suspension.corner import Corner  # noqa: E402
from suspension.model import load_model  # noqa: E402

H = 1e-3
STEPS = 300


def drive(t):
    """Road bump, chassis heave (z, v, a) and spin at time t: smooth, closed-form."""
    phase = np.clip((t - 0.05) / 0.08, 0.0, 1.0)
    road = 0.04 * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))
    w = 2.0 * np.pi * 3.0
    heave = (0.01 * np.sin(w * t), 0.01 * w * np.cos(w * t), -0.01 * w * w * np.sin(w * t))
    return road, heave, 40.0 + 100.0 * t, 100.0


def run(name):
    corner = Corner(load_model(HERE.parents[1] / "models" / f"{name}.toml"))
    corner.set_state(travel=corner.equilibrium())
    times, values = [], []
    for k in range(STEPS):
        t = k * H
        road, (hz, hv, ha), spin, spin_acc = drive(t)
        road_next = drive(t + H)[0]
        corner.set_inputs({"road_z": road, "road_dz": (road_next - road) / H, "heave_z": hz,
                           "heave_v": hv, "heave_a": ha, "spin": spin, "spin_acc": spin_acc})
        if k % 2 == 0:
            times.append(t)
            values.append(corner.output_values())
        corner.advance(t + H)
    return np.array(times), corner.output_names, np.array(values), corner.ground_z


def main():
    data = {}
    for name in ("swing_arm", "double_wishbone", "hmmwv_front"):
        times, names, values, ground_z = run(name)
        data[f"{name}.times"] = times
        data[f"{name}.names"] = np.array(names)
        data[f"{name}.values"] = values
        data[f"{name}.ground_z"] = ground_z
    np.savez_compressed(HERE / "heave_b8e4168.npz", **data)


if __name__ == "__main__":
    main()
