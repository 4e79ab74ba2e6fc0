"""The tyre block (fmu_src/vehicle/tyre.py) and its data (models/tyres/hmmwv_tmeasy.toml).

Each check is against something the block does not compute: the Chrono data typed here, Rill's
formulas written out again here by hand (load interpolation, the rational slip curve, the
dynamic radius), closed forms of rigid-body mechanics (T / J, r x F, a mirror image), or
exact invariants (zero force at rest, a stopped wheel staying stopped, bit-identical replay):

- data: the file's numbers are Chrono's; every number has a unit and a source; bad files
  (missing key, out of range, wrong unit, extra field, broken coupling) name file, key, value
  and rule; the block re-checks a JSON dict;
- pure rolling: Fz = k delta (+ damping, never pulling, zero in the air), r_D by hand, no slip
  force but the rolling resistance's -f_r Fz;
- slip curves: slope dF0(Fz) at small slip (loads 0.6..3 pn, by hand), FM at sM and FS beyond
  sS at pn and 2 pn, friction scaling, a small side slip through the block settling to the hand
  curve; combined slip inside the combined peak and opposite to the slip velocity;
- frames and signs: a wheel yawed left gets Fy to the left and an aligning Mz that yaws it back;
  the mirrored right wheel gives the mirrored loads; the carrier's rotation moves the contact
  point; the wheel load is the contact forces moved to the centre (level road, and a cambered,
  yawed wheel on a slope, by hand); the static wheel load;
- spin: a free wheel keeps its spin, a driven one in the air spins up at T / J, the brake stops
  and holds a wheel exactly, a braked wheel at rest on the road stays, a driven wheel on the road
  settles where r_S Fx = T + My, J domega/dt = T + e.M; at rest on a level road every horizontal
  force and moment is exactly zero for 2 s; at 0.5 m/s the default step agrees with a 20x finer;
- state: restore gives a bit-identical continuation (also on a fresh block); a refused step
  (the rim reached mid-step, a bad step size or axis) leaves the state as it was.
"""

import json
import math
import tomllib

import numpy as np
import pytest

from conftest import ROOT
from vehicle.block import BlockError
from vehicle.road import Road
from vehicle.tyre import Tyre, combined_forces, curve_parameters, load_tyre, slip_curve, steady_state_forces

TYRE_FILE = ROOT / "models" / "tyres" / "hmmwv_tmeasy.toml"

# Chrono data/vehicle/hmmwv/tire/HMMWV_TMeasyTire.json @05a1a976a65b, typed from the file.
R0, RIM, MU0, FR = 0.4699, 0.2095, 0.8, 0.015
PN, PN_MAX = 8562.8266, 29969.893
CZ, DZ = 411121.0, 3900.0
CX, DX, CY, DY = 185004.42, 3700.0, 164448.37, 3488.0
WEIGHTS = (0.375, 0.75)
LON = {"dF0": (151447.29, 236412.79), "FM": (7575.3614, 12808.276), "FS": (4657.9208, 8625.3352),
       "sM": (0.12, 0.15), "sS": (0.9, 0.95)}
LAT = {"dF0": (50931.693, 94293.847), "FM": (6615.0404, 12509.947), "FS": (6091.5092, 11443.875),
       "sM": (0.38786, 0.38786), "sS": (0.82534, 0.91309)}
ALIGN = {"nL0": (0.178, 0.19), "sq0": (0.40726, 0.40726), "sqe": (0.82534, 0.91309)}
J_WHEEL = 6.87652  # models/hmmwv_front.toml [bodies.wheel], about the spin axis
H = 1e-3  # communication step of the block tests


@pytest.fixture(scope="module")
def data():
    return load_tyre(TYRE_FILE)


# -- hand formulas (Rill), written independently of the module ------------------------------

def by_hand_quadratic(fz, x1, x2):
    """X(Fz) through (0, 0), (pn, x1), (2 pn, x2): a parabola, solved here as a*F + b*F^2."""
    b = (x2 - 2.0 * x1) / (2.0 * PN * PN)
    a = (x1 - b * PN * PN) / PN
    return a * fz + b * fz * fz


def by_hand_linear(fz, x1, x2):
    return x1 + (x2 - x1) * (fz - PN) / PN


def by_hand_rational(s, dF0, sM, FM):
    """F(s) = dF0 s / (1 + sigma (sigma + dF0 sM / FM - 2)), sigma = s / sM (Rill, s <= sM)."""
    sigma = s / sM
    return dF0 * s / (1.0 + sigma * (sigma + dF0 * sM / FM - 2.0))


def by_hand_rolling_radius(fz, deflection):
    """r_D = lambda r0 + (1 - lambda) r_S, lambda linear in the load through the two weights,
    held beyond the load where r0 - r_D = (1 - lambda(F)) F / c_z peaks:
    d/dF [(1 - l1 - (l2 - l1)(F/pn - 1)) F] = 0  at  F = pn (1 + l2 - 2 l1) / (2 (l2 - l1))."""
    l1, l2 = WEIGHTS
    f_crit = PN * (1.0 + l2 - 2.0 * l1) / (2.0 * (l2 - l1))
    lam = l1 + (l2 - l1) * (min(fz, f_crit) / PN - 1.0)
    return lam * R0 + (1.0 - lam) * (R0 - deflection)


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


