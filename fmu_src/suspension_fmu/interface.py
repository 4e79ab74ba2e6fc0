"""The FMU interface of a suspension model: every variable, its unit, meaning and dependencies.

One list serves the slave (which registers the variables in this order, so value references
are list positions) and the build (which writes the model description from it). It takes the
dynamics core as an argument so that the vendored copy inside an FMU uses its own core.
"""

import math

from .variables import FmuVariable

# FMU input name -> core input name
INPUTS = {
    "road.z": "road_z",
    "road.dz": "road_dz",
    "wheel.spin": "spin",
    "wheel.spin_acc": "spin_acc",
    **{f"chassis.pos.{c}": f"pos_{c}" for c in "xyz"},
    "chassis.roll": "roll",
    "chassis.pitch": "pitch",
    "chassis.yaw": "yaw",
    **{f"chassis.vel.{c}": f"vel_{c}" for c in "xyz"},
    **{f"chassis.acc.{c}": f"acc_{c}" for c in "xyz"},
    **{f"chassis.angvel.{c}": f"angvel_{c}" for c in "xyz"},
    **{f"chassis.angacc.{c}": f"angacc_{c}" for c in "xyz"},
    "steering.rack": "rack",
    "steering.rack_v": "rack_v",
    "steering.rack_a": "rack_a",
    "tyre.Fx": "tyre_fx",
    "tyre.Fy": "tyre_fy",
    **{f"wheel_load.force.{c}": f"load_f{c}" for c in "xyz"},
    **{f"wheel_load.moment.{c}": f"load_m{c}" for c in "xyz"},
}
STEERING_INPUTS = ("steering.rack", "steering.rack_v", "steering.rack_a")  # steered corners only
# Limits beyond which a finite input is absurd, whatever the model (assumed, with the reason;
# README "Faults"). A master gets fmi2Error for a value outside them, as for NaN.
INPUT_RANGES = {
    "road.z": (-1.0e4, 1.0e4),  # m: a world height: no road on Earth is 10 km below or above sea level
    "road.dz": (-100.0, 100.0),  # m/s: a 45 degree ramp taken at 360 km/h
    "wheel.spin": (-1000.0, 1000.0),  # rad/s: 1080 km/h at a 0.3 m rolling radius
    "wheel.spin_acc": (-1.0e4, 1.0e4),  # rad/s2: a wheel locked from 100 rad/s in 10 ms
    "chassis.pos.x": (-1.0e7, 1.0e7),  # m: a quarter of the Earth's circumference
    "chassis.pos.y": (-1.0e7, 1.0e7),  # m: as x
    "chassis.pos.z": (-1.0e4, 1.0e4),  # m: as road.z
    "chassis.roll": (-math.pi, math.pi),  # rad: upside down at the limit
    "chassis.pitch": (-0.5 * math.pi, 0.5 * math.pi),  # rad: the range of R = Rz Ry Rx's pitch
    "chassis.yaw": (-1.0e6, 1.0e6),  # rad: yaw accumulates while turning: a day of circling
    "chassis.vel.x": (-200.0, 200.0),  # m/s: 720 km/h
    "chassis.vel.y": (-200.0, 200.0),
    "chassis.vel.z": (-200.0, 200.0),
    "chassis.acc.x": (-1000.0, 1000.0),  # m/s2: 100 g, a crash pulse
    "chassis.acc.y": (-1000.0, 1000.0),
    "chassis.acc.z": (-1000.0, 1000.0),
    "chassis.angvel.x": (-100.0, 100.0),  # rad/s: a vehicle tumbling at 16 turns a second
    "chassis.angvel.y": (-100.0, 100.0),
    "chassis.angvel.z": (-100.0, 100.0),
    "chassis.angacc.x": (-1.0e4, 1.0e4),  # rad/s2: 100 rad/s reached in 10 ms
    "chassis.angacc.y": (-1.0e4, 1.0e4),
    "chassis.angacc.z": (-1.0e4, 1.0e4),
    "steering.rack_v": (-10.0, 10.0),  # m/s: lock to lock (0.15 m) in 15 ms
    "steering.rack_a": (-1.0e4, 1.0e4),  # m/s2: that speed reached in 1 ms
    "tyre.Fx": (-2.0e5, 2.0e5),  # N: 20 t, ten times a heavy corner's load
    "tyre.Fy": (-2.0e5, 2.0e5),  # N: as tyre.Fx
    **{f"wheel_load.force.{c}": (-2.0e5, 2.0e5) for c in "xyz"},  # N: as tyre.Fx
    **{f"wheel_load.moment.{c}": (-1.0e5, 1.0e5) for c in "xyz"},  # N.m: 2e5 N at a 0.5 m arm
}
# Parameter limits (assumed, with the reason): a value beyond them describes another machine.
HARDPOINT_SHIFT = 0.25  # m: a hardpoint moved further than this from design is another suspension
FREE_LENGTH_FACTORS = (0.25, 4.0)  # x the spring's design length
SPRING_RATE_MAX = 1.0e7  # N/m: 100x a heavy truck's suspension spring
TABLE_SCALE_MAX = 10.0  # x the tabulated spring force
DAMPING_MAX = 1.0e6  # N.s/m: 50x a heavy truck's damper
TYRE_RATE_RANGE = (1.0e3, 1.0e8)  # N/m: a zero rate has no static deflection; 1e8 is a steel wheel
TYRE_DAMPING_MAX = 1.0e5  # N.s/m: 25x a truck tyre's
MASS_RANGE = (1.0e-3, 1.0e4)  # kg: every body has mass (model files require it); 10 t is no corner
AXES = "chassis axes (X forward, Y left, Z up)"
JOINT_KIND = {
    "spherical": "spherical joint", "revolute": "revolute joint", "universal": "universal joint",
    "fixed": "fixed joint", "inline": "in-line primitive", "link": "massless link",
    "wheel_bearing": "wheel bearing (spin driven)",
}


