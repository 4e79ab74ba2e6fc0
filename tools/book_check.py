"""Print the book's hand calculation (Blundell & Harty eqs 4.336-4.338) done by the core.

    python tools/book_check.py

The lower wishbone of models/double_wishbone.toml turns about its pivot axis Z2 at the book's
w2 = 12.266 rad/s and a2 = 10.642 rad/s^2 (at design travel; spring, damper and tyre forces set
to zero so that Body 2 carries only the joint forces at E, F and G, as in the book's free-body
diagram). Prints the reactions on Body 2 in its frame O2 and the three moment equations.
"""

import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fmu_src"))

from suspension import Corner, load_model  # noqa: E402
from suspension.mechanism import Mechanism  # noqa: E402

R = {"E": np.array([-155.0, 5.0, 115.0]), "F": np.array([-155.0, 5.0, -115.0]),
     "G": np.array([120.0, -4.0, 0.0])}  # mm, seed 001 eq 4.332 in O2 (signs as in the model)


def main():
    model = load_model(ROOT / "models" / "double_wishbone.toml")
    corner = Corner(model)
    mech = Mechanism(model)
    st = mech.analyse(0.0)
    i = mech.index["lower_arm"]
    to_o2 = np.array(model.bodies["lower_arm"].axes)
    z2 = to_o2[2]
    ratio = float(st.jw[i] @ z2)
    sd = 12.266 / ratio
    sdd = (10.642 - float(st.kw[i] @ z2) * sd * sd) / ratio
    zero = {name: 0.0 for name in list(model.springs) + list(model.dampers)}
    rows = corner.inverse_dynamics(0.0, sd, sdd, fz=0.0, **zero)
    print(f"travel rate {sd:.6f} m/s and acceleration {sdd:.6f} m/s^2 give w2 = 12.266 rad/s, a2 = 10.642 rad/s^2\n")
    print("force on Body 2 (lower wishbone), frame O2, N:")
    forces = {}
    for joint in "EFG":
        f = to_o2 @ np.array([rows[f"{joint}.force.{k}"] for k in "xyz"])
        forces[joint] = f
        label = {"E": "F_E21", "F": "F_F21", "G": "F_G24"}[joint]
        print(f"  {label} = ({f[0]:11.4f}, {f[1]:11.4f}, {f[2]:11.4f})")
    moment = sum(np.cross(R[j] * 1e-3, forces[j]) for j in "EFG")
    print("\nsum of R x F about G2, frame O2 (eqs 4.336, 4.337, 4.338), N*m:")
    for n, value, book in zip((4.336, 4.337, 4.338), moment, (0.0, 0.0, 38e-3 * 10.642)):
        print(f"  eq {n}: {value: .9f}   book: {book:.6f}")


if __name__ == "__main__":
    main()
