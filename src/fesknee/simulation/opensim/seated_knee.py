"""A small seated-knee OpenSim model built with the OpenSim API from published figures.

The thigh is fixed and horizontal (the seat), the knee a pin, the shank and the foot two bodies joined
by an ankle coordinate (to be locked), two Thelen-2003 muscles. Its knee coordinate ``knee_angle``
follows OpenSim's convention: 0 at full extension, negative in flexion (fesknee's flexion = -q);
hanging, the shank is at q = -90 deg. Sources:

- shank and foot: de Leva (1996), Table 4, the mean male (73.0 kg, 1.741 m): shank 4.33 % of body mass
  (3.161 kg), 434 mm knee to ankle, centre of mass at 44.59 %, sagittal radius of gyration 25.5 % of
  its length; foot 1.37 % (1.000 kg), 258.1 mm, radius of gyration 25.7 %; the foot's centre of mass
  is placed 60 mm in front of and 40 mm below the ankle (de Leva does not place it relative to the shank);
- ``vasti``: the three vasti of Delp et al. (1990) as one muscle: their summed maximal isometric force
  (1294 + 1365 + 1871 = 4530 N) with vastus intermedius's optimal fibre length 87 mm, tendon slack
  length 136 mm and pennation 3 deg; its path wraps a 40 mm cylinder at the knee (the patella's lever,
  a constant moment arm, cf. 40-50 mm in Buford et al. 1997);
- ``hamstrings``: the four hamstrings of Delp et al. (1990) as one muscle: 1030 + 328 + 717 + 804 =
  2879 N with biceps femoris long head's 109 mm, 341 mm and 0 deg; origin 450 mm behind the knee (the
  ischial tuberosity with the hip flexed 90 deg), insertion 30 mm behind and 50 mm below it (moment arm
  32-58 mm over 0-120 deg);
- the knee's viscosity 0.0838 N m s/rad (the chapter's Table 3, a healthy subject's pendulum test) and
  joint stops at -5 and 140 deg (assumed: 10 N m per degree past the stop).

Run as ``python -m fesknee.simulation.opensim.seated_knee OUT.osim`` (what :func:`write_seated_knee`
does: OpenSim is imported only in a process of its own, :mod:`.worker` says why).
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

__all__ = ["write_seated_knee", "SEATED_KNEE_TOML"]

SEATED_KNEE_TOML = """\
name = "seated-knee"
description = "A small seated knee built with the OpenSim API (fesknee.simulation.opensim.seated_knee)."

[opensim]
model = "{model}"
knee = "knee_angle"
flexion_sign = -1
quadriceps = ["vasti"]
hamstrings = ["hamstrings"]

[opensim.locked_deg]
ankle_angle = 0.0
"""
"""The OpenSim subject file of the model (``{model}``: the .osim's path relative to the file)."""


def _build(path: str) -> None:
    import opensim as osim

    osim.Logger.setLevelString("error")
    m = osim.Model()
    m.setName("seated_knee")
    m.setGravity(osim.Vec3(0, -9.80665, 0))
    ground = m.getGround()
    knee_height = 0.5
    shank_len, shank_mass = 0.434, 3.161
    shank_izz = shank_mass * (0.255 * shank_len) ** 2
    shank = osim.Body(
        "shank", shank_mass, osim.Vec3(0, -0.4459 * shank_len, 0), osim.Inertia(shank_izz, 0.1 * shank_izz, shank_izz)
    )
    m.addBody(shank)
    # at q = 0 the shank points forward (+x): the joint frame in the thigh is turned +90 deg about z
    knee = osim.PinJoint(
        "knee", ground, osim.Vec3(0, knee_height, 0), osim.Vec3(0, 0, math.pi / 2), shank, osim.Vec3(0), osim.Vec3(0)
    )
    m.addJoint(knee)
    q = knee.upd_coordinates(0)
    q.setName("knee_angle")
    q.setRangeMin(math.radians(-140.0))
    q.setRangeMax(math.radians(10.0))
    q.setDefaultValue(math.radians(-90.0))
    foot_mass, foot_len = 1.000, 0.2581
    foot_i = foot_mass * (0.257 * foot_len) ** 2
    foot = osim.Body("foot", foot_mass, osim.Vec3(0.06, -0.04, 0), osim.Inertia(0.25 * foot_i, foot_i, foot_i))
    m.addBody(foot)
    ankle = osim.PinJoint("ankle", shank, osim.Vec3(0, -shank_len, 0), osim.Vec3(0), foot, osim.Vec3(0), osim.Vec3(0))
    m.addJoint(ankle)
    ankle.upd_coordinates(0).setName("ankle_angle")
    cyl = osim.WrapCylinder()
    cyl.setName("patella_cylinder")
    cyl.set_radius(0.04)
    cyl.set_length(0.1)
    cyl.set_translation(osim.Vec3(0, knee_height, 0))
    cyl.set_xyz_body_rotation(osim.Vec3(0, 0, math.radians(45.0)))  # its +x side faces up and forward
    cyl.set_quadrant("+x")
    ground.addWrapObject(cyl)
    vasti = osim.Thelen2003Muscle("vasti", 4530.0, 0.087, 0.136, math.radians(3.0))
    vasti.addNewPathPoint("origin", ground, osim.Vec3(-0.10, knee_height + 0.035, 0))
    vasti.addNewPathPoint("insertion", shank, osim.Vec3(0.035, -0.08, 0))
    vasti.updGeometryPath().addPathWrap(cyl)
    m.addForce(vasti)
    ham = osim.Thelen2003Muscle("hamstrings", 2879.0, 0.109, 0.341, 0.0)
    ham.addNewPathPoint("origin", ground, osim.Vec3(-0.45, knee_height - 0.05, 0))
    ham.addNewPathPoint("insertion", shank, osim.Vec3(-0.03, -0.05, 0))
    m.addForce(ham)
    visc = osim.SpringGeneralizedForce("knee_angle")
    visc.setName("knee_viscosity")
    visc.setStiffness(0.0)
    visc.setViscosity(0.0838)
    m.addForce(visc)
    stops = osim.CoordinateLimitForce("knee_angle", 5.0, 10.0, -140.0, 10.0, 0.05, 2.0)
    stops.setName("knee_stops")
    m.addForce(stops)
    m.finalizeConnections()
    m.initSystem()
    m.printToXML(path)


def write_seated_knee(folder: str | Path) -> Path:
    """Write ``seated_knee.osim`` and its subject file ``seated_knee.toml`` into ``folder``; the TOML's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    osim_path = folder / "seated_knee.osim"
    done = subprocess.run(
        [sys.executable, "-m", "fesknee.simulation.opensim.seated_knee", str(osim_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0 or not osim_path.is_file():
        raise RuntimeError(f"building the seated knee failed: {done.stderr[-2000:]}")
    toml = folder / "seated_knee.toml"
    toml.write_text(SEATED_KNEE_TOML.format(model=osim_path.name))
    return toml


if __name__ == "__main__":
    _build(sys.argv[1])
