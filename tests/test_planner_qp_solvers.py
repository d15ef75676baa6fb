"""QP solvers of the RTI planner, compiled functions and their cache.

Every planner here is small (N = 10, one or two slots) and uses CasADi's virtual machine,
except the module's one compiled problem (a temporary cache: one compiler run per session),
solved by CasADi's conic (the direct HPIPM driver: ``tests/test_planner_hpipm_driver.py``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from planner import MPCConfig, MPCPlanner, ObstacleArrays, codegen, straight_path
from prediction.errors import ParameterError
from tests.synthetic_predictions import constant_velocity_prediction

PATH = straight_path((2.0, -80.0), math.pi / 2, 200.0, speed=8.0)
SMALL = {"horizon": 10, "n_slots": 2, "n_discs": 3}
N = SMALL["horizon"]


def static_disc(centre: tuple[float, float], radius: float) -> ObstacleArrays:
    c = np.tile(np.asarray(centre, float), (1, N + 1, 1))
    return ObstacleArrays(c, np.tile(np.eye(2) / radius**2, (1, N + 1, 1, 1)))


#: (x0, obstacles, corridor_left): off the path on a free road, a pedestrian crossing ahead,
#: a disc in the lane with no room to pass
PROBLEMS = {
    "free road": (np.array([2.8, -70.0, math.pi / 2 + 0.1, 4.0]), None, 5.0),
    "crossing": (
        np.array([2.0, -62.0, math.pi / 2, 8.0]),
        [constant_velocity_prediction((0.5, -53.0), (1.3, 0.0), horizon=N)],
        5.0,
    ),
    "blocked lane": (np.array([2.0, -60.0, math.pi / 2, 8.0]), static_disc((2.0, -50.0), 1.5), 0.5),
}


def first_control(qp_solver: str, problem: str, **options) -> np.ndarray:
    x0, obstacles, left = PROBLEMS[problem]
    planner = MPCPlanner(
        MPCConfig(qp_solver=qp_solver, codegen=False, corridor_left=left, **SMALL, **options)
    )
    r = planner.solve(x0, obstacles, reference=PATH)
    assert r.success, r.status
    return r.control


@pytest.fixture(scope="module")
def defaults() -> dict[str, np.ndarray]:
    return {name: first_control("hpipm", name) for name in PROBLEMS}


def test_the_fixed_problems_need_different_inputs(defaults) -> None:
    # not a vacuous comparison: the three first inputs differ and none is zero
    u = np.array(list(defaults.values()))
    assert np.all(np.linalg.norm(u, axis=1) > 1e-2)
    assert np.min([np.linalg.norm(a - b) for i, a in enumerate(u) for b in u[i + 1 :]]) > 1e-2
    assert defaults["blocked lane"][0] < -1.0  # brakes for the disc


@pytest.mark.parametrize("qp_solver", ["piqp", "osqp", "daqp", "qpoases"])
@pytest.mark.parametrize("problem", list(PROBLEMS))
def test_qp_solvers_give_the_default_first_control(defaults, qp_solver, problem) -> None:
    u = first_control(qp_solver, problem)
    np.testing.assert_allclose(u, defaults[problem], atol=2e-3 if qp_solver == "osqp" else 2e-4)


def test_hpipm_modes_agree_and_bad_options_are_reported(defaults) -> None:
    u = first_control("hpipm", "crossing", qp_options={"hpipm": {"mode": "robust"}})
    np.testing.assert_allclose(u, defaults["crossing"], atol=2e-4)
    with pytest.raises(ParameterError, match="Unknown mode"):
        MPCPlanner(MPCConfig(codegen=False, qp_options={"hpipm": {"mode": "fastest"}}, **SMALL))
    with pytest.raises(ParameterError, match="qp_options"):
        MPCConfig(qp_options=["mode", "speed"])


def test_qp_bounds_are_the_planner_bounds_finite() -> None:
    """The QP data function rebuilds the variable bounds from z0 and the speed bounds: they
    must equal the numpy bounds, clipped to +-QP_BOUND, with z0 fixed."""
    from planner.guess import cold_guess
    from planner.qp import QP_BOUND

    planner = MPCPlanner(MPCConfig(codegen=False, **SMALL))
    lay = planner.layout
    z0 = np.array([2.0, -60.0, math.pi / 2, 12.0, 0.3, -0.05])
    vmax = planner._bounds.speed_bounds(z0[3], speed_limit=7.0)
    lbx, ubx = planner._bounds.bounds(z0, vmax)
    np.testing.assert_allclose(vmax, np.maximum(7.0, 12.0 - 0.45 * np.arange(1, N + 1)))
    assert np.all(ubx[lay.speed_idx] == vmax)
    w = cold_guess(lay, 0.1, z0, PATH, float(PATH.project(z0[:2]))) + 0.01
    p = np.zeros(lay.n_params)
    p[:6] = z0
    out = planner.solver.data_fn.call([ca.DM(w), ca.DM(p), ca.DM(vmax)])
    np.testing.assert_allclose(np.asarray(out[5]).ravel(), np.clip(lbx - w, -QP_BOUND, QP_BOUND))
    np.testing.assert_allclose(np.asarray(out[6]).ravel(), np.clip(ubx - w, -QP_BOUND, QP_BOUND))
    assert np.all(lbx[lay.z_idx[0]] == z0) and np.all(ubx[lay.z_idx[0]] == z0)
    assert np.max(np.abs(np.asarray(out[3]))) <= QP_BOUND and np.max(np.asarray(out[4])) <= QP_BOUND


# ------------------------------------------------------------------ compiled functions
@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("pedmpc_cache")


@pytest.fixture(scope="module")
def compiled(cache) -> tuple[MPCPlanner, int]:
    """The module's one compiled planner, and the compiler runs it took."""
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    before = codegen.compile_count()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PEDMPC_CACHE", str(cache))
        planner = MPCPlanner(MPCConfig(codegen=True, direct_qp=False, **SMALL))
    return planner, codegen.compile_count() - before


