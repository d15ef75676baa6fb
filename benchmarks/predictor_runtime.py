"""Reproduce the paper's Table I: prediction runtime against horizon, measured side by side.

Usage::

    python benchmarks/predictor_runtime.py [--runs 1000] [--quick]

Rows (one pedestrian, the paper's ``x0`` on ``paper_intersection``): the compiled (numba) path
as :class:`Prediction` (``predict``) and as packed arrays (``predict_arrays``: position
covariances, full covariances, float32), the numpy path with BLAS pinned per call, fixed at one
thread and left at its default thread count, the relinearised variant, and a *bare kernel*: a
compiled loop over the same segments and steps as the prediction (the same mean and covariance
step functions, no locating, no tree logic, no branch gather, no Python), the arithmetic limit.
Then 100 pedestrians at once (``predict_many``, ``predict_batch_arrays``), the cost of the BLAS
pin, and the RL/planning baseline when ``benchmarks/rl_runtime.py`` is present.

Variants are timed round-robin (one call of each in turn) so that load from other processes
hits them alike; CPU time per call is recorded beside wall time. Prints markdown tables and
writes ``benchmarks/results/predictor_runtime.json``. ``--ratios``: only the array path
against the bare kernels per horizon and 100 pedestrians x 200 steps (about 20 s; writes
``predictor_ratios.json``); ``--rounds N`` repeats it (medians of the rounds), ``--against
DIR`` times another version's ``prediction`` package (a copy of the repository at ``DIR``, e.g.
from ``git archive``) in the same rounds. Pin BLAS for comparable numbers:
``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/predictor_runtime.py --ratios``.
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from _common import machine, markdown_table, write_json  # noqa: E402

from prediction import ArrayWorkspace, LQRPredictor, paper_intersection, set_blas_threads  # noqa: E402
from prediction._kernel import HAVE_NUMBA  # noqa: E402
from prediction.lqr import _blas_single_thread  # noqa: E402

HORIZONS = (50, 100, 150, 200)
PAPER_LQR_MS = {50: 6.6, 100: 9.3, 150: 14.7, 200: 19.5}
PAPER_RL_S = {50: 1.19, 100: 2.14, 150: 3.39, 200: 4.31}
X0 = np.array([-3.5, -10.0, 1.0, np.pi / 2])
Variant = tuple[Callable[[], object], int, Callable[[], object] | None]  # call, runs, setup

if HAVE_NUMBA:
    from numba import njit

    from prediction._kernel import (
        _cov_full,
        _cov_pos,
        _mean_step,
        _segment_start,
        config,
        grow_segments,
        locate_roots,
        topology,
    )

    @njit(cache=False, fastmath=False)
    def _bare(
        reps,
        seg_edge,
        seg_len,
        seg_stop,
        seg_x0,
        seg_P0p,
        geo,
        table_of_edge,
        tables,
        ts,
        full,
        out_m,
        out_c,
        out_f,
    ):
        """``reps`` times: every segment's means and covariances, step by step, into flat
        buffers (the library's step functions and tables; nothing else)."""
        Pp = np.empty((4, 4))
        row = 0
        for _ in range(reps):
            row = 0
            for j in range(seg_edge.shape[0]):
                e = seg_edge[j]
                g = geo[e]
                tab = tables[table_of_edge[e]]
                e0, e1, e2, e3, ar0, vr = _segment_start(seg_x0[j], seg_stop[j], g)
                P0p = seg_P0p[j].reshape(4, 4)
                for st in range(seg_len[j]):
                    Phi, N = tab[0, st], tab[1, st]
                    mx, my, mv, mth = _mean_step(Phi, e0, e1, e2, e3, ar0, vr, st, ts, g)
                    out_m[row, 0] = mx
                    out_m[row, 1] = my
                    out_m[row, 2] = mv
                    out_m[row, 3] = mth
                    if full:
                        _cov_full(Phi, P0p, N, g[2], g[3], Pp, out_f[row])
                    else:
                        xx, xy, yy = _cov_pos(Phi, P0p, N, g[2], g[3])
                        out_c[row, 0] = xx
                        out_c[row, 1] = xy
                        out_c[row, 2] = yy
                    row += 1
        return row

    @njit(cache=False, fastmath=False)
    def _bare_dense(reps, seg_edge, seg_len, seg_P0p, geo, table_of_edge, tables, out_f):
        """The covariance steps with dense 4x4 products, rotation included (the arithmetic of
        the kernel this library had before the array path), for reference."""
        T = np.zeros((4, 4))
        T[2, 2] = T[3, 3] = 1.0
        tmp = np.empty((4, 4))
        Pp = np.empty((4, 4))
        row = 0
        for _ in range(reps):
            row = 0
            for j in range(seg_edge.shape[0]):
                e = seg_edge[j]
                T[0, 0] = T[1, 1] = geo[e, 2]
                T[0, 1] = geo[e, 3]
                T[1, 0] = -geo[e, 3]
                P0p = seg_P0p[j].reshape(4, 4)
                for st in range(seg_len[j]):
                    Phi = tables[table_of_edge[e], 0, st]
                    N = tables[table_of_edge[e], 1, st]
                    for a in range(4):
                        for b in range(4):
                            acc = 0.0
                            for k in range(4):
                                acc += Phi[a, k] * P0p[k, b]
                            tmp[a, b] = acc
                    for a in range(4):
                        for b in range(a, 4):
                            acc = N[a, b]
                            for k in range(4):
                                acc += tmp[a, k] * Phi[b, k]
                            Pp[a, b] = Pp[b, a] = acc
                    for a in range(4):
                        for b in range(4):
                            acc = 0.0
                            for k in range(4):
                                acc += T[k, a] * Pp[k, b]
                            tmp[a, b] = acc
                    for a in range(4):
                        for b in range(a, 4):
                            acc = 0.0
                            for k in range(4):
                                acc += tmp[a, k] * T[k, b]
                            out_f[row, a, b] = out_f[row, b, a] = acc
                    row += 1
        return row


def time_side_by_side(variants: dict[str, Variant], warmup: int = 3) -> dict[str, dict]:
    """Median, p95, min and mean wall time [s] of each variant's calls, the variants called in
    turn (a variant's untimed ``setup`` runs before each of its calls); also the median CPU
    time of the process per call [s] (``cpu_median``, time.process_time: what load from other
    processes does not add) and the minor page faults per call."""
    for fn, _, setup in variants.values():
        for _ in range(warmup):
            if setup:
                setup()
            fn()
    times: dict[str, list[float]] = {k: [] for k in variants}
    cpu: dict[str, list[int]] = {k: [] for k in variants}
    faults = dict.fromkeys(variants, 0)
    for i in range(max(n for _, n, _ in variants.values())):
        for name, (fn, n, setup) in variants.items():
            if i >= n:
                continue
            if setup:
                setup()
            f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            c = time.process_time_ns()
            t = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t)
            cpu[name].append(time.process_time_ns() - c)
            faults[name] += resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
    out = {}
    for name, ts in times.items():
        ts.sort()
        p95 = ts[min(len(ts) - 1, int(0.95 * len(ts)))]
        out[name] = {
            "median": statistics.median(ts),
            "p95": p95,
            "min": ts[0],
            "mean": statistics.fmean(ts),
            "runs": len(ts),
            "cpu_median": statistics.median(cpu[name]) * 1e-9,
            "page_faults_per_call": faults[name] / len(ts),
        }
    return out


