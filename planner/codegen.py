"""Compiled CasADi functions: C code generation, a C compiler and an on-disk cache.

:func:`compile_functions` writes the C code of a few :class:`casadi.Function` objects into one
source (``casadi.CodeGenerator``), compiles it with ``gcc -O2 -shared -fPIC`` into a shared
library and loads each function back with ``casadi.external``. The library is cached on disk
under a name holding a hash of the generated source, the compiler, its flags and the CasADi
version: any change of the problem definition (horizon, slots, weights, vehicle, ...) gives a
new file, an unchanged problem reuses the old one without compiling. :func:`compile_library`
does the same for a whole C source with extra flags (the direct HPIPM driver,
:mod:`planner.hpipm_driver`).

- Cache location: ``$PEDMPC_CACHE`` if set, else ``~/.cache/pedmpc/mpc``. Clear it with
  ``rm -rf ~/.cache/pedmpc/mpc`` or :func:`clear_cache` (files are rebuilt on demand).
- Compiler: ``$PEDMPC_CC``, else ``$CC``, else ``gcc`` or ``cc`` on the ``PATH``.
- ``$PEDMPC_CODEGEN`` = ``0`` / ``off`` / ``false`` disables compilation wherever the planner's
  ``MPCConfig.codegen`` is left at None; ``1`` / ``on`` / ``true`` (or unset) enables it.

Whenever generating, compiling or loading fails (no compiler, a read-only cache, a compiler
error), the original functions are returned with a note saying why: they are evaluated by
CasADi's virtual machine, with the same results (a few ulp apart).
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

#: Flags of the compiler call (the source file and ``-o`` target follow).
CFLAGS = ("-O2", "-shared", "-fPIC")
#: Longest accepted compile [s] before giving up (the library is then not used).
COMPILE_TIMEOUT = 300.0
_TRUE = ("1", "on", "true", "yes")
_FALSE = ("0", "off", "false", "no")

_compile_count = 0  # compiler runs in this process (for tests and benchmarks)


@dataclass(frozen=True)
class Compiled:
    """Functions ready to call, and how they were obtained.

    Attributes
    ----------
    functions : dict of str to casadi.Function
        By name: ``casadi.external`` functions of the compiled library, or the originals.
    compiled : bool
        The functions come from a compiled library.
    note : str
        ``"compiled <path> in <t> s"``, ``"cached <path>"`` or ``"casadi vm: <reason>"``.
    path : Path or None
        The shared library, when used.
    """

    functions: dict[str, ca.Function]
    compiled: bool
    note: str
    path: Path | None = None


def cache_dir() -> Path:
    """Directory of the compiled libraries: ``$PEDMPC_CACHE`` or ``~/.cache/pedmpc/mpc``."""
    env = os.environ.get("PEDMPC_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "pedmpc" / "mpc"


def env_enabled() -> bool:
    """Code generation allowed by ``$PEDMPC_CODEGEN`` (unset: allowed).

    Raises
    ------
    ValueError
        On a value that is neither on nor off.
    """
    value = os.environ.get("PEDMPC_CODEGEN", "1").strip().lower()
    if value in _TRUE:
        return True
    if value in _FALSE:
        return False
    raise ValueError(f"PEDMPC_CODEGEN must be one of {_TRUE + _FALSE}, got {value!r}")


def find_compiler() -> str | None:
    """The C compiler: ``$PEDMPC_CC``, ``$CC``, or ``gcc``/``cc`` on the ``PATH`` (None: none)."""
    for var in ("PEDMPC_CC", "CC"):
        value = os.environ.get(var)
        if value:
            return shutil.which(value)
    return shutil.which("gcc") or shutil.which("cc")


def compile_count() -> int:
    """Compiler runs of this process so far (a cache hit does not count)."""
    return _compile_count


def clear_cache(directory: Path | None = None) -> int:
    """Delete the compiled libraries in ``directory`` (default :func:`cache_dir`); returns
    how many files were removed."""
    root = cache_dir() if directory is None else Path(directory)
    removed = 0
    for path in root.glob("*.so"):
        path.unlink(missing_ok=True)
        removed += 1
    return removed


def generated_source(name: str, functions: Sequence[ca.Function]) -> str:
    """The C source of ``functions`` in one translation unit named ``name``."""
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False, "verbose": False})
    for fn in functions:
        gen.add(fn)
    return gen.dump()


def source_hash(source: str, compiler: str) -> str:
    """First 16 hex digits of the SHA-256 of what determines the library."""
    key = "\n".join([source, compiler, " ".join(CFLAGS), ca.CasadiMeta.version(), platform.machine()])
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def compile_functions(
    name: str, functions: Sequence[ca.Function], *, directory: Path | None = None
) -> Compiled:
    """Compiled versions of ``functions`` (from the cache, or compiled now), or the originals
    with a note when that is not possible.

    Parameters
    ----------
    name : str
        Stem of the library file (``<name>_<hash>.so``).
    functions : sequence of casadi.Function
        SX or MX functions that CasADi can generate C code for.
    directory : Path, optional
        Cache directory (default :func:`cache_dir`).
    """
    originals = {fn.name(): fn for fn in functions}
    compiler = find_compiler()
    if compiler is None:
        wanted = os.environ.get("PEDMPC_CC") or os.environ.get("CC") or "gcc"
        return Compiled(originals, False, f"casadi vm: no C compiler ({wanted!r} not found)")
    try:
        source = generated_source(name, functions)
    except RuntimeError as exc:
        return Compiled(originals, False, f"casadi vm: code generation failed: {_first(exc)}")
    root = cache_dir() if directory is None else Path(directory)
    lib = root / f"{name}_{source_hash(source, compiler)}.so"
    note = f"cached {lib}"
    if not lib.exists():
        t0 = time.perf_counter()
        error = _compile(source, compiler, lib)
        if error is not None:
            return Compiled(originals, False, f"casadi vm: {error}")
        note = f"compiled {lib} in {time.perf_counter() - t0:.1f} s"
    try:
        loaded = {n: ca.external(n, str(lib)) for n in originals}
    except RuntimeError as exc:
        return Compiled(originals, False, f"casadi vm: loading {lib} failed: {_first(exc)}")
    return Compiled(loaded, True, note, lib)


def compile_library(
    name: str, source: str, flags: Sequence[str] = (), *, directory: Path | None = None
) -> tuple[Path | None, str]:
    """A shared library of the C ``source`` (from the cache, or compiled now).

    Parameters
    ----------
    name : str
        Stem of the library file (``<name>_<hash>.so``).
    source : str
        The whole translation unit.
    flags : sequence of str
        Extra compiler and linker flags after the source (include and library paths, ``-l``
        options); part of the hash.
    directory : Path, optional
        Cache directory (default :func:`cache_dir`).

    Returns
    -------
    path : Path or None
        The library, None when it could not be built.
    note : str
        ``"compiled <path> in <t> s"``, ``"cached <path>"`` or why it failed.
    """
    compiler = find_compiler()
    if compiler is None:
        return None, "no C compiler"
    root = cache_dir() if directory is None else Path(directory)
    lib = root / f"{name}_{source_hash(source + chr(10).join(flags), compiler)}.so"
    if lib.exists():
        return lib, f"cached {lib}"
    t0 = time.perf_counter()
    error = _compile(source, compiler, lib, tuple(flags))
    if error is not None:
        return None, error
    return lib, f"compiled {lib} in {time.perf_counter() - t0:.1f} s"


def _compile(source: str, compiler: str, lib: Path, flags: tuple[str, ...] = ()) -> str | None:
    """Compile ``source`` into ``lib`` (atomically: a temporary file, then a rename) with the
    extra ``flags``; returns None or what went wrong."""
    global _compile_count
    try:
        lib.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=lib.parent, prefix=".build-") as tmp:
            src, out = Path(tmp) / f"{lib.stem}.c", Path(tmp) / lib.name
            src.write_text(source)
            _compile_count += 1
            proc = subprocess.run(
                [compiler, *CFLAGS, str(src), "-o", str(out), *flags, "-lm"],
                capture_output=True,
                text=True,
                timeout=COMPILE_TIMEOUT,
                check=False,
            )
            if proc.returncode != 0:
                return f"{compiler} failed ({proc.returncode}): {proc.stderr.strip()[:300]}"
            os.replace(out, lib)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"compiling into {lib.parent} failed: {exc}"
    return None


def _first(exc: BaseException) -> str:
    """First non-empty line of an exception's message."""
    lines = [s for s in str(exc).splitlines() if s.strip()]
    return lines[0] if lines else type(exc).__name__