def variables(model, core_inputs, ride_height=0.0):
    """All FMU variables of `model`, in value-reference order; names must not collide.

    `ride_height` (m): the start of chassis.pos.z, the height above a road at world Z = 0 at
    which the corner rests at design travel (solved by the build, `Corner.ride_height`).
    """
    result = parameters(model) + inputs(model, core_inputs, ride_height) + outputs(model)
    seen = set()
    for var in result:
        if var.name in seen:
            raise ValueError(f"{model.source_file}: FMU variable {var.name!r} would be defined twice: "
                             "rename the joint, force element or body that makes it")
        seen.add(var.name)
    return result


def steered(model):
    return model.steering is not None


def inputs(model, core_inputs, ride_height=0.0):
    result = []
    for name, key in INPUTS.items():
        if name in STEERING_INPUTS and not steered(model):
            continue
        unit, text = core_inputs[key]
        # The core writes its units as the FMU does ("m/s2", "rad/s2").
        lo, hi = model.steering.travel if name == "steering.rack" else INPUT_RANGES[name]
        text = text[0].upper() + text[1:] + INPUT_NOTES.get(name, "")
        if name == "steering.rack":
            text += f" ({tuple(round(c, 6) for c in model.steering.axis)} in chassis axes; the same on a mirrored corner)"
        start = ride_height if name == "chassis.pos.z" else 0.0
        result.append(FmuVariable(name, "input", "continuous", unit, text, start=start, min=lo, max=hi))
    return result


INPUT_NOTES = {
    "tyre.Fx": "; ignored when tyre.external = 1",
    "tyre.Fy": "; ignored when tyre.external = 1",
    "road.z": "; used by the built-in tyre only (tyre.external = 0)",
    "road.dz": "; used by the built-in tyre only (tyre.external = 0)",
    "wheel_load.force.x": " (what an external tyre model gives; acts in both tyre modes)",
    "steering.rack": "; positive moves the tie rod's chassis end along the model's rack axis",
}