def _segments(pred: LQRPredictor, h: int) -> dict[str, np.ndarray]:
    """The segment table of the prediction from ``X0`` (edges, lengths, start states)."""
    cfg, geo, tables, topo = pred._kernel_args(h)
    _, d, ts, cos_reversal, heading_consistent, _ = config(cfg)
    table_of_edge, _, succ_ptr, succ_idx = topology(topo, len(geo))
    _, r_ped, r_edge, r_w, r_stop = locate_roots(X0[None].copy(), geo, succ_ptr, succ_idx, d, cos_reversal)
    n, segi, segf = grow_segments(
        r_ped,
        r_edge,
        r_w,
        r_stop,
        np.tile(X0, (len(r_ped), 1)),
        np.tile(pred.initial_cov.reshape(16), (len(r_ped), 1)),
        1,
        h,
        d,
        ts,
        geo,
        table_of_edge,
        tables,
        succ_ptr,
        succ_idx,
        heading_consistent,
        10**6,
    )
    return {
        "edge": segi[:n, 1].copy(),
        "len": segi[:n, 3] + 1,
        "stopped": segi[:n, 5] != 0,
        "x0": segf[:n, 1:5].copy(),
        "P0p": segf[:n, 5:21].copy(),
    }


def _bare_calls(pred: LQRPredictor, h: int, reps: int) -> tuple[dict[str, Variant], int]:
    """Timed calls of the bare kernels (each runs ``reps`` predictions' worth of steps)."""
    seg = _segments(pred, h)
    cfg, geo, tables, topo = pred._kernel_args(h)
    table_of_edge = topology(topo, len(geo))[0]
    rows = int(seg["len"].sum())
    om, oc, of = np.empty((rows, 4)), np.empty((rows, 3)), np.empty((rows, 4, 4))
    common = (
        seg["edge"],
        seg["len"],
        seg["stopped"],
        seg["x0"],
        seg["P0p"],
        geo,
        table_of_edge,
        tables,
        float(cfg[2]),
    )
    dense = (seg["edge"], seg["len"], seg["P0p"], geo, table_of_edge, tables, of)
    return {
        "bare kernel (position covariances)": (lambda: _bare(reps, *common, False, om, oc, of), 0, None),
        "bare kernel (full covariances)": (lambda: _bare(reps, *common, True, om, oc, of), 0, None),
        "bare kernel (dense 4x4, covariances only)": (lambda: _bare_dense(reps, *dense), 0, None),
    }, rows


