"""The FMU interface of a suspension model: every variable, its unit, meaning and dependencies.

One list serves the slave (which registers the variables in this order, so value references
are list positions) and the build (which writes the model description from it). It takes the
dynamics core as an argument so that the vendored copy inside an FMU uses its own core.
"""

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
        result.append(FmuVariable(name, "input", "continuous", unit, text[0].upper() + text[1:],
                                  start=0.0))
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
        p.append(FmuVariable(f"{name}.free_length", "parameter", "tunable", "m",
                             f"free length of spring element '{name}'", start=spring.free_length,
                             initial="exact", min=0.0))
        if spring.stiffness is not None:
            p.append(FmuVariable(f"{name}.stiffness", "parameter", "tunable", "N/m",
                                 f"rate of linear spring element '{name}'", start=spring.stiffness,
                                 initial="exact", min=0.0))
        else:
            p.append(FmuVariable(f"{name}.table_scale", "parameter", "tunable", "1",
                                 f"factor on the force table of spring element '{name}' (stops "
                                 "excluded)", start=spring.table_scale, initial="exact", min=0.0))
    for name, damper in model.dampers.items():
        for side in ("bump", "rebound"):
            value = getattr(damper, side)
            if not isinstance(value, tuple):
                p.append(FmuVariable(f"{name}.{side}", "parameter", "tunable", "N.s/m",
                                     f"{side} damping coefficient of damper element '{name}'", start=value,
                                     initial="exact", min=0.0))
    tyre = model.tyre
    p += [FmuVariable("tyre.stiffness", "parameter", "tunable", "N/m", "tyre vertical stiffness",
                      start=tyre.stiffness, initial="exact", min=0.0),
          FmuVariable("tyre.damping", "parameter", "tunable", "N.s/m", "tyre vertical damping",
                      start=tyre.damping, initial="exact", min=0.0)]
    for name, body in model.bodies.items():
        p.append(FmuVariable(f"{name}.mass", "parameter", "fixed", "kg", f"mass of body {name}",
                             start=body.mass, initial="exact", min=0.0))
    for name, xyz in model.points.items():
        for axis, value in zip("xyz", xyz):
            p.append(FmuVariable(f"hardpoints.{name}.{axis}", "parameter", "fixed", "m",
                                 f"hardpoint {name}, {axis.upper()} in the chassis frame at design",
                                 start=value, initial="exact"))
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
                    "design, chassis frame (positive bump); min and max are the reach of the tables",
                    min=model.travel[0], max=model.travel[1], depends_on=state_only),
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
                    "on the wheel (>= 0: lifts off)", min=0.0, depends_on=all_inputs),
        FmuVariable("tyre.deflection", "output", "continuous", "m", "tyre penetration into the road "
                    "(negative: in the air)", depends_on=("road.z", "chassis.heave.z")),
    ]
    for name in model.springs:
        out += [FmuVariable(f"{name}.force", "output", "continuous", "N",
                            f"force of spring element '{name}' incl. stops (positive pushing its ends apart)",
                            depends_on=state_only),
                FmuVariable(f"{name}.length", "output", "continuous", "m", f"length of spring element '{name}'",
                            min=0.0, depends_on=state_only),
                FmuVariable(f"{name}.motion_ratio", "output", "continuous", "1",
                            f"motion ratio of spring element '{name}': its compression per unit wheel travel", depends_on=state_only)]
    for name in model.dampers:
        out += [FmuVariable(f"{name}.force", "output", "continuous", "N",
                            f"force of damper element '{name}' (positive pushing its ends apart)", depends_on=state_only),
                FmuVariable(f"{name}.length", "output", "continuous", "m", f"length of damper element '{name}'",
                            min=0.0, depends_on=state_only),
                FmuVariable(f"{name}.velocity", "output", "continuous", "m/s",
                            f"extension rate of damper element '{name}'", depends_on=state_only)]
    return out
