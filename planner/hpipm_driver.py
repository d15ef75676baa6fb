"""The RTI iteration in one C call: QP data, HPIPM and the rollout projection, without CasADi.

:class:`HpipmDriver` compiles a small C driver (``planner/c/rti_driver.c``) together with the
generated C of the QP data function and the projection, linked against the HPIPM and BLASFEO
libraries that ship with the CasADi wheel (``casadi/libhpipm.so``, ``casadi/include``). One
:meth:`HpipmDriver.step` evaluates the QP data at ``w``, scatters it into HPIPM's per-stage
blocks the way CasADi's HPIPM interface does (the Hessian and gradient halved, ``b = -lba``
on the gap rows, bounds clipped at ``inf``), solves with the same dimensions and options and a
zero primal guess, and projects the step: the same arithmetic as the CasADi path
(``planner.qp.QPIterations`` with ``casadi.conic("hpipm")``), so the same iterates, without
the numpy-to-``DM`` conversions and the conic's per-call allocations.

The library is cached like the other compiled functions (:mod:`planner.codegen`): its name
holds a hash of the whole source, the flags (with the CasADi directory) and the CasADi
version.
"""

from __future__ import annotations

import ctypes
import math
import os
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from planner.codegen import compile_library, generated_source

#: Per-stage blocks of the QP buffer, in the driver's order (``planner/c/rti_driver.c``).
FIELDS = ("A", "B", "b", "Q", "S", "R", "q", "r", "lbx", "ubx", "lbu", "ubu", "C", "D", "lg", "ug", "I")
#: HPIPM's ``hpipm_mode`` values.
MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
#: The HPIPM options of CasADi's interface that the driver sets (the same struct fields).
OPTIONS = (
    "mu0",
    "alpha_min",
    "res_g_max",
    "res_b_max",
    "res_d_max",
    "res_m_max",
    "reg_prim",
    "lam_min",
    "t_min",
    "iter_max",
    "stat_max",
    "pred_corr",
    "cond_pred_corr",
    "itref_pred_max",
    "itref_corr_max",
    "lq_fact",
    "warm_start",
    "abs_form",
    "comp_dual_sol_eq",
    "comp_res_exit",
)
_DRIVER_C = Path(__file__).with_name("c") / "rti_driver.c"


class DriverUnavailable(RuntimeError):
    """The direct driver cannot be used for this problem or on this machine."""


def casadi_dir() -> Path:
    """Directory of the CasADi package (its ``libhpipm.so``, ``libblasfeo.so``, ``include/``)."""
    return Path(ca.__file__).resolve().parent


def link_flags() -> tuple[str, ...]:
    """Compiler flags for HPIPM's headers and the CasADi wheel's HPIPM and BLASFEO.

    Raises
    ------
    DriverUnavailable
        When the wheel holds no HPIPM library or headers.
    """
    root = casadi_dir()
    if not (root / "libhpipm.so").exists() or not (root / "include" / "hpipm_d_ocp_qp_ipm.h").exists():
        raise DriverUnavailable(f"no libhpipm.so / HPIPM headers in {root}")
    return (
        f"-I{root / 'include'}",
        f"-L{root}",
        "-lhpipm",
        "-lblasfeo",
        f"-Wl,-rpath,{root}",
        "-Wl,-Bsymbolic",
    )


class StageDims:
    """Stage dimensions ``nx, nu, ng`` (length ``N + 1``) and the offsets they imply.

    Parameters
    ----------
    nx, nu, ng : sequence of int
        States, inputs and general constraints of stages ``0..N`` (``nu[N] = ng[N] = 0`` here).
    """

    def __init__(self, nx: Sequence[int], nu: Sequence[int], ng: Sequence[int]) -> None:
        self.nx, self.nu, self.ng = (np.asarray(v, dtype=np.int32) for v in (nx, nu, ng))
        self.N = len(self.nx) - 1
        sizes = self.nx + self.nu
        self.col0 = np.concatenate([[0], np.cumsum(sizes)])  # first variable of each stage
        rows = np.append(self.nx[1:], 0) + self.ng
        self.row0 = np.concatenate([[0], np.cumsum(rows)])  # first constraint row of each stage

    def block_sizes(self, k: int) -> dict[str, int]:
        """Entries of each block of stage ``k`` (0: none)."""
        nx, nu, ng = int(self.nx[k]), int(self.nu[k]), int(self.ng[k])
        nx1 = int(self.nx[k + 1]) if k < self.N else 0
        return {
            "A": nx1 * nx,
            "B": nx1 * nu,
            "b": nx1,
            "Q": nx * nx,
            "S": nu * nx,
            "R": nu * nu,
            "q": nx,
            "r": nu,
            "lbx": nx,
            "ubx": nx,
            "lbu": nu,
            "ubu": nu,
            "C": ng * nx,
            "D": ng * nu,
            "lg": ng,
            "ug": ng,
            "I": nx1,
        }

    def offsets(self) -> tuple[np.ndarray, int]:
        """Offsets ``(N + 1, 17)`` of every block in the QP buffer (-1: the stage has none)
        and the buffer length."""
        out = np.full((self.N + 1, len(FIELDS)), -1, dtype=np.int32)
        pos = 0
        for k in range(self.N + 1):
            sizes = self.block_sizes(k)
            for f, name in enumerate(FIELDS):
                if name in ("A", "B", "b", "I") and k == self.N:
                    continue
                out[k, f] = pos
                pos += sizes[name]
        return out, pos

    def variable(self, c: int) -> tuple[int, int]:
        """Stage and position within the stage ``[x, u]`` of variable ``c``."""
        k = int(np.searchsorted(self.col0, c, side="right") - 1)
        return k, c - int(self.col0[k])

    def row(self, r: int) -> tuple[int, int]:
        """Stage and position within the stage's rows ``[gap, general]`` of row ``r``."""
        k = int(np.searchsorted(self.row0, r, side="right") - 1)
        return k, r - int(self.row0[k])