# -- a block driven like a corner would drive it --------------------------------------------

def make(data, **values):
    """A tyre with values set (underscores for dots), initialized at t = 0."""
    tyre = Tyre(data)
    for name, value in values.items():
        tyre.set(name.replace("__", "."), value)
    tyre.initialize(0.0)
    return tyre


def set_vector(tyre, name, v):
    for axis, x in zip("xyz", v):
        tyre.set(f"{name}.{axis}", float(x))


def run(tyre, seconds, pos, vel, axis, each=None):
    """Step for `seconds` with the wheel centre at `pos` + `vel` t (world, t the block's time), spin axis
    `axis`, the wheel's absolute angular velocity = spin * axis (a carrier that does not turn),
    as a corner gives them at each communication point. Returns the last outputs."""
    pos, vel, axis = (np.asarray(v, dtype=float) for v in (pos, vel, axis))
    set_vector(tyre, "wheel.vel", vel)
    set_vector(tyre, "wheel.axis", axis)
    steps = int(round(seconds / H))
    t = tyre.time
    for k in range(steps):
        set_vector(tyre, "wheel.pos", pos + vel * (t + k * H))
        set_vector(tyre, "wheel.angvel", tyre.spin * axis)
        if each:
            each(tyre, k)
        tyre.step(t + k * H, H)
    set_vector(tyre, "wheel.pos", pos + vel * (t + steps * H))
    set_vector(tyre, "wheel.angvel", tyre.spin * axis)
    return tyre.outputs()


def loaded_height(fz):
    """Wheel-centre height over a level road at which the (linear) tyre carries fz."""
    return R0 - fz / CZ


# -- the data file ----------------------------------------------------------------------------

def test_data_are_chrono_hmmwv_tmeasy(data):
    assert data["design"]["unloaded_radius"] == R0 and data["design"]["rim_radius"] == RIM
    assert data["design"]["mass"] == 37.6 and data["design"]["width"] == 0.3175
    assert data["friction"]["mu_0"] == MU0 and data["rolling"]["resistance"] == FR
    assert data["load"]["pn"] == PN and data["load"]["pn_max"] == PN_MAX
    assert data["vertical"]["stiffness"] == [CZ, CZ] and data["vertical"]["damping"] == DZ
    assert (data["longitudinal"]["stiffness"], data["longitudinal"]["damping"]) == (CX, DX)
    assert (data["lateral"]["stiffness"], data["lateral"]["damping"]) == (CY, DY)
    assert tuple(data["rolling"]["dynamic_radius_weights"]) == WEIGHTS
    for section, table in (("longitudinal", LON), ("lateral", LAT), ("aligning", ALIGN)):
        for key, pair in table.items():
            assert tuple(data[section][key]) == pair, (section, key)
    assert data["wheel"]["spin_inertia"] == J_WHEEL
    # The block runs from the JSON form (what an FMU carries) exactly as from the dict.
    assert json.loads(json.dumps(data)) == data


def test_every_number_in_the_file_has_unit_and_source():
    raw = tomllib.loads(TYRE_FILE.read_text(encoding="utf-8"))
    found = []

    def walk(node, where):
        if isinstance(node, dict) and "value" in node:
            assert set(node) == {"value", "unit", "source"}, where
            assert isinstance(node["unit"], str) and node["unit"], where
            assert isinstance(node["source"], str) and len(node["source"]) > 20, where
            found.append(where)
        elif isinstance(node, dict):
            for key, child in node.items():
                walk(child, f"{where}.{key}" if where else key)
        else:
            assert not isinstance(node, (int, float, list)), f"{where} = {node!r}: a bare number"

    walk(raw, "")
    assert len(found) == 31


def write_variant(tmp_path, old, new):
    text = TYRE_FILE.read_text(encoding="utf-8")
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    return path


@pytest.mark.parametrize("old, new, key, words", [
    ('FM  = { value = [7575.3614, 12808.276], unit = "N", source = "Chrono HMMWV_TMeasyTire.json @05a1a976a65b: Parameters, Longitudinal, Maximum Fx Load [N]" }\n',
     "", "longitudinal.FM", ["missing"]),
    ("sM  = { value = [0.12, 0.15]", "sM  = { value = [-0.12, 0.15]", "longitudinal.sM",
     ["-0.12", "[0.001, 10.0]"]),
    ('pn_max = { value = 29969.893, unit = "N"', 'pn_max = { value = 29969.893, unit = "kN"',
     "load.pn_max.unit", ["'kN'", "['N']"]),
    ('damping   = { value = 3488.0, unit = "N*s/m", source = "Chrono',
     'damping   = { value = 3488.0, unit = "N*s/m", source = "", note = "Chrono', "lateral.damping",
     ['source = "..." } and nothing else']),
    ("sS  = { value = [0.82534, 0.91309]", "sS  = { value = [0.3, 0.91309]", "lateral.sS",
     ["must exceed sM"]),
    ("rim_radius      = { value = 0.2095", "rim_radius      = { value = 0.5", "design.rim_radius",
     ["below unloaded_radius"]),
])
def test_bad_file_names_file_key_value_and_limit(tmp_path, old, new, key, words):
    path = write_variant(tmp_path, old, new)
    with pytest.raises(ValueError) as info:
        load_tyre(path)
    message = str(info.value)
    assert isinstance(info.value, BlockError)
    assert message.startswith(f"{path}: [{key}]"), message
    for word in words:
        assert word in message, message


