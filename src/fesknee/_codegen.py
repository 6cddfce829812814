"""Code generation for the hot paths: CasADi functions compiled to C, cached on disk.

CasADi's virtual machine is exact but slow for the small, call-heavy functions
of a simulation or a real-time controller, and a Python call of a CasADi
function costs tens of microseconds in argument conversion. Two remedies are
used where they pay:

- :func:`compile_library` writes C for a set of CasADi functions (plus optional
  hand-written C around them), compiles it with the system C compiler and loads
  it with :mod:`ctypes`; the shared library is cached under
  ``$FESKNEE_CACHE_DIR`` (default ``$XDG_CACHE_HOME/fesknee`` or ``~/.cache/fesknee``),
  keyed by a hash of the source, so the compiler runs once per machine and model version.
- The cache is loaded from only when it is safe (:func:`secure_dir`): the folder and every
  folder above it belong to this user (or root) and no one else can write there (a
  world-writable folder counts only if it is sticky, like ``/tmp``), and the library file
  is a regular file of this user's that no one else can write. The folder is created
  0700. Otherwise -- a shared ``/tmp/fesknee-cache``, another user's folder -- the code is
  compiled into a private temporary folder for this process and nothing found is loaded.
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

import atexit
import ctypes
import hashlib
import os
import shutil
import stat
import subprocess
import tempfile
from importlib.metadata import version as _dist_version
from pathlib import Path

import casadi as ca

__all__ = ["codegen_enabled", "compile_library", "fast_function", "cache_dir", "secure_dir", "library_path"]

_CFLAGS = ("-O2", "-shared", "-fPIC")
_LIBS: dict[str, ctypes.CDLL | None] = {}
_CASADI_VERSION = _dist_version("casadi")  # in the cache key: a new CasADi writes different C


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


def secure_dir(path: Path) -> str | None:
    """Why ``path`` is not a safe place to load code from, or None when it is.

    Safe: a folder (not a link) owned by this user, writable by no one else, under folders each
    owned by this user or root and writable by no one else unless sticky (``/tmp``)."""
    uid = os.geteuid() if hasattr(os, "geteuid") else None
    try:
        st = os.lstat(path)
    except OSError as exc:
        return f"{path}: {exc.strerror}"
    if not stat.S_ISDIR(st.st_mode):
        return f"{path} is not a folder"
    if uid is not None and st.st_uid != uid:
        return f"{path} belongs to another user (uid {st.st_uid})"
    if st.st_mode & 0o022:
        return f"{path} can be written by other users (mode {stat.S_IMODE(st.st_mode):o})"
    parent = Path(os.path.realpath(path)).parent
    while True:
        try:
            pst = os.stat(parent)
        except OSError as exc:
            return f"{parent}: {exc.strerror}"
        if uid is not None and pst.st_uid not in (uid, 0):
            return f"{parent} belongs to another user (uid {pst.st_uid})"
        if pst.st_mode & 0o022 and not pst.st_mode & stat.S_ISVTX:
            return f"{parent} can be written by other users and is not sticky"
        if parent.parent == parent:
            return None
        parent = parent.parent


def _safe_file(path: Path) -> bool:
    """A regular file (not a link) of this user's that no one else can write."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    uid = os.geteuid() if hasattr(os, "geteuid") else st.st_uid
    return stat.S_ISREG(st.st_mode) and st.st_uid == uid and not st.st_mode & 0o022


_PRIVATE: list[Path] = []
_WARNED: set[str] = set()


def _private_dir() -> Path:
    """A folder of this process's own (``mkdtemp``: 0700, unpredictable name), removed at exit."""
    if not _PRIVATE:
        d = Path(tempfile.mkdtemp(prefix="fesknee-codegen-"))
        atexit.register(shutil.rmtree, d, True)
        _PRIVATE.append(d)
    return _PRIVATE[0]


def _configured_dir() -> Path:
    d = os.environ.get("FESKNEE_CACHE_DIR")
    if d:
        return Path(d)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "fesknee"


def cache_dir() -> Path:
    """Where compiled libraries are kept: the configured folder when it is safe (:func:`secure_dir`),
    created 0700 if missing; otherwise this process's private temporary folder (with a warning when
    a configured folder was refused)."""
    path = _configured_dir()
    try:
        if not os.path.lexists(path):
            path.parent.mkdir(parents=True, exist_ok=True)
            path.mkdir(mode=0o700)
            os.chmod(path, 0o700)
    except OSError:
        return _private_dir()
    why = secure_dir(path)
    if why is None and os.access(path, os.W_OK):
        return path
    if why is not None and str(path) not in _WARNED:
        import warnings

        _WARNED.add(str(path))
        warnings.warn(
            f"fesknee: the compiled-code cache is not used ({why}); compiling into a private temporary folder",
            RuntimeWarning,
            stacklevel=2,
        )
    return _private_dir()


def library_path(functions: list[ca.Function], name: str, extra_c: str = "") -> Path:
    """Where :func:`compile_library` keeps (and looks for) the library of ``functions``."""
    return cache_dir() / f"{name}_{_key(_source(functions, extra_c))}.so"


def _key(src: str) -> str:
    return hashlib.sha256((src + " ".join(_CFLAGS) + _CASADI_VERSION).encode()).hexdigest()[:16]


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
    cc = _compiler() if codegen_enabled() else None
    if cc is None:
        return None
    src = _source(functions, extra_c)
    key = _key(src)
    if key in _LIBS:
        return _LIBS[key]
    lib_path = cache_dir() / f"{name}_{key}.so"
    lib = None
    try:
        if not _safe_file(lib_path):  # absent, or not ours alone: build it (never load what we did not make)
            with tempfile.TemporaryDirectory(dir=lib_path.parent) as tmp:
                c_file = Path(tmp) / f"{name}.c"
                c_file.write_text(src)
                out = Path(tmp) / lib_path.name
                subprocess.run(
                    [cc, *_CFLAGS, str(c_file), "-o", str(out), "-lm"],
                    check=True,
                    capture_output=True,
                    timeout=300,
                )
                os.chmod(out, 0o700)
                os.replace(out, lib_path)  # atomic: concurrent builders do not clash
        if secure_dir(lib_path.parent) is None and _safe_file(lib_path):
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