def _hessian_map(dims: StageDims, sp: ca.Sparsity, off: np.ndarray) -> tuple[list[int], list[float]]:
    """Destinations of the Hessian's nonzeros in ``Q``, ``S`` (lower block), ``R``; halved."""
    dst = []
    F = {name: i for i, name in enumerate(FIELDS)}
    for r, c in zip(*sp.get_triplet(), strict=True):
        (kr, i), (kc, j) = dims.variable(r), dims.variable(c)
        if kr != kc:
            raise DriverUnavailable(f"Hessian entry ({r}, {c}) couples stages {kr} and {kc}")
        nx, nu = int(dims.nx[kr]), int(dims.nu[kr])
        if i < nx and j < nx:
            dst.append(off[kr, F["Q"]] + i + j * nx)
        elif i >= nx and j >= nx:
            dst.append(off[kr, F["R"]] + (i - nx) + (j - nx) * nu)
        elif i >= nx:
            dst.append(off[kr, F["S"]] + (i - nx) + j * nu)
        else:
            dst.append(-1)  # the upper block S^T: HPIPM takes S
    return dst, [0.5] * len(dst)


def _jacobian_map(dims: StageDims, sp: ca.Sparsity, off: np.ndarray) -> list[int]:
    """Destinations of the constraint matrix's nonzeros in ``A``, ``B``, ``C``, ``D`` and
    the ``I`` of the next state."""
    F = {name: i for i, name in enumerate(FIELDS)}
    dst = []
    for r, c in zip(*sp.get_triplet(), strict=True):
        (k, i), (kc, j) = dims.row(r), dims.variable(c)
        nx, nx1 = int(dims.nx[k]), int(dims.nx[k + 1]) if k < dims.N else 0
        ng = int(dims.ng[k])
        if kc == k + 1 and i < nx1 and j == i:
            dst.append(off[k, F["I"]] + i)
        elif kc != k:
            raise DriverUnavailable(f"constraint entry ({r}, {c}) outside the stage structure")
        elif i < nx1:
            dst.append(off[k, F["A"]] + i + j * nx1 if j < nx else off[k, F["B"]] + i + (j - nx) * nx1)
        else:
            g = i - nx1
            dst.append(off[k, F["C"]] + g + j * ng if j < nx else off[k, F["D"]] + g + (j - nx) * ng)
    return dst


def _vector_map(
    dims: StageDims, n: int, off: np.ndarray, by_row: bool, names: tuple[str, str], gap_scale: float
) -> tuple[list[int], list[float]]:
    """Destinations and factors of a dense vector: by variable into ``names`` (state, input
    part), or by constraint row into ``names`` (gap part scaled by ``gap_scale``, general
    part); a gap scale of 0 drops the gap rows."""
    F = {name: i for i, name in enumerate(FIELDS)}
    dst, scl = [], []
    for e in range(n):
        k, i = dims.row(e) if by_row else dims.variable(e)
        first = int(dims.nx[k + 1]) if by_row and k < dims.N else int(dims.nx[k]) if not by_row else 0
        if i < first:
            dst.append(off[k, F[names[0]]] + i if gap_scale != 0 else -1)
            scl.append(gap_scale)
        else:
            dst.append(off[k, F[names[1]]] + i - first)
            scl.append(1.0)
    return dst, scl