def test_the_block_checks_its_data_dict(data):
    bad = json.loads(json.dumps(data))
    bad["lateral"]["FM"] = [6615.0, float("nan")]
    with pytest.raises(BlockError, match=r"\[lateral\.FM\]"):
        Tyre(bad)


# -- signals -------------------------------------------------------------------------------------

def test_signals_are_the_interface(data):
    tyre = Tyre(data)
    by_name = {s.name: s for s in tyre.signals}
    inputs = [f"wheel.{q}.{a}" for q in ("pos", "vel", "axis", "angvel") for a in "xyz"]
    inputs += ["drive.torque", "brake.torque"]
    outputs = [f"wheel_load.{q}.{a}" for q in ("force", "moment") for a in "xyz"]
    outputs += ["wheel.spin", "wheel.spin_acc", "tyre.Fx", "tyre.Fy", "tyre.Fz", "tyre.Mz",
                "tyre.slip_long", "tyre.slip_lat", "tyre.slip_angle", "tyre.deflection", "road.z"]
    outputs += [f"tyre.contact.{a}" for a in "xyz"]
    fixed = ["initial.spin", "road.type", "road.bump.height", "road.bump.length", "road.bump.start",
             "road.bump.tracks", "road.iso.class", "road.iso.seed", "road.iso.start",
             "road.iso.length", "road.track"]
    for name in inputs:
        assert by_name[name].kind == "input"
    for name in outputs:
        assert by_name[name].kind == "output"
    for name in fixed:
        assert by_name[name].kind == "fixed"
    for name in ("tyre.friction", "tyre.vertical.stiffness_scale", "tyre.vertical.damping_scale",
                 "wheel.inertia"):
        assert by_name[name].kind == "parameter"
    assert by_name["wheel.inertia"].start == J_WHEEL and by_name["wheel.axis.y"].start == 1.0
    assert by_name["drive.torque"].min == -20000 and by_name["brake.torque"].min == 0.0
    for s in tyre.signals:
        if s.kind != "output":
            assert s.min is not None and s.max is not None and s.min <= s.start <= s.max, s.name
            assert len(s.description) > 20, s.name
    assert set(tyre.outputs()) == {s.name for s in tyre.signals if s.kind == "output"}


# -- vertical force and pure rolling ---------------------------------------------------------------

def test_pure_rolling_has_no_slip_force_and_fz_is_k_delta(data):
    z = loaded_height(PN)
    v = 10.0
    r_dyn = by_hand_rolling_radius(PN, R0 - z)
    tyre = make(data, initial__spin=v / r_dyn)
    set_vector(tyre, "wheel.pos", (0.0, 0.0, z))
    set_vector(tyre, "wheel.vel", (v, 0.0, 0.0))
    set_vector(tyre, "wheel.angvel", (0.0, v / r_dyn, 0.0))
    out = tyre.outputs()
    assert out["tyre.Fz"] == pytest.approx(CZ * (R0 - z), rel=1e-12)
    assert out["tyre.rolling_radius"] == pytest.approx(r_dyn, rel=1e-12)
    assert abs(out["tyre.Fx"]) < 1e-6 and out["tyre.Fy"] == 0.0
    assert abs(out["tyre.slip_long"]) < 1e-12 and out["tyre.slip_lat"] == 0.0
    # Rolling on, the rolling resistance slows the wheel until the tyre's slip force balances
    # it: Fx r_S = My, i.e. Fx = -f_r Fz (tanh(v / 0.25 m/s) = 1 to 1e-30).
    out = run(tyre, 1.0, (0, 0, z), (v, 0, 0), (0, 1, 0))
    assert out["tyre.My"] == pytest.approx(-FR * PN * z, rel=1e-12)
    assert out["tyre.Fx"] == pytest.approx(-FR * PN, rel=1e-6)
    assert out["tyre.Fy"] == 0.0 and out["tyre.Mz"] == 0.0
    assert out["wheel.spin"] == pytest.approx(v / r_dyn, rel=2e-3)


def test_rolling_radius_by_hand_and_never_growing_with_load(data):
    tyre = make(data)
    radii = []
    for q in np.linspace(0.05, 3.5, 70):
        tyre.set("wheel.pos.z", loaded_height(q * PN))
        out = tyre.outputs()
        assert out["tyre.rolling_radius"] == pytest.approx(
            by_hand_rolling_radius(q * PN, out["tyre.deflection"]), rel=1e-12)
        radii.append(out["tyre.rolling_radius"])
    assert np.all(np.diff(radii) < 0.0)
    assert R0 - radii[-1] < 3.5 * PN / CZ  # between r0 and the static radius