def parameters(model):
    """Tunable force-element rates and fixed geometry, masses and gravity (tables depend on those)."""
    p = [FmuVariable("gravity", "parameter", "fixed", "m/s2", "gravitational acceleration, along -Z",
                     start=model.gravity, initial="exact", min=0.0, max=100.0),
         FmuVariable("initial.travel", "parameter", "fixed", "m",
                     "initial wheel travel (wheel-centre Z from design, chassis frame); used when "
                     "initial.equilibrium = 0", start=0.0, initial="exact",
                     min=model.travel[0], max=model.travel[1]),
         FmuVariable("initial.equilibrium", "parameter", "fixed", "1",
                     "1: start at rest in static equilibrium for the initial inputs; 0: at rest at "
                     "initial.travel", start=1.0, initial="exact", min=0.0, max=1.0),
         FmuVariable("solver.max_step", "parameter", "fixed", "s",
                     "largest internal Runge-Kutta step; communication steps are split into equal "
                     "internal steps no longer than this", start=1e-3, initial="exact", min=1e-6, max=1e-2),
         FmuVariable("tyre.external", "parameter", "fixed", "1",
                     "0: the built-in vertical point-contact tyre (road.z, tyre.stiffness, tyre.Fx/Fy); "
                     "1: external tyre: the built-in tyre is off (no force, road.z unused but for "
                     "tyre.deflection) and the wheel load comes in as wheel_load.force/moment",
                     start=0.0, initial="exact", min=0.0, max=1.0)]
    for name, spring in model.springs.items():
        design = math.dist(model.points[spring.point], model.points[spring.other_point])
        lo, hi = (f * design for f in FREE_LENGTH_FACTORS)
        p.append(FmuVariable(f"{name}.free_length", "parameter", "tunable", "m",
                             f"free length of spring element '{name}' (limits: "
                             f"{FREE_LENGTH_FACTORS[0]:g} to {FREE_LENGTH_FACTORS[1]:g} x its design "
                             f"length {design:.6g} m)", start=spring.free_length,
                             initial="exact", min=min(lo, spring.free_length), max=max(hi, spring.free_length)))
        if spring.stiffness is not None:
            p.append(FmuVariable(f"{name}.stiffness", "parameter", "tunable", "N/m",
                                 f"rate of linear spring element '{name}'", start=spring.stiffness,
                                 initial="exact", min=0.0, max=max(SPRING_RATE_MAX, spring.stiffness)))
        else:
            p.append(FmuVariable(f"{name}.table_scale", "parameter", "tunable", "1",
                                 f"factor on the force table of spring element '{name}' (stops "
                                 "excluded)", start=spring.table_scale, initial="exact", min=0.0,
                                 max=max(TABLE_SCALE_MAX, spring.table_scale)))
    for name, damper in model.dampers.items():
        for side in ("bump", "rebound"):
            value = getattr(damper, side)
            if not isinstance(value, tuple):
                p.append(FmuVariable(f"{name}.{side}", "parameter", "tunable", "N.s/m",
                                     f"{side} damping coefficient of damper element '{name}'", start=value,
                                     initial="exact", min=0.0, max=max(DAMPING_MAX, value)))
    tyre = model.tyre
    p += [FmuVariable("tyre.stiffness", "parameter", "tunable", "N/m", "tyre vertical stiffness",
                      start=tyre.stiffness, initial="exact", min=min(TYRE_RATE_RANGE[0], tyre.stiffness),
                      max=max(TYRE_RATE_RANGE[1], tyre.stiffness)),
          FmuVariable("tyre.damping", "parameter", "tunable", "N.s/m", "tyre vertical damping",
                      start=tyre.damping, initial="exact", min=0.0, max=max(TYRE_DAMPING_MAX, tyre.damping))]
    for name, body in model.bodies.items():
        p.append(FmuVariable(f"{name}.mass", "parameter", "fixed", "kg", f"mass of body {name}",
                             start=body.mass, initial="exact", min=min(MASS_RANGE[0], body.mass),
                             max=max(MASS_RANGE[1], body.mass)))
    for name, xyz in model.points.items():
        for axis, value in zip("xyz", xyz):
            p.append(FmuVariable(f"hardpoints.{name}.{axis}", "parameter", "fixed", "m",
                                 f"hardpoint {name}, {axis.upper()} in the chassis frame at design "
                                 f"(limits: design +- {HARDPOINT_SHIFT:g} m)",
                                 start=value, initial="exact", min=value - HARDPOINT_SHIFT,
                                 max=value + HARDPOINT_SHIFT))
    return p


