"""The OpenSim side of an OpenSim plant: a process that owns the model and answers requests.

OpenSim's Python bindings carry their own CasADi library, of another version than fesknee's, and the
two cannot be loaded in one process (the second fails with undefined symbols). So the OpenSim model
lives in a child process started by :class:`~fesknee.simulation.opensim.plant.OpenSimPlant`
(``python -m fesknee.simulation.opensim.worker FD``), which imports OpenSim and numpy only, and talks
over a local socket pair (pickled requests, :mod:`multiprocessing.connection`).

The requests are pure functions of their arguments: the plant's state travels as OpenSim's state
vector y (joint angles and speeds, activations, fibre lengths) and time; the worker rebuilds a
``SimTK::State`` from the model's initial state (every discrete variable fixed by the model and the
locks) with ``setY``, integrates, and answers with the new y. Nothing about a run stays here between
requests but the model's default controls, which every request that integrates sets first.
"""

from __future__ import annotations

import math
import sys
import traceback
from collections.abc import Sequence
from typing import Any

import numpy as np

ROTATIONAL, TRANSLATIONAL = 1, 2  # OpenSim's Coordinate.MotionType
TORQUE_ACTUATOR = "fesknee_external_torque"
CHANNELS = ("quadriceps", "hamstrings")
_STATIONS = ((0.0, 0.0, 0.0), (0.3, 0.2, 0.1))  # body-fixed points: a body that moves moves one of them
_H = 1e-5  # finite-difference step in the knee angle [rad]


class ModelError(ValueError):
    """The model does not fit the subject file (the message names the file and the field)."""


def _osim() -> Any:
    import opensim

    opensim.Logger.setLevelString("error")  # missing geometry meshes are warnings: nothing a plant needs
    return opensim


def _vec3(v: Any) -> np.ndarray:
    return np.array([v.get(0), v.get(1), v.get(2)])