def test_vertical_force_damping_and_lift_off(data):
    z = loaded_height(PN)
    tyre = make(data)
    set_vector(tyre, "wheel.pos", (0.0, 0.0, z))
    tyre.set("wheel.vel.z", -0.1)  # compressing
    assert tyre.outputs()["tyre.Fz"] == pytest.approx(CZ * (R0 - z) + DZ * 0.1, rel=1e-12)
    tyre.set("wheel.vel.z", 5.0)  # leaving faster than the spring pushes: never pulls
    assert tyre.outputs()["tyre.Fz"] == 0.0
    tyre.set("wheel.vel.z", 0.0)
    tyre.set("tyre.vertical.stiffness_scale", 2.0)
    tyre.set("tyre.vertical.damping_scale", 0.5)
    assert tyre.outputs()["tyre.Fz"] == pytest.approx(2 * CZ * (R0 - z), rel=1e-12)
    assert tyre.vertical_force(0.01) == pytest.approx(2 * CZ * 0.01, rel=1e-12)
    tyre.set("wheel.pos.z", R0 + 0.01)  # in the air
    out = tyre.outputs()
    assert out["tyre.deflection"] == pytest.approx(-0.01, abs=1e-15)
    for name in ("tyre.Fz", "tyre.Fx", "tyre.Fy", "tyre.Mz", "tyre.My"):
        assert out[name] == 0.0
    assert all(out[f"wheel_load.{q}.{a}"] == 0.0 for q in ("force", "moment") for a in "xyz")


# -- the slip curves ------------------------------------------------------------------------------

@pytest.mark.parametrize("q", [0.6, 1.0, 1.7, 2.0, 3.0])
def test_small_slip_slope_is_dF0_of_the_load(data, q):
    fz = q * PN
    s = 1e-5
    fx, fy = steady_state_forces(s, 0.0, fz, data)
    assert fy == 0.0
    assert fx == pytest.approx(by_hand_quadratic(fz, *LON["dF0"]) * s, rel=2e-4)
    fx, fy = steady_state_forces(0.0, -s, fz, data)
    assert fx == 0.0
    assert fy == pytest.approx(-by_hand_quadratic(fz, *LAT["dF0"]) * s, rel=2e-4)


def test_small_lateral_slip_through_the_block(data):
    """A wheel rolling at 10 m/s with a small side velocity settles (tread relaxation) to
    Fy = F(s_y) of the rational curve with dF0_y(Fz), sM, FM by hand."""
    fz = 1.4 * PN
    z = loaded_height(fz)
    r_dyn = by_hand_rolling_radius(fz, R0 - z)
    v, side = 10.0, -0.005  # sliding to the right: s_y > 0, Fy > 0
    tyre = make(data, initial__spin=v / r_dyn, tyre__rolling_resistance=0.0)
    out = run(tyre, 2.0, (0, 0, z), (v, side, 0), (0, 1, 0))
    sy = -side / (v + 0.01)
    assert out["tyre.slip_lat"] == pytest.approx(sy, rel=1e-9)
    assert abs(out["tyre.slip_long"]) < 1e-12
    dF0 = by_hand_quadratic(fz, *LAT["dF0"])
    expected = by_hand_rational(sy, dF0, by_hand_linear(fz, *LAT["sM"]), by_hand_quadratic(fz, *LAT["FM"]))
    assert out["tyre.Fy"] == pytest.approx(expected, rel=1e-9)
    assert out["tyre.Fy"] == pytest.approx(dF0 * sy, rel=2e-3)  # small slip: nearly linear


@pytest.mark.parametrize("q", [1.0, 2.0])
def test_peak_at_sM_and_sliding_beyond_sS(data, q):
    """At the data loads, the pure-slip curves peak at FM at sM and slide at FS beyond sS:
    the data's numbers, with no interpolation."""
    fz = q * PN
    i = 0 if q == 1.0 else 1
    for table, pick in ((LON, lambda s: steady_state_forces(s, 0.0, fz, data)[0]),
                        (LAT, lambda s: steady_state_forces(0.0, s, fz, data)[1])):
        sM, FM, sS, FS = table["sM"][i], table["FM"][i], table["sS"][i], table["FS"][i]
        assert pick(sM) == pytest.approx(FM, rel=1e-12)
        assert pick(0.99 * sM) < FM and pick(1.01 * sM) < FM
        assert max(pick(s) for s in np.linspace(0.0, 3.0, 3001)) <= FM * (1 + 1e-12)
        for s in (sS, 1.2 * sS, 5.0):
            assert pick(s) == pytest.approx(FS, rel=1e-12)
        assert pick(-sM) == pytest.approx(-FM, rel=1e-12)  # odd
        # the curve is continuous through sM and sS
        assert pick(sS * (1 - 1e-9)) == pytest.approx(FS, rel=1e-6)


def test_friction_scales_peak_and_its_slip(data):
    mu = 0.4
    fx = steady_state_forces(LON["sM"][0] * mu / MU0, 0.0, PN, data, mu=mu)[0]
    assert fx == pytest.approx(LON["FM"][0] * mu / MU0, rel=1e-12)
    assert steady_state_forces(5.0, 0.0, PN, data, mu=mu)[0] == pytest.approx(LON["FS"][0] * mu / MU0)