def scatter_maps(dims: StageDims, data_fn: ca.Function) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sizes, destinations and factors of the nonzeros of ``data_fn``'s outputs ``(H, g, A,
    lba, uba, lbx, ubx)`` in the QP buffer (destination -1: not used).

    Raises
    ------
    DriverUnavailable
        When the QP does not have the stage structure of ``dims``.
    """
    off, _ = dims.offsets()
    n_w, n_a = int(dims.col0[-1]), int(dims.row0[-1])
    if data_fn.n_out() != 7 or data_fn.size1_out(0) != n_w or data_fn.size1_out(2) != n_a:
        raise DriverUnavailable("QP data function does not match the stage dimensions")
    h_dst, h_scl = _hessian_map(dims, data_fn.sparsity_out(0), off)
    g_dst, g_scl = _vector_map(dims, n_w, off, False, ("q", "r"), 1.0)
    a_dst = _jacobian_map(dims, data_fn.sparsity_out(2), off)
    lba = _vector_map(dims, n_a, off, True, ("b", "lg"), -1.0)
    uba = _vector_map(dims, n_a, off, True, ("b", "ug"), 0.0)
    lbx = _vector_map(dims, n_w, off, False, ("lbx", "lbu"), 1.0)
    ubx = _vector_map(dims, n_w, off, False, ("ubx", "ubu"), 1.0)
    parts = [
        (h_dst, h_scl),
        (g_dst, [0.5] * n_w),
        (a_dst, [1.0] * len(a_dst)),
        lba,
        uba,
        lbx,
        ubx,
    ]
    for i, (d, _) in enumerate(parts):
        if len(d) != data_fn.nnz_out(i) or not data_fn.sparsity_out(i).is_dense() and i not in (0, 2):
            raise DriverUnavailable(f"QP data output {i} has an unexpected sparsity")
    nnz = np.array([len(d) for d, _ in parts], dtype=np.int32)
    dst = np.concatenate([np.asarray(d, dtype=np.int32) for d, _ in parts])
    scl = np.concatenate([np.asarray(s, dtype=float) for _, s in parts])
    return nnz, dst, scl


def _pointer(a: np.ndarray) -> int:
    """Address of a contiguous array's data (for ``ctypes`` arguments)."""
    return int(a.ctypes.data)


def _load(path: Path) -> ctypes.CDLL:
    """The driver library with the argument types of its functions."""
    lib = ctypes.CDLL(str(path))
    vp, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    lib.pedmpc_rti_create.restype = vp
    lib.pedmpc_rti_create.argtypes = [i, vp, vp, vp, vp, i, i, vp, vp, vp, i, d]
    lib.pedmpc_rti_option.restype = i
    lib.pedmpc_rti_option.argtypes = [vp, ctypes.c_char_p, d]
    lib.pedmpc_rti_setup.restype = i
    lib.pedmpc_rti_setup.argtypes = [vp]
    lib.pedmpc_rti_step.restype = i
    lib.pedmpc_rti_step.argtypes = [vp, vp, vp, vp, vp, vp, vp]
    lib.pedmpc_rti_free.restype = None
    lib.pedmpc_rti_free.argtypes = [vp]
    return lib


