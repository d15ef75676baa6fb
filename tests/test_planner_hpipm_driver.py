"""The direct HPIPM driver: the same iterates as CasADi's conic, its cache and its fallbacks.

One small problem (N = 10, two slots) compiled into a temporary cache: the QP data and
projection functions (``pedmpc_qp_*.so``) and the driver (``pedmpc_rti_*.so``).
"""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from planner import MPCConfig, MPCPlanner, codegen, step, straight_path
from planner.hpipm_driver import DriverUnavailable, StageDims, scatter_maps
from planner.qp import QPIterations
from prediction.errors import ParameterError
from tests.synthetic_predictions import constant_velocity_prediction

PATH = straight_path((2.0, -80.0), math.pi / 2, 200.0, speed=8.0)
SMALL = {"horizon": 10, "n_slots": 2, "n_discs": 3, "codegen": True}
X0 = np.array([2.0, -62.0, math.pi / 2, 8.0])
CROSSING = [constant_velocity_prediction((0.5, -53.0), (1.3, 0.0), horizon=10)]


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    return tmp_path_factory.mktemp("pedmpc_driver_cache")


@pytest.fixture
def in_cache(cache, monkeypatch) -> Path:
    monkeypatch.setenv("PEDMPC_CACHE", str(cache))
    monkeypatch.delenv("PEDMPC_DIRECT_QP", raising=False)
    return cache


def planner(**kw) -> MPCPlanner:
    return MPCPlanner(MPCConfig(**{**SMALL, **kw}))


def closed_loop(p: MPCPlanner, steps: int = 15) -> tuple[np.ndarray, list[str], list[int]]:
    """Inputs, statuses and iterations of a short closed loop past a crossing pedestrian."""
    x, us, status, iters = X0, [], [], []
    for _ in range(steps):
        r = p.solve(x, CROSSING, reference=PATH)
        us.append(r.control)
        status.append(r.status)
        iters.append(r.iterations)
        x = step(x, r.control, 0.1)
    return np.array(us), status, iters


@pytest.mark.parametrize("solver", ["rti", "sqp"])
def test_driver_and_conic_drive_the_same_closed_loop(in_cache, solver) -> None:
    direct, conic = planner(solver=solver, max_iter=8), planner(solver=solver, max_iter=8, direct_qp=False)
    assert isinstance(direct.solver, QPIterations) and direct.solver.driver is not None
    assert "; QP by hpipm driver: " in direct.backend and "QP by" not in conic.backend
    u_d, s_d, it_d = closed_loop(direct)
    u_c, s_c, it_c = closed_loop(conic)
    assert np.ptp(u_c[:, 0]) > 0.1  # the inputs do change over the loop
    assert max(it_c) >= 1 and s_d == s_c and it_d == it_c
    np.testing.assert_array_equal(u_d, u_c)  # the same arithmetic: bit for bit


def test_one_iteration_matches_the_conic_path(in_cache) -> None:
    p = planner()
    solver = p.solver
    assert isinstance(solver, QPIterations) and solver.driver is not None
    p.solve(X0, CROSSING, reference=PATH)  # fills the parameters
    w = p._warm.guess(np.concatenate([X0, [0.0, 0.0]]), PATH, float(PATH.project(X0[:2])))
    w = w + 0.01 * np.sin(np.arange(w.size))  # an iterate with dynamics gaps
    params, vmax = p._params.copy(), np.full(p.layout.horizon, 15.0)
    w_new, step_, sq, status, iters = solver.driver.step(w, params, vmax)
    data = solver.data_fn.call([ca.DM(w), ca.DM(params), ca.DM(vmax)])
    dw = solver.qp.call(data + solver.pad)[0]
    ref, ref_step, ref_sq = solver.project_fn.call([ca.DM(w), dw, ca.DM(params)])
    assert status == 0 and 1 <= iters <= 50 and step_ > 1e-3
    np.testing.assert_array_equal(w_new, np.asarray(ref).ravel())
    assert step_ == float(ref_step) and sq == float(ref_sq)