def test_combined_slip_stays_inside_the_combined_curve_and_opposes_the_slip_velocity(data):
    rng = np.random.default_rng(3)
    for fz in (0.5 * PN, PN, 2.0 * PN, 3.0 * PN):
        p = curve_parameters(data, fz)
        fxm, fym = by_hand_quadratic(fz, *LON["FM"]), by_hand_quadratic(fz, *LAT["FM"])
        for _ in range(300):
            phi = rng.uniform(-math.pi, math.pi)
            s = 10 ** rng.uniform(-4, 0.5)
            vsx, vsy = -s * math.cos(phi), -s * math.sin(phi)  # slip velocity / v_T
            fx, fy, _ = combined_forces(-vsx, -vsy, p)
            f = math.hypot(fx, fy)
            assert f <= math.hypot(fxm * math.cos(phi), fym * math.sin(phi)) * (1 + 1e-12)
            assert f <= max(fxm, fym) * (1 + 1e-12)
            # along -v_s: no component across it, a negative one along it
            assert abs(fx * vsy - fy * vsx) <= 1e-12 * f * s
            assert fx * vsx + fy * vsy < 0.0
        # pure directions reduce to the pure curves
        assert combined_forces(0.05, 0.0, p)[0] == pytest.approx(
            slip_curve(0.05, *(p[k][0] for k in ("dF0", "sM", "FM", "sS", "FS")))[0], rel=1e-15)


def test_the_carriers_rotation_moves_the_contact_point(data):
    """wheel.angvel is the wheel's absolute angular velocity; without the spin it is the
    carrier's w_c, whose point at the contact Q moves by w_c x (Q - C): a pitch rate q moves it
    back by q r_S, a roll rate p sideways by p r_S (the rolling speed is r_D * spin)."""
    z = loaded_height(PN)
    spin, v, q, p = 20.0, 9.0, 0.7, -0.4
    tyre = make(data, initial__spin=spin)
    set_vector(tyre, "wheel.pos", (0.0, 0.0, z))
    set_vector(tyre, "wheel.vel", (v, 0.0, 0.0))
    set_vector(tyre, "wheel.angvel", (p, spin + q, 0.0))
    out = tyre.outputs()
    r_dyn = by_hand_rolling_radius(PN, R0 - z)
    v_t = r_dyn * spin + 0.01
    assert out["tyre.slip_long"] == pytest.approx(-((v - q * z) - r_dyn * spin) / v_t, rel=1e-12)
    assert out["tyre.slip_lat"] == pytest.approx(-(p * z) / v_t, rel=1e-12)
    assert out["tyre.slip_angle"] == pytest.approx(math.atan2(-p * z, v - q * z), rel=1e-12)


# -- signs, frames, mirror ------------------------------------------------------------------------

def yawed_axis(yaw):
    """Spin axis of a wheel yawed by `yaw` about +Z (positive: heading to the left)."""
    return np.array([-math.sin(yaw), math.cos(yaw), 0.0])


def test_wheel_yawed_left_gets_a_force_to_the_left(data):
    yaw = math.radians(2.0)
    z = loaded_height(PN)
    v = 15.0
    tyre = make(data, initial__spin=v / by_hand_rolling_radius(PN, R0 - z))
    set_vector(tyre, "wheel.pos", (0.0, 0.0, z))
    set_vector(tyre, "wheel.vel", (v, 0.0, 0.0))
    set_vector(tyre, "wheel.axis", yawed_axis(yaw))
    set_vector(tyre, "wheel.angvel", tyre.spin * yawed_axis(yaw))  # a carrier that does not turn
    assert tyre.outputs()["tyre.slip_angle"] == pytest.approx(yaw, rel=1e-12)
    out = run(tyre, 1.0, (0, 0, z), (v, 0, 0), yawed_axis(yaw))
    assert out["tyre.slip_angle"] == pytest.approx(yaw, rel=1e-12)
    assert out["tyre.slip_lat"] > 0.0 and out["tyre.Fy"] > 1000.0
    assert out["wheel_load.force.y"] > 1000.0  # to the vehicle's left, in world axes
    assert out["tyre.Mz"] < 0.0 and out["wheel_load.moment.z"] < 0.0  # aligning: yaws it back
    assert out["wheel_load.force.x"] < 0.0  # the side force has a rearward world component


def test_right_wheel_mirrors_the_left(data):
    """The right wheel, under the mirror image (y -> -y) of the left one's motion, gives the
    mirror image of its loads: forces (Fx, -Fy, Fz), moments (-Mx, My, -Mz). Axial vectors
    (spin axis, angular velocity) mirror as -M v; the spin axis still points left."""
    m = np.diag([1.0, -1.0, 1.0])
    yaw, camber = math.radians(3.0), math.radians(2.0)
    e_left = unit([-math.sin(yaw), math.cos(yaw) * math.cos(camber), math.sin(camber)])
    z = loaded_height(1.3 * PN)
    bump = dict(road__type=1, road__bump__height=0.04, road__bump__length=2.0,
                road__bump__start=3.0, road__bump__tracks=2)
    results = []
    for track, mirror in ((1, np.eye(3)), (-1, m)):
        tyre = make(data, road__track=track, initial__spin=20.0, **bump)

        def torques(t, k):
            t.set("drive.torque", 800.0 if k < 300 else 0.0)
            t.set("brake.torque", 0.0 if k < 300 else 2500.0)

        pos = mirror @ np.array([0.0, 0.8, z])
        vel = mirror @ np.array([9.0, 0.3, 0.0])
        axis = -mirror @ e_left if track == -1 else e_left
        results.append(run(tyre, 0.6, pos, vel, axis, each=torques))
    left, right = results
    scale = {"force": 3e4, "moment": 1e4, "contact": 10.0}
    for q, s in scale.items():
        for i, a in enumerate("xyz"):
            name = f"wheel_load.{q}.{a}" if q != "contact" else f"tyre.contact.{a}"
            sign = {"force": (1, -1, 1), "moment": (-1, 1, -1), "contact": (1, -1, 1)}[q][i]
            assert right[name] == pytest.approx(sign * left[name], abs=1e-10 * s), name
    for name, sign in (("tyre.Fx", 1), ("tyre.Fy", -1), ("tyre.Fz", 1), ("tyre.Mz", -1),
                       ("tyre.slip_lat", -1), ("tyre.slip_angle", -1), ("wheel.spin", 1)):
        assert right[name] == pytest.approx(sign * left[name], rel=1e-10, abs=1e-10), name
    assert abs(left["tyre.Fy"]) > 500.0 and abs(left["tyre.Mz"]) > 1.0  # not a trivial case


