"""The batched MPC's N condensed QPs: DAQP in a loop against proxsuite's BatchQP / ``solve_in_parallel``.

Run ``python benchmarks/qp_batch.py [--n 100 1000]``: the QPs are the ones ``mpc`` solves on plants
drawn around the healthy subject, at one sample of ``mpc-steps`` in the 90 -> 45 deg transient
(a different estimate per plant). Prints the wall time per QP of each way and the largest
difference of the first move. Needs ``proxsuite`` (not a dependency of fesknee).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from fesknee.control.mpc import INF, design
from fesknee.model.params import load_subject


def problems(n: int, seed: int = 0):
    """N (f, bl, bu) of the MPC's QP at 45 deg for random estimates in the transient."""
    c = design(load_subject("healthy"))
    L, W = c._entry(c.operating_angle(np.radians(45.0)), 0.01)
    rng = np.random.default_rng(seed)
    P = np.column_stack(
        [
            rng.uniform(0, 200, n),
            np.radians(rng.uniform(45, 90, n)),
            rng.uniform(-3, 1, n),
            rng.uniform(-2, 2, n),
            np.full(n, np.radians(45.0)),
            rng.uniform(0, 0.4, n),
            np.ones(n),
        ]
    )
    out = []
    for p in P:
        W.p[:] = p
        np.dot(L.Gf, p, out=W.f)
        np.dot(L.Gc, p, out=W.c)
        c._bounds(W, np.radians(45.0))
        out.append((W.f.copy(), W.bl.copy(), W.bu.copy()))
    return c, L, W, out


def run(n: int, repeat: int = 5) -> dict:
    c, L, W, qps = problems(n)
    nz = L.H.shape[0]
    res = {}
    # DAQP, one workspace, a loop (what MPC.step_batch does)
    best, z_daqp = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        zs = []
        for f, bl, bu in qps:
            W.f[:] = f
            W.bl[:] = bl
            W.bu[:] = bu
            z, *_ = W.solve(None)
            zs.append(z[0])
        best = min(best, time.perf_counter() - t0)
        z_daqp = np.array(zs)
    res["daqp loop"] = best / n
    try:
        import proxsuite
    except ImportError:
        return res
    dense = proxsuite.proxqp.dense
    H = L.H
    C = np.vstack([np.eye(nz), L.A_con])  # BatchQP has no box constraints: the bounds as rows
    for threads in (1, 2):
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            batch = dense.BatchQP()
            for f, bl, bu in qps:
                qp = batch.init_qp_in_place(nz, 0, C.shape[0])
                qp.settings.eps_abs = 1e-6  # first move within 1e-6 of DAQP's
                qp.init(H, f, None, None, C, np.maximum(bl, -1e20), np.minimum(bu, 1e20))
            t1 = time.perf_counter()
            dense.solve_in_parallel(batch, num_threads=threads)
            t2 = time.perf_counter()
            zp = np.array([batch.get(i).results.x[0] for i in range(n)])
            if t2 - t0 < best:
                best, solve_only = t2 - t0, t2 - t1
        res[f"proxsuite BatchQP (set-up + solve_in_parallel), {threads} thread(s)"] = best / n
        res[f"proxsuite solve_in_parallel alone, {threads} thread(s)"] = solve_only / n
        res[f"max |first move| difference, proxsuite {threads}"] = float(np.max(np.abs(zp - z_daqp)))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[100, 1000])
    args = ap.parse_args(argv)
    with threadpool_limits(1):
        for n in args.n:
            for k, v in run(n).items():
                print(f"N={n}: {k}: " + (f"{v * 1e6:.1f} us per QP" if "difference" not in k else f"{v:.2e}"))


if __name__ == "__main__":
    assert INF == 1e30
    main()
