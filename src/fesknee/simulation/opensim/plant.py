"""An OpenSim model as a fesknee plant: one knee, two stimulation channels, N = 1.

**Stimulation to excitation** (written once: :func:`excitation`). Each channel's command (current,
pulse width, frequency) recruits alpha = :func:`~fesknee.model.stimulation.recruitment` of the
``[opensim] stimulation`` subject's muscle, and a train at f Hz drives the fused activation
alpha g(f) (:func:`~fesknee.model.fatigue.fatigue_activation`, g the force-frequency gain of that
muscle's chemical input). Every muscle of the channel's group receives that value as its OpenSim
excitation, held over the period; OpenSim's activation dynamics (Thelen 2003: 10 ms up, 40 ms down,
floor 0.01) and contraction dynamics do the rest. Pulses are not resolved: the excitation is the
train's fused level (``docs/opensim.md``).

**One period** (:meth:`OpenSimPlant.advance`). The plant's state is an :class:`OpenSimState`: the
angle and rate in fesknee's convention and OpenSim's continuous state vector y (joint angles and
speeds, activations, fibre lengths), read-only. A step sends (t, y, the held excitations, the
external torque, the period's end) to the model's worker process (:mod:`.worker`), which rebuilds a
``SimTK::State`` from the model's initial state and y, sets the model's default controls to the
excitations (the model has no controller; OpenSim recomputes its controls from these at every stage
of every integrator step), integrates with OpenSim's Runge-Kutta-Merson integrator
(error-controlled, ``accuracy``) and answers with the new y: state in, state out, nothing of the run
kept anywhere else. A fixed-step integrator at the 10 ms period is unstable on the stiff tendons.

An external torque (positive flexes) reaches the knee through a coordinate actuator fesknee adds to
its in-memory copy of the model. What fesknee's plant has and this one has not -- fatigue, batches of
plants, the reference integrator -- is refused where it is asked for.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import tempfile
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from ...model.fatigue import force_frequency_gain
from ...model.params import Muscle, ParameterError
from ...model.stimulation import Stim, recruitment
from ..plant import ClampedResponse
from . import require
from .subject import OpenSimSubject, load_opensim_subject
from .worker import CHANNELS

__all__ = ["OpenSimState", "OpenSimPlant", "excitation", "load_opensim_plant"]


def excitation_array(commands: np.ndarray, muscle: Muscle) -> np.ndarray:
    """(...,) excitation of (..., 3) commands (mA, us, Hz) of one channel: min(1, alpha(I, PW)) g(f), the fused
    activation of the train (:func:`~fesknee.model.fatigue.fatigue_activation`: recruitment times the
    force-frequency gain of ``muscle``'s chemical input); 0 where the channel is off or not finite."""
    c = np.asarray(commands, dtype=float)
    flat = c.reshape(-1, 3)
    out = np.zeros(len(flat))
    on = np.isfinite(flat).all(axis=1) & (flat > 0).all(axis=1)
    if on.any():
        alpha = np.minimum(1.0, np.asarray(recruitment(flat[on, 0], flat[on, 1], muscle), dtype=float))
        freqs, where = np.unique(flat[on, 2], return_inverse=True)
        gain = np.array([force_frequency_gain(muscle, float(f)) for f in freqs])
        out[on] = alpha * gain[where]
    return out.reshape(c.shape[:-1])


def excitation(stim: Stim, muscle: Muscle) -> float:
    """Excitation in [0, 1] of a channel's muscles for one command (:func:`excitation_array`); 0 when off.

    >>> from fesknee.model.params import load_subject
    >>> q = load_subject("healthy").quadriceps
    >>> round(excitation(Stim(60.0, 300.0, 40.0), q), 3), excitation(Stim(0.0, 300.0, 40.0), q)
    (0.453, 0.0)
    """
    return float(excitation_array(np.array([stim.current, stim.pulse_width, stim.frequency], dtype=float), muscle))


@dataclass(frozen=True, eq=False)
class OpenSimState:
    """One plant state: time [s], fesknee's 6-vector ``x`` and OpenSim's state vector ``y`` (read-only).

    ``x`` is (K_q, K_h, F_q, F_h, theta, omega) as for fesknee's plant, with F the channel's summed active
    fibre force along the tendons [N] and K its summed fibre stiffness along the tendons [N/m]. ``y`` is
    OpenSim's continuous state (joint angles and speeds, activations, fibre lengths): with the model's
    fixed discrete variables it is the whole ``SimTK::State``.
    """

    t: float
    x: np.ndarray
    y: np.ndarray
    fitness: None = None


class OpenSimPlant:
    """An OpenSim subject's model as a plant (see the module docstring); pickled as its subject.

    The model lives in a worker process (:mod:`.worker`: OpenSim's bundled CasADi and fesknee's cannot
    share one); this object computes the excitations and holds nothing of a run.
    """

    fatigues = False

    def __init__(self, subject: OpenSimSubject):
        self.subject = subject
        self.name = subject.name
        stim = subject.stimulation_subject()
        self.stimulation = stim
        self.muscles: tuple[Muscle, Muscle] = (stim.quadriceps, stim.hamstrings)
        path = subject.model_path
        if not path.is_file():
            raise ParameterError(f"{subject.where()}: field 'opensim.model': no such file {path}")
        self._worker = _Worker()
        table = subject.opensim
        spec = {
            "where": subject.where(),
            "model_path": str(path),
            "model_name": path.name,
            "knee": table.knee,
            "flexion_sign": table.flexion_sign,
            "extension_deg": table.extension_deg,
            "quadriceps": list(table.quadriceps),
            "hamstrings": list(table.hamstrings),
            "locked_deg": dict(table.locked_deg),
            "locked_m": dict(table.locked_m),
            "accuracy": table.accuracy,
            "scale": table.scale.model_dump(),
        }
        info = self._worker.call("build", spec)
        lo, hi = info["theta_range_deg"]
        self.theta_range_deg: tuple[float, float] = (float(lo), float(hi))
        self.max_force: tuple[float, float] = (float(info["max_force"][0]), float(info["max_force"][1]))
        """(quadriceps, hamstrings) summed max isometric force of each group [N] (after ``scale``)."""
        self.coupled: tuple[str, ...] = tuple(info["coupled"])
        self.carried_bodies: tuple[str, ...] = tuple(info["carried_bodies"])

    def call(self, request: str, *args: Any) -> Any:
        """Send ``request`` to the model's worker (:class:`~.worker.Server`'s method of that name)."""
        return self._worker.call(request, *args)

    # -- the transition ---------------------------------------------------------------------------

    def _state(self, reply: tuple[float, np.ndarray, np.ndarray]) -> OpenSimState:
        t, y, x = reply
        y.setflags(write=False)
        x.setflags(write=False)
        return OpenSimState(float(t), x, y)

    def initial(self, theta: float, omega: float = 0.0, t: float = 0.0) -> OpenSimState:
        """The knee at ``theta`` [rad] moving at ``omega`` [rad/s], every muscle relaxed and in equilibrium."""
        return self._state(self.call("initial", float(theta), float(omega), float(t)))

    def excitations(self, command: np.ndarray) -> np.ndarray:
        """(..., 2) excitation of (quadriceps, hamstrings) for (..., 2, 3) commands (mA, us, Hz); a non-finite
        channel stimulates nothing (the envelope has turned it off before it gets here)."""
        c = np.asarray(command, dtype=float)
        return np.stack([excitation_array(c[..., i, :], m) for i, m in enumerate(self.muscles)], axis=-1)

    def alphas(self, stim: np.ndarray) -> np.ndarray:
        """(..., 2) recruitment of (..., 2, 3) commands (what fesknee records as ``alpha``); 0 where off."""
        c = np.asarray(stim, dtype=float)
        out = []
        for i, m in enumerate(self.muscles):
            ch = c[..., i, :]
            on = np.isfinite(ch).all(axis=-1) & (ch > 0).all(axis=-1)
            a = np.asarray(recruitment(np.where(on, ch[..., 0], 0.0), np.where(on, ch[..., 1], 0.0), m), dtype=float)
            out.append(np.where(on, a, 0.0))
        return np.stack(out, axis=-1)

    def advance(self, state: OpenSimState, command: np.ndarray, t_next: float, tau_ext: float = 0.0) -> OpenSimState:
        """The state at ``t_next`` [s] with ``command`` (2, 3) and ``tau_ext`` [N m, positive flexes] held."""
        if not t_next > state.t:
            raise ValueError(f"t_next ({t_next}) must be after the state's time ({state.t})")
        exc = self.excitations(command)
        return self._state(self.call("advance", state.t, state.y, exc, float(tau_ext), float(t_next)))

    # -- what the rest of fesknee asks of a plant -------------------------------------------------

    # -- experiments on the model (what a lab measures; :mod:`fesknee.identification.opensim`) -----

    def facts(self, angles_deg: Sequence[float]) -> dict[str, Any]:
        """The model's own values at each angle (:meth:`.worker.Server.facts`): inertia about the knee,
        gravity's torque, moment arms, carried mass, thigh inclination, max isometric forces."""
        out: dict[str, Any] = self.call("facts", [float(a) for a in angles_deg])
        return out

    def static_torque(self, angles_deg: Sequence[float]) -> np.ndarray:
        """The torque holding the relaxed knee still at each angle [N m, flexion positive] (a dynamometer
        weighing the leg: gravity and every passive force)."""
        return np.asarray(self.call("static_torque", [float(a) for a in angles_deg]), dtype=float)

    def max_isometric_torque(self, muscle: str, angles_deg: Sequence[float], activation: float = 1.0) -> np.ndarray:
        """The group's steady active knee torque at ``activation`` (default: full) at each angle [N m, its own
        direction]: fibres in equilibrium, the torque at the floor activation taken off."""
        args = (CHANNELS.index(muscle), [float(a) for a in angles_deg], float(activation))
        return np.asarray(self.call("max_isometric_torque", *args), dtype=float)

    def lengths(self, angles_deg: Sequence[float]) -> dict[str, np.ndarray]:
        """Each group muscle's musculotendon length at each angle [m]."""
        return {k: np.asarray(v) for k, v in self.call("lengths", [float(a) for a in angles_deg]).items()}

    def clamped(self, theta: float, commands: np.ndarray, dt: float) -> np.ndarray:
        """The knee locked at ``theta`` [rad], command row k (mA, us, Hz) held over [k dt, (k + 1) dt]: the
        muscles' knee torque at each row's time [N m, extension positive], the value at rest taken off."""
        exc = self.excitations(np.asarray(commands, dtype=float))
        return np.asarray(self.call("clamped", float(theta), exc, float(dt)), dtype=float)

    def rest_angle(self) -> float:
        """The relaxed knee's equilibrium [rad]: where the holding torque crosses zero, restoring (brentq)."""
        from scipy.optimize import brentq

        lo, hi = self.theta_range_deg
        grid = np.linspace(lo + 1.0, hi - 1.0, 27)
        tau = self.static_torque(list(grid))
        # holding torque h(theta) = -(applied): at a stable rest the applied torque falls through zero
        for a, b, ta, tb in zip(grid[:-1], grid[1:], tau[:-1], tau[1:], strict=True):
            if ta < 0 <= tb:
                root = brentq(lambda d: float(self.static_torque([d])[0]), a, b, xtol=1e-6)
                return float(np.radians(root))
        raise ValueError(f"{self.subject.where()}: the relaxed knee has no rest angle within {lo:g}-{hi:g} deg")

    def simulate_clamped(
        self,
        command: tuple[Stim, Stim] | Callable[[float], tuple[Stim, Stim]],
        duration: float,
        theta0: float,
        omega: float = 0.0,
        stim_end: float = math.inf,
        move_start: float = 0.0,
        sample: float = 1e-3,
        on: Callable[[float], bool] | None = None,
    ) -> ClampedResponse:
        """:func:`fesknee.simulation.plant.simulate_clamped` on the OpenSim leg (its arguments, the same
        response): the knee locked, or driven at ``omega`` from ``move_start``; each sample's command read at
        its start and held as the muscles' excitation over it. Pulses are not resolved: a single pulse (a
        command on for less than its period, ``stim_end``) excites at its recruitment alpha until
        ``stim_end`` -- what follows is OpenSim's activation dynamics, not a twitch."""
        if not duration > 0 or not sample > 0:
            raise ValueError(f"duration and sample must be > 0 s, got {duration}, {sample}")
        n = int(round(duration / sample))
        rows = np.zeros((n + 1, 2, 3))
        for k in range(n + 1):
            t = k * sample
            cmd = command(t) if callable(command) else command
            if t < stim_end - 1e-12 and (on is None or bool(on(t))):
                rows[k] = [(c.current, c.pulse_width, c.frequency) if c.on else (0.0, 0.0, 0.0) for c in cmd]
        exc = self.excitations(rows)
        alpha = self.alphas(rows)
        fixed = not callable(command)
        if not callable(command):  # a single pulse (on for less than its period): its recruitment, no fusion
            for c, stim in enumerate(command):
                if stim.on and stim_end < 1.0 / float(stim.frequency):
                    exc[:, c] = np.where(rows[:, c, 0] > 0, alpha[:, c], 0.0)
        got = self.call("clamped_response", float(theta0), float(omega), float(move_start), exc, float(sample))
        return ClampedResponse(
            np.asarray(got["time"]),
            np.asarray(got["theta"]),
            np.column_stack([got["F_q"], got["F_h"]]),
            np.column_stack([got["tau_q"], got["tau_h"]]),
            (float(alpha[0, 0]), float(alpha[0, 1])) if fixed else alpha,
            None,
        )

    @property
    def quadriceps(self) -> Muscle:
        """The quadriceps channel's stimulation interface (the stimulation subject's muscle)."""
        return self.muscles[0]

    @property
    def hamstrings(self) -> Muscle:
        """The hamstrings channel's stimulation interface (the stimulation subject's muscle)."""
        return self.muscles[1]

    @property
    def fatigue(self) -> None:
        """None: an OpenSim leg has no fatigue model."""
        return None

    def with_fatigue(self, on: bool | None) -> OpenSimPlant:
        """This plant (``on`` None or False); fatigue is refused: OpenSim's muscles have no fitness state."""
        if on:
            raise ParameterError(
                f"{self.subject.where()}: an OpenSim plant has no fatigue (its muscles keep no fitness state): a "
                "fatigue scenario cannot run on it"
            )
        return self

    def close(self) -> None:
        """Stop the worker process (also done when the plant is garbage-collected)."""
        self._worker.close()

    def __reduce__(self) -> tuple[type[OpenSimPlant], tuple[OpenSimSubject]]:
        return (OpenSimPlant, (self.subject,))

    def __repr__(self) -> str:
        return f"OpenSimPlant({self.name!r}, {self.subject.model_path.name})"


class _Worker:
    """The child process that owns the model, and the socket to it."""

    def __init__(self) -> None:
        require()  # refuse early, with the install hint, when the bindings are absent
        parent, child = socket.socketpair()
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 (closed by the finalizer, with the process)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "fesknee.simulation.opensim.worker", str(child.fileno())],
            pass_fds=(child.fileno(),),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=self._log,
        )
        child.close()
        self._conn = Connection(parent.detach())
        self._finalizer = weakref.finalize(self, _stop, self._proc, self._conn, self._log)

    def call(self, request: str, *args: Any) -> Any:
        try:
            self._conn.send((request, args))
            kind, reply = self._conn.recv()
        except (EOFError, OSError, BrokenPipeError):
            self._proc.wait(timeout=10)
            self._log.seek(0)
            tail = self._log.read().decode("utf-8", "replace")[-2000:]
            raise RuntimeError(f"the OpenSim worker died (exit {self._proc.returncode}): {tail}") from None
        if kind == "ok":
            return reply
        if kind == "model":
            raise ParameterError(reply)
        raise RuntimeError(f"OpenSim worker: {reply}")

    def close(self) -> None:
        self._finalizer()


def _stop(proc: subprocess.Popen[bytes], conn: Connection, log: Any) -> None:
    conn.close()  # the worker ends at end of file
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    log.close()


def load_opensim_plant(path: str | Path) -> OpenSimPlant:
    """Build the plant of an OpenSim subject file."""
    return OpenSimPlant(load_opensim_subject(path))