class HpipmDriver:
    """QP data, HPIPM and projection of one RTI iteration in one C call.

    Parameters
    ----------
    dims : StageDims
        Stage dimensions of the QP (as passed to CasADi's ``conic("hpipm")``).
    data_fn, project_fn : casadi.Function
        ``(w, p, vmax) -> (H, g, A, lba, uba, lbx, ubx)`` and ``(w, dw, p) -> (w_new, max
        |dw|, |dw|^2)`` (:func:`planner.qp.qp_data_function`, :func:`planner.qp.project_function`).
    options : dict
        HPIPM options as for CasADi's interface (``mode`` and any of :data:`OPTIONS`).
    inf : float
        Bounds beyond ``+-inf`` are clipped to it.

    Attributes
    ----------
    note : str
        How the library was obtained (``"compiled <path> in <t> s"``, ``"cached <path>"``).

    Raises
    ------
    DriverUnavailable
        When the options are not supported, there is no compiler or HPIPM, or building or
        loading fails.
    """

    def __init__(
        self, dims: StageDims, data_fn: ca.Function, project_fn: ca.Function, options: dict, inf: float
    ) -> None:
        unknown = sorted(set(options) - set(OPTIONS) - {"mode"})
        if unknown or options.get("mode", "robust") not in MODES:
            raise DriverUnavailable(f"HPIPM options not supported by the direct driver: {options}")
        nnz, dst, scl = scatter_maps(dims, data_fn)
        offsets, buf_len = dims.offsets()
        try:
            source = generated_source("pedmpc_rti", [data_fn, project_fn]) + _DRIVER_C.read_text()
        except (OSError, RuntimeError) as exc:
            raise DriverUnavailable(f"no driver source: {str(exc).splitlines()[0]}") from None
        path, note = compile_library("pedmpc_rti", source, link_flags())
        if path is None:
            raise DriverUnavailable(note)
        try:
            self._lib = _load(path)
        except OSError as exc:
            raise DriverUnavailable(f"loading {path} failed: {exc}") from None
        self.note = note
        self._keep = [dims.nx, dims.nu, dims.ng, offsets.ravel(), nnz, dst, scl]
        handle = self._lib.pedmpc_rti_create(
            dims.N, *(_pointer(a) for a in self._keep[:4]), buf_len, len(nnz),
            *(_pointer(a) for a in self._keep[4:]), MODES[options.get("mode", "robust")], inf,
        )  # fmt: skip
        if not handle:
            raise DriverUnavailable("the driver could not allocate its memory")
        self._handle: ctypes.c_void_p | None = ctypes.c_void_p(handle)
        for key, value in options.items():
            if key != "mode" and self._lib.pedmpc_rti_option(self._handle, key.encode(), float(value)):
                raise DriverUnavailable(f"HPIPM option {key!r} not supported")
        if self._lib.pedmpc_rti_setup(self._handle):
            raise DriverUnavailable("the driver could not allocate HPIPM's memory")
        self.n_w = int(dims.col0[-1])
        # persistent buffers at fixed addresses: w, p, vmax, w_new, (step, sq), (status, iters)
        self._w, self._w_new = np.zeros(self.n_w), np.zeros(self.n_w)
        self._p, self._vmax = np.zeros(data_fn.size1_in(1)), np.zeros(data_fn.size1_in(2))
        self._out, self._info = np.zeros(2), np.zeros(2, dtype=np.int32)
        bufs = (self._w, self._p, self._vmax, self._w_new, self._out, self._info)
        self._args = (self._handle, *(_pointer(a) for a in bufs))

    def set_parameters(self, p: np.ndarray, vmax: np.ndarray) -> None:
        """Parameters ``p`` and speed bounds ``vmax`` [m/s] of the following :meth:`iterate`
        calls (copied).

        Raises
        ------
        ValueError
            On arrays of the wrong size.
        """
        np.copyto(self._p, p)
        np.copyto(self._vmax, vmax)

    def iterate(self, w: np.ndarray) -> tuple[np.ndarray, float, float, int, int]:
        """One iteration at ``w`` with the parameters of :meth:`set_parameters`.

        Returns
        -------
        w_new : ndarray
            The projected iterate (a new array; ``w`` when HPIPM failed).
        step, sq : float
            ``max |dw|`` and ``|dw|^2`` (NaN when HPIPM failed).
        status, iterations : int
            HPIPM's return status (0: solved) and its interior-point iterations.

        Raises
        ------
        RuntimeError
            When a generated function reports an error.
        """
        np.copyto(self._w, w)
        code = self._lib.pedmpc_rti_step(*self._args)
        if code:
            raise RuntimeError(f"RTI driver: generated function failed ({code})")
        status, iters = int(self._info[0]), int(self._info[1])
        if status != 0:
            return w, math.nan, math.nan, status, iters
        return self._w_new.copy(), float(self._out[0]), float(self._out[1]), status, iters

    def step(
        self, w: np.ndarray, p: np.ndarray, vmax: np.ndarray
    ) -> tuple[np.ndarray, float, float, int, int]:
        """:meth:`set_parameters` then :meth:`iterate` at ``w``."""
        self.set_parameters(p, vmax)
        return self.iterate(w)

    def __del__(self) -> None:
        handle = getattr(self, "_handle", None)
        if handle is not None:
            self._lib.pedmpc_rti_free(handle)
            self._handle = None


def env_enabled() -> bool:
    """The driver allowed by ``$PEDMPC_DIRECT_QP`` (unset: allowed).

    Raises
    ------
    ValueError
        On a value that is neither on nor off.
    """
    value = os.environ.get("PEDMPC_DIRECT_QP", "1").strip().lower()
    if value in ("1", "on", "true", "yes"):
        return True
    if value in ("0", "off", "false", "no"):
        return False
    raise ValueError(f"PEDMPC_DIRECT_QP must be on (1/on/true/yes) or off (0/off/false/no), got {value!r}")


def direct_driver(
    dims: StageDims, data_fn: ca.Function, project_fn: ca.Function, conic_options: dict
) -> tuple[HpipmDriver | None, str]:
    """The driver for the QP that CasADi's ``conic("hpipm", ..., conic_options)`` would
    solve, or None and why not (options the driver does not reproduce, no HPIPM, a build
    failure)."""
    extra = sorted(set(conic_options) - {"error_on_fail", "N", "nx", "nu", "ng", "inf", "hpipm"})
    if extra or conic_options.get("error_on_fail") is not True:
        return None, f"conic options {extra or ['error_on_fail']} not reproduced by the driver"
    try:
        driver = HpipmDriver(
            dims, data_fn, project_fn, dict(conic_options.get("hpipm", {})), conic_options["inf"]
        )
    except DriverUnavailable as exc:
        return None, str(exc)
    return driver, driver.note
