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
    "chassis.heave.z": "heave_z",
    "chassis.heave.v": "heave_v",
    "chassis.heave.a": "heave_a",
    "tyre.Fx": "tyre_fx",
    "tyre.Fy": "tyre_fy",
}
# Limits beyond which a finite input is absurd, whatever the model (assumed, with the reason;
# README "Faults"). A master gets fmi2Error for a value outside them, as for NaN.
INPUT_RANGES = {
    "road.z": (-1.0, 1.0),  # m: more than 1 m under one tyre is a wall or a cliff, not a road
    "road.dz": (-100.0, 100.0),  # m/s: a 45 degree ramp taken at 360 km/h
    "wheel.spin": (-1000.0, 1000.0),  # rad/s: 1080 km/h at a 0.3 m rolling radius
    "wheel.spin_acc": (-1.0e4, 1.0e4),  # rad/s2: a wheel locked from 100 rad/s in 10 ms
    "chassis.heave.z": (-1.0, 1.0),  # m: beyond any suspension's travel, as road.z
    "chassis.heave.v": (-20.0, 20.0),  # m/s: the speed of a 20 m free fall
    "chassis.heave.a": (-1000.0, 1000.0),  # m/s2: 100 g, a crash pulse
    "tyre.Fx": (-2.0e5, 2.0e5),  # N: 20 t, ten times a heavy corner's load
    "tyre.Fy": (-2.0e5, 2.0e5),  # N: as tyre.Fx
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


def variables(model, core_inputs):
    """All FMU variables of `model`, in value-reference order; names must not collide."""
    result = parameters(model) + inputs(core_inputs) + outputs(model)
    seen = set()
    for var in result:
        if var.name in seen:
            raise ValueError(f"{model.source_file}: FMU variable {var.name!r} would be defined twice: "
                             "rename the joint, force element or body that makes it")
        seen.add(var.name)
    return result


def inputs(core_inputs):
    result = []
    for name, key in INPUTS.items():
        unit, text = core_inputs[key]
        # The core writes its units as the FMU does ("m/s2", "rad/s2").
        lo, hi = INPUT_RANGES[name]
        result.append(FmuVariable(name, "input", "continuous", unit, text[0].upper() + text[1:],
                                  start=0.0, min=lo, max=hi))
    return result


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
                     "internal steps no longer than this", start=1e-3, initial="exact", min=1e-6, max=1e-2)]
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
    all_inputs = tuple(INPUTS)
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
    for c in "xyz":
        out.append(FmuVariable(f"chassis.force.{c}", "output", "continuous", "N",
                               f"{c.upper()} resultant force of the corner (joints, springs, dampers) "
                               f"on the chassis, {AXES}", depends_on=all_inputs))
    for c in "xyz":
        out.append(FmuVariable(f"chassis.moment.{c}", "output", "continuous", "N.m",
                               f"{c.upper()} resultant moment of the corner on the chassis about the "
                               f"chassis-frame origin ({model.origin or 'see model file'}), {AXES}",
                               depends_on=all_inputs))
    state_only = ()
    out += [
        FmuVariable("travel", "output", "continuous", "m", "wheel travel: wheel-centre Z relative to "
                    f"design, chassis frame (positive bump); the tables reach {model.travel[0]:+.6g} "
                    f"to {model.travel[1]:+.6g} m", depends_on=state_only),
        FmuVariable("travel_rate", "output", "continuous", "m/s", "rate of wheel travel", depends_on=state_only),
        FmuVariable("travel_acc", "output", "continuous", "m/s2", "acceleration of wheel travel",
                    depends_on=all_inputs),
        FmuVariable("wheel_centre.x", "output", "continuous", "m", "wheel-centre X, chassis frame",
                    depends_on=state_only),
        FmuVariable("wheel_centre.y", "output", "continuous", "m", "wheel-centre Y, chassis frame",
                    depends_on=state_only),
        FmuVariable("wheel_centre.z", "output", "continuous", "m", "wheel-centre Z, chassis frame",
                    depends_on=state_only),
        FmuVariable("camber", "output", "continuous", "rad", "camber angle (positive: wheel top "
                    "leaning outboard)", display_unit="deg", depends_on=state_only),
        FmuVariable("toe", "output", "continuous", "rad", "toe angle (positive: toe-in, wheel front "
                    "pointing inboard)", display_unit="deg", depends_on=state_only),
        FmuVariable("tyre.force.z", "output", "continuous", "N", "vertical tyre force from the road "
                    "on the wheel (>= 0: lifts off)", depends_on=all_inputs),
        FmuVariable("tyre.deflection", "output", "continuous", "m", "tyre penetration into the road "
                    "(negative: in the air)", depends_on=("road.z", "chassis.heave.z")),
    ]
    for name in model.springs:
        out += [FmuVariable(f"{name}.force", "output", "continuous", "N",
                            f"force of spring element '{name}' incl. stops (positive pushing its ends apart)",
                            depends_on=state_only),
                FmuVariable(f"{name}.length", "output", "continuous", "m", f"length of spring element '{name}'",
                            depends_on=state_only),
                FmuVariable(f"{name}.motion_ratio", "output", "continuous", "1",
                            f"motion ratio of spring element '{name}': its compression per unit wheel travel", depends_on=state_only)]
    for name in model.dampers:
        out += [FmuVariable(f"{name}.force", "output", "continuous", "N",
                            f"force of damper element '{name}' (positive pushing its ends apart)", depends_on=state_only),
                FmuVariable(f"{name}.length", "output", "continuous", "m", f"length of damper element '{name}'",
                            depends_on=state_only),
                FmuVariable(f"{name}.velocity", "output", "continuous", "m/s",
                            f"extension rate of damper element '{name}'", depends_on=state_only)]
    return out
