"""The vehicle as an SSP system: its components, connections and parameter values, and the
manoeuvres it is run through.

Components (10 FMU instances of 7 FMUs): the corners fl, fr, rl, rr (the front ones steered),
the chassis, one tyre per corner (tyre_fl … tyre_rr: one FMU, four instances whose parameters
pick the track and the start spin) and the driver.

Connections, once per communication step (output → input; every one is listed by
`connections`, and the .ssd states each with its causality):

    chassis  <c>.pos, roll/pitch/yaw, <c>.vel, <c>.acc, angvel, angacc  → corner c  chassis.*
    corner c chassis.force, chassis.moment                               → chassis   <c>.force/moment
    corner c wheel.pos, wheel.vel, wheel.axis, wheel.angvel              → tyre_c    wheel.*
    tyre_c   wheel_load.force/moment, wheel.spin, wheel.spin_acc         → corner c
    driver   steering.rack, rack_v, rack_a                               → fl, fr (one rack)
    driver   <c>.drive_torque, <c>.brake_torque                          → tyre_c    drive/brake.torque
    chassis  speed, yaw_rate, lateral_acc, longitudinal_acc              → driver

The algebraic loop (a corner's resultant depends on the chassis acceleration it is given) is
broken by the chassis's apparent-mass correction (vehicle.chassis): the chassis FMU gets the
corners' 6 x 6 apparent mass about its mass centre, solved by the build (statics), as its
`coupling.mass.m<i><j>` parameters. The tyre–corner loop has no direct feed-through: the wheel
state depends on the corner's state only.

The road is the tyres' (vehicle.road): every tyre carries the same road parameters and reads
its own track, so the rear wheels see the front's profile wheelbase/speed later.
"""

import math
from dataclasses import dataclass, field

from . import ssp
from .data import CORNERS

STEERED = ("fl", "fr")
XYZ = "xyz"


@dataclass(frozen=True)
class Manoeuvre:
    """One test drive: its name, what it is, how long, at what speed, and the parameters it
    gives the driver and the road (every tyre)."""

    name: str
    description: str
    stop_time: float  # s
    speed: float  # m/s at the start (and the driver's target unless the driver says otherwise)
    driver: dict = field(default_factory=dict)
    road: dict = field(default_factory=dict)
    offset: dict = field(default_factory=dict)  # added to the chassis's static start: "pos.z" (m), "pitch" (rad)
    corner: dict = field(default_factory=dict)  # parameter values for every corner (e.g. damper rates)


G = 9.80665
#: The manoeuvres of issue 9 (roads and driver settings: assumed where the issue is silent, as
#: written in each description).
MANOEUVRES = {
    "rest": Manoeuvre("rest", "2 s at rest on a level road", 2.0, 0.0,
                      {"manoeuvre": 0, "target.speed": 0.0, "drive.resistance": 0.0}),
    "bump": Manoeuvre("bump", "a 50 mm cosine bump, 1 m long (assumed), under the left wheels at "
                      "10 m/s; it starts 2 m ahead of the front wheels", 2.0, 10.0,
                      {"manoeuvre": 0, "target.speed": 10.0},
                      {"road.type": 1, "road.bump.height": 0.05, "road.bump.length": 1.0,
                       "road.bump.tracks": 1, "road.bump.start": 2.0}),
    "iso_c": Manoeuvre("iso_c", "an ISO 8608 class C random road at 20 m/s (seed 1, independent left "
                       "and right tracks), from 2 m ahead of the front wheels", 3.0, 20.0,
                       {"manoeuvre": 0, "target.speed": 20.0},
                       {"road.type": 2, "road.iso.class": 3, "road.iso.seed": 1, "road.iso.start": 2.0,
                        "road.iso.length": 200.0}),
    "braking": Manoeuvre("braking", "braking at 0.5 g from 20 m/s, from t = 0.5 s", 3.0, 20.0,
                         {"manoeuvre": 1, "target.speed": 20.0, "brake.start": 0.5,
                          "brake.decel": 0.5 * G}),
    "circle": Manoeuvre("circle", "a steady left circle at 0.3 g lateral and 15 m/s (radius 76 m)",
                        8.0, 15.0, {"manoeuvre": 2, "target.speed": 15.0,
                                    "circle.lateral_acc": 0.3 * G}),
    "step_steer": Manoeuvre("step_steer", "a step steer to the left at 15 m/s: the rack moves 8 mm in "
                            "0.2 s from t = 0.5 s", 3.0, 15.0,
                            {"manoeuvre": 3, "target.speed": 15.0, "step.start": 0.5,
                             "step.rack": -0.008, "step.duration": 0.2}),
}


def ride_release(name, dz=0.0, dpitch=0.0, stop_time=3.0, speed=20.0, damped=True):
    """A free ride vibration: the chassis released from its static pose moved by dz (m) and
    dpitch (rad), the wheels where they rest (for the ride-frequency checks), driving at `speed`.
    Rolling, not at rest: a tyre at rest sticks to the road (its tread is a spring, TMeasy's
    standstill model), and the contact patches, which move sideways and fore-aft with travel
    (0.38 and 0.20 m/m at the HMMWV front), would add their tread stiffness to the ride rate.
    `damped` False: the dampers off (their rates 0), for the undamped natural frequencies."""
    return Manoeuvre(name, f"the chassis released at {speed:g} m/s {dz * 1e3:+.1f} mm and "
                     f"{dpitch * 1e3:+.2f} mrad off its static pose" + ("" if damped else ", dampers off"),
                     stop_time, speed, {"manoeuvre": 0, "target.speed": speed},
                     offset={"pos.z": dz, "pitch": dpitch},
                     corner={} if damped else {"damper.bump": 0.0, "damper.rebound": 0.0})