# -- the wheel load ---------------------------------------------------------------------------------

def test_wheel_load_on_a_level_road_by_hand(data):
    z = loaded_height(PN)
    tyre = make(data, initial__spin=25.0)
    out = run(tyre, 0.3, (0, 0, z), (10.0, 0.2, 0.0), (0, 1, 0))
    fx, fy, fz, mz, my = (out[k] for k in ("tyre.Fx", "tyre.Fy", "tyre.Fz", "tyre.Mz", "tyre.My"))
    r = z  # the contact is on the road plane z = 0, straight below the centre
    assert out["tyre.contact.z"] == 0.0 and out["tyre.contact.x"] == pytest.approx(3.0, abs=1e-12)
    assert (out["wheel_load.force.x"], out["wheel_load.force.y"], out["wheel_load.force.z"]) == \
        pytest.approx((fx, fy, fz), rel=1e-14)
    # M = (Q - C) x F + Mz n + My y_t with Q - C = (0, 0, -r): (r Fy, -r Fx + My, Mz)
    assert out["wheel_load.moment.x"] == pytest.approx(r * fy, rel=1e-12)
    assert out["wheel_load.moment.y"] == pytest.approx(-r * fx + my, rel=1e-12)
    assert out["wheel_load.moment.z"] == pytest.approx(mz, rel=1e-12)
    assert abs(fx) > 100 and abs(fy) > 100


def bump_slope(x, h, length, x0):
    """d/dx of h/2 (1 - cos(2 pi (x - x0) / L)), by hand."""
    return h / 2 * (2 * math.pi / length) * math.sin(2 * math.pi * (x - x0) / length)


def test_wheel_load_on_a_slope_cambered_and_yawed_by_hand(data):
    """On the flank of a long bump, with camber and yaw: the road normal from the profile's
    slope at the contact point, the heading from it, and the wheel load as the contact forces
    moved to the centre by (Q - C) x F, all by hand from the outputs."""
    h, length, x0 = 0.3, 8.0, 0.0
    tyre = make(data, road__type=1, road__bump__height=h, road__bump__length=length,
                road__bump__start=x0, road__bump__tracks=2, initial__spin=10.0)
    e = unit([-math.sin(0.04), math.cos(0.04), math.sin(0.05)])
    centre_x = 2.0  # the flank's steepest point is at L/4
    z_road = h / 2 * (1 - math.cos(2 * math.pi * centre_x / length))
    out = run(tyre, 0.2, (centre_x - 0.2 * 4.0, 0.1, z_road + 0.44), (4.0, 0.1, 0.0), e,
              each=lambda t, k: t.set("drive.torque", 600.0))
    c = np.array([out[f"tyre.contact.{a}"] for a in "xyz"])
    pos = np.array([centre_x, 0.1 + 0.1 * 0.2, z_road + 0.44])
    slope = bump_slope(c[0], h, length, x0)
    n = unit([-slope, 0.0, 1.0])
    assert unit(pos - c) == pytest.approx(n, abs=2e-5)  # Q is the foot of the road's normal
    assert c[2] == pytest.approx(h / 2 * (1 - math.cos(2 * math.pi * c[0] / length)), abs=2e-5)
    assert out["tyre.deflection"] == pytest.approx(R0 - np.linalg.norm(pos - c), abs=1e-12)
    n = unit(pos - c)  # exactly the block's normal, for the moving of the forces
    x_t = unit(np.cross(e, n))
    y_t = np.cross(n, x_t)
    f = out["tyre.Fx"] * x_t + out["tyre.Fy"] * y_t + out["tyre.Fz"] * n
    m = np.cross(c - pos, f) + out["tyre.Mz"] * n + out["tyre.My"] * y_t
    assert np.array([out[f"wheel_load.force.{a}"] for a in "xyz"]) == pytest.approx(f, abs=1e-7)
    assert np.array([out[f"wheel_load.moment.{a}"] for a in "xyz"]) == pytest.approx(m, abs=1e-7)
    assert abs(out["tyre.Fx"]) > 500 and abs(out["tyre.Fy"]) > 50