class Server:
    """One model, built from a subject's spec (a dict of the ``[opensim]`` fields and ``where``)."""

    def __init__(self, spec: dict[str, Any], prescribe: tuple[float, float, float] | None = None):
        """``prescribe`` = (theta0, omega, move_start): the knee driven at a constant speed as a dynamometer's
        motor drives it, theta = theta0 + omega (t - move_start) [rad, rad/s, s] (an isokinetic test)."""
        osim = self.osim = _osim()
        self.spec = spec
        self.where = spec["where"]
        self.sign = float(spec["flexion_sign"])
        self.q_ext = math.radians(spec["extension_deg"])
        path = spec["model_path"]
        try:
            model = osim.Model(path)
        except Exception as exc:  # OpenSim's own exception types
            raise ModelError(f"{self.where}: field 'opensim.model': OpenSim cannot read {path}: {exc}") from None
        self.model = model
        self.model_name = spec["model_name"]
        self._check_and_lock()
        self._scale()
        act = osim.CoordinateActuator(spec["knee"])
        act.setName(TORQUE_ACTUATOR)
        act.setOptimalForce(1.0)
        act.setMinControl(-math.inf)
        act.setMaxControl(math.inf)
        model.addForce(act)
        # a clamped coordinate's setValue silently clips to its range; forward dynamics never clamps: unclamp
        # it in this copy, so that a state is where it is asked to be (the range is checked where it matters)
        model.getCoordinateSet().get(spec["knee"]).set_clamped(False)
        if prescribe is not None:  # q(t) = q0 + omega (t - move_start): a constant speed, no kink to step over
            th0, om, start = prescribe
            q0 = self.q_ext + self.sign * th0
            knee = model.getCoordinateSet().get(spec["knee"])
            knee.setPrescribedFunction(osim.LinearFunction(self.sign * om, q0 - self.sign * om * start))
            knee.setDefaultIsPrescribed(True)
        self.state0 = model.initSystem()
        self.knee = model.getCoordinateSet().get(spec["knee"])
        acts = model.getActuators()
        names = [acts.get(i).getName() for i in range(acts.getSize())]
        self.group_index = tuple([names.index(m) for m in spec[g]] for g in CHANNELS)
        self.torque_index = names.index(TORQUE_ACTUATOR)
        self.n_controls = model.getNumControls()
        self.groups = tuple([model.getMuscles().get(m) for m in spec[g]] for g in CHANNELS)
        self.manager = osim.Manager(model)
        self.manager.setWriteToStorage(False)
        self.manager.setPerformAnalyses(False)
        self.manager.setRecordStatesTrajectory(False)
        self.manager.setIntegratorAccuracy(float(spec["accuracy"]))
        if prescribe is None:  # a prescribed knee has no moment arm to check (the main model has been)
            self._check_directions()

    # -- construction -----------------------------------------------------------------------------

    def _coords(self) -> list[str]:
        cs = self.model.getCoordinateSet()
        return [cs.get(i).getName() for i in range(cs.getSize())]

    def _check_and_lock(self) -> None:
        osim, spec, where, model = self.osim, self.spec, self.where, self.model
        cs = model.getCoordinateSet()
        coords = self._coords()
        knee_name = spec["knee"]
        if knee_name not in coords:
            raise ModelError(
                f"{where}: field 'opensim.knee': the model {self.model_name} has no coordinate '{knee_name}' "
                f"(its coordinates: {', '.join(coords)})"
            )
        knee = cs.get(knee_name)
        if knee.getMotionType() != ROTATIONAL:
            raise ModelError(f"{where}: field 'opensim.knee': coordinate '{knee_name}' is not rotational")
        if knee.getDefaultLocked() or knee.get_prescribed():
            how = "locked" if knee.getDefaultLocked() else "prescribed"
            raise ModelError(
                f"{where}: field 'opensim.knee': coordinate '{knee_name}' is {how} in {self.model_name}: the "
                "plant's knee must move (unlock it in the model)"
            )
        muscles = model.getMuscles()
        muscle_names = [muscles.get(i).getName() for i in range(muscles.getSize())]
        for group in CHANNELS:
            missing = [m for m in spec[group] if m not in muscle_names]
            if missing:
                raise ModelError(
                    f"{where}: field 'opensim.{group}': the model {self.model_name} has no muscle "
                    f"{', '.join(repr(m) for m in missing)} (its muscles: {', '.join(muscle_names) or 'none'})"
                )
        coupled = set()
        constraints = model.getConstraintSet()
        for i in range(constraints.getSize()):
            cc = osim.CoordinateCouplerConstraint.safeDownCast(constraints.get(i))
            if cc is None:
                continue
            ind = cc.getIndependentCoordinateNames()
            if [ind.get(j) for j in range(ind.getSize())] == [knee_name]:
                coupled.add(cc.getDependentCoordinateName())
        self.coupled = sorted(coupled)
        for field, kind, unit in (("locked_deg", ROTATIONAL, "deg"), ("locked_m", TRANSLATIONAL, "m")):
            for name, value in spec[field].items():
                if name not in coords:
                    raise ModelError(
                        f"{where}: field 'opensim.{field}.{name}': the model has no coordinate '{name}' "
                        f"(its coordinates: {', '.join(coords)})"
                    )
                c = cs.get(name)
                if name in coupled:
                    raise ModelError(
                        f"{where}: field 'opensim.{field}.{name}': '{name}' follows the knee (a coupler "
                        "constraint): it cannot be locked"
                    )
                if c.getMotionType() != kind:
                    other = "locked_m" if kind == ROTATIONAL else "locked_deg"
                    what = "rotational" if kind == ROTATIONAL else "translational"
                    raise ModelError(
                        f"{where}: field 'opensim.{field}.{name}': '{name}' is not {what}: put it in [opensim.{other}]"
                    )
                v = math.radians(value) if kind == ROTATIONAL else float(value)
                lo, hi = c.getRangeMin(), c.getRangeMax()
                if not lo - 1e-12 <= v <= hi + 1e-12:
                    conv = math.degrees if kind == ROTATIONAL else float
                    raise ModelError(
                        f"{where}: field 'opensim.{field}.{name}': {value:g} {unit} is outside the coordinate's "
                        f"range (allowed: {conv(lo):.4g} <= value <= {conv(hi):.4g} {unit})"
                    )
                c.setDefaultValue(v)
                c.setDefaultLocked(True)
        free = [
            n
            for n in coords
            if n != knee_name
            and n not in coupled
            and not cs.get(n).getDefaultLocked()
            and not cs.get(n).get_prescribed()
        ]
        if free:
            raise ModelError(
                f"{where}: field 'opensim.locked_deg': coordinate(s) {', '.join(free)} of {self.model_name} are "
                "free: a knee plant has one degree of freedom -- lock every other coordinate in "
                "[opensim.locked_deg] (rotational) or [opensim.locked_m] (translational)"
            )

    def _carried_bodies(self) -> list[str]:
        """Bodies that move when the knee moves (every other coordinate locked): found by moving it."""
        model = self.model
        state = model.initSystem()
        knee = model.getCoordinateSet().get(self.spec["knee"])
        bodies = model.getBodySet()

        def positions(q: float) -> list[np.ndarray]:
            knee.setValue(state, q)
            model.realizePosition(state)
            return [
                np.concatenate(
                    [_vec3(bodies.get(i).findStationLocationInGround(state, self.osim.Vec3(*s))) for s in _STATIONS]
                )
                for i in range(bodies.getSize())
            ]

        mid = 0.5 * (knee.getRangeMin() + knee.getRangeMax())
        a, b = positions(mid - 0.1), positions(mid + 0.1)  # two stations per body: any motion shows
        return [bodies.get(i).getName() for i in range(bodies.getSize()) if np.linalg.norm(a[i] - b[i]) > 1e-9]

    def _scale(self) -> None:
        sc, model = self.spec["scale"], self.model
        for group in CHANNELS:
            for name in self.spec[group]:
                m = model.getMuscles().get(name)
                m.setMaxIsometricForce(m.getMaxIsometricForce() * sc[f"{group}_max_isometric_force"])
                m.setOptimalFiberLength(m.getOptimalFiberLength() * sc[f"{group}_optimal_fiber_length"])
                m.setTendonSlackLength(m.getTendonSlackLength() * sc[f"{group}_tendon_slack_length"])
        self.carried = self._carried_bodies()
        f = sc["shank_mass"]
        if f != 1.0:
            bodies = model.getBodySet()
            for name in self.carried:
                b = bodies.get(name)
                b.setMass(b.getMass() * f)
                inertia = b.getInertia()
                mom, prod = inertia.getMoments(), inertia.getProducts()
                b.setInertia(
                    self.osim.Inertia(*(mom.get(i) * f for i in range(3)), *(prod.get(i) * f for i in range(3)))
                )

    def _check_directions(self) -> None:
        """Refuse a group whose muscle turns the knee the other way (at 45 deg of flexion)."""
        st = self._state_at(math.radians(45.0))
        for group, muscles, want in zip(CHANNELS, self.groups, (-1.0, 1.0), strict=True):
            for m in muscles:
                arm = self.sign * m.computeMomentArm(st, self.knee)  # > 0: flexes
                if not arm * want > 1e-4:
                    does = "does not cross the knee" if abs(arm) <= 1e-4 else ("flexes" if arm > 0 else "extends")
                    raise ModelError(
                        f"{self.where}: field 'opensim.{group}': muscle '{m.getName()}' {does} at 45 deg "
                        f"(moment arm {abs(arm) * 1000:.1f} mm about '{self.spec['knee']}'); the {group} must "
                        f"{'extend' if want < 0 else 'flex'} it"
                    )

    # -- angles and states -----------------------------------------------------------------------

    def to_q(self, theta: float) -> float:
        return self.q_ext + self.sign * float(theta)

    def to_theta(self, q: float) -> float:
        return self.sign * (float(q) - self.q_ext)

    def theta_range_deg(self) -> tuple[float, float]:
        a, b = (math.degrees(self.to_theta(q)) for q in (self.knee.getRangeMin(), self.knee.getRangeMax()))
        return (min(a, b), max(a, b))

    def _state_at(self, theta: float, omega: float = 0.0, t: float = 0.0, check: bool = True) -> Any:
        """The state at ``theta`` [rad] moving at ``omega``; ``check``: refuse an angle outside the knee
        coordinate's range (the model's plausible range: a start there is refused; a dynamometer's imposed
        motion, ``check=False``, may pass it -- forward dynamics has no such stop)."""
        lo, hi = self.theta_range_deg()
        deg = math.degrees(theta)
        if check and not lo - 1e-9 <= deg <= hi + 1e-9:
            raise ModelError(
                f"{self.where}: knee angle {deg:.1f} deg is outside the range of '{self.spec['knee']}' in "
                f"{self.model_name} (allowed: {lo:.4g} <= theta <= {hi:.4g} deg)"
            )
        st = self.osim.State(self.state0)
        st.setTime(float(t))
        self.knee.setValue(st, self.to_q(theta))  # assembles the coupled coordinates
        self.knee.setSpeedValue(st, self.sign * float(omega))
        self.model.realizeVelocity(st)
        return st

    def _from_y(self, t: float, y: np.ndarray) -> Any:
        st = self.osim.State(self.state0)
        st.setTime(float(t))
        st.setY(self.osim.Vector(list(map(float, y))))
        return st

    def _out(self, st: Any) -> tuple[float, np.ndarray, np.ndarray]:
        self.model.realizeDynamics(st)
        x = np.empty(6)
        for g, muscles in enumerate(self.groups):
            x[g] = sum(m.getFiberStiffnessAlongTendon(st) for m in muscles)
            x[2 + g] = sum(m.getActiveFiberForceAlongTendon(st) for m in muscles)
        x[4] = self.to_theta(self.knee.getValue(st))
        x[5] = self.sign * self.knee.getSpeedValue(st)
        y = st.getY()
        return float(st.getTime()), np.array([y.get(i) for i in range(y.size())]), x

    def _controls(self, excitations: Sequence[float], tau_ext: float) -> None:
        u = self.osim.Vector(self.n_controls, 0.0)
        for idx, e in zip(self.group_index, excitations, strict=True):
            for i in idx:
                u.set(i, float(e))
        u.set(self.torque_index, self.sign * float(tau_ext))  # positive tau_ext flexes
        self.model.setDefaultControls(u)

    # -- requests --------------------------------------------------------------------------------

    def info(self) -> dict[str, Any]:
        """What the plant needs to know of the model."""
        return {
            "theta_range_deg": self.theta_range_deg(),
            "max_force": tuple(float(sum(m.getMaxIsometricForce() for m in ms)) for ms in self.groups),
            "coupled": list(self.coupled),
            "carried_bodies": list(self.carried),
            "ny": int(self.state0.getNY()),
        }

    def initial(self, theta: float, omega: float, t: float) -> tuple[float, np.ndarray, np.ndarray]:
        """The knee at ``theta`` moving at ``omega``, every muscle at its activation floor, in equilibrium."""
        self._controls((0.0, 0.0), 0.0)
        st = self._state_at(theta, omega, t)
        muscles = self.model.getMuscles()
        for i in range(muscles.getSize()):
            muscles.get(i).setActivation(st, 0.0)  # OpenSim clamps it to the muscle's own floor
        self.model.equilibrateMuscles(st)
        return self._out(st)

    def advance(
        self, t: float, y: np.ndarray, excitations: Sequence[float], tau_ext: float, t_next: float
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """Integrate from (t, y) to ``t_next`` with the excitations and torque held."""
        self._controls(excitations, tau_ext)
        self.manager.initialize(self._from_y(t, y))
        end = self.manager.integrate(float(t_next))
        if abs(end.getTime() - t_next) > 1e-9:
            raise RuntimeError(f"OpenSim stopped at t = {end.getTime():.6f} s before {t_next:.6f} s")
        return self._out(self.osim.State(end))

    # -- the model's own values ------------------------------------------------------------------

    def _slopes(self, theta: float) -> np.ndarray:
        """d q / d theta of every coordinate (the knee's sign, the coupled ones' slopes, 0 for the locked)."""
        cs = self.model.getCoordinateSet()
        a, b = (self._state_at(theta + d, check=False) for d in (-_H, _H))
        return np.array([(cs.get(i).getValue(b) - cs.get(i).getValue(a)) / (2 * _H) for i in range(cs.getSize())])

    def _moving(self, theta: float, omega: float) -> Any:
        """The state at ``theta`` with every coordinate moving as the knee at ``omega`` makes it."""
        st = self._state_at(theta)
        cs = self.model.getCoordinateSet()
        for i, s in enumerate(self._slopes(theta)):
            if s != 0.0:
                cs.get(i).setSpeedValue(st, float(s * omega))
        self.model.realizeVelocity(st)
        return st

    def _gravity_potential(self, theta: float) -> float:
        st = self._state_at(theta, check=False)  # a finite difference may step past the range's end
        g = _vec3(self.model.getGravity())
        bodies = self.model.getBodySet()
        pe = 0.0
        for name in self.carried:
            b = bodies.get(name)
            pe -= b.getMass() * float(g @ _vec3(b.findStationLocationInGround(st, b.getMassCenter())))
        return pe

    def _group_torque(self, theta: float, activation: float | None, groups: Sequence[int] = (0, 1)) -> float:
        """Knee torque of the groups' muscles [N m, flexion positive] at rest at ``theta``, every muscle at
        its floor except the groups' at ``activation`` (None: the floor), fibres in equilibrium."""
        st = self._state_at(theta)
        muscles = self.model.getMuscles()
        for i in range(muscles.getSize()):
            muscles.get(i).setActivation(st, 0.0)
        if activation is not None:
            for g in groups:
                for m in self.groups[g]:
                    m.setActivation(st, float(activation))
        self.model.equilibrateMuscles(st)
        self.model.realizeDynamics(st)
        return float(
            sum(
                self.sign * m.computeMomentArm(st, self.knee) * m.getTendonForce(st)
                for g in groups
                for m in self.groups[g]
            )
        )

    def facts(self, angles_deg: Sequence[float]) -> dict[str, Any]:
        """The model's own values at each angle: inertia about the knee (twice the kinetic energy at unit
        knee speed), gravity's torque (from the carried bodies' centres of mass), the groups' moment arms
        (positive: the group's own direction), the carried mass, the thigh's inclination, the static torque."""
        out: dict[str, Any] = {"angles_deg": [float(a) for a in angles_deg]}
        inertia: list[float] = []
        gravity: list[float] = []
        arms: dict[str, list[float]] = {m.getName(): [] for ms in self.groups for m in ms}
        for deg in angles_deg:
            th = math.radians(deg)
            inertia.append(2.0 * self.model.calcKineticEnergy(self._moving(th, 1.0)))
            gravity.append(-(self._gravity_potential(th + _H) - self._gravity_potential(th - _H)) / (2 * _H))
            st = self._state_at(th)
            for g, ms in enumerate(self.groups):
                for m in ms:  # quadriceps: extension positive; hamstrings: flexion positive
                    arms[m.getName()].append((1.0 if g else -1.0) * self.sign * m.computeMomentArm(st, self.knee))
        out["inertia"], out["gravity_torque"], out["moment_arms"] = inertia, gravity, arms
        out["max_isometric_force"] = {m.getName(): float(m.getMaxIsometricForce()) for ms in self.groups for m in ms}
        bodies = self.model.getBodySet()
        out["carried_mass"] = float(sum(bodies.get(n).getMass() for n in self.carried))
        out["thigh_inclination_deg"] = self._thigh_inclination_deg()
        return out

    def _thigh_inclination_deg(self) -> float:
        """The thigh below the horizontal [deg]: the line from the knee to the farthest joint down the shank
        (the ankle) at full extension (hip, knee and ankle in line), as markers on them would show it."""
        st = self._state_at(0.0)
        joint = self.knee.getJoint()
        knee_at = _vec3(joint.getChildFrame().getPositionInGround(st))
        shank = joint.getChildFrame().findBaseFrame().getName()
        joints = self.model.getJointSet()
        below = [
            _vec3(joints.get(i).getParentFrame().getPositionInGround(st)) - knee_at
            for i in range(joints.getSize())
            if joints.get(i).getParentFrame().findBaseFrame().getName() == shank
            and joints.get(i).getName() != joint.getName()
        ]
        if not below:
            raise ModelError(f"{self.where}: no joint below the knee's body '{shank}' to measure the thigh's line")
        d = max(below, key=lambda v: float(np.linalg.norm(v)))
        up = -_vec3(self.model.getGravity())
        up /= np.linalg.norm(up)
        return float(math.degrees(math.asin(float(np.clip(-float(d @ up) / np.linalg.norm(d), -1.0, 1.0)))))

    def static_torque(self, angles_deg: Sequence[float]) -> list[float]:
        """The torque that holds the relaxed knee still at each angle [N m, flexion positive]: minus the sum of
        gravity, every muscle at its activation floor (fibres in equilibrium) and every other force."""
        ids = self.osim.InverseDynamicsSolver(self.model)
        out = []
        for deg in angles_deg:
            th = math.radians(deg)
            slopes = self._slopes(th)
            st = self._state_at(th)
            muscles = self.model.getMuscles()
            for i in range(muscles.getSize()):
                muscles.get(i).setActivation(st, 0.0)
            self._controls((0.0, 0.0), 0.0)
            self.model.equilibrateMuscles(st)
            self.model.realizeDynamics(st)
            tau = ids.solve(st, self.osim.Vector(st.getNU(), 0.0))
            # the coordinates' mobilities in order (each coordinate here is one mobility: u = qdot)
            out.append(float(sum(s * tau.get(i) for i, s in enumerate(slopes))))
        return out

    def max_isometric_torque(self, group: int, angles_deg: Sequence[float], activation: float = 1.0) -> list[float]:
        """The group's active torque at ``activation`` (default full), fibres in equilibrium, at each angle
        [N m, the group's direction positive]: the torque at that activation minus at the floor."""
        sign = 1.0 if group else -1.0
        out = []
        for d in angles_deg:
            th = math.radians(d)
            out.append(sign * (self._group_torque(th, activation, (group,)) - self._group_torque(th, None, (group,))))
        return out

    def lengths(self, angles_deg: Sequence[float]) -> dict[str, list[float]]:
        """Each group muscle's musculotendon path length at each angle [m]."""
        out: dict[str, list[float]] = {m.getName(): [] for ms in self.groups for m in ms}
        for deg in angles_deg:
            st = self._state_at(math.radians(deg))
            for ms in self.groups:
                for m in ms:
                    out[m.getName()].append(float(m.getLength(st)))
        return out

    def clamped(self, theta: float, excitations: np.ndarray, dt: float) -> list[float]:
        """The knee locked at ``theta`` (a dynamometer), row k's excitations held over [k dt, (k + 1) dt]:
        the muscles' knee torque at each row's time, extension positive, its value at rest taken off."""
        st = self._state_at(theta)
        muscles = self.model.getMuscles()
        for i in range(muscles.getSize()):
            muscles.get(i).setActivation(st, 0.0)
        self._controls((0.0, 0.0), 0.0)
        self.model.equilibrateMuscles(st)
        self.knee.setLocked(st, True)
        all_muscles = [muscles.get(i) for i in range(muscles.getSize())]

        def torque(s: Any) -> float:  # every muscle: the dynamometer cannot tell them apart
            self.model.realizeDynamics(s)
            return float(-sum(self.sign * m.computeMomentArm(s, self.knee) * m.getTendonForce(s) for m in all_muscles))

        rest = torque(st)
        out = [0.0]
        for k in range(len(excitations) - 1):
            self._controls(excitations[k], 0.0)
            st.invalidateAllCacheAtOrAbove(self.osim.Stage(self.osim.Stage.Velocity))  # the controls changed
            self.manager.initialize(st)
            st = self.osim.State(self.manager.integrate((k + 1) * dt))
            out.append(torque(st) - rest)
        return out

    def clamped_response(
        self, theta0: float, omega: float, move_start: float, excitations: np.ndarray, dt: float
    ) -> dict[str, list[float]]:
        """The knee driven by a dynamometer (locked at ``theta0``, or moving at ``omega`` [rad/s] from
        ``move_start``), row k's excitations held over [k dt, (k + 1) dt]: each row's time, knee angle,
        each group's active fibre force along its tendons [N] and its knee torque [N m] (quadriceps in
        extension, hamstrings in flexion, as fesknee's dynamometer reports them)."""
        n = len(excitations) - 1
        k_move = int(round(move_start / dt)) if omega != 0.0 else n + 1
        st = self._state_at(theta0, check=False)
        muscles = self.model.getMuscles()
        for i in range(muscles.getSize()):
            muscles.get(i).setActivation(st, 0.0)
        self._controls((0.0, 0.0), 0.0)
        self.model.equilibrateMuscles(st)
        self.knee.setLocked(st, True)  # held still until the motion starts (all along, isometric)
        out: dict[str, list[float]] = {"time": [], "theta": [], "F_q": [], "F_h": [], "tau_q": [], "tau_h": []}

        def record(srv: Server, s: Any) -> None:
            srv.model.realizeDynamics(s)
            out["time"].append(float(s.getTime()))
            out["theta"].append(srv.to_theta(srv.knee.getValue(s)))
            for g, (fk, tk, sign) in enumerate((("F_q", "tau_q", -1.0), ("F_h", "tau_h", 1.0))):
                f = [m.getActiveFiberForceAlongTendon(s) for m in srv.groups[g]]
                arm = [sign * srv.sign * m.computeMomentArm(s, srv.knee) for m in srv.groups[g]]
                out[fk].append(float(sum(f)))
                out[tk].append(float(sum(a * x for a, x in zip(arm, f, strict=True))))

        srv: Server = self
        record(srv, st)
        for k in range(n):
            if k == k_move:  # the motor starts: the same muscles' states, the knee now driven at omega
                moving = Server(self.spec, (theta0, omega, move_start))
                st2 = moving._state_at(theta0, omega, float(st.getTime()), check=False)
                st2.setZ(st.getZ())
                srv, st = moving, st2
            srv._controls(excitations[k], 0.0)
            st.invalidateAllCacheAtOrAbove(self.osim.Stage(self.osim.Stage.Velocity))  # the controls changed
            srv.manager.initialize(st)
            st = self.osim.State(srv.manager.integrate((k + 1) * dt))
            record(srv, st)
        return out


def _serve(conn: Any) -> None:
    server: Server | None = None
    while True:
        try:
            request = conn.recv()
        except EOFError:
            return
        name, args = request
        try:
            if name == "build":
                server = Server(*args)
                reply: Any = server.info()
            elif server is None:
                raise RuntimeError("no model built")
            else:
                reply = getattr(server, name)(*args)
            conn.send(("ok", reply))
        except ModelError as exc:
            conn.send(("model", str(exc)))
        except Exception as exc:  # reported to the parent with its traceback, which re-raises it
            conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


def main(argv: list[str]) -> None:
    """Serve requests on the socket whose file descriptor is ``argv[0]``."""
    import socket
    from multiprocessing.connection import Connection

    sock = socket.socket(fileno=int(argv[0]))
    _serve(Connection(sock.detach()))


if __name__ == "__main__":
    main(sys.argv[1:])