def _compiled_calls(fast: LQRPredictor, h: int, runs: int) -> dict[str, Variant]:
    return {
        "predict (compiled)": (lambda: fast.predict(X0, horizon=h), runs, None),
        "predict_arrays (compiled)": (lambda: fast.predict_arrays(X0, horizon=h), runs, None),
        "predict_arrays full_cov (compiled)": (
            lambda: fast.predict_arrays(X0, horizon=h, full_cov=True),
            runs,
            None,
        ),
        "predict_arrays float32 (compiled)": (
            lambda: fast.predict_arrays(X0, horizon=h, dtype=np.float32),
            runs,
            None,
        ),
    }


def _numpy_calls(slow: LQRPredictor, relin: LQRPredictor, h: int, runs: int) -> dict[str, Variant]:
    ncpu = os.cpu_count() or 1
    return {
        "predict (numpy, BLAS pinned per call)": (
            lambda: slow.predict(X0, horizon=h),
            runs,
            lambda: set_blas_threads(None),
        ),
        "predict (numpy, set_blas_threads(1))": (
            lambda: slow.predict(X0, horizon=h),
            runs,
            lambda: set_blas_threads(1),
        ),
        "predict (numpy, BLAS default threads, unpinned)": (
            lambda: slow.predict(X0, horizon=h),
            max(5, runs // 20),
            lambda: set_blas_threads(ncpu),
        ),
        "predict (relinearised)": (
            lambda: relin.predict(X0, horizon=h),
            max(5, runs // 50),
            lambda: set_blas_threads(None),
        ),
    }


def measure_single(runs: int) -> tuple[dict, dict, dict]:
    """One pedestrian: every variant per horizon [s], the bare kernels, the segment counts.

    Two groups, each timed in turn: the compiled variants with the bare kernels (one bare
    prediction per call, so that its caches are as warm as the others'), then the numpy and
    relinearised variants (which would evict the compiled ones' caches)."""
    graph = paper_intersection()
    fast = LQRPredictor(graph, backend="numba") if HAVE_NUMBA else None
    slow = LQRPredictor(graph, backend="numpy")
    relin = LQRPredictor(graph, model="relinearised")
    out: dict[str, dict] = {}
    bare: dict[str, dict] = {}
    counts: dict[int, dict] = {}
    for h in HORIZONS:
        res = {}
        if fast is not None:
            calls, rows = _bare_calls(fast, h, 1)
            v = {**_compiled_calls(fast, h, runs), **{k: (fn, runs, None) for k, (fn, _, _) in calls.items()}}
            res = time_side_by_side(v)
            pred = fast.predict(X0, horizon=h)
            counts[h] = {
                "segment_steps": rows,
                "branches": pred.n_branches,
                "branch_steps": pred.n_branches * (h + 1),
            }
        res.update(time_side_by_side(_numpy_calls(slow, relin, h, runs)))
        set_blas_threads(None)
        for name, stats in res.items():
            (bare if name.startswith("bare") else out).setdefault(name, {})[h] = stats
    return out, bare, counts


def _batch_calls(
    fast: LQRPredictor | None, slow: LQRPredictor, states: np.ndarray, h: int, runs: int
) -> dict[str, Variant]:
    v: dict[str, Variant] = {}
    if fast is not None:
        ws = ArrayWorkspace()
        v = {
            "predict_many (compiled)": (lambda: fast.predict_many(states, horizon=h), runs, None),
            "predict_batch_arrays (compiled)": (
                lambda: fast.predict_batch_arrays(states, horizon=h),
                runs,
                None,
            ),
            "predict_batch_arrays float32 (compiled)": (
                lambda: fast.predict_batch_arrays(states, horizon=h, dtype=np.float32),
                runs,
                None,
            ),
            "predict_batch_arrays full_cov (compiled)": (
                lambda: fast.predict_batch_arrays(states, horizon=h, full_cov=True),
                runs,
                None,
            ),
            "predict_batch_arrays, workspace (compiled)": (
                lambda: fast.predict_batch_arrays(states, horizon=h, workspace=ws),
                runs,
                None,
            ),
        }
    v["predict_many (numpy, BLAS pinned per call)"] = (
        lambda: slow.predict_many(states, horizon=h),
        max(3, runs // 4),
        None,
    )
    return v


def measure_warm(runs: int, h: int = 200) -> dict:
    """The compiled variants and bare kernels at ``h`` steps, each in its own loop (warm caches,
    the planner calling the predictor back to back), one after the other [s]."""
    if not HAVE_NUMBA:
        return {}
    fast = LQRPredictor(paper_intersection(), backend="numba")
    calls, _ = _bare_calls(fast, h, 1)
    v = {**_compiled_calls(fast, h, runs), **{k: (fn, runs, None) for k, (fn, _, _) in calls.items()}}
    out = {name: time_side_by_side({name: call})[name] for name, call in v.items()}
    for a, b in (
        ("predict_arrays (compiled)", "bare kernel (position covariances)"),
        ("predict_arrays full_cov (compiled)", "bare kernel (full covariances)"),
        ("predict (compiled)", "bare kernel (full covariances)"),
    ):
        out[f"{a} / {b}"] = out[a]["median"] / out[b]["median"]
    return {"horizon": h, **out}


def measure_batch(runs: int, horizons: tuple[int, ...]) -> dict:
    """100 pedestrians at once, per horizon [s] (and minor page faults per call)."""
    graph = paper_intersection()
    states = _batch_states()
    fast = LQRPredictor(graph, backend="numba") if HAVE_NUMBA else None
    slow = LQRPredictor(graph, backend="numpy")
    out: dict[str, dict] = {}
    for h in horizons:
        for name, stats in time_side_by_side(_batch_calls(fast, slow, states, h, runs), 2).items():
            out.setdefault(name, {})[h] = stats
        if fast is not None:
            arr = fast.predict_batch_arrays(states, horizon=h)
            out.setdefault("_output", {})[h] = {
                "branches": arr.n_branches,
                "bytes": int(arr.means.nbytes + arr.pos_covs.nbytes),
            }
    return out


def measure_blas(runs: int) -> dict:
    """Cost [s] of the BLAS pin: the library's per-call limiter and a fresh threadpool_limits."""
    try:
        from threadpoolctl import threadpool_info, threadpool_limits  # noqa: PLC0415
    except ImportError:
        return {"threadpoolctl": False}

    def pinned() -> None:
        with _blas_single_thread():
            pass

    def fresh() -> None:
        with threadpool_limits(1, "blas"):
            pass

    res = time_side_by_side(
        {
            "per call (cached controller)": (pinned, runs, None),
            "threadpool_limits(1, 'blas') per call": (fresh, max(5, runs // 10), None),
        }
    )
    info = [
        {k: d.get(k) for k in ("internal_api", "num_threads", "version")}
        for d in threadpool_info()
        if d.get("user_api") == "blas"
    ]
    return {"threadpoolctl": True, "libraries": info, **res}


def _lscpu() -> list[str]:
    try:
        done = subprocess.run(["lscpu"], capture_output=True, text=True, check=True)
        return done.stdout.splitlines()[:10]
    except (OSError, subprocess.CalledProcessError):
        return []


def _table(header: list[str], rows: Sequence[Sequence[object]]) -> str:
    """:func:`markdown_table` of any rows."""
    return markdown_table(header, [list[object](r) for r in rows])


def _ms(stats: dict) -> str:
    return f"{stats['median'] * 1e3:.3f} ms"


def print_tables(results: dict, runs: int) -> None:
    """Markdown tables of :func:`main`'s results."""
    lqr, bare, counts = results["lqr"], results.get("bare_kernel", {}), results.get("segments", {})
    header = ["variant"] + [f"{h} steps" for h in HORIZONS]
    rows = [["paper LQR (MATLAB)"] + [f"{PAPER_LQR_MS[h]} ms" for h in HORIZONS]]
    rows += [[name] + [_ms(per_h[h]) for h in HORIZONS] for name, per_h in {**lqr, **bare}.items()]
    rows.append(["paper RL (MATLAB, 100 samples)"] + [f"{PAPER_RL_S[h]} s" for h in HORIZONS])
    rl = results.get("rl")
    if rl:
        for key, label in (
            ("online_single_goal", "rl (ours, goal g, 100 samples)"),
            ("online_all_goals", "rl (ours, all goals, 100 samples each)"),
        ):
            online = rl.get(key, {})
            rows.append(
                [label] + [f"{online[h]['median_ms']:.2f} ms" if h in online else "-" for h in HORIZONS]
            )
        online, base = rl.get("online_single_goal", {}), lqr.get("predict (compiled)")
        if base:
            rows.append(
                ["ratio rl (goal g) / predict (compiled)"]
                + [
                    f"{online[h]['median_ms'] / 1e3 / base[h]['median']:.0f}x" if h in online else "-"
                    for h in HORIZONS
                ]
            )
    print(
        f"Prediction runtime, median of up to {runs} runs, from x0 on paper_intersection "
        f"({results['machine']['cpus']} cores), variants timed in turn\n"
    )
    print(_table(header, rows))
    if counts:
        print(
            "\nsegment-steps / branches / branch-steps per horizon: "
            + ", ".join(
                f"{h}: {c['segment_steps']} / {c['branches']} / {c['branch_steps']}"
                for h, c in counts.items()
            )
        )
    if rl and "value_iteration" in rl:
        print(
            "RL value iteration per goal [s]: "
            + ", ".join(f"{g}: {v['time_s']:.2f}" for g, v in rl["value_iteration"].items())
        )
    ratios = results.get("ratios", {})
    if ratios:
        rows = [[k] + [f"{v[h]:.2f}x" for h in HORIZONS] for k, v in ratios.items()]
        print("\n" + _table(["ratio (medians)"] + [f"{h} steps" for h in HORIZONS], rows))
    warm = results.get("warm_loops", {})
    if warm:
        print(
            f"\nEach in its own loop at {warm['horizon']} steps (warm caches): "
            + ", ".join(f"{k}: {v['median'] * 1e3:.3f} ms" for k, v in warm.items() if isinstance(v, dict))
            + "; "
            + ", ".join(f"{k}: {v:.2f}x" for k, v in warm.items() if isinstance(v, float))
        )
    batch = results.get("batch", {})
    hs = [h for h in HORIZONS if h in next(iter(batch.values()), {})]
    if batch:
        rows = [
            [name]
            + [f"{per_h[h]['median'] * 1e3:.2f} ms ({per_h[h]['page_faults_per_call']:.0f})" for h in hs]
            for name, per_h in batch.items()
            if not name.startswith("_")
        ]
        print("\n100 pedestrians at once, median (minor page faults per call)\n")
        print(_table(["variant"] + [f"{h} steps" for h in hs], rows))
    blas = results.get("blas", {})
    if blas.get("threadpoolctl"):
        print(
            "\nBLAS pin per call: "
            + ", ".join(
                f"{k}: {v['median'] * 1e6:.1f} us"
                for k, v in blas.items()
                if isinstance(v, dict) and "median" in v
            )
        )


def _ratios(lqr: dict, bare: dict) -> dict:
    """Medians of the predictions over the matching bare kernel, and numpy over compiled."""
    pairs = {
        "predict / bare (full covariances)": ("predict (compiled)", "bare kernel (full covariances)"),
        "predict_arrays / bare (position covariances)": (
            "predict_arrays (compiled)",
            "bare kernel (position covariances)",
        ),
        "predict_arrays full_cov / bare (full covariances)": (
            "predict_arrays full_cov (compiled)",
            "bare kernel (full covariances)",
        ),
        "predict (numpy, pinned per call) / predict_arrays (compiled)": (
            "predict (numpy, BLAS pinned per call)",
            "predict_arrays (compiled)",
        ),
        "predict (numpy, pinned per call) / predict (compiled)": (
            "predict (numpy, BLAS pinned per call)",
            "predict (compiled)",
        ),
        "predict (numpy, unpinned) / predict (numpy, pinned per call)": (
            "predict (numpy, BLAS default threads, unpinned)",
            "predict (numpy, BLAS pinned per call)",
        ),
    }
    both = {**lqr, **bare}
    return {
        k: {h: both[a][h]["median"] / both[b][h]["median"] for h in HORIZONS}
        for k, (a, b) in pairs.items()
        if a in both and b in both
    }


def other_predictor(tree: Path) -> Any:
    """An ``LQRPredictor`` (compiled) on ``paper_intersection`` from the ``prediction`` package
    of another copy of the repository at ``tree`` (e.g. ``git archive <rev> prediction | tar
    -x -C tree``), imported as ``prediction_other`` from a temporary copy whose imports are
    rewritten, to time two versions side by side in one process."""
    tmp = Path(tempfile.mkdtemp(prefix="pedmpc-other-"))
    atexit.register(shutil.rmtree, tmp, True)
    shutil.copytree(tree / "prediction", tmp / "prediction_other")
    pattern = re.compile(r"\b(from|import) prediction\b")
    for f in (tmp / "prediction_other").rglob("*.py"):
        f.write_text(pattern.sub(r"\1 prediction_other", f.read_text()))
    sys.path.insert(0, str(tmp))
    lqr = importlib.import_module("prediction_other.lqr")
    maps = importlib.import_module("prediction_other.maps")
    return lqr.LQRPredictor(maps.paper_intersection(), backend="numba")


def measure_ratios(
    runs: int, batch_runs: int, rounds: int = 1, other: Any = None, horizons: tuple[int, ...] = HORIZONS
) -> dict:
    """The array path against the bare kernels doing the same segment-steps, per horizon
    (``predict_arrays``, ``predict_arrays full_cov``, ``predict``; round robin, wall and CPU
    medians; ``rounds`` rounds, each ratio the median of the rounds'), and 100 pedestrians x
    200 steps (``predict_batch_arrays``), with the machine's load average before and after.
    ``other``: a predictor of another version (:func:`other_predictor`), timed in the same
    rounds (its variants prefixed ``other ``). ``horizons``: e.g. ``(1,)`` for the fixed cost
    of a call."""
    if not HAVE_NUMBA:
        return {}
    fast = LQRPredictor(paper_intersection(), backend="numba")
    out: dict[str, Any] = {"load_before": os.getloadavg(), "rounds": rounds, "horizons": {}}
    for h in horizons:
        calls, rows = _bare_calls(fast, h, 1)
        v: dict[str, Variant] = {
            **{
                k: (fn, runs, None)
                for k, (fn, _, _) in _compiled_calls(fast, h, runs).items()
                if "float32" not in k
            },
            **{k: (fn, runs, None) for k, (fn, _, _) in calls.items() if "dense" not in k},
        }
        if other is not None:
            v.update(
                {
                    f"other {k}": (fn, runs, None)
                    for k, (fn, _, _) in _compiled_calls(other, h, runs).items()
                    if "float32" not in k
                }
            )
        per_round = [time_side_by_side(v, warmup=20) for _ in range(rounds)]
        out["horizons"][h] = {"segment_steps": rows, **_median_round(per_round)}
    states = _batch_states()
    batch: dict[str, Variant] = {
        "predict_batch_arrays": (lambda: fast.predict_batch_arrays(states, horizon=200), batch_runs, None)
    }
    if other is not None:
        batch["other predict_batch_arrays"] = (
            lambda: other.predict_batch_arrays(states, horizon=200),
            batch_runs,
            None,
        )
    out["batch_100x200"] = time_side_by_side(batch, warmup=3)
    out["load_after"] = os.getloadavg()
    return out


def _median_round(per_round: list[dict[str, dict]]) -> dict[str, dict]:
    """Per variant: the median over rounds of the wall and CPU medians [s], and of the ratio
    of each to the bare kernel of its arithmetic (``ratio``, ``cpu_ratio``)."""
    out = {}
    for name in per_round[0]:
        bare = (
            "bare kernel (position covariances)"
            if "predict_arrays (" in name
            else "bare kernel (full covariances)"
        )
        out[name] = {
            key: statistics.median(r[name][key] for r in per_round) for key in ("median", "cpu_median")
        }
        if not name.startswith("bare"):
            out[name]["ratio"] = statistics.median(r[name]["median"] / r[bare]["median"] for r in per_round)
            out[name]["cpu_ratio"] = statistics.median(
                r[name]["cpu_median"] / r[bare]["cpu_median"] for r in per_round
            )
    return out


def print_ratios(res: dict) -> None:
    """Markdown tables of :func:`measure_ratios`."""
    if not res:
        print("numba not installed: no compiled path to measure")
        return
    hs = list(res["horizons"])
    first = res["horizons"][hs[0]]
    names = [n for n in first if n != "segment_steps" and not n.startswith("bare")]
    rows = [
        [f"{n} / bare ({clock})"] + [f"{res['horizons'][h][n][key]:.2f}x" for h in hs]
        for n in names
        for clock, key in (("wall", "ratio"), ("CPU", "cpu_ratio"))
    ]
    print(_table(["ratio (medians)"] + [f"{h} steps" for h in hs], rows))
    rows = [
        [n]
        + [
            f"{res['horizons'][h][n]['median'] * 1e3:.3f} / "
            f"{res['horizons'][h][n]['cpu_median'] * 1e3:.3f} ms"
            for h in hs
        ]
        for n in first
        if n != "segment_steps"
    ]
    print("\n" + _table(["wall / CPU (medians)"] + [f"{h} steps" for h in hs], rows))
    for name, b in res["batch_100x200"].items():
        print(
            f"\n100 pedestrians x 200 steps, {name}: {b['median'] * 1e3:.2f} ms wall, "
            f"{b['cpu_median'] * 1e3:.2f} ms CPU (median of {b['runs']})"
        )
    print(f"\n{res['rounds']} round(s); load average before {res['load_before']}, after {res['load_after']}")


def _batch_states() -> np.ndarray:
    """100 pedestrians about the paper's ``x0`` (seeded)."""
    rng = np.random.default_rng(0)
    states = np.tile(X0, (100, 1))
    states[:, 1] += rng.uniform(-9.0, 5.0, 100)
    states[:, 2] = rng.uniform(0.6, 1.8, 100)
    return states


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="runs per horizon (paper: 1000)")
    ap.add_argument("--quick", action="store_true", help="100 runs, for a smoke test")
    ap.add_argument(
        "--ratios",
        action="store_true",
        help="only the array path against the bare kernels and the 100-pedestrian "
        "batch (writes predictor_ratios.json)",
    )
    ap.add_argument("--rounds", type=int, default=1, help="--ratios: rounds (median of them)")
    ap.add_argument(
        "--horizons",
        type=lambda t: tuple(int(h) for h in t.split(",")),
        default=HORIZONS,
        help="--ratios: comma-separated horizons [steps] (default 50,100,150,200)",
    )
    ap.add_argument(
        "--against",
        type=Path,
        default=None,
        help="--ratios: also time the prediction package of this copy of the "
        "repository, side by side (other_predictor)",
    )
    args = ap.parse_args(argv)
    runs = 100 if args.quick else args.runs
    if args.ratios:
        other = other_predictor(args.against) if args.against else None
        res = measure_ratios(runs, max(20, runs // 20), args.rounds, other, args.horizons)
        print_ratios(res)
        print(f"wrote {write_json('predictor_ratios', {'machine': machine(), **res})}")
        return 0
    lqr, bare, counts = measure_single(runs)
    results = {
        "machine": {**machine(), "lscpu": _lscpu(), "blas": "pinned by the library"},
        "x0": X0.tolist(),
        "map": "paper_intersection",
        "lqr": lqr,
        "bare_kernel": bare,
        "segments": counts,
        "ratios": _ratios(lqr, bare),
        "warm_loops": measure_warm(runs),
        "batch": measure_batch(max(5, runs // 50), HORIZONS),
        "blas": measure_blas(runs),
    }
    set_blas_threads(1)  # the RL baseline's numpy work, as before: one BLAS thread
    try:
        from rl_runtime import measure_rl  # noqa: PLC0415

        results["rl"] = measure_rl(horizons=HORIZONS, n_runs=max(10, runs // 20))
    except ImportError as exc:
        print(f"(RL baseline not measured: {exc})")
    set_blas_threads(None)
    print_tables(results, runs)
    path = write_json("predictor_runtime", results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