def test_static_wheel_load_on_a_slope(data):
    tyre = Tyre(data)
    for name, value in dict(road__type=1, road__bump__height=0.3, road__bump__length=8.0,
                            road__bump__start=0.0, road__bump__tracks=2).items():
        tyre.set(name.replace("__", "."), value)
    pos = np.array([2.0, 0.0, 0.15 + 0.45])
    force, moment = tyre.static_wheel_load(pos, (0.0, 1.0, 0.0))
    road = Road({"road.type": 1, "road.bump.height": 0.3, "road.bump.length": 8.0, "road.bump.start": 0.0})
    tyre.initialize(0.0)
    set_vector(tyre, "wheel.pos", pos)
    out = tyre.outputs()
    contact = np.array([out[f"tyre.contact.{a}"] for a in "xyz"])
    n = unit([-bump_slope(contact[0], 0.3, 8.0, 0.0), 0.0, 1.0])
    assert unit(pos - contact) == pytest.approx(n, abs=2e-5)
    assert force == pytest.approx(tyre.vertical_force(out["tyre.deflection"]) * unit(pos - contact), rel=1e-12)
    assert force == pytest.approx([out[f"wheel_load.force.{a}"] for a in "xyz"], rel=1e-12)
    assert np.all(moment == 0.0) and out["road.z"] == road.height(2.0, 0.0)


# -- the spin ----------------------------------------------------------------------------------------

AIR = (0.0, 0.0, 2.0)  # a wheel centre 2 m up: off the road


def test_free_wheel_in_the_air_keeps_its_spin(data):
    tyre = make(data, initial__spin=30.0)
    out = run(tyre, 2.0, AIR, (10.0, 0.0, 0.0), (0, 1, 0))
    assert out["wheel.spin"] == 30.0 and out["wheel.spin_acc"] == 0.0


def test_drive_torque_in_the_air_spins_up_at_T_over_J(data):
    tyre = make(data, initial__spin=5.0)
    out = run(tyre, 1.0, AIR, (0, 0, 0), (0, 1, 0), each=lambda t, k: t.set("drive.torque", 500.0))
    assert out["wheel.spin_acc"] == pytest.approx(500.0 / J_WHEEL, rel=1e-14)
    assert out["wheel.spin"] == pytest.approx(5.0 + 500.0 / J_WHEEL * 1.0, rel=1e-12)


def test_brake_stops_a_wheel_in_the_air_and_holds_it(data):
    tyre = make(data, initial__spin=20.0)
    spins = []
    run(tyre, 0.5, AIR, (0, 0, 0), (0, 1, 0),
        each=lambda t, k: (t.set("brake.torque", 500.0), t.set("drive.torque", 200.0), spins.append(t.spin)))
    spins = np.array(spins + [tyre.spin])
    t = np.arange(len(spins)) * H
    stop = 20.0 * J_WHEEL / 300.0  # (brake - drive) decelerates it linearly
    moving = t < stop - H
    assert spins[moving] == pytest.approx(20.0 - 300.0 / J_WHEEL * t[moving], rel=1e-10, abs=1e-10)
    assert np.all(spins[t > stop + H] == 0.0)
    assert tyre.outputs()["wheel.spin_acc"] == 0.0  # 200 N.m of drive is within the brake's 500
    tyre.set("drive.torque", 800.0)  # beyond it: it turns, at (800 - 500) / J
    assert tyre.outputs()["wheel.spin_acc"] == pytest.approx(300.0 / J_WHEEL, rel=1e-14)


def test_braked_wheel_at_rest_on_the_road_stays_at_rest(data):
    z = loaded_height(PN)
    tyre = make(data)
    out = run(tyre, 1.0, (0, 0, z), (0, 0, 0), (0, 1, 0),
              each=lambda t, k: (t.set("brake.torque", 3000.0), t.set("drive.torque", 1000.0)))
    assert out["wheel.spin"] == 0.0 and out["wheel.spin_acc"] == 0.0
    # The drive torque is held by the brake, not by the road.
    assert out["tyre.Fx"] == 0.0 and out["wheel_load.moment.y"] == 0.0


def test_driven_wheel_settles_where_the_road_takes_the_torque(data):
    """On the road at 10 m/s a 1500 N.m drive torque settles at J domega/dt = 0:
    T - r_S Fx + My = 0 (a forward Fx slows the wheel), and Fx = F(s_x) by hand."""
    z = loaded_height(PN)
    torque = 1500.0
    tyre = make(data, initial__spin=10.0 / by_hand_rolling_radius(PN, R0 - z))
    out = run(tyre, 2.0, (0, 0, z), (10.0, 0, 0), (0, 1, 0), each=lambda t, k: t.set("drive.torque", torque))
    fx, my, sx = out["tyre.Fx"], out["tyre.My"], out["tyre.slip_long"]
    assert fx * z == pytest.approx(torque + my, rel=1e-7)
    assert out["wheel.spin_acc"] == pytest.approx(0.0, abs=1e-6)
    assert 0.0 < sx < LON["sM"][0]
    assert fx == pytest.approx(by_hand_rational(sx, LON["dF0"][0], LON["sM"][0], LON["FM"][0]), rel=1e-7)
    # the spin equation itself: J domega/dt = T + e . (moment of the road about the centre)
    tyre.set("drive.torque", 2500.0)
    out = tyre.outputs()
    assert J_WHEEL * out["wheel.spin_acc"] == pytest.approx(2500.0 + out["wheel_load.moment.y"], rel=1e-12)


