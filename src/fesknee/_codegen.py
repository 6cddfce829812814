"""Code generation for the hot paths: CasADi functions compiled to C, cached on disk.

CasADi's virtual machine is exact but slow for the small, call-heavy functions
of a simulation or a real-time controller, and a Python call of a CasADi
function costs tens of microseconds in argument conversion. Two remedies are
used where they pay:

- :func:`compile_library` writes C for a set of CasADi functions (plus optional
  hand-written C around them), compiles it with the system C compiler and loads
  it with :mod:`ctypes`; the shared library is cached under
  ``$FESKNEE_CACHE_DIR`` (default ``~/.cache/fesknee``), keyed by a hash of the
  source, so the compiler runs once per machine and model version.
- :func:`fast_function` returns a CasADi function backed by that library
  (``casadi.external``), or the original function when no compiler is available.

Set ``FESKNEE_CODEGEN=0`` to disable compilation (the CasADi virtual machine is
used instead; results agree to rounding).

Examples
--------
>>> import casadi as ca
>>> x = ca.SX.sym("x")
>>> f = fast_function(ca.Function("twice", [x], [2 * x]))
>>> float(f(3.0))
6.0
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["codegen_enabled", "compile_library", "fast_function", "cache_dir"]

_CFLAGS = ("-O2", "-shared", "-fPIC")
_LIBS: dict[str, ctypes.CDLL | None] = {}


def codegen_enabled() -> bool:
    """True unless ``FESKNEE_CODEGEN=0`` or no C compiler (``$CC``, ``cc``, ``gcc``) is found."""
    if os.environ.get("FESKNEE_CODEGEN", "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    return _compiler() is not None


def _compiler() -> str | None:
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return shutil.which(cc)
    return None


def cache_dir() -> Path:
    """Where compiled libraries are kept (``$FESKNEE_CACHE_DIR`` or ``~/.cache/fesknee``)."""
    d = os.environ.get("FESKNEE_CACHE_DIR")
    path = Path(d) if d else Path.home() / ".cache" / "fesknee"
    try:
        path.mkdir(parents=True, exist_ok=True)
        if os.access(path, os.W_OK):
            return path
    except OSError:
        pass
    path = Path(tempfile.gettempdir()) / "fesknee-cache"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _source(functions: list[ca.Function], extra_c: str) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("gen.c", {"with_header": False, "verbose": False})
        for f in functions:
            cg.add(f)
        cg.generate(tmp + os.sep)
        return Path(tmp, "gen.c").read_text() + "\n" + extra_c


def compile_library(functions: list[ca.Function], name: str, extra_c: str = "") -> ctypes.CDLL | None:
    """Generate, compile (once per machine) and load C for ``functions``; None if that is not possible.

    Parameters
    ----------
    functions : CasADi functions to generate (their names become C symbols)
    name : prefix of the cached library's file name
    extra_c : C source appended after the generated code (wrappers calling it)
    """
    if not codegen_enabled():
        return None
    src = _source(functions, extra_c)
    key = hashlib.sha256((src + " ".join(_CFLAGS) + ca.__version__).encode()).hexdigest()[:16]
    if key in _LIBS:
        return _LIBS[key]
    lib_path = cache_dir() / f"{name}_{key}.so"
    lib = None
    try:
        if not lib_path.exists():
            with tempfile.TemporaryDirectory(dir=lib_path.parent) as tmp:
                c_file = Path(tmp) / f"{name}.c"
                c_file.write_text(src)
                out = Path(tmp) / lib_path.name
                subprocess.run(
                    [_compiler(), *_CFLAGS, str(c_file), "-o", str(out), "-lm"],
                    check=True,
                    capture_output=True,
                    timeout=300,
                )
                os.replace(out, lib_path)  # atomic: concurrent builders do not clash
        lib = ctypes.CDLL(str(lib_path))
    except (OSError, subprocess.SubprocessError):
        lib = None
    _LIBS[key] = lib
    return lib


def fast_function(f: ca.Function, fallback: ca.Function | None = None) -> ca.Function:
    """``f`` compiled to C and loaded with ``casadi.external``; ``fallback`` (default ``f``) if that fails."""
    fallback = f if fallback is None else fallback
    lib = compile_library([f], f"fn_{f.name()}")
    if lib is None:
        return fallback
    try:
        return ca.external(f.name(), lib._name)
    except RuntimeError:
        return fallback
