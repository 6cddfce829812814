"""Real-time benchmarks of fesknee, measured against do-mpc in the same run; writes ``BENCHMARKS.md``.

Run with ``python benchmarks/run.py`` (``--quick`` for a short smoke run).
Needs the ``bench`` extra (do-mpc); without it the do-mpc rows are skipped.

Sections written between markers in ``BENCHMARKS.md`` (other sections kept):

- ``realtime-controllers``: per-step time (median, p99, max) of ``mpc``
  (DAQP and OSQP), ``pp``, ``pp-classic``, ``nmpc`` and do-mpc's NMPC on the same
  reduced model, horizon, weights and bounds, closed loop on ``mpc-steps``
  (full-model plant, healthy subject), with the tracking of each; ratios to do-mpc;
- ``realtime-batched``: batched controller steps, time per plant against N;
- ``scale-loop`` and ``scale-sweeps`` (``benchmarks/bench_scale.py``): one closed-loop run per
  controller and 1,000-run Monte-Carlo sweeps (local processes and Dask), beside the previous path
  (fesknee before the batched loop) measured in the same run; time against N;
- ``bench_fatigue`` (``benchmarks/bench_fatigue.py``, ``--only fatigue``): the 30-minute ``session``
  (fatigue simulated, paraplegic1) per controller: wall and CPU time, simulated s per wall s.

Every timed process runs with single-threaded BLAS (``threadpoolctl`` and ``OPENBLAS_NUM_THREADS=1``).
Every figure is from this run on this machine; the machine is shared, so the
ratios (measured side by side) are the figures to compare, not lone times.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # single-threaded BLAS for everything timed (and below)
os.environ.setdefault("OMP_NUM_THREADS", "1")

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

import sections  # noqa: E402

from fesknee.control.actuation import Actuation, alpha_to_stim  # noqa: E402
from fesknee.control.base import Observation  # noqa: E402
from fesknee.control.nmpc import NMPCWeights, discrete_model  # noqa: E402
from fesknee.control.nmpc import design as nmpc_design  # noqa: E402
from fesknee.control.registry import make_controller  # noqa: E402
from fesknee.model.knee import param_vector  # noqa: E402
from fesknee.model.params import load_subject  # noqa: E402
from fesknee.model.stimulation import OFF  # noqa: E402
from fesknee.simulation import integrate  # noqa: E402
from fesknee.simulation.metrics import tracking_metrics  # noqa: E402
from fesknee.simulation.simulate import simulate_closed_loop  # noqa: E402
from fesknee.studies.scenarios import load_scenario  # noqa: E402

OUT = ROOT / "BENCHMARKS.md"
NMPC_DEFAULT = "`nmpc` (RTI, default: Nu = 10, the chapter's Hu)"
NMPC_FULL = "`nmpc` (RTI, Nu = Hp = 30: the problem do-mpc solves)"


# -- helpers -------------------------------------------------------------------------------------
def fast_reference(sc):
    """The scenario's reference (rad) as a plain-Python function: the same values as
    ``Scenario.reference_deg`` without its numpy overhead (which would be timed as simulator time)."""
    steps = [(st.start, st.stop, float(np.radians(st.value_deg))) for st in sc.steps]
    default = float(np.radians(sc.reference_default_deg))

    def ref(t):
        value = default
        for a, b, v in steps:
            if a <= t < b:
                value = v
        return value

    for t in np.arange(0.0, sc.duration, 0.01):
        assert abs(ref(t) - np.radians(sc.reference_deg(t))) < 1e-12
    return ref


def write_section(name: str, body: str, path: Path = OUT) -> None:
    """The section ``name`` of ``BENCHMARKS.md`` (:func:`sections.write_section`)."""
    sections.write_section(name, body, path)


def stats_ms(v) -> dict:
    v = np.asarray(v, float)
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "max": float(np.max(v))}


def machine_line() -> str:
    la = os.getloadavg()
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, "
        f"CasADi {ca.__version__}, integrator backend `{integrate.backend()}`; "
        f"load average at the end {la[0]:.1f} / {la[1]:.1f} / {la[2]:.1f} (1 / 5 / 15 min)"
    )


class Timed:
    """Wraps a controller and logs the wall time of every whole ``step`` (``bench_step_ms``)."""

    def __init__(self, inner):
        self.inner, self.name = inner, inner.name

    def reset(self, obs):
        return self.inner.reset(obs)

    def step(self, state, obs):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        cmd, state, info = self.inner.step(state, obs)
        t1 = time.perf_counter()
        c1 = time.thread_time()
        info = dict(info)
        info["bench_step_ms"] = (t1 - t0) * 1e3
        info["bench_cpu_ms"] = (c1 - c0) * 1e3
        return cmd, state, info


def nmpc_breakdown(c, s, ref, duration) -> dict:
    """Median and p99 time [ms] of each part of an ``nmpc`` step: the three generated calls and the rest."""
    ws = c.workspace()
    fns = {"prepare": ws.prepare, "qp": ws.qp, "update": ws.update}
    acc = {k: [] for k in ("prepare", "qp", "update")}
    saved = {}
    for key in acc:
        b = fns[key]
        saved[key] = b.ev

        def timed(ev=b.ev, out=acc[key]):
            t0 = time.perf_counter()
            ev()
            out.append((time.perf_counter() - t0) * 1e3)

        b.ev = timed
    try:
        run = simulate_closed_loop(s, Timed(c), ref, duration, theta0=np.radians(90.0), safety="envelope")
    finally:
        for key in acc:
            fns[key].ev = saved[key]
    step = np.asarray(run.info["bench_step_ms"])
    parts = {k: np.asarray(v) for k, v in acc.items()}
    parts["python (state, copies, info)"] = step - sum(parts.values())
    out = {k: (float(np.median(v)), float(np.percentile(v, 99))) for k, v in parts.items()}
    out["cpu"] = (float(np.median(run.info["bench_cpu_ms"])), float(np.percentile(run.info["bench_cpu_ms"], 99)))
    out["wall"] = (float(np.median(step)), float(np.percentile(step, 99)))
    return out


# -- do-mpc's NMPC on the same problem ------------------------------------------------------------------------
class EKF:
    """The EKF of :mod:`fesknee.control.nmpc` (same model, noise and form), in plain numpy + CasADi."""

    def __init__(self, subject, weights: NMPCWeights, period, frequency=40.0, substeps=2):
        F = discrete_model(substeps, "resolved")
        xa, a = ca.SX.sym("xa", 5), ca.SX.sym("a")
        fa = ca.vertcat(F(xa[:4], a, xa[4], param_vector(subject), frequency, period), xa[4])
        self.f = ca.Function("ekf_f", [xa, a], [fa, ca.jacobian(fa, xa)])
        self.Q = np.diag(np.asarray(weights.ekf_sd) ** 2)
        self.R = weights.angle_sd**2

    def reset(self, theta, sd):
        P0 = np.diag([100.0, 50.0, np.radians(1.0), 0.2, 2.0]) ** 2 + np.diag(np.asarray(sd) ** 2)
        return np.array([0.0, 0.0, theta, 0.0, 0.0]), P0

    def correct(self, x, P, theta):
        S = P[2, 2] + self.R
        K = P[:, 2] / S
        x = x + K * (theta - x[2])
        P = P - np.outer(K, K) * S
        return x, 0.5 * (P + P.T)

    def predict(self, x, P, alpha):
        xn, Phi = self.f(x, alpha)
        xn, Phi = np.asarray(xn).ravel(), np.asarray(Phi)
        P = Phi @ P @ Phi.T + self.Q
        return xn, 0.5 * (P + P.T)


class DoMPCController:
    """do-mpc's NMPC (multiple shooting on the discrete model, IPOPT) with the EKF of ``nmpc``.

    Same prediction model (the reduced model, RK4 with 2 substeps over Ts), horizon,
    weights (terminal factor, rate penalty on alpha), input bounds and a single
    slack for the soft angle bounds (do-mpc penalises it linearly).
    """

    name = "do-mpc"

    def __init__(self, subject, horizon=30, period=0.01, weights=None, bounds_deg=(0.0, 90.0)):
        import do_mpc

        weights = weights or NMPCWeights()

        self.subject, self.weights, self.period = subject, weights, period
        self.ekf = EKF(subject, weights, period)
        F = discrete_model(2, "resolved")
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", (4, 1))
        alpha = model.set_variable("_u", "alpha")
        d = model.set_variable("_tvp", "d")
        ref = model.set_variable("_tvp", "ref")
        model.set_rhs("x", F(x, alpha, d, param_vector(subject), 40.0, period))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = horizon
        mpc.settings.t_step = period
        mpc.settings.n_robust = 0
        mpc.settings.store_full_solution = False
        mpc.settings.nl_cons_single_slack = True
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
        w = weights
        lterm = w.q_theta * (x[2] - ref) ** 2 + w.q_omega * x[3] ** 2
        mterm = w.q_theta * w.terminal_factor * (x[2] - ref) ** 2 + w.q_omega * x[3] ** 2
        mpc.set_objective(lterm=lterm, mterm=mterm)
        mpc.set_rterm(alpha=w.r_delta)
        mpc.bounds["lower", "_u", "alpha"] = 0.0
        mpc.bounds["upper", "_u", "alpha"] = 1.0
        lo, hi = np.radians(bounds_deg)
        mpc.set_nl_cons("theta_max", x[2], ub=hi, soft_constraint=True, penalty_term_cons=w.slack_linear)
        mpc.set_nl_cons("theta_min", -x[2], ub=-lo, soft_constraint=True, penalty_term_cons=w.slack_linear)
        self._tvp = {"d": 0.0, "ref": 0.0}
        tmpl = mpc.get_tvp_template()

        def tvp_fun(t_now):
            for k in range(horizon + 1):
                tmpl["_tvp", k, "d"] = self._tvp["d"]
                tmpl["_tvp", k, "ref"] = self._tvp["ref"]
            return tmpl

        mpc.set_tvp_fun(tvp_fun)
        mpc.setup()
        self.mpc = mpc
        self.actuation = Actuation(mode="pulse_width", current=60.0)

    def reset(self, obs):
        x, P = self.ekf.reset(obs.theta, self.weights.ekf_sd)
        self.mpc.reset_history()
        self.mpc.x0 = x[:4]
        self.mpc.u0 = np.zeros(1)
        self.mpc.set_initial_guess()
        return x, P

    def step(self, state, obs):
        t0 = time.perf_counter()
        x, P = self.ekf.correct(*state, obs.theta)
        self._tvp.update(d=float(x[4]), ref=float(obs.theta_ref))
        ts = time.perf_counter()
        u = self.mpc.make_step(x[:4].reshape(4, 1))
        solve = (time.perf_counter() - ts) * 1e3
        alpha = float(np.clip(np.asarray(u).ravel()[0], 0.0, 1.0))
        x, P = self.ekf.predict(x, P, alpha)
        ok = bool(self.mpc.solver_stats.get("success", True))
        info = {
            "alpha": alpha,
            "saturated": float(alpha >= 1 - 1e-9),
            "solve_time_ms": solve,
            "solver_ok": 1.0 if ok else 0.0,
            "step_time_ms": (time.perf_counter() - t0) * 1e3,
        }
        return (alpha_to_stim(alpha, self.subject.quadriceps, self.actuation), OFF), (x, P), info


# -- sections --------------------------------------------------------------------------------------------
def bench_controllers(quick: bool) -> tuple[str, dict]:
    s = load_subject("healthy")
    sc = load_scenario("mpc-steps")
    duration = 4.0 if quick else sc.duration
    ref = fast_reference(sc)
    entries = []
    entries.append(("`mpc` (linear MPC, condensed QP, DAQP: the default)", lambda: make_controller("mpc", s)))
    entries.append(('`mpc`, qp_solver="osqp"', lambda: make_controller("mpc", s, qp_solver="osqp")))
    entries.append(("`pp`", lambda: make_controller("pp", s)))
    entries.append(("`pp-classic`", lambda: make_controller("pp-classic", s)))
    entries.append((NMPC_DEFAULT, lambda: nmpc_design(s)))
    entries.append((NMPC_FULL, lambda: nmpc_design(s, control_horizon=30)))
    have_dompc = importlib.util.find_spec("do_mpc") is not None
    if have_dompc:
        with contextlib.suppress(AttributeError):
            ca.GlobalOptions.setNumpyMode(-1)  # do-mpc calls numpy on CasADi values: keep legacy, quietly
    if have_dompc:
        entries.append(("do-mpc NMPC (IPOPT, warm start)", lambda: DoMPCController(s)))
    results = {}
    for label, make in entries:
        t0 = time.perf_counter()
        c = make()
        t_design = time.perf_counter() - t0
        # one untimed warm-up step (first-call allocation of every solver)
        obs = Observation(0.0, np.radians(90), np.radians(90))
        c.step(c.reset(obs), obs)
        t0 = time.perf_counter()
        run = simulate_closed_loop(s, Timed(c), ref, duration, theta0=np.radians(sc.theta0_deg), safety="envelope")
        wall = time.perf_counter() - t0
        m = tracking_metrics(run)
        step = stats_ms(run.info["bench_step_ms"])
        cpu = stats_ms(run.info["bench_cpu_ms"])
        solve = stats_ms(run.info["solve_time_ms"]) if "solve_time_ms" in run.info else None
        fails = int(np.sum(run.info.get("solver_ok", np.ones(1)) != 1))
        results[label] = dict(
            step=step,
            solve=solve,
            rmse=m["rmse_deg"],
            settle=m["settling_time_s"],
            overshoot=m["overshoot_deg"],
            sse=m["steady_state_error_deg"],
            design=t_design,
            wall=wall,
            fails=fails,
            cpu=cpu,
        )
        print(
            f"  {label}: step median {step['median']:.3f} ms p99 {step['p99']:.3f} ms, rmse {m['rmse_deg']:.3f}",
            flush=True,
        )
    dompc = next((v for k, v in results.items() if k.startswith("do-mpc")), None)
    lines = [
        "## Controllers: per-step time and tracking on `mpc-steps`",
        "",
        f"Closed loop on the full-model plant (healthy subject, {duration:g} s, Ts = 10 ms, Hp = 30, "
        "alpha in [0, 1], theta in [0, 90] deg soft). Step = the whole controller step (estimator + "
        "linearisation + QP/NLP), timed by the benchmark around `step`; solve = the controller's own "
        "`solve_time_ms` (for `mpc` the QP update and solve only, for `nmpc` the whole step, for do-mpc "
        "`make_step`). "
        "`nmpc` and do-mpc share the model (reduced, RK4 2 substeps), weights (NMPCWeights defaults), "
        "bounds and EKF; do-mpc solves the NLP to convergence with IPOPT every sample, `nmpc` takes "
        "one Gauss-Newton SQP step (DAQP on the condensed QP).",
        "",
        "| controller | step median [ms] | step p99 [ms] | step max [ms] | CPU median / p99 [ms] | "
        "solve median [ms] | do-mpc median / this median | RMSE [deg] | settling [s] | overshoot [deg] | "
        "failed solves |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, r in results.items():
        ratio = f"{dompc['step']['median'] / r['step']['median']:.1f}x" if dompc else "n/a"
        solve = f"{r['solve']['median']:.3f}" if r["solve"] else "-"
        settle = ", ".join("-" if v is None else f"{v:.2f}" for v in r["settle"])
        lines.append(
            f"| {label} | {r['step']['median']:.3f} | {r['step']['p99']:.3f} | {r['step']['max']:.2f} | "
            f"{r['cpu']['median']:.3f} / {r['cpu']['p99']:.3f} | {solve} | {ratio} | {r['rmse']:.3f} | "
            f"{settle} | {r['overshoot']:.2f} | {r['fails']} |"
        )
    if not have_dompc:
        lines += ["", "do-mpc is not installed (`pip install do-mpc`, the `bench` extra): its rows are skipped."]
    tgt = []
    lm = next((v for k, v in results.items() if k.startswith("`mpc` (")), None)
    if lm:
        tgt.append(
            f"`mpc` median {1e3 * lm['step']['median']:.0f} us (target <= 50 us: "
            f"{'met' if lm['step']['median'] <= 0.05 else 'MISSED'}), p99 {1e3 * lm['step']['p99']:.0f} us "
            f"(target <= 200 us: {'met' if lm['step']['p99'] <= 0.2 else 'MISSED'})"
        )
    nm = results.get(NMPC_DEFAULT)
    if nm:
        tgt.append(
            f"`nmpc` median {nm['step']['median']:.3f} ms (target <= 0.1 ms: "
            f"{'met' if nm['step']['median'] <= 0.1 else 'MISSED by %.3f ms' % (nm['step']['median'] - 0.1)})"
        )
        if dompc:
            full = results.get(NMPC_FULL, nm)
            ratio = dompc["step"]["median"] / full["step"]["median"]
            tgt.append(f"`nmpc` on do-mpc's problem (Nu = 30) {ratio:.0f}x faster than do-mpc's median")
            tgt.append(
                f"its RMSE {full['rmse']:.3f} deg against do-mpc's {dompc['rmse']:.3f} deg "
                f"({'equal or better' if full['rmse'] <= dompc['rmse'] + 1e-3 else 'worse'})"
            )
    if tgt:
        lines += ["", "Targets: " + "; ".join(tgt) + "."]
    # QP solver of nmpc, by measurement
    from fesknee.control.nmpc import QP_SOLVERS

    qrows = []
    for qp in QP_SOLVERS:
        c = nmpc_design(s, qp_solver=qp)
        run = simulate_closed_loop(s, Timed(c), ref, duration, theta0=np.radians(sc.theta0_deg), safety="envelope")
        st = stats_ms(run.info["bench_step_ms"])
        qrows.append(
            f"| {qp} | {st['median']:.3f} | {st['p99']:.3f} | {tracking_metrics(run)['rmse_deg']:.3f} | "
            f"{int(np.sum(run.info['solver_ok'] != 1))} |"
        )
    lines += [
        "",
        "`nmpc` by QP solver (same run conditions):",
        "",
        "| qp_solver | step median [ms] | step p99 [ms] | RMSE [deg] | failed QPs |",
        "|---|---|---|---|---|",
        *qrows,
    ]
    bd = nmpc_breakdown(nmpc_design(s), s, ref, duration)
    lines += [
        "",
        "Where an `nmpc` step's time goes (median / p99 [ms], same run conditions): "
        + "; ".join(f"{k} {v[0]:.3f} / {v[1]:.3f}" for k, v in bd.items() if k not in ("cpu", "wall"))
        + f"; whole step wall {bd['wall'][0]:.3f} / {bd['wall'][1]:.3f}, CPU time of the thread "
        f"{bd['cpu'][0]:.3f} / {bd['cpu'][1]:.3f}. A p99 of wall time far above the CPU time's p99 is "
        "the thread waiting for a core (the machine is shared), not work the step does.",
    ]
    lines += [
        "",
        "Design (build + first compile or cache load) times [s]: "
        + ", ".join(f"{k.split(' ')[0]} {v['design']:.1f}" for k, v in results.items())
        + ".",
    ]
    return "\n".join(lines), results


_CPU: dict = {}


def _best_of(fn, repeat):
    """Best wall time of ``repeat`` runs; the CPU time of that run is left in ``_CPU["last"]``."""
    best, cpu = np.inf, np.inf
    for _ in range(repeat):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        w = time.perf_counter() - t0
        if w < best:
            best, cpu = w, time.process_time() - c0
    _CPU["last"] = cpu
    return best


def bench_batched(quick: bool) -> tuple[str, dict]:
    """Batched controller steps: time per plant against N, beside the scalar step of the same controller."""
    from fesknee.control.base import ObservationBatch, as_batch

    s = load_subject("healthy")
    Ns = [1, 10, 100] if quick else [1, 10, 100, 1000]
    reps = 20 if quick else 50
    names = [("mpc", {}), ("pp", {}), ("pp-classic", {}), ("nmpc", {})]
    rng = np.random.default_rng(0)
    lines = [
        "## Batched controller steps: time per plant against N",
        "",
        "`step_batch` of N controllers in lockstep (explicit batched state), at samples of the 90 -> 45 deg "
        "transient with a different measured angle per plant (best of 3 runs of "
        f"{reps} consecutive samples), beside N scalar `step` calls. `mpc`: vectorised estimator, target "
        "and QP data, the N QPs solved by DAQP in a loop (faster here than proxsuite's `solve_in_parallel`, "
        "`benchmarks/qp_batch.py`); `pp`, `pp-classic`: numpy over N; `nmpc`: the real-time iterations "
        "in a loop over the shared generated functions (faster than CasADi `map`, `docs/control-mpc-pp.md`).",
        "",
        "| controller | N | batched [us per plant per sample] | scalar steps [us per plant per sample] | ratio |",
        "|---|---|---|---|---|",
    ]
    res: dict = {}
    for name, opts in names:
        c = make_controller(name, s, **opts)
        batch = as_batch(c)
        for n in Ns:
            theta0 = np.radians(90.0 - 5.0 * rng.random(n))
            seq = [
                ObservationBatch(0.01 * k, theta0 - np.radians(0.3 * k), np.full(n, np.radians(45.0)), np.zeros(n))
                for k in range(reps)
            ]

            def run_batch(seq=seq, batch=batch):
                st = batch.reset_batch(seq[0])
                for o in seq:
                    _, st, _ = batch.step_batch(st, o)

            def run_scalar(seq=seq, c=c, n=n):
                sts = [c.reset(seq[0].item(i)) for i in range(n)]
                for o in seq:
                    for i in range(n):
                        _, sts[i], _ = c.step(sts[i], o.item(i))

            run_batch()  # warm-up (linearisations, solvers)
            tb = _best_of(run_batch, 3) / (reps * n) * 1e6
            ts = _best_of(run_scalar, 1 if n >= 1000 else 3) / (reps * n) * 1e6
            res[(name, n)] = (tb, ts)
            lines.append(f"| `{name}` | {n} | {tb:.1f} | {ts:.1f} | {ts / tb:.2f}x |")
            print(f"  batched {name} N={n}: {tb:.1f} us/plant (scalar {ts:.1f})", flush=True)
    # nmpc: CasADi map over N of the linearisation/condensing (prepare) against a loop of buffered calls
    ws = make_controller("nmpc", s).workspace()
    n = Ns[-1] if quick else 100
    fm = ws.prepare.f.map(n, "serial")
    args = [np.tile(a, (1, n)) for a in ws.prepare.args]
    fm(*args)
    t_map = _best_of(lambda: fm(*args), 3) / n * 1e6

    def loop(ev=ws.prepare.ev, n=n):
        for _ in range(n):
            ev()

    t_loop = _best_of(loop, 3) / n * 1e6
    res["nmpc prepare map"], res["nmpc prepare loop"] = t_map, t_loop
    lines += [
        "",
        f"`nmpc`'s `prepare` (EKF correction, linearisation, condensing) for N = {n}: CasADi `map` "
        f"{t_map:.1f} us per plant, a loop of buffered calls {t_loop:.1f} us per plant "
        f"({'the loop is kept' if t_loop <= t_map else 'map is faster: revisit step_batch'}).",
    ]
    return "\n".join(lines), res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (smoke test), figures not representative")
    ap.add_argument("--only", choices=["controllers", "batched", "loop", "sweeps", "fatigue"], action="append")
    args = ap.parse_args(argv)
    todo = args.only or ["controllers", "batched", "loop", "sweeps", "fatigue"]
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    import bench_fatigue
    import bench_scale
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # single-threaded BLAS in this process (child processes get OPENBLAS_NUM_THREADS=1)
    old = bench_scale.previous_path(n=12 if args.quick else 48) if {"loop", "sweeps"} & set(todo) else None
    for name, fn, section in [
        ("controllers", bench_controllers, "realtime-controllers"),
        ("batched", bench_batched, "realtime-batched"),
        ("loop", lambda q: bench_scale.bench_loop(q, old), "scale-loop"),
        ("sweeps", lambda q: bench_scale.bench_sweeps(q, old), "scale-sweeps"),
        ("fatigue", bench_fatigue.bench, "bench_fatigue"),
    ]:
        if name not in todo:
            continue
        print(f"[{name}]", flush=True)
        body, _ = fn(args.quick)
        body += f"\n\n_Measured {stamp}{' (--quick)' if args.quick else ''}: {machine_line()}._"
        write_section(section, body)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