def test_at_rest_on_a_level_road_nothing_moves(data):
    z = loaded_height(1.7 * PN)
    tyre = make(data)
    history = []
    out = run(tyre, 2.0, (3.0, -1.2, z), (0, 0, 0), (0, 1, 0), each=lambda t, k: history.append(t.outputs()))
    history.append(out)
    for o in history:
        assert o["tyre.Fx"] == 0.0 and o["tyre.Fy"] == 0.0 and o["tyre.Mz"] == 0.0
        assert o["wheel_load.force.x"] == 0.0 and o["wheel_load.force.y"] == 0.0
        assert all(o[f"wheel_load.moment.{a}"] == 0.0 for a in "xyz")
        assert o["wheel.spin"] == 0.0 and o["wheel.spin_acc"] == 0.0
        assert o["tyre.Fz"] == pytest.approx(1.7 * PN, rel=1e-12)
    assert tyre.state()["xe"] == 0.0 and tyre.state()["ye"] == 0.0


def test_slow_wheel_is_not_stiff(data):
    """At 0.5 m/s, driving, then braking hard enough to lock the wheel within 2 ms: with the
    block's default sub-step (1 ms) the force agrees with a 20x finer run to 2e-4 of its peak
    while driving (measured 8e-5), to 4e-3 (measured 3.4e-3) from the lock on: the wheel stops
    inside a sub-step, which is first order, and the difference then decays with the tread's
    relaxation. No oscillation: the spin never turns backwards, the force stays within the
    friction limit."""
    z = loaded_height(PN)

    def torques(t, k):
        t.set("drive.torque", 1200.0 if k < 400 else 0.0)
        t.set("brake.torque", 0.0 if k < 400 else 4000.0)

    runs = []
    for max_step in (1e-3, 5e-5):
        tyre = make(data, initial__spin=0.5 / by_hand_rolling_radius(PN, R0 - z), solver__max_step=max_step)
        fx, spin = [], []
        run(tyre, 0.8, (0, 0, z), (0.5, 0, 0), (0, 1, 0),
            each=lambda t, k: (torques(t, k), fx.append(t.outputs()["tyre.Fx"]), spin.append(t.spin)))
        runs.append(np.array(fx))
        assert min(spin) == 0.0 and spin[-1] == 0.0  # locked, never backwards
    coarse, fine = runs
    peak = np.max(np.abs(fine))
    assert 4000.0 < peak <= LON["FM"][0] * (1 + 1e-9)
    error = np.abs(coarse - fine)
    assert np.max(error[:400]) < 2e-4 * peak
    assert np.max(error) < 4e-3 * peak


# -- state and faults ----------------------------------------------------------------------------------

def test_state_restore_continues_bit_identically(data):
    values = dict(road__type=2, road__iso__class=4, road__iso__start=-10.0, initial__spin=25.0)
    tyre = make(data, **values)
    z = loaded_height(1.2 * PN)

    def torques(t, k):
        t.set("drive.torque", 900.0 * math.sin(20.0 * t.time))
        t.set("brake.torque", 1500.0 if 0.15 < t.time < 0.22 or t.time > 0.35 else 0.0)

    run(tyre, 0.3, (0, 0.8, z), (11.0, 0.2, 0.0), yawed_axis(0.03), each=torques)
    saved, saved_values = json.loads(json.dumps(tyre.state())), dict(tyre.values)

    def continue_(t):
        return [run(t, H, (0, 0.8, z), (11.0, 0.2, 0.0), yawed_axis(0.03), each=torques) for _ in range(100)]

    first = continue_(tyre)
    again = Tyre(data)  # a fresh block: values set, then the state restored
    for name, value in saved_values.items():
        again.values[name] = value
    again.restore(saved)
    second = continue_(again)
    assert first == second
    tyre.restore(saved)
    assert continue_(tyre) == first


def test_a_refused_step_changes_nothing(data):
    z = loaded_height(PN)
    tyre = make(data, initial__spin=12.0)
    run(tyre, 0.1, (0, 0, z), (5.0, 0, 0), (0, 1, 0), each=lambda t, k: t.set("drive.torque", 700.0))
    before, out_before = tyre.state(), tyre.outputs()
    # The wheel centre falls 10 m/s: within the step the road reaches the rim.
    tyre.set("wheel.vel.z", -10.0)
    with pytest.raises(BlockError, match="reaches the rim"):
        tyre.step(tyre.time, 0.03)
    tyre.set("wheel.vel.z", 0.0)
    assert tyre.state() == before and tyre.outputs() == out_before
    for bad in ((tyre.time, 0.0), (tyre.time, float("nan")), (tyre.time, 2000.0)):
        with pytest.raises(BlockError):
            tyre.step(*bad)
        assert tyre.state() == before
    tyre.set("wheel.axis.y", 0.5)  # not a unit vector
    with pytest.raises(BlockError, match="unit vector"):
        tyre.step(tyre.time, H)
    assert tyre.state() == before
    with pytest.raises(BlockError, match="road.track"):
        tyre.set("road.track", 0.0)
    with pytest.raises(BlockError, match="not initialized"):
        Tyre(data).step(0.0, H)
    with pytest.raises(BlockError, match="spin"):
        tyre.restore({"time": 0.0, "xe": 0.0, "ye": 0.0})
    assert tyre.state() == before
