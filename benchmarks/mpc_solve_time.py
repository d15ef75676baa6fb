"""MPC solve-time benchmark: receding-horizon runs past crossing pedestrians.

For every slot count (1/4/8/16), horizon (20/30/50) and solver, the ego drives 100+ steps along
a straight lane across two crosswalks with eight pedestrians (two branches each, 16 ellipse
tracks per step), re-planning every 0.1 s from the planner's own model. Besides the solvers,
``failsafe`` is :class:`planner.FailSafePlanner` (RTI, far level 0.9: its braking check on
every step, a second, safe solve on a rejected one). ``rti-<plugin>`` is the default RTI with
another CasADi QP solver, ``rti-vm`` the default without compiled functions. Prints a markdown
table and writes JSON (``benchmarks/results/mpc_solve_time*.json``).

``--qp-compare`` replays the QPs of the default planner's run (same problems, same guesses)
through every QP solver and reports the QP solve time alone, iterations, failures and the
largest difference of the first input from a tightly solved reference.

``--baseline DIR`` also runs the default ``rti`` planner of another source tree (e.g. an
unpacked ``git archive`` of an earlier commit) in a subprocess, right after the same case of
this tree (row ``rti@baseline``; ``x faster than baseline`` compares the medians), and checks
that both drive the same closed loop (final state).

Usage::

    python benchmarks/mpc_solve_time.py            # full sweep (a few minutes on 2 cores)
    python benchmarks/mpc_solve_time.py --quick    # 8 slots, N = 30 only (own JSON file)
    python benchmarks/mpc_solve_time.py --quick --slots 8,16 --repeats 3 \\
        --solvers ipopt,rti,rti-piqp,rti-osqp,rti-daqp,rti-qpoases
    python benchmarks/mpc_solve_time.py --qp-compare --slots 8,16
    git archive HEAD~1 | tar -x -C /tmp/before
    python benchmarks/mpc_solve_time.py --quick --slots 8,16 --solvers ipopt,rti --baseline /tmp/before
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

# one BLAS thread for the small-matrix work (set before numpy loads BLAS)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import casadi as ca
import numpy as np

from planner import FailSafePlanner, MPCConfig, MPCPlanner, step, straight_path
from planner.vehicle import disc_centers
from prediction.contract import Branch, Prediction

SOLVERS: dict[str, dict] = {
    "ipopt": {"solver": "ipopt"},
    "sqp": {"solver": "sqp", "max_iter": 10},
    "fatrop": {"solver": "fatrop"},
    "rti": {"solver": "rti"},  # the default: HPIPM on the stage-structured QP, compiled
    "rti-vm": {"solver": "rti", "codegen": False},
    # the default without the direct HPIPM driver: CasADi's conic("hpipm") per iteration
    "rti-conic": {"solver": "rti", "direct_qp": False},
    "rti-piqp": {"solver": "rti", "qp_solver": "piqp"},
    "rti-osqp": {"solver": "rti", "qp_solver": "osqp"},
    "rti-daqp": {"solver": "rti", "qp_solver": "daqp"},
    "rti-qpoases": {"solver": "rti", "qp_solver": "qpoases"},
    "rti+fatrop": {"solver": "rti", "rescue_solver": "fatrop"},
    # the opt-in planner.FailSafePlanner (a second, safe solve on rejected steps)
    "failsafe": {"solver": "rti", "far_confidence": 0.9},
}
QP_SOLVERS = ("hpipm", "piqp", "osqp", "daqp", "qpoases")
# (start x, crosswalk y, velocity x) of the pedestrians: a group walking east over the first
# crosswalk, one walking west over the second, spaced so that the car can slow, let the first
# ones pass and go behind them
PEDESTRIANS = [
    (-5.0, -45.0, 1.3),
    (-7.0, -44.5, 1.3),
    (-9.5, -45.5, 1.4),
    (-12.0, -45.0, 1.3),
    (18.0, -15.0, -1.3),
    (20.0, -15.5, -1.3),
    (22.5, -14.5, -1.4),
    (25.0, -15.0, -1.3),
]


def pedestrian_prediction(pos: np.ndarray, vx: float, horizon: int = 60) -> Prediction:
    """Two branches: keep walking, or slow to half speed; isotropic growing covariance."""
    t = 0.1 * np.arange(horizon + 1)
    branches = []
    for factor in (1.0, 0.5):
        means = np.zeros((horizon + 1, 4))
        means[:, 0] = pos[0] + factor * vx * t
        means[:, 1] = pos[1]
        means[:, 2] = abs(factor * vx)
        means[:, 3] = 0.0 if vx > 0 else math.pi
        covs = np.zeros((horizon + 1, 4, 4))
        covs[:, 0, 0] = covs[:, 1, 1] = (0.1 + 0.15 * t) ** 2
        covs[:, 2, 2] = covs[:, 3, 3] = 0.05
        branches.append(Branch(("cv",), means, covs, weight=0.5))
    return Prediction(0.1, horizon, tuple(branches))


def scene(steps: int) -> list[list[Prediction]]:
    """The predictions of every step (made before timing: not part of the planner's cost)."""
    peds = np.array([[p[0], p[1]] for p in PEDESTRIANS])
    vel = np.array([[p[2], 0.0] for p in PEDESTRIANS])
    return [
        [pedestrian_prediction(p, v[0]) for p, v in zip(peds + vel * 0.1 * k, vel, strict=True)]
        for k in range(steps)
    ]


def run_case(solver: str, n_slots: int, horizon: int, steps: int) -> dict:
    """One receding-horizon run; returns timing and safety statistics."""
    cfg = MPCConfig(horizon=horizon, n_slots=n_slots, n_discs=3, **SOLVERS[solver])
    t0 = time.perf_counter()
    planner = FailSafePlanner(cfg) if solver == "failsafe" else MPCPlanner(cfg)
    build_s = time.perf_counter() - t0
    backend = getattr(planner.nominal if isinstance(planner, FailSafePlanner) else planner, "backend", "")
    path = straight_path((2.0, -100.0), math.pi / 2, 250.0, speed=8.0)
    x = np.array([2.0, -80.0, math.pi / 2, 8.0])
    peds = np.array([[p[0], p[1]] for p in PEDESTRIANS])
    vel = np.array([[p[2], 0.0] for p in PEDESTRIANS])
    predictions = scene(steps)
    times, cpu_times, solver_times, iters = [], [], [], []
    fallbacks = rescues = 0
    worst = 0.0
    clearance = math.inf
    load_start = os.getloadavg()[0]
    for k in range(steps):
        c0 = time.process_time()
        r = planner.solve(x, predictions[k], reference=path)
        cpu_times.append(time.process_time() - c0)
        times.append(r.solve_time_s)
        solver_times.append(r.solver_time_s)
        iters.append(r.iterations)
        fallbacks += r.used_fallback
        rescues += r.status.startswith("rescued")
        worst = max(worst, r.max_violation)
        x = step(x, r.control, cfg.dt)
        d = disc_centers(x[None], planner.disc_offsets)[0][None] - (peds + vel * 0.1 * (k + 1))[:, None]
        clearance = min(clearance, float(np.min(np.hypot(d[..., 0], d[..., 1])) - planner.disc_radius))
    t = np.array(times[1:]) * 1e3  # the first (cold) solve is reported separately
    cpu = np.array(cpu_times[1:]) * 1e3
    return {
        "load_avg_1min": load_start,
        "load_avg_1min_end": os.getloadavg()[0],
        "solver": solver,
        "qp_solver": cfg.qp_solver if cfg.solver in ("rti", "sqp") else None,
        "backend": backend,
        "n_slots": n_slots,
        "horizon": horizon,
        "n_discs": 3,
        "steps": steps,
        "build_s": build_s,
        "first_solve_ms": times[0] * 1e3,
        "median_ms": float(np.median(t)),
        "p95_ms": float(np.percentile(t, 95)),
        "max_ms": float(np.max(t)),
        "solver_median_ms": float(np.median(np.array(solver_times[1:]) * 1e3)),
        "cpu_median_ms": float(np.median(cpu)),
        "cpu_max_ms": float(np.max(cpu)),
        "iter_median": float(np.median(iters[1:])),
        "iter_max": int(np.max(iters[1:])),
        "fallbacks": int(fallbacks),
        "rescues": int(rescues),
        "rejected": int(getattr(planner, "n_rejected", 0)),
        "max_violation": float(worst),
        "min_clearance_m": float(clearance),
        "final_y_m": float(x[1]),
        "final_state": [float(v) for v in x],
    }


def _key(row: dict) -> tuple[int, int, int]:
    return row["n_slots"], row["horizon"], row.get("repeat", 0)


def markdown(rows: list[dict]) -> str:
    """A markdown table; ``x ipopt`` is IPOPT's median over the row's (same run, same case),
    ``x baseline`` the baseline tree's ``rti`` median over the ``rti`` row's."""
    ipopt = {_key(r): r["median_ms"] for r in rows if r["solver"] == "ipopt"}
    base = {_key(r): r["median_ms"] for r in rows if r["solver"] == "rti@baseline"}
    head = (
        "| solver | slots | N | median ms | p95 ms | max ms | CPU median/max ms "
        "| x faster than ipopt (median) | x faster than baseline | iters med/max | fallbacks "
        "| rescues/rejected | max viol. | min clearance m | load 1 min |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        ref, before = ipopt.get(_key(r)), base.get(_key(r))
        ratio = f"{ref / r['median_ms']:.1f}" if ref else "-"
        gain = f"{before / r['median_ms']:.2f}" if before and r["solver"] == "rti" else "-"
        lines.append(
            f"| {r['solver']} | {r['n_slots']} | {r['horizon']} | {r['median_ms']:.2f} "
            f"| {r['p95_ms']:.2f} | {r['max_ms']:.2f} | {r['cpu_median_ms']:.2f}/"
            f"{r['cpu_max_ms']:.1f} | {ratio} | {gain} | {r['iter_median']:.0f}/"
            f"{r['iter_max']} | {r['fallbacks']} | {r['rescues']}/{r['rejected']} | {r['max_violation']:.3f} "
            f"| {r['min_clearance_m']:.2f} | {r['load_avg_1min']:.1f}-{r['load_avg_1min_end']:.1f} |"
        )
    return head + "\n".join(lines)


#: The default planner's targets at N = 30: median and max step [ms], speed-up over IPOPT,
#: 16-slot over 8-slot median.
TARGETS = {"median_ms": 2.5, "max_ms": 6.0, "x_ipopt": 20.0, "x_16_over_8": 1.5}


def summary(rows: list[dict]) -> str:
    """The default ``rti`` planner against :data:`TARGETS` (N = 30 rows; medians of repeats)."""

    def median(solver: str, slots: int, field: str) -> float | None:
        vals = [
            r[field] for r in rows if r["solver"] == solver and r["n_slots"] == slots and r["horizon"] == 30
        ]
        return float(np.median(vals)) if vals else None

    out = []
    for m in sorted({r["n_slots"] for r in rows if r["solver"] == "rti" and r["horizon"] == 30}):
        med, mx, cpu = (median("rti", m, f) for f in ("median_ms", "max_ms", "cpu_median_ms"))
        if med is None or mx is None or cpu is None:
            continue
        ipopt = median("ipopt", m, "median_ms")
        base, base_cpu = median("rti@baseline", m, "median_ms"), median("rti@baseline", m, "cpu_median_ms")
        line = (
            f"rti, {m} slots, N = 30: median {med:.2f} ms (target <= {TARGETS['median_ms']}), "
            f"max {mx:.2f} ms (<= {TARGETS['max_ms']}), CPU median {cpu:.2f} ms"
        )
        ipopt_cpu, cpu_max = median("ipopt", m, "cpu_median_ms"), median("rti", m, "cpu_max_ms")
        line += f", CPU max {cpu_max:.2f} ms"
        if ipopt and ipopt_cpu and cpu:
            line += f", {ipopt / med:.1f}x faster than IPOPT (>= {TARGETS['x_ipopt']:g}; "
            line += f"CPU {ipopt_cpu / cpu:.1f}x)"
        if base and base_cpu:
            line += f", {base / med:.2f}x faster than the baseline ({base:.2f} ms; CPU {base_cpu / cpu:.2f}x)"
        out.append(line)
    m8, m16 = median("rti", 8, "median_ms"), median("rti", 16, "median_ms")
    c8, c16 = median("rti", 8, "cpu_median_ms"), median("rti", 16, "cpu_median_ms")
    if m8 and m16 and c8 and c16:
        out.append(
            f"16 slots / 8 slots: median {m16 / m8:.2f}x, CPU median {c16 / c8:.2f}x "
            f"(target <= {TARGETS['x_16_over_8']})"
        )
    return "\n".join(out)


def _same_loop(rows: list[dict]) -> str:
    """Whether ``rti`` and ``rti@baseline`` ended every case in the same state."""
    final = {(_key(r), r["solver"]): r["final_state"] for r in rows}
    pairs = [
        (final[k, "rti"], final[k, "rti@baseline"])
        for k, s in final
        if s == "rti" and (k, "rti@baseline") in final
    ]
    if not pairs:
        return ""
    same = sum(a == b for a, b in pairs)
    return f"\nsame final state as the baseline (closed loop identical): {same} of {len(pairs)} cases"


def run_baseline(tree: str, n_slots: int, horizon: int, steps: int) -> dict:
    """:func:`run_case` of the default ``rti`` planner imported from the source tree ``tree``
    (a subprocess with ``tree`` first on the path)."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(Path(tree).resolve()), os.environ.get("PYTHONPATH", "")]),
    }
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]); import mpc_solve_time as b; "
        "print(json.dumps(b.run_case('rti', *map(int, sys.argv[2:]))))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(Path(__file__).parent), str(n_slots), str(horizon), str(steps)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"baseline run in {tree} failed: {proc.stderr.strip()[-500:]}")
    return {**json.loads(proc.stdout.strip().splitlines()[-1]), "solver": "rti@baseline"}


def capture_qps(
    n_slots: int, horizon: int, steps: int, inputs: list[list[np.ndarray]] | None = None
) -> tuple[MPCPlanner, list[list[ca.DM]]]:
    """The QP data (the conic solver's inputs) of every QP of the default planner's run (on
    CasADi's conic path, whose QP data function is called from Python); the data function's
    inputs ``(w, p, vmax)`` are appended to ``inputs`` when given."""
    planner = MPCPlanner(MPCConfig(horizon=horizon, n_slots=n_slots, n_discs=3, direct_qp=False))
    data: list[list[ca.DM]] = []
    qp_iterations = _qp_of(planner.config, planner)
    real = qp_iterations.data_fn

    class Spy:
        """Records each evaluation of the QP data function."""

        def call(self, args: list) -> list:
            out = real.call(args)
            data.append(out)
            if inputs is not None:
                inputs.append([np.asarray(a, dtype=float).ravel() for a in args])
            return out

    qp_iterations.data_fn = Spy()
    path = straight_path((2.0, -100.0), math.pi / 2, 250.0, speed=8.0)
    x = np.array([2.0, -80.0, math.pi / 2, 8.0])
    for preds in scene(steps):
        x = step(x, planner.solve(x, preds, reference=path).control, 0.1)
    qp_iterations.data_fn = real
    return planner, data


def qp_compare(n_slots: int, horizon: int, steps: int, repeats: int) -> list[dict]:
    """Every QP solver on the same QP sequence (zero primal guess, the previous solution's
    multipliers shifted by one stage as dual guess); CPU time of the solve call alone."""
    inputs: list[list[np.ndarray]] = []
    ref_planner, data = capture_qps(n_slots, horizon, steps, inputs)
    tight = _qp_of(
        MPCConfig(
            horizon=horizon,
            n_slots=n_slots,
            n_discs=3,
            qp_solver="piqp",
            qp_options={"piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10}},
        )
    )
    ref = [np.asarray(tight.qp.call(d + tight.pad)[0]).ravel() for d in data]
    lay = ref_planner.layout
    iu = lay.u_idx[0, :2]  # the first input [a, delta]
    n_g = _qp_of(ref_planner.config).lbg.size
    rows = []
    for name in QP_SOLVERS:
        cfg = MPCConfig(
            horizon=horizon, n_slots=n_slots, n_discs=3, qp_solver=name, qp_options={"error_on_fail": False}
        )
        qp = _qp_of(cfg).qp
        n_rows = n_g // horizon
        cpu, wall, its, errs, fails = [], [], [], [], 0
        for rep in range(repeats):
            lam_x, lam_a = ca.DM.zeros(lay.n_w), ca.DM.zeros(n_g)
            for j, d in enumerate(data):
                args = d + [
                    ca.DM.zeros(lay.n_w),
                    _shift(lam_x, lay.stride),
                    _shift(lam_a, n_rows),
                    ca.DM(),
                    ca.DM(),
                ]
                c0, t0 = time.process_time(), time.perf_counter()
                x, _, lam_a, lam_x = qp.call(args)
                cpu.append(time.process_time() - c0)
                wall.append(time.perf_counter() - t0)
                if rep == 0:
                    st = qp.stats()
                    fails += not st.get("success", False)
                    its.append(int(st.get("iter_count", -1)))
                    errs.append(float(np.max(np.abs(np.asarray(x).ravel()[iu] - ref[j][iu]))))
        c, w = np.array(cpu) * 1e3, np.array(wall) * 1e3
        rows.append(
            {
                "qp_solver": name,
                "n_slots": n_slots,
                "horizon": horizon,
                "n_qps": len(data),
                "repeats": repeats,
                "cpu_median_ms": float(np.median(c)),
                "cpu_p95_ms": float(np.percentile(c, 95)),
                "cpu_max_ms": float(np.max(c)),
                "wall_median_ms": float(np.median(w)),
                "iter_median": float(np.median(its)),
                "iter_max": int(np.max(its)),
                "failures": int(fails),
                "max_du0_error": float(np.max(errs)),
                "median_du0_error": float(np.median(errs)),
                "load_avg_1min": os.getloadavg()[0],
            }
        )
        print(
            f"{name:>8} M={n_slots:<2} CPU median {rows[-1]['cpu_median_ms']:8.3f} ms  "
            f"failures {fails}  max |du0 - ref| {rows[-1]['max_du0_error']:.1e}",
            flush=True,
        )
    rows.append(driver_compare(ref_planner, inputs, ref, repeats))
    return rows


def driver_compare(
    planner: MPCPlanner, inputs: list[list[np.ndarray]], ref: list[np.ndarray], repeats: int
) -> dict:
    """The direct HPIPM driver (:mod:`planner.hpipm_driver`) on the same iterations: CPU time
    of one ``step`` (QP data, HPIPM and projection in one C call), the first input of the new
    iterate against the tight reference step, and the largest difference of the new iterate
    from the conic path's (CasADi's data function, ``conic("hpipm")``, projection)."""
    solver = _qp_of(MPCConfig(**{k: getattr(planner.config, k) for k in ("horizon", "n_slots", "n_discs")}))
    driver = solver.driver
    assert driver is not None, solver.backend
    conic = _qp_of(planner.config, planner)
    lay = planner.layout
    iu = lay.u_idx[0, :2]
    cpu, errs, diffs, its, fails = [], [], [], [], 0
    for rep in range(repeats):
        for j, (w, p, vmax) in enumerate(inputs):
            c0 = time.process_time()
            w_new, _, _, status, n_it = driver.step(w, p, vmax)
            cpu.append(time.process_time() - c0)
            if rep == 0:
                fails += status != 0
                its.append(n_it)
                w_ref = np.asarray(conic.project_fn.call([ca.DM(w), ca.DM(ref[j]), ca.DM(p)])[0]).ravel()
                errs.append(float(np.max(np.abs(w_new[iu] - w_ref[iu]))))
                dw = conic.qp.call(conic.data_fn.call([ca.DM(w), ca.DM(p), ca.DM(vmax)]) + conic.pad)[0]
                w_conic = np.asarray(conic.project_fn.call([ca.DM(w), dw, ca.DM(p)])[0]).ravel()
                diffs.append(float(np.max(np.abs(w_new - w_conic))))
    c = np.array(cpu) * 1e3
    row = {
        "qp_solver": "hpipm driver (data+QP+projection)",
        "n_slots": lay.n_slots,
        "horizon": lay.horizon,
        "n_qps": len(inputs),
        "repeats": repeats,
        "cpu_median_ms": float(np.median(c)),
        "cpu_p95_ms": float(np.percentile(c, 95)),
        "cpu_max_ms": float(np.max(c)),
        "wall_median_ms": float("nan"),
        "iter_median": float(np.median(its)),
        "iter_max": int(np.max(its)),
        "failures": int(fails),
        "max_du0_error": float(np.max(errs)),
        "median_du0_error": float(np.median(errs)),
        "max_diff_to_conic_path": float(np.max(diffs)),
        "load_avg_1min": os.getloadavg()[0],
    }
    print(
        f"  driver M={lay.n_slots:<2} CPU median {row['cpu_median_ms']:8.3f} ms  failures {fails}  "
        f"max |w_new - conic path's| {row['max_diff_to_conic_path']:.1e}",
        flush=True,
    )
    return row


def _qp_of(config: MPCConfig, planner: MPCPlanner | None = None) -> Any:
    """The RTI solver (:class:`planner.qp.QPIterations`: conic solver, QP data function) of
    ``planner`` or of a planner built from ``config`` (imported here: a ``--baseline`` tree
    may predate the module)."""
    from planner.qp import QPIterations

    solver = (planner or MPCPlanner(config)).solver
    assert isinstance(solver, QPIterations)
    return solver


def _shift(lam: ca.DM, block: int) -> ca.DM:
    """Multipliers moved one stage (``block`` entries) earlier, the last stage repeated."""
    v = np.asarray(lam).ravel()
    return ca.DM(np.concatenate([v[block:], v[-block:]])[: v.size])


def qp_markdown(rows: list[dict]) -> str:
    """The QP solver comparison as a markdown table (``x hpipm``: CPU median over HPIPM's)."""
    hp = {r["n_slots"]: r["cpu_median_ms"] for r in rows if r["qp_solver"] == "hpipm"}
    head = (
        "| QP solver | slots | QPs | CPU median ms | p95 ms | max ms | x slower than hpipm "
        "| iters med/max | failures | max / median abs. error of u0 |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    return head + "\n".join(
        f"| {r['qp_solver']} | {r['n_slots']} | {r['n_qps']} | {r['cpu_median_ms']:.2f} "
        f"| {r['cpu_p95_ms']:.2f} | {r['cpu_max_ms']:.2f} | {r['cpu_median_ms'] / hp[r['n_slots']]:.1f} "
        f"| {_iters(r)} | {r['failures']} "
        f"| {r['max_du0_error']:.1e} / {r['median_du0_error']:.0e} |"
        for r in rows
    )


def _iters(row: dict) -> str:
    """``median/max`` iterations, ``-`` where the plugin does not report them."""
    return "-" if row["iter_max"] < 0 else f"{row['iter_median']:.0f}/{row['iter_max']}"


def machine() -> dict:
    """CPU model, cores, software versions."""
    try:
        model = next(
            line.split(":", 1)[1].strip()
            for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
            if line.startswith("Model name")
        )
    except (OSError, StopIteration):
        model = platform.processor()
    return {
        "cpus": os.cpu_count(),
        "model": model,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "casadi": ca.CasadiMeta.version(),
        "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
    }


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line, checked; ``out`` filled with the default JSON path."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only N = 30 (and 8 slots unless --slots)")
    ap.add_argument("--slots", default=None, help="comma-separated slot counts (default 1,4,8,16)")
    ap.add_argument("--steps", type=int, default=150, help="receding-horizon steps (>= 100)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each case, back to back")
    ap.add_argument(
        "--solvers",
        default="ipopt,fatrop,rti,rti+fatrop,failsafe",
        help=f"comma-separated subset of {','.join(SOLVERS)}",
    )
    ap.add_argument(
        "--qp-compare", action="store_true", help=f"replay the default's QPs through {', '.join(QP_SOLVERS)}"
    )
    ap.add_argument(
        "--baseline",
        default=None,
        metavar="DIR",
        help="also run the default rti planner of the source tree DIR (before/after)",
    )
    ap.add_argument("--out", default=None, help="JSON path (default results/mpc_solve_time[_quick|_qp].json)")
    args = ap.parse_args(argv)
    if args.steps < 100:
        ap.error(f"--steps must be >= 100, got {args.steps}")
    unknown = [s for s in args.solvers.split(",") if s and s not in SOLVERS]
    if unknown:
        ap.error(f"unknown solvers {unknown}; choose from {list(SOLVERS)}")
    if args.out is None:
        name = (
            "mpc_solve_time_qp.json"
            if args.qp_compare
            else "mpc_solve_time_quick.json"
            if args.quick
            else "mpc_solve_time.json"
        )
        args.out = str(Path(__file__).parent / "results" / name)
    return args


def run_sweep(
    solvers: list[str], slots: list[int], horizons: list[int], args: argparse.Namespace
) -> list[dict]:
    """Every case's rows, all solvers of a case back to back (comparable ratios)."""
    rows = []
    for n in horizons:
        for m in slots:
            for rep in range(args.repeats):
                for s in solvers + (["rti@baseline"] if args.baseline else []):
                    row = (
                        run_baseline(args.baseline, m, n, args.steps)
                        if s == "rti@baseline"
                        else run_case(s, m, n, args.steps)
                    )
                    rows.append({**row, "repeat": rep})
                    print(
                        f"{s:>12} M={m:<2} N={n:<2} median {row['median_ms']:7.2f} ms  "
                        f"max {row['max_ms']:7.2f} ms  CPU median {row['cpu_median_ms']:6.2f} ms  "
                        f"fallbacks {row['fallbacks']}  load {row['load_avg_1min']:.1f}",
                        flush=True,
                    )
    return rows


def main(argv: list[str] | None = None) -> None:
    """Run the sweep (or the QP comparison), print the table, write the JSON."""
    args = parse_args(argv)
    solvers = [s for s in args.solvers.split(",") if s]
    slots = (
        [int(s) for s in args.slots.split(",")]
        if args.slots
        else [8]
        if args.quick or args.qp_compare
        else [1, 4, 8, 16]
    )
    horizons = [30] if args.quick or args.qp_compare else [20, 30, 50]
    meta = {
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "load_avg_start": os.getloadavg(),
        "quick": args.quick,
        "steps": args.steps,
        "repeats": args.repeats,
        "codegen_env": os.environ.get("PEDMPC_CODEGEN", "unset"),
        "baseline": args.baseline,
    }
    if args.qp_compare:
        rows = [r for m in slots for r in qp_compare(m, 30, args.steps, max(1, args.repeats))]
        table = qp_markdown(rows)
    else:
        rows = run_sweep(solvers, slots, horizons, args)
        table = markdown(rows) + "\n\n" + summary(rows) + _same_loop(rows)
    print()
    print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta["load_avg_end"] = os.getloadavg()
    out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
