"""C3D files read safely: the header checked first, then ezc3d in a child process with limits.

ezc3d (C++) trusts what a file declares: corrupt headers crash it, make it allocate gigabytes or
loop, and a truncated file is read without a word (measured in ``docs/identification.md``). So
:func:`read_c3d`

1. reads only a regular file of at most :data:`MAX_C3D_BYTES`;
2. parses the 512-byte header (C3D.org, *The C3D File Format User Guide*, ch. 3): the key byte
   0x50, the parameter block, the processor type (byte order), the point and analog counts, the
   frame range, the scale factor (integer or float samples) and the first data block; and
   refuses a file too short for the frames it declares, saying how many it holds;
3. reads the file with ezc3d in a child Python process with an address-space limit
   (``resource.setrlimit(RLIMIT_AS)``), a CPU limit and a wall-clock timeout: a crash, a
   limit reached or an ezc3d error becomes an :class:`~fesknee.identification.inputs.InputError`
   naming the file;
4. checks that the parameters agree with the header (frames, points, data start, scale, rate).

Examples
--------
>>> import os, tempfile
>>> from fesknee.model.params import load_subject
>>> from fesknee.identification.pendulum.io import write_c3d
>>> from fesknee.identification.pendulum.synth import synth_pendulum
>>> path = write_c3d(synth_pendulum(load_subject("healthy"), duration=3.0), os.path.join(tempfile.mkdtemp(), "t.c3d"))
>>> header = read_header(path)
>>> header.points, header.n_frames, header.processor
(3, 251, 'intel')
>>> data = read_c3d(path)
>>> data.labels, data.points.shape, data.rate
(('HIP', 'KNEE', 'ANKLE'), (4, 3, 251), 50.0)
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .inputs import InputError, check_input_file, printable

__all__ = ["C3DHeader", "C3DData", "read_header", "read_c3d", "MAX_C3D_BYTES"]

MAX_C3D_BYTES = 256 * 2**20
"""Largest C3D file read [bytes] (256 MiB: hours of a full-body marker set at 100 Hz)."""

_EZC3D_HINT = "If you want to ignore this error, set ignoreBadFormatting to true:"
_PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}
_KEY = 0x50
_BLOCK = 512


@dataclass(frozen=True)
class C3DHeader:
    """What the 512-byte header of a C3D file declares.

    Attributes
    ----------
    parameter_block : first block of the parameter section (1-based, 512-byte blocks)
    processor : ``"intel"``, ``"dec"`` or ``"mips"`` (byte order and float format)
    points : 3D points per frame
    analog_per_frame : analog samples per 3D frame (channels x samples per frame)
    first_frame, last_frame : frame range (1-based, inclusive)
    scale : scale factor; negative means float samples
    data_start : first block of the data section (1-based)
    rate : 3D frame rate [Hz]
    """

    parameter_block: int
    processor: str
    points: int
    analog_per_frame: int
    first_frame: int
    last_frame: int
    scale: float
    data_start: int
    rate: float

    @property
    def n_frames(self) -> int | None:
        """Frames declared, or None when the 16-bit header field cannot hold the count (then the
        parameter ``POINT:FRAMES`` carries it)."""
        if self.last_frame == 0xFFFF or self.last_frame < self.first_frame:
            return None
        return self.last_frame - self.first_frame + 1

    @property
    def bytes_per_frame(self) -> int:
        """Bytes of one frame: 4 words per point (x, y, z, residual) and the analog samples."""
        return (4 * self.points + self.analog_per_frame) * (4 if self.scale < 0 else 2)

    @property
    def data_offset(self) -> int:
        """Byte offset of the first frame."""
        return (self.data_start - 1) * _BLOCK


def _float(b: bytes, processor: str) -> float:
    if processor == "mips":
        return struct.unpack(">f", b)[0]
    if processor == "dec":  # DEC F-float: 16-bit words swapped, exponent bias 128 (ezc3d does the same)
        return struct.unpack("<f", b[2:4] + b[0:2])[0] / 4.0
    return struct.unpack("<f", b)[0]


def read_header(path) -> C3DHeader:
    """Parse and check the header of the C3D file ``path`` (and its parameter section's first bytes).

    Raises
    ------
    InputError
        not a C3D file, an impossible header, or a file shorter than the frames it declares.
    """
    path = Path(path)
    size = check_input_file(path, MAX_C3D_BYTES, "C3D file")
    with open(path, "rb") as fh:
        head = fh.read(_BLOCK)
        if len(head) < _BLOCK:
            raise InputError(f"{path}: not a C3D file ({len(head)} bytes; a C3D header alone is {_BLOCK})")
        if head[1] != _KEY:
            raise InputError(f"{path}: not a C3D file (byte 2 of the header is {head[1]}, a C3D file has {_KEY})")
        pblock = head[0]
        if pblock < 2 or (pblock - 1) * _BLOCK + 4 > size:
            raise InputError(f"{path}: corrupt C3D header: parameter section at block {pblock} of a {size}-byte file")
        fh.seek((pblock - 1) * _BLOCK)
        phead = fh.read(4)
    processor = _PROCESSORS.get(phead[3])
    if processor is None:
        raise InputError(f"{path}: corrupt C3D parameter section: processor type {phead[3]} (84, 85 or 86 expected)")
    end = ">" if processor == "mips" else "<"
    words = struct.unpack(end + "256H", head)
    h = C3DHeader(
        parameter_block=pblock,
        processor=processor,
        points=words[1],
        analog_per_frame=words[2],
        first_frame=words[3],
        last_frame=words[4],
        scale=_float(head[12:16], processor),
        data_start=words[8],
        rate=_float(head[20:24], processor),
    )
    if not math.isfinite(h.scale) or h.scale == 0:
        raise InputError(f"{path}: corrupt C3D header: scale factor {h.scale}")
    if h.data_start <= pblock or h.data_offset > size:
        raise InputError(
            f"{path}: corrupt C3D header: data start at block {h.data_start} "
            f"(parameters at block {pblock}, file of {size // _BLOCK} blocks)"
        )
    if h.first_frame < 1:
        raise InputError(f"{path}: corrupt C3D header: first frame {h.first_frame} (frames count from 1)")
    n = h.n_frames
    if n is not None and h.bytes_per_frame > 0:
        held = (size - h.data_offset) // h.bytes_per_frame
        if held < n:
            raise InputError(
                f"{path}: truncated C3D file: it holds {held} of the {n} frames its header declares "
                f"({size} bytes, {h.data_offset + n * h.bytes_per_frame} needed); copy the file again"
            )
    return h


@dataclass(frozen=True)
class C3DData:
    """Markers of a C3D file, as ezc3d read them in the child process.

    Attributes
    ----------
    labels : POINT:LABELS
    points : (4, n_labels, n_frames) x, y, z and 1 (ezc3d's homogeneous coordinate)
    residuals : (1, n_labels, n_frames) or None
    rate : POINT:RATE [Hz]
    units : POINT:UNITS (``""`` when absent)
    header : what the header declared
    """

    labels: tuple[str, ...]
    points: np.ndarray
    residuals: np.ndarray | None
    rate: float
    units: str
    header: C3DHeader


def _limits(size: int) -> tuple[int, float]:
    """(memory budget [bytes], time limit [s]) for reading a file of ``size`` bytes with ezc3d.

    A valid 24 MB file takes about 310 MB and 1 s on this project's 2-core machine (a 50 KB one
    0.15 s, mostly the child's start); the budget is 512 MiB plus 40 times the file size, the time
    10 s plus 0.5 s per MB.
    """
    return 512 * 2**20 + 40 * size, 10.0 + size / 2e6


def read_c3d(path, timeout: float | None = None, memory: int | None = None) -> C3DData:
    """Read the markers of a C3D file safely (module docstring); an ``InputError`` if it cannot be.

    Parameters
    ----------
    path : the .c3d file
    timeout : wall-clock limit of the child process [s] (default: from the file size)
    memory : address space the child may add to what it uses after its imports [bytes]
    """
    path = Path(path)
    header = read_header(path)
    budget, limit = _limits(os.path.getsize(path))
    memory = budget if memory is None else int(memory)
    timeout = limit if timeout is None else float(timeout)
    import fesknee

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    root = str(Path(fesknee.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])
    with tempfile.TemporaryDirectory(prefix="fesknee-c3d-") as tmp:
        out = Path(tmp) / "markers.npz"
        cmd = [sys.executable, "-c", _CHILD, str(path.resolve()), str(out), str(memory), str(math.ceil(timeout))]
        try:
            proc = subprocess.run(
                cmd, env=env, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
            )
        except subprocess.TimeoutExpired:
            raise InputError(f"{path}: not a readable C3D file: reading it took longer than {timeout:.3g} s") from None
        why = (proc.stderr.strip().splitlines() or [""])[-1].replace(_EZC3D_HINT, "").strip()
        if proc.returncode == 4:
            raise InputError(
                f"{path}: not a readable C3D file: reading it needs more than {memory / 2**20:.0f} MiB "
                "(its parameter section declares more data than the file can hold)"
            )
        if proc.returncode < 0:
            import signal

            try:
                name = signal.Signals(-proc.returncode).name
            except ValueError:
                name = f"signal {-proc.returncode}"
            raise InputError(f"{path}: not a readable C3D file: the C3D reader (ezc3d) crashed ({name})")
        if proc.returncode != 0 or not out.exists():
            raise InputError(f"{path}: not a readable C3D file ({why or f'reader exit code {proc.returncode}'})")
        with np.load(out, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    return _checked(path, header, data)


def _checked(path, h: C3DHeader, d: dict) -> C3DData:
    """The child's arrays as :class:`C3DData`, after checking them against the header."""
    pts = d["points"]
    labels = tuple(printable(s).strip() for s in d["labels"])

    def one(key):
        return d[key].reshape(-1)[0].item() if d[key].size else None

    frames, used, start, scale, rate = (one(k) for k in ("frames", "used", "data_start", "scale", "rate"))
    n_read = pts.shape[2] if pts.ndim == 3 else 0
    n_pts = pts.shape[1] if pts.ndim == 3 else 0
    declared = h.n_frames if h.n_frames is not None else frames
    problems = []
    if declared is None:
        problems.append("neither the header nor POINT:FRAMES gives the number of frames")
    elif n_read != declared:
        problems.append(f"{n_read} frames read, {declared} declared")
    if frames is not None and h.n_frames is not None and frames != h.n_frames:
        problems.append(f"the header declares {h.n_frames} frames, POINT:FRAMES {frames}")
    if pts.ndim != 3 or pts.shape[0] != 4 or n_pts != h.points:
        problems.append(f"the header declares {h.points} points, the data have {n_pts}")
    if used is not None and used != h.points:
        problems.append(f"the header declares {h.points} points, POINT:USED {used}")
    if len(labels) != n_pts:
        problems.append(f"POINT:LABELS names {len(labels)} markers for {n_pts} points")
    if start is not None and start != h.data_start:
        problems.append(f"data start: header block {h.data_start}, POINT:DATA_START {start}")
    if scale is not None and (scale < 0) != (h.scale < 0):
        problems.append(f"scale: header {h.scale:g}, POINT:SCALE {scale:g} (float or integer samples?)")
    rate = float("nan") if rate is None else float(rate)
    if not (math.isfinite(rate) and 0 < rate <= 1e5):
        problems.append(f"POINT:RATE {rate:g} Hz (0 to 100 kHz expected)")
    elif h.rate > 0 and abs(h.rate - rate) > 1e-3 * rate:
        problems.append(f"frame rate: header {h.rate:g} Hz, POINT:RATE {rate:g} Hz")
    if np.isinf(pts).any():
        problems.append("infinite coordinates")
    if problems:
        raise InputError(f"{path}: corrupt C3D file: " + "; ".join(problems))
    res = d["residuals"] if d["residuals"].size else None
    units = printable(d["units"])
    return C3DData(labels, pts, res, rate, units, h)


# The child process: import, limit itself, read with ezc3d, save the arrays. Exit 3 on an ezc3d
# error (message on stderr), 4 when memory ran out; a crash ends it with a signal.
_CHILD = r"""
import resource, sys
import numpy as np
import ezc3d

path, out, memory, cpu = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
used = 0
with open("/proc/self/status") as fh:
    for line in fh:
        if line.startswith("VmSize:"):
            used = int(line.split()[1]) * 1024
resource.setrlimit(resource.RLIMIT_AS, (used + memory, used + memory))
resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))


def value(group, name, kind):
    try:
        v = c["parameters"][group][name]["value"]
    except (KeyError, TypeError):
        return np.array([], dtype=kind)
    v = np.atleast_1d(np.asarray(v))
    return v[:1].astype(kind) if v.size and v.dtype.kind in "iuf" else np.array([], dtype=kind)


try:
    c = ezc3d.c3d(path)
    points = np.asarray(c["data"]["points"], dtype=float)
    meta = c["data"]["meta_points"] if "meta_points" in c["data"] else None
    residuals = np.asarray(meta["residuals"], dtype=float) if meta is not None else np.empty(0)
    par = c["parameters"]["POINT"]
    labels = [str(s) for s in par["LABELS"]["value"]] if "LABELS" in par else []
    units = np.atleast_1d(par["UNITS"]["value"]) if "UNITS" in par else []
    units = str(units[0]).strip().lower() if len(units) else ""
    np.savez(
        out,
        points=points,
        residuals=residuals,
        labels=np.array(labels, dtype=str),
        units=np.array(units),
        rate=value("POINT", "RATE", float),
        frames=value("POINT", "FRAMES", int),
        used=value("POINT", "USED", int),
        data_start=value("POINT", "DATA_START", int),
        scale=value("POINT", "SCALE", float),
    )
except MemoryError:
    sys.exit(4)
except Exception as exc:
    if "bad_alloc" in str(exc) or "vector::" in str(exc):
        sys.exit(4)
    print(" ".join(str(exc).split())[:300] or type(exc).__name__, file=sys.stderr)
    sys.exit(3)
"""