def outputs(model):
    """Every output, in the order the core computes them (`Corner.output_names`)."""
    all_inputs = tuple(n for n in INPUTS if steered(model) or n not in STEERING_INPUTS)
    rack = ("steering.rack",) if steered(model) else ()
    rack_v = ("steering.rack_v",) if steered(model) else ()
    pose = ("chassis.pos.x", "chassis.pos.y", "chassis.pos.z", "chassis.roll", "chassis.pitch", "chassis.yaw")
    motion = ("chassis.vel.x", "chassis.vel.y", "chassis.vel.z", "chassis.angvel.x", "chassis.angvel.y",
              "chassis.angvel.z")
    out = []
    for name, joint in model.joints.items():
        what = f"{JOINT_KIND[joint.type]} {name} ({joint.description or joint.body + '-' + joint.other})"
        where = f"to body {joint.body} (from {joint.other}) at point {joint.point}, {AXES}"
        for c in "xyz":
            out.append(FmuVariable(f"{name}.force.{c}", "output", "continuous", "N",
                                   f"{c.upper()} force that {what} applies {where}", depends_on=all_inputs))
        for c in "xyz":
            out.append(FmuVariable(f"{name}.moment.{c}", "output", "continuous", "N.m",
                                   f"{c.upper()} moment that {what} applies {where}", depends_on=all_inputs))
    rack_note = " and the steering gear's force on the rack" if steered(model) else ""
    for c in "xyz":
        out.append(FmuVariable(f"chassis.force.{c}", "output", "continuous", "N",
                               f"{c.upper()} resultant force of the corner (joints, springs, dampers"
                               f"{rack_note}) on the chassis, {AXES}", depends_on=all_inputs))
    for c in "xyz":
        out.append(FmuVariable(f"chassis.moment.{c}", "output", "continuous", "N.m",
                               f"{c.upper()} resultant moment of the corner on the chassis about the "
                               f"chassis-frame origin ({model.origin or 'see model file'}), {AXES}",
                               depends_on=all_inputs))
    if steered(model):
        out.append(FmuVariable("steering.rack_force", "output", "continuous", "N",
                               "force that the steering gear applies to the rack to hold it on its "
                               "prescribed motion, along the rack axis (= tie-rod force on the upright "
                               "along the axis: positive when the tie rod pulls the rack along -axis)",
                               depends_on=all_inputs))
    state_only = rack
    out += [
        FmuVariable("travel", "output", "continuous", "m", "wheel travel: wheel-centre Z relative to "
                    f"design, chassis frame (positive bump); the tables reach {model.travel[0]:+.6g} "
                    f"to {model.travel[1]:+.6g} m", depends_on=()),
        FmuVariable("travel_rate", "output", "continuous", "m/s", "rate of wheel travel (relative to the chassis)",
                    depends_on=()),
        FmuVariable("travel_acc", "output", "continuous", "m/s2", "acceleration of wheel travel (relative to the chassis)",
                    depends_on=all_inputs),
        FmuVariable("wheel_centre.x", "output", "continuous", "m", "wheel-centre X, chassis frame",
                    depends_on=state_only),
        FmuVariable("wheel_centre.y", "output", "continuous", "m", "wheel-centre Y, chassis frame",
                    depends_on=state_only),
        FmuVariable("wheel_centre.z", "output", "continuous", "m", "wheel-centre Z, chassis frame",
                    depends_on=()),
        FmuVariable("camber", "output", "continuous", "rad", "camber angle relative to the chassis "
                    "(positive: wheel top leaning outboard)", display_unit="deg", depends_on=state_only),
        FmuVariable("toe", "output", "continuous", "rad", "toe angle relative to the chassis X axis "
                    "(positive: toe-in, wheel front pointing inboard; on a steered corner it includes "
                    "the steer angle)", display_unit="deg", depends_on=state_only),
        FmuVariable("tyre.force.z", "output", "continuous", "N", "normal force of the built-in tyre from "
                    "the road on the wheel, along world +Z at tyre.contact (>= 0: lifts off; 0 when "
                    "tyre.external = 1)", depends_on=("road.z", "road.dz") + pose + motion + rack + rack_v),
        FmuVariable("tyre.deflection", "output", "continuous", "m", "tyre penetration into the road: "
                    "road.z - (wheel-centre world Z - unloaded radius) (negative: in the air)",
                    depends_on=("road.z", "chassis.pos.z", "chassis.roll", "chassis.pitch") + rack),
    ]
    for name in model.springs:
        out += [FmuVariable(f"{name}.force", "output", "continuous", "N",
                            f"force of spring element '{name}' incl. stops (positive pushing its ends apart)",
                            depends_on=state_only),
                FmuVariable(f"{name}.length", "output", "continuous", "m", f"length of spring element '{name}'",
                            depends_on=state_only),
                FmuVariable(f"{name}.motion_ratio", "output", "continuous", "1",
                            f"motion ratio of spring element '{name}': its compression per unit wheel travel",
                            depends_on=state_only)]
    for name in model.dampers:
        out += [FmuVariable(f"{name}.force", "output", "continuous", "N",
                            f"force of damper element '{name}' (positive pushing its ends apart)",
                            depends_on=state_only + rack_v),
                FmuVariable(f"{name}.length", "output", "continuous", "m", f"length of damper element '{name}'",
                            depends_on=state_only),
                FmuVariable(f"{name}.velocity", "output", "continuous", "m/s",
                            f"extension rate of damper element '{name}'", depends_on=state_only + rack_v)]
    world = "world axes (X, Y horizontal, Z up)"
    for c in "xyz":
        out.append(FmuVariable(f"wheel.pos.{c}", "output", "continuous", "m",
                               f"wheel-centre position, {c.upper()} in {world}", depends_on=pose + rack))
    for c in "xyz":
        out.append(FmuVariable(f"wheel.vel.{c}", "output", "continuous", "m/s",
                               f"absolute velocity of the wheel centre, {c.upper()} in {world}",
                               depends_on=pose + motion + rack + rack_v))
    for c in "xyz":
        out.append(FmuVariable(f"wheel.angvel.{c}", "output", "continuous", "rad/s",
                               f"absolute angular velocity of the wheel, spin included, {c.upper()} in {world}",
                               depends_on=pose + motion + rack + rack_v + ("wheel.spin",)))
    for c in "xyz":
        out.append(FmuVariable(f"wheel.axis.{c}", "output", "continuous", "1",
                               f"unit spin axis of the wheel (positive wheel.spin turns the wheel about it, "
                               f"right-handed; it points to the vehicle's left), {c.upper()} in {world}",
                               depends_on=pose + rack))
    for r in "xyz":
        for c in "xyz":
            out.append(FmuVariable(f"wheel.rotation.{r}{c}", "output", "continuous", "1",
                                   f"orientation of the wheel carrier (the wheel without its spin angle): "
                                   f"element ({r.upper()}, {c.upper()}) of the matrix taking components "
                                   f"in the carrier's axes (chassis axes at design) to {world}",
                                   depends_on=pose + rack))
    for c in "xyz":
        out.append(FmuVariable(f"tyre.contact.{c}", "output", "continuous", "m",
                               f"contact point of the built-in tyre: the point of the road (height road.z) "
                               f"straight below the wheel centre, {c.upper()} in {world}",
                               depends_on=pose + rack + (("road.z",) if c == "z" else ())))
    return out