def run(planner: MPCPlanner, steps: int = 12) -> np.ndarray:
    x0, obstacles, _ = PROBLEMS["crossing"]
    from planner import step

    planner.reset()
    x, us = x0, []
    for _ in range(steps):
        r = planner.solve(x, obstacles, reference=PATH)
        us.append(r.control)
        x = step(x, r.control, 0.1)
    return np.array(us)


def test_compiled_and_virtual_machine_give_the_same_plans(compiled) -> None:
    planner, runs = compiled
    assert runs == 1 and planner.backend.startswith("compiled ")
    vm = MPCPlanner(MPCConfig(codegen=False, **SMALL))
    assert vm.backend == "casadi vm: code generation disabled"
    u_c, u_vm = run(planner), run(vm)
    assert np.ptp(u_c[:, 0]) > 0.1  # the inputs do change over the run
    np.testing.assert_allclose(u_c, u_vm, atol=1e-9)


def test_second_build_reuses_the_cached_library(compiled, cache, monkeypatch) -> None:
    planner, _ = compiled
    libs = sorted(cache.glob("*.so"))
    assert len(libs) == 1
    mtime = libs[0].stat().st_mtime_ns
    before = codegen.compile_count()
    monkeypatch.setenv("PEDMPC_CACHE", str(cache))
    again = MPCPlanner(MPCConfig(codegen=True, direct_qp=False, **SMALL))
    assert codegen.compile_count() == before  # no compiler run
    assert again.backend == f"cached {libs[0]}"
    assert libs[0].stat().st_mtime_ns == mtime
    # parameters that are not part of the problem's code (levels, corridor) share the library
    other = MPCPlanner(MPCConfig(codegen=True, direct_qp=False, confidence=0.95, corridor_left=2.0, **SMALL))
    assert other.backend == again.backend and codegen.compile_count() == before


def test_the_library_name_changes_with_the_problem() -> None:
    def source(**kw):
        planner = MPCPlanner(MPCConfig(codegen=False, **{**SMALL, **kw}))
        fns = [planner.solver.data_fn, planner.solver.project_fn, planner.solver.rollout_fn]
        return codegen.source_hash(codegen.generated_source("pedmpc_qp", fns), "gcc")

    base = source()
    assert source() == base  # deterministic
    assert len({base, source(slack_penalty=500.0), source(n_slots=3), source(horizon=11)}) == 4


def test_missing_compiler_falls_back_with_a_note(tmp_path, monkeypatch, defaults) -> None:
    monkeypatch.delenv("PEDMPC_CODEGEN", raising=False)
    monkeypatch.setenv("PEDMPC_CACHE", str(tmp_path))
    monkeypatch.setenv("PEDMPC_CC", str(tmp_path / "no-such-cc"))
    before = codegen.compile_count()
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        explicit = MPCPlanner(MPCConfig(codegen=True, **SMALL))
    assert explicit.backend.startswith("casadi vm: no C compiler")
    implicit = MPCPlanner(MPCConfig(**SMALL))  # codegen=None: the same fallback, no warning
    assert implicit.backend == explicit.backend
    assert codegen.compile_count() == before and not list(tmp_path.glob("*.so"))
    x0, obstacles, _ = PROBLEMS["crossing"]
    r = implicit.solve(x0, obstacles, reference=PATH)
    np.testing.assert_allclose(r.control, defaults["crossing"], atol=1e-9)


def test_a_failing_compiler_falls_back_with_its_message(tmp_path, monkeypatch) -> None:
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'cc: fatal error: out of luck' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PEDMPC_CACHE", str(tmp_path))
    monkeypatch.setenv("PEDMPC_CC", str(fake))
    with pytest.warns(RuntimeWarning, match="out of luck"):
        planner = MPCPlanner(MPCConfig(codegen=True, **SMALL))
    assert planner.backend.startswith("casadi vm: ") and not list(tmp_path.glob("*.so"))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".build-")]  # cleaned up


def test_environment_switch(monkeypatch) -> None:
    monkeypatch.setenv("PEDMPC_CODEGEN", "0")
    assert MPCPlanner(MPCConfig(**SMALL)).backend == "casadi vm: code generation disabled"
    monkeypatch.setenv("PEDMPC_CODEGEN", "maybe")
    with pytest.raises(ValueError, match="PEDMPC_CODEGEN"):
        MPCPlanner(MPCConfig(**SMALL))
    with pytest.raises(ParameterError, match="codegen"):
        MPCConfig(codegen="yes")
    monkeypatch.delenv("PEDMPC_CACHE", raising=False)
    assert codegen.cache_dir() == Path.home() / ".cache" / "pedmpc" / "mpc"
    monkeypatch.setenv("PEDMPC_CACHE", "~/elsewhere")
    assert codegen.cache_dir() == Path(os.path.expanduser("~/elsewhere"))


def test_clear_cache_removes_the_libraries(tmp_path) -> None:
    (tmp_path / "pedmpc_qp_0123.so").write_bytes(b"x")
    (tmp_path / "keep.txt").write_text("x")
    assert codegen.clear_cache(tmp_path) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]
