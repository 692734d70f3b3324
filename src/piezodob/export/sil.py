"""Software in the loop: an exported C controller, compiled with the system C compiler
and loaded with ``ctypes``, as a piezodob controller (the simulator calls the C step
each tick), and the compiler flags the exports are held to."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from piezodob.control.base import KIND_PYTHON, Y_VALID, Y_VALUE
from piezodob.errors import ParameterError

__all__ = ["STRICT_FLAGS", "CController", "c_compiler", "compile_shared"]

#: every exported file compiles without a warning under these, in both precisions, with
#: gcc and clang (PX4's float flags: no double arithmetic in the float build, no implicit
#: narrowing, no ``==`` on reals, no shadowed names)
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
                "-Wconversion", "-Wfloat-equal", "-Wshadow")


def c_compiler() -> str | None:
    """The system C compiler (``cc``, ``gcc`` or ``clang`` on the PATH), or ``None``."""
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


def compile_shared(src_dir: str | Path, out: str | Path, *, real: str = "double",
                   extra: Sequence[str] = ()) -> Path:
    """Compile ``piezodob_ctrl.c`` of an export folder into a shared library.

    Parameters
    ----------
    src_dir : str or path-like
        The export folder.
    out : str or path-like
        The library to write.
    real : {"double", "float"}, default "double"
        ``PZD_REAL``.
    extra : sequence of str
        Further compiler flags (``-fsanitize=...``).

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    ParameterError
        No C compiler, or the code does not compile (with the compiler's first line).
    """
    cc = c_compiler()
    if cc is None:
        raise ParameterError("no C compiler on the PATH (cc, gcc or clang)")
    if real not in ("double", "float"):
        raise ParameterError(f"real must be 'double' or 'float', got {real!r}")
    cmd = [cc, *STRICT_FLAGS, "-O2", "-fPIC", "-shared", f"-DPZD_REAL={real}",
           *extra, str(Path(src_dir) / "piezodob_ctrl.c"), "-o", str(out), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        first = (res.stderr.strip().splitlines() or ["(no message)"])[0]
        raise ParameterError(f"the exported C does not compile: {first}")
    return Path(out)


class CController:
    """A compiled export as a piezodob controller (Python engine; software in the loop).

    Parameters
    ----------
    library : str or path-like
        The shared library (:func:`compile_shared`, double build).
    n_params, n_state, signal_names : int, int, sequence of str
        The export's sizes and signals (from the controller it was exported from).
    Ts : float
        Its sampling period [s].
    real : {"double", "float"}, default "double"
        The library's ``PZD_REAL``.
    start_tick : int, default 0
        The tick counter's value at ``pzd_init`` (0 <= start_tick < 2**32): a counter
        near its wrap behaves as one started at 0.
    start_k0 : int, optional
        The counter's reference ``k0`` at ``pzd_init`` (0 <= start_k0 < 2**32; default
        ``start_tick``): ``start_tick - start_k0`` (modulo 2**32) ticks already elapsed,
        to test the elapsed count near its saturation at 2**31.

    Notes
    -----
    The step reads a copy of ``PZD_PARAMS`` (:meth:`set_param` changes it at run time,
    as a target that keeps its parameters in RAM could).
    """

    kind: ClassVar[int] = KIND_PYTHON
    uses_oracle: ClassVar[bool] = False

    def __init__(self, library: str | Path, n_params: int, n_state: int,
                 signal_names: Sequence[str], Ts: float, real: str = "double",
                 start_tick: int = 0, start_k0: int | None = None) -> None:
        k0 = start_tick if start_k0 is None else start_k0
        for key, value in (("start_tick", start_tick), ("start_k0", k0)):
            if (isinstance(value, bool) or not isinstance(value, int)
                    or not 0 <= value < 2**32):
                raise ParameterError(f"{key} must be an integer in [0, 2**32), got "
                                     f"{value!r}")
        self._start, self._start_k0 = start_tick, k0
        self._lib = ctypes.CDLL(str(library))
        n_sig = max(len(signal_names), 1)
        r: Any = ctypes.c_double if real == "double" else ctypes.c_float

        class State(ctypes.Structure):
            _fields_: ClassVar[list[tuple[str, Any]]] = [
                ("x", r * max(n_state, 1)), ("sig", r * n_sig), ("k", ctypes.c_uint32),
                ("k0", ctypes.c_uint32)]

        self._State = State
        self._params = (r * n_params)()
        ctypes.memmove(self._params, (r * n_params).in_dll(self._lib, "PZD_PARAMS"),
                       ctypes.sizeof(self._params))
        self._lib.pzd_init.argtypes = [ctypes.POINTER(State), ctypes.c_void_p]
        self._lib.pzd_init.restype = None
        self._lib.pzd_step.argtypes = [ctypes.POINTER(State), ctypes.c_void_p, r, ctypes.c_int,
                                       r, r, r]
        self._lib.pzd_step.restype = r
        self.signal_names = tuple(signal_names)
        self.Ts = float(Ts)
        self._n_sig = len(signal_names)
        self._s = State()

    def params(self) -> np.ndarray:
        """Nothing for the compiled kernels (this controller runs in Python)."""
        return np.zeros(0)

    def initial_state(self) -> np.ndarray:
        """The C state is inside the wrapper: ``pzd_init`` runs here, once per run."""
        self._lib.pzd_init(ctypes.byref(self._s), ctypes.addressof(self._params))
        self._s.k, self._s.k0 = self._start, self._start_k0
        return np.zeros(0)

    def set_param(self, index: int, value: float) -> None:
        """Set slot ``index`` of the parameter copy the step reads (a gain changed at run
        time; any value, a NaN included)."""
        if not 0 <= index < len(self._params):
            raise ParameterError(f"index must be in [0, {len(self._params)}), got {index!r}")
        self._params[index] = float(value)

    @property
    def tick(self) -> int:
        """The C state's tick counter ``k`` (it wraps modulo 2**32)."""
        return int(self._s.k)

    @property
    def elapsed(self) -> int:
        """The C state's elapsed ticks ``k - k0`` (modulo 2**32; saturated at 2**31)."""
        return (int(self._s.k) - int(self._s.k0)) % 2**32

    def step(self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
             oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray) -> None:
        """``pzd_step`` with the sample, its valid flag and the reference rows."""
        valid = 1 if y.shape[0] <= Y_VALID or y[Y_VALID] != 0.0 else 0
        u_out[0] = self._lib.pzd_step(ctypes.byref(self._s), ctypes.addressof(self._params),
                                      float(y[Y_VALUE]), valid, float(ref[0, 0]),
                                      float(ref[1, 0]), float(ref[2, 0]))
        for i in range(self._n_sig):
            sig[i] = self._s.sig[i]