def _each(prefix, names=XYZ):
    return [f"{prefix}.{c}" for c in names]


def connections():
    """Every connection of the vehicle (ssp.Connection), in a fixed order."""
    out = []

    def link(a, va, b, vb):
        out.append(ssp.Connection(a, va, b, vb))

    for c in CORNERS:
        tyre = f"tyre_{c}"
        for v in ("pos", "vel", "acc"):
            for x in XYZ:
                link("chassis", f"{c}.{v}.{x}", c, f"chassis.{v}.{x}")
        for angle in ("roll", "pitch", "yaw"):
            link("chassis", angle, c, f"chassis.{angle}")
        for v in ("angvel", "angacc"):
            for x in XYZ:
                link("chassis", f"{v}.{x}", c, f"chassis.{v}.{x}")
        for v in ("force", "moment"):
            for x in XYZ:
                link(c, f"chassis.{v}.{x}", "chassis", f"{c}.{v}.{x}")
        for v in ("pos", "vel", "axis", "angvel"):
            for x in XYZ:
                link(c, f"wheel.{v}.{x}", tyre, f"wheel.{v}.{x}")
        for v in ("force", "moment"):
            for x in XYZ:
                link(tyre, f"wheel_load.{v}.{x}", c, f"wheel_load.{v}.{x}")
        link(tyre, "wheel.spin", c, "wheel.spin")
        link(tyre, "wheel.spin_acc", c, "wheel.spin_acc")
        link("driver", f"{c}.drive_torque", tyre, "drive.torque")
        link("driver", f"{c}.brake_torque", tyre, "brake.torque")
    for c in STEERED:
        for v in ("rack", "rack_v", "rack_a"):
            link("driver", f"steering.{v}", c, f"steering.{v}")
    for v in ("speed", "yaw_rate", "lateral_acc", "longitudinal_acc"):
        link("chassis", v, "driver", v)
    return out


def system(build, manoeuvre, step_size=1e-3, apparent_mass=True):
    """The ssp.System of the vehicle `build` (vehicle.build.VehicleBuild) for `manoeuvre`.
    `apparent_mass` False gives the chassis no coupling correction (the plain lagged loop: to
    measure what the correction does)."""
    st = build.statics
    v = manoeuvre.speed
    mass = st["apparent_mass"] if apparent_mass else [[0.0] * 6 for _ in range(6)]
    off = manoeuvre.offset
    pitch = st["pitch"] + off.get("pitch", 0.0)
    # the start velocity is horizontal in the world: (v, 0, 0) in chassis axes of a pitched chassis
    chassis = {"initial.pos.z": st["z"] + off.get("pos.z", 0.0), "initial.roll": st["roll"],
               "initial.pitch": pitch, "initial.vel.x": v * math.cos(pitch),
               "initial.vel.z": v * math.sin(pitch)}
    for i in range(6):
        for j in range(i, 6):
            chassis[f"coupling.mass.m{i}{j}"] = mass[i][j]
    components = [ssp.Component("chassis", build.fmus["chassis"], chassis)]
    for c in CORNERS:
        # a released chassis leaves the wheels where they rest: travel takes up its offset
        # there (body down at the corner, dz - x pitch < 0: bump, positive travel)
        x = build.vehicle.corners[c].mount[0]
        travel = st["travel"][c] - (off.get("pos.z", 0.0) - x * off.get("pitch", 0.0))
        components.append(ssp.Component(c, build.fmus[c], {
            "tyre.external": 1.0, "initial.equilibrium": 0.0, "initial.travel": travel,
            **{k: float(x) for k, x in manoeuvre.corner.items()}}))
    for c in CORNERS:
        tyre = {"road.track": 1.0 if c.endswith("l") else -1.0, "wheel.inertia": st["spin_inertia"][c],
                "initial.spin": v / st["rolling_radius"][c]}
        tyre.update(_road(manoeuvre.road, st))
        components.append(ssp.Component(f"tyre_{c}", build.fmus["tyre"], tyre))
    driver = {"vehicle.mass": st["total_mass"], "wheel.radius": st["rolling_radius"]["fl"],
              "wheelbase": build.vehicle.wheelbase, "steering.ratio": st["steering_ratio"],
              "brake.front_share": build.vehicle.brake_front_share,
              "drive.front_share": build.vehicle.drive_front_share,
              "drive.resistance": st["rolling_resistance"]}
    driver.update(manoeuvre.driver)
    components.append(ssp.Component("driver", build.fmus["driver"], {k: float(x) for k, x in driver.items()}))
    return ssp.System(f"{build.vehicle.name}_{manoeuvre.name}", components, connections(),
                      step_size=step_size, start_time=0.0, stop_time=manoeuvre.stop_time,
                      description=f"{build.vehicle.description}. Manoeuvre: {manoeuvre.description}. "
                      f"Fixed communication step {step_size * 1e3:g} ms; every connection output → "
                      "input, exchanged once per step.")


def _road(road, statics):
    """The road parameters, with positions measured from the front wheels at the start."""
    out = {k: float(x) for k, x in road.items()}
    for key in ("road.bump.start", "road.iso.start"):
        if key in out:
            out[key] += statics["front_wheel_x"]
    return out