def test_the_driver_library_is_cached(in_cache) -> None:
    planner()  # built (or found) once in this cache
    before = codegen.compile_count()
    again = planner(confidence=0.95)  # a parameter: the same libraries
    assert codegen.compile_count() == before
    libs = sorted(in_cache.glob("pedmpc_rti_*.so"))
    assert len(libs) == 1 and again.backend.endswith(f"QP by hpipm driver: cached {libs[0]}")


def test_a_failed_qp_reports_the_same_status(in_cache) -> None:
    opts = {"hpipm": {"iter_max": 2}}
    direct, conic = planner(qp_options=opts), planner(qp_options=opts, direct_qp=False)
    assert "QP by hpipm driver" in direct.backend
    a = direct.solve(X0, CROSSING, reference=PATH)
    b = conic.solve(X0, CROSSING, reference=PATH)
    assert a.used_fallback and a.status == b.status == "fallback: QP failed (hpipm: 1)"
    np.testing.assert_array_equal(a.controls, b.controls)


def test_options_the_driver_does_not_reproduce_fall_back_to_the_conic(in_cache) -> None:
    quiet = planner(qp_options={"print_time": False})
    assert quiet.solver.driver is None  # type: ignore[union-attr]
    assert "QP by casadi conic: conic options ['print_time']" in quiet.backend
    with pytest.warns(RuntimeWarning, match="direct_qp=True"):
        planner(qp_options={"error_on_fail": False}, direct_qp=True)
    assert planner(qp_solver="piqp").backend.count("QP by") == 0


def test_switches(in_cache, monkeypatch) -> None:
    assert planner(codegen=False).solver.driver is None  # type: ignore[union-attr]
    monkeypatch.setenv("PEDMPC_DIRECT_QP", "0")
    assert planner().solver.driver is None  # type: ignore[union-attr]
    assert planner(direct_qp=True).solver.driver is not None  # type: ignore[union-attr]
    monkeypatch.setenv("PEDMPC_DIRECT_QP", "sometimes")
    with pytest.raises(ValueError, match="PEDMPC_DIRECT_QP"):
        planner()
    with pytest.raises(ParameterError, match="direct_qp"):
        MPCConfig(direct_qp="yes")  # type: ignore[arg-type]


def test_scatter_maps_place_every_entry_once() -> None:
    p = MPCPlanner(MPCConfig(horizon=10, n_slots=2, n_discs=3, codegen=False))
    lay, N = p.layout, p.layout.horizon
    dims = StageDims([6] * (N + 1), [4] * N + [0], [lay.n_path] * N + [0])
    nnz, dst, scl = scatter_maps(dims, p.solver.data_fn)  # type: ignore[union-attr]
    _, buf_len = dims.offsets()
    used = dst[dst >= 0]
    assert nnz.sum() == dst.size == scl.size and used.size == np.unique(used).size
    assert used.max() < buf_len and set(np.unique(scl)) == {-1.0, 0.0, 0.5, 1.0}
    coupled = ca.Function("bad", [ca.SX.sym("x")], [ca.SX.zeros(1)] * 7)
    with pytest.raises(DriverUnavailable):
        scatter_maps(dims, coupled)


def test_no_hpipm_library_falls_back_to_the_conic(in_cache, monkeypatch, tmp_path) -> None:
    import planner.hpipm_driver as hd

    monkeypatch.setattr(hd, "casadi_dir", lambda: tmp_path)
    p = planner()
    assert p.solver.driver is None  # type: ignore[union-attr]
    assert p.backend.endswith(f"QP by casadi conic: no libhpipm.so / HPIPM headers in {tmp_path}")
    u, _, _ = closed_loop(p, steps=2)
    assert np.all(np.isfinite(u))
