"""Write the road cases as fmpy input files (CSV: time, then FMU input names).

    python cases/make_cases.py     # rewrites cases/*.csv

Each case gives road.z and its rate road.dz at 1 ms, so that the FMU's hold over a
communication step (value plus rate) follows the road to first order.
"""

import pathlib

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
DT = 1e-3


def half_cosine_bump(t, height, start, length):
    phase = np.clip((t - start) / length, 0.0, 1.0)
    return height * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))


def write(name, t, z, extra=None):
    dz = np.gradient(z, t, edge_order=2)
    columns = {"time": t, "road.z": z, "road.dz": dz, **(extra or {})}
    header = ",".join(f'"{k}"' for k in columns)
    data = np.column_stack(list(columns.values()))
    np.savetxt(HERE / f"{name}.csv", data, delimiter=",", header=header, comments="", fmt="%.9g")


def main():
    t = np.round(np.arange(0.0, 1.0 + DT / 2, DT), 9)
    # 50 mm bump 80 ms long: a 0.8 m long bump at 36 km/h.
    write("bump_50mm", t, half_cosine_bump(t, 0.05, 0.2, 0.08))
    # A 30 mm pothole (negative bump) with the wheel spinning at 36 km/h on a 0.3 m wheel.
    write("pothole_30mm", t, -half_cosine_bump(t, 0.03, 0.2, 0.06),
          {"wheel.spin": np.full_like(t, 10.0 / 0.3)})


if __name__ == "__main__":
    main()
