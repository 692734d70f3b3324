"""Exception types of piezodob: one root, every domain error under it.

Every error piezodob raises on bad input or an impossible request is a
:class:`PiezodobError`, and also a :class:`ValueError` or :class:`TypeError`, so
callers can catch either the package's root or the builtin types.  The message is
one line that names the bad value, where it was found (file, line, key, index) and
what is allowed.  Anything else that escapes the package is a bug; the command line
reports it as an internal error (exit code 1), and a :class:`PiezodobError` or a
file-system error as the user's (exit code 2).

The hierarchy (``SpreadError``, ``MonteCarloError`` and ``StoreError`` are defined in
the Monte Carlo modules that raise them, the others here)::

    PiezodobError
    ├── ParameterError (ValueError)          a parameter out of its allowed range
    │   ├── ResourceError                    more memory or time than the machine has
    │   ├── ScenarioError                    a scenario file or override
    │   │   └── SpreadError                  a Monte Carlo spread file
    │   ├── MonteCarloError                  a Monte Carlo study's settings
    │   ├── TimebaseError                    a controller and a loop with different Ts
    │   └── UsageError                       a command-line option
    ├── DataError (ValueError)               unusable data: NaN, wrong shape, too short
    │   ├── DataFileError                    a CSV file
    │   ├── ModelFileError                   a model file
    │   └── StoreError                       a Monte Carlo store
    ├── OutputError (ValueError)             an output that cannot be written
    │   ├── OutputPathError                  not a regular file or directory
    │   └── OutputBusyError                  another run holds the directory
    ├── SimulationDivergedError (ValueError) the state or command became non-finite
    ├── ControllerError (ValueError)         a user's controller raised (its own bug)
    ├── DeviceError (ValueError)             a motion controller refused or failed
    │   ├── GCSError                         an error code the controller reported
    │   ├── DeviceConnectionError            no connection, refused, or lost
    │   ├── DeviceTimeoutError               no answer in time
    │   └── UnsafeStateError                 an axis not in a state it is safe to drive
    └── PiezodobTypeError (TypeError)        an argument of the wrong type

and one warning, ``ModelRangeWarning`` (a ``UserWarning``): a model used beyond the
range it was identified over (an error under ``piezodob --strict``).
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ControllerError",
    "DataError",
    "DataFileError",
    "DeviceConnectionError",
    "DeviceError",
    "DeviceTimeoutError",
    "GCSError",
    "ModelFileError",
    "ModelRangeWarning",
    "OutputBusyError",
    "OutputError",
    "OutputPathError",
    "ParameterError",
    "PiezodobError",
    "PiezodobTypeError",
    "ResourceError",
    "ScenarioError",
    "SimulationDivergedError",
    "TimebaseError",
    "UnsafeStateError",
    "UsageError",
]


class PiezodobError(Exception):
    """Root of every error piezodob raises on purpose."""


class ParameterError(PiezodobError, ValueError):
    """A model or controller parameter is out of its allowed range."""


class DataError(PiezodobError, ValueError):
    """A data array (measurement, signal) is unusable: NaN, wrong shape, too short."""


class PiezodobTypeError(PiezodobError, TypeError):
    """An argument has the wrong type."""


class ResourceError(ParameterError):
    """A request would need more memory (or time) than this machine can give it."""


class TimebaseError(ParameterError):
    """A controller designed for one sampling period is run at another."""


class ScenarioError(ParameterError):
    """A scenario file or override is invalid (one-line message, names file and key)."""


class UsageError(ParameterError):
    """A command-line option is invalid."""


class DataFileError(DataError):
    """A data file is unreadable or invalid (the message names the file, line, column)."""


class ModelFileError(DataError):
    """A model file is unreadable or invalid (the message names the file and key)."""


class OutputError(PiezodobError, ValueError):
    """An output cannot be written where it was asked for."""


class OutputPathError(OutputError):
    """An output path that is not a regular file or a new path (a device, a FIFO, a
    directory where a file is expected)."""


class OutputBusyError(OutputError):
    """Another piezodob run holds the output directory's lock."""


class SimulationDivergedError(PiezodobError, ValueError):
    """The state or the command became non-finite.

    Attributes
    ----------
    t : float
        Time of the tick at which it was detected [s].
    state : numpy.ndarray
        The plant state then.
    result : SimulationResult
        The partial result up to the last good tick (``status == "diverged"``).
    """

    def __init__(self, t: float, state: Any, result: Any) -> None:
        import numpy as np

        self.t = t
        self.state = state
        self.result = result
        super().__init__(
            f"simulation diverged at t = {t:.6g} s (tick {result.t.size}): non-finite "
            f"state or command; state = {np.array2string(state, precision=4)}"
        )


class ControllerError(PiezodobError, ValueError):
    """A controller that is not piezodob's own raised from its ``step`` (or its
    ``initial_state``, ``params``) during a run: a bug of the user's code, reported
    as theirs; the original exception is ``__cause__``.

    Attributes
    ----------
    controller : str
        The controller's class name.
    tick : int or None
        The tick whose ``step`` raised (None outside the loop).
    """

    def __init__(self, message: str, controller: str = "", tick: int | None = None) -> None:
        super().__init__(message)
        self.controller = controller
        self.tick = tick


class DeviceError(PiezodobError, ValueError):
    """A motion controller (a real one or ``piezodob sim-controller``) refused a
    request or failed."""


class GCSError(DeviceError):
    """An error code the controller reported (``ERR?``).

    Attributes
    ----------
    code : int
        The GCS error code.
    command : str
        The command after which it was reported (``""`` if unknown).
    """

    def __init__(self, code: int, command: str = "", message: str = "") -> None:
        self.code = int(code)
        self.command = command
        after = f" after {command!r}" if command else ""
        super().__init__(f"the controller reported GCS error {self.code}"
                         f"{' (' + message + ')' if message else ''}{after}")


class DeviceConnectionError(DeviceError):
    """The connection to the controller failed, was refused or was lost."""


class DeviceTimeoutError(DeviceError):
    """The controller did not answer in time."""


class UnsafeStateError(DeviceError):
    """The axis is not in a state it is safe to drive from (moving, in closed loop, a
    wave generator running) or a table would leave the voltage limits."""


class ModelRangeWarning(UserWarning):
    """A model is used beyond the input or output range it was identified over (a
    warning; ``piezodob --strict`` makes it an error)."""
