"""One axis of a PI controller, in GCS commands: the only place the workflows' command
strings are written (:class:`Axis`), and the safe session around a run
(:func:`driven`).

Safety, as :func:`driven` enforces it:

- before: the voltage limits are read (``VMI?``/``VMA?``); an axis whose wave
  generator runs, or in closed loop (``SVO? = 1``), is refused unless told
  (``allow_running``, ``allow_closed_loop``: the servo is then switched off for the run
  and back on after);
- during: every table is checked against the limits before upload
  (:meth:`Axis.upload_wave`: the voltage limits, or for a closed-loop session's
  position tables the travel ``TMN?``/``TMX?``), and every command's error state is
  checked (the link);
- after, on success, error, Ctrl-C or a lost connection: the wave generator is stopped,
  the open-loop voltage ramped back (1 V steps, 280 V/s) to the value before the run
  (a safe value by the definition of "before") and the servo state restored, each
  step tried even if an earlier one fails; Ctrl-C and SIGTERM wait for it.  With the
  connection lost this cannot be done from here; the controller's own watchdog must
  (``sim-controller``'s does).

A closed-loop session (``driven(..., closed_loop=True)``, ``hw learn --servo on``) holds the
present voltage as any other, then switches the servo on (bumpless on the controller:
the target becomes the present position) and reads the travel; its wave tables are
position targets.  Its restore switches the servo off first (the open-loop value
becomes the present voltage), then ramps and restores as above.
"""

from __future__ import annotations

import contextlib
import math
import re
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from piezodob._io import signals_held
from piezodob.errors import DeviceError, UnsafeStateError, UsageError
from piezodob.hw import gcs
from piezodob.hw.client import Link

__all__ = ["SERVO_TIME_PARAM", "Axis", "Session", "driven"]

#: ``SPA?`` parameter of the servo update time [s].
SERVO_TIME_PARAM = 0x0E000200
#: Wave points per ``WAV … PNT`` command.
BUNCH = 256
#: Points per ``DRR?`` request.
READ_BLOCK = 20_000
#: The restore's voltage ramp: its largest ``SVA`` step [V] and its rate [V/s].
RAMP_STEP, RAMP_RATE = 1.0, 280.0
#: Data-recorder option of the sensor position and of the output voltage.
REC_POSITION, REC_VOLTAGE = 2, 7
#: A GCS axis identifier (nothing a command line could be split at).
_AXIS_ID = re.compile(r"[A-Za-z0-9_]{1,16}")
#: The servo update times a controller may report [s] (PI's span 10 us ... 5 ms).
SERVO_TIME_RANGE = (1e-6, 0.1)
#: The largest count (wave points, recorded points) a controller may report.
MAX_COUNT = 1 << 31


def _finite(text: str, what: str) -> float:
    """``text`` as a finite number, else :class:`DeviceError` naming ``what``."""
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not math.isfinite(x):
        raise DeviceError(f"the answer to {what!r} is not a finite number: "
                          f"{text[:40]!r}")
    return x


def _count(text: str, what: str, low: int = 0) -> int:
    """``text`` as an integer in ``[low, MAX_COUNT]``, else :class:`DeviceError`."""
    try:
        n = int(text)
    except ValueError:
        n = -1
    if not low <= n <= MAX_COUNT:
        raise DeviceError(f"the answer to {what!r} is not a count in [{low}, {MAX_COUNT}]:"
                          f" {text[:40]!r}")
    return n


class Axis:
    """GCS operations on one axis (its piezo channel, sensor, wave generator and two
    record tables share its number, as on an E-727).

    Parameters
    ----------
    link : Link
        The connection.
    axis : str, default "1"
        Axis identifier.
    wave_table : int, default 1
        The wave table the workflows use.

    Raises
    ------
    UsageError
        For an axis that is not a GCS identifier (it is written into every command:
        ``"1\\nSVA 1 200"`` would be two), or a wave table outside ``[1, 1024]``.
    """

    def __init__(self, link: Link, axis: str = "1", wave_table: int = 1) -> None:
        if not (isinstance(axis, str) and _AXIS_ID.fullmatch(axis)):
            raise UsageError(f"axis must be a GCS axis identifier (1 to 16 letters, digits "
                             f"or _), got {str(axis)[:40]!r}")
        if isinstance(wave_table, bool) or not isinstance(wave_table, int) or not (
                1 <= wave_table <= 1024):
            raise UsageError(f"wave_table must be an integer in [1, 1024], got "
                             f"{str(wave_table)[:40]}")
        self.link = link
        self.axis = axis
        self.wave_table = wave_table
        self.wave_generator = axis
        self.limits: tuple[float, float] | None = None
        self.travel: tuple[float, float] | None = None

    def _value(self, query: str) -> str:
        text = f"{query} {self.axis}"
        items = gcs.parse_items(self.link.query(text), text)
        if self.axis not in items or not items[self.axis]:
            raise DeviceError(f"the answer to {text!r} has no value for axis {self.axis}")
        return items[self.axis][0]

    def _float(self, query: str) -> float:
        return _finite(self._value(query), f"{query} {self.axis}")

    # ---- state -------------------------------------------------------------------------
    def identity(self) -> str:
        """``*IDN?``."""
        return self.link.query("*IDN?").strip()

    def servo_time(self) -> float:
        """The servo update time [s] (``SPA? axis 0x0E000200``)."""
        text = f"SPA? {self.axis} 0x{SERVO_TIME_PARAM:08X}"
        items = gcs.parse_items(self.link.query(text), text)
        for key, val in items.items():
            if key.split()[0] == self.axis and val:
                t = _finite(val[0], text)
                lo, hi = SERVO_TIME_RANGE
                if not lo <= t <= hi:
                    raise DeviceError(f"the answer to {text!r} is a servo update time of "
                                      f"{t:g} s, not within [{lo:g}, {hi:g}] s")
                return t
        raise DeviceError(f"the answer to {text!r} has no servo update time")

    def servo(self) -> bool:
        """``SVO?``."""
        return self._value("SVO?") == "1"

    def set_servo(self, on: bool) -> None:
        """``SVO``."""
        self.link.command(f"SVO {self.axis} {1 if on else 0}")

    def target_um(self) -> float:
        """The closed-loop target [µm] (``MOV?``)."""
        return self._float("MOV?")

    def move(self, x_um: float) -> None:
        """``MOV`` [µm]."""
        self.link.command(f"MOV {self.axis} {x_um:.6f}")

    def voltage(self) -> float:
        """The output voltage [V] (``VOL?``)."""
        return self._float("VOL?")

    def open_loop_value(self) -> float:
        """``SVA?`` [V]."""
        return self._float("SVA?")

    def position_um(self) -> float:
        """``POS?`` [µm]."""
        return self._float("POS?")

    def voltage_limits(self) -> tuple[float, float]:
        """``(VMI?, VMA?)`` [V], kept for the table checks."""
        lo, hi = self._float("VMI?"), self._float("VMA?")
        if not lo < hi:
            raise DeviceError(f"the controller reports voltage limits [{lo:g}, {hi:g}] V")
        self.limits = (lo, hi)
        return self.limits

    def travel_limits(self) -> tuple[float, float]:
        """``(TMN?, TMX?)`` [µm], the closed-loop travel, kept for the checks of
        position tables (:meth:`check_positions`)."""
        lo, hi = self._float("TMN?"), self._float("TMX?")
        if not lo < hi:
            raise DeviceError(f"the controller reports a travel [{lo:g}, {hi:g}] um")
        self.travel = (lo, hi)
        return self.travel

    def wave_running(self) -> bool:
        """``WGO?`` non-zero."""
        text = f"WGO? {self.wave_generator}"
        items = gcs.parse_items(self.link.query(text), text)
        return any(v and v[0] != "0" for v in items.values())

    def max_wave_points(self) -> int:
        """``WMS?`` of the wave table."""
        text = f"WMS? {self.wave_table}"
        items = gcs.parse_items(self.link.query(text), text)
        val = items.get(str(self.wave_table))
        if not val:
            raise DeviceError(f"the answer to {text!r} has no value for table "
                              f"{self.wave_table}")
        return _count(val[0], text, low=2)

    # ---- open loop, wave generator, recorder ------------------------------------------
    def check_voltages(self, values: np.ndarray, what: str) -> None:
        """Refuse a voltage table outside the limits read (or not finite).

        Raises
        ------
        UnsafeStateError
            Naming the first bad index and value.
        """
        if self.limits is None:
            raise UnsafeStateError("the voltage limits have not been read (VMI?/VMA?)")
        _check_within(values, self.limits, what, "V", "limits")

    def check_positions(self, values: np.ndarray, what: str) -> None:
        """Refuse a position table [µm] outside the travel read (or not finite).

        Raises
        ------
        UnsafeStateError
            Naming the first bad index and value.
        """
        if self.travel is None:
            raise UnsafeStateError("the travel has not been read (TMN?/TMX?)")
        _check_within(values, self.travel, what, "um", "travel")

    def set_open_loop(self, v: float) -> None:
        """``SVA`` [V], within the limits read."""
        self.check_voltages(np.array([v]), "SVA")
        self.link.command(f"SVA {self.axis} {v:.6f}")

    def ramp_open_loop(self, v: float, rate: float = RAMP_RATE) -> None:
        """Bring the open-loop voltage to ``v`` [V] in ``SVA`` steps of at most
        :data:`RAMP_STEP`, at about ``rate`` [V/s], rather than in one jump."""
        self.check_voltages(np.array([v]), "SVA")
        lo, hi = self.limits or (v, v)
        v0 = min(hi, max(lo, self.voltage()))  # every step within the limits
        n = max(1, math.ceil(abs(v - v0) / RAMP_STEP))
        for x in np.linspace(v0, v, n + 1)[1:]:
            self.link.command(f"SVA {self.axis} {x:.6f}")
            if n > 1:
                time.sleep(abs(v - v0) / rate / n)

    def upload_wave(self, values: np.ndarray, *, positions: bool = False) -> None:
        """The wave table: ``WAV table X|& PNT first n values`` in bunches, after
        checking every point against the limits and the table size: voltages [V]
        against the voltage limits, or (``positions``: a closed-loop table) positions
        [µm] against the travel."""
        values = np.asarray(values, dtype=np.float64)
        if positions:
            self.check_positions(values, "wave table")
        else:
            self.check_voltages(values, "wave table")
        cap = self.max_wave_points()
        if values.size > cap:
            raise UnsafeStateError(f"wave table of {values.size} points; the controller "
                                   f"holds {cap}")
        for i in range(0, values.size, BUNCH):
            seg = values[i:i + BUNCH]
            pts = " ".join(f"{x:.6f}" for x in seg)
            self.link.command(f"WAV {self.wave_table} {'&' if i else 'X'} PNT {i + 1} "
                              f"{seg.size} {pts}")

    def configure_record(self, rate: int) -> None:
        """Record tables 1, 2: the sensor position and the output voltage, every
        ``rate`` servo cycles, from the wave generator's start."""
        self.link.command(f"DRC 1 {self.axis} {REC_POSITION} 2 {self.axis} {REC_VOLTAGE}")
        self.link.command("DRT 0 0 0")
        self.link.command(f"RTR {rate}")

    def play(self, rate: int, cycles: int = 1, interpolation: int = 1) -> None:
        """Connect the table (``WSL``), set cycles (``WGC``) and table rate (``WTR``),
        start (``WGO … 1``)."""
        g = self.wave_generator
        self.link.command(f"WSL {g} {self.wave_table}")
        self.link.command(f"WGC {g} {cycles}")
        self.link.command(f"WTR {g} {rate} {interpolation}")
        self.link.command(f"WGO {g} 1")

    def stop_wave(self) -> None:
        """``WGO … 0``."""
        self.link.command(f"WGO {self.wave_generator} 0")

    def recorded(self) -> int:
        """Points recorded (``DRL? 1``)."""
        items = gcs.parse_items(self.link.query("DRL? 1"), "DRL? 1")
        val = items.get("1")
        if not val:
            raise DeviceError("the answer to 'DRL? 1' has no value for table 1")
        return _count(val[0], "DRL? 1")

    def read_record(self, n: int) -> tuple[float, np.ndarray, np.ndarray]:
        """``(sample time [s], position [µm], voltage [V])`` of the first ``n`` points."""
        pos, vol, dt = [], [], float("nan")
        for start in range(1, n + 1, READ_BLOCK):
            count = min(READ_BLOCK, n - start + 1)
            text = f"DRR? {start} {count} 1 2"
            header, data = self.link.read_record([1, 2], start, count)
            dt = _finite(header.get("SAMPLE_TIME", "nan"), f"{text} (SAMPLE_TIME)")
            if data.shape != (count, 2):
                raise DeviceError(f"the answer to {text!r} has {data.shape[0]} points of "
                                  f"{data.shape[1] if data.ndim == 2 else 0} tables, "
                                  f"{count} of 2 asked for")
            bad = np.nonzero(~np.isfinite(data))[0]
            if bad.size:
                raise DeviceError(f"the answer to {text!r}: point {start + int(bad[0])} "
                                  "is not a finite number")
            pos.append(data[:, 0])
            vol.append(data[:, 1])
        if not pos:
            return dt, np.zeros(0), np.zeros(0)
        return dt, np.concatenate(pos), np.concatenate(vol)


@dataclass(frozen=True)
class Session:
    """What :func:`driven` found: the voltage limits [V], the state it restores
    (servo, its target [µm], the open-loop voltage [V]; ``None``: not read yet), the
    servo update time [s] and ``*IDN?``."""

    v_lo: float
    v_hi: float
    servo_was_on: bool
    target_um: float | None
    rest_voltage: float | None
    servo_time: float
    identity: str
    closed_loop: bool = False


@contextlib.contextmanager
def driven(axis: Axis, *, allow_closed_loop: bool = False,
           allow_running: bool = False, closed_loop: bool = False) -> Iterator[Session]:
    """The safe session of a workflow (module docstring); with ``closed_loop`` a
    closed-loop one (the servo switched on after the present voltage is held, the
    travel read; ``Session.closed_loop``).

    Raises
    ------
    UnsafeStateError
        If the wave generator runs or the servo is on, without the matching
        ``allow_*``.
    """
    ident = axis.identity()
    servo_time = axis.servo_time()
    lo, hi = axis.voltage_limits()
    running = axis.wave_running()
    if running and not allow_running:
        raise UnsafeStateError(f"axis {axis.axis}: the wave generator is running; stop it "
                               "first (or pass --allow-running to stop it for the run)")
    servo_on = axis.servo()
    if servo_on and not allow_closed_loop:
        raise UnsafeStateError(
            f"axis {axis.axis} is in closed loop (servo on); this workflow drives it in "
            "open loop: pass --allow-closed-loop to switch the servo off for the run and "
            "back on after")
    target = axis.target_um() if servo_on else None
    # from the first command that changes the controller's state on, it is restored
    session = Session(lo, hi, servo_on, target, None, servo_time, ident)
    try:
        if running:
            axis.stop_wave()
        if servo_on:
            axis.set_servo(False)
        # hold the present voltage: this ends any ramp of the controller's own (a
        # watchdog's), so that nothing moves under the run
        rest = min(hi, max(lo, axis.voltage()))
        axis.set_open_loop(rest)
        session = Session(lo, hi, servo_on, target, rest, servo_time, ident)
        if closed_loop:
            axis.travel_limits()
            session = Session(lo, hi, servo_on, target, rest, servo_time, ident, True)
            axis.set_servo(True)
        yield session
    finally:
        with signals_held():  # Ctrl-C waits for the restore, then takes effect
            _restore(axis, session)


def _restore(axis: Axis, s: Session) -> None:
    """Stop the wave, switch a closed-loop session's servo off, ramp to the rest
    voltage, restore the servo and its target: each step tried."""
    errors: list[str] = []

    def servo_off() -> None:
        if s.closed_loop:  # the open-loop value becomes the present voltage
            axis.set_servo(False)

    def servo() -> None:
        if s.servo_was_on:
            axis.set_servo(True)
            if s.target_um is not None:
                axis.move(s.target_um)

    def voltage() -> None:
        if s.rest_voltage is not None:
            axis.ramp_open_loop(s.rest_voltage)

    for step in (axis.stop_wave, servo_off, voltage, servo):
        try:
            step()
        except DeviceError as exc:
            errors.append(str(exc))
    if errors:
        warnings.warn(f"could not restore the controller's state: {errors[0]}",
                      stacklevel=3)


def _check_within(values: np.ndarray, bounds: tuple[float, float], what: str, unit: str,
                  name: str) -> None:
    """Refuse a table with a point outside ``bounds`` or not finite, naming the first."""
    lo, hi = bounds
    bad = np.nonzero(~np.isfinite(values) | (values < lo) | (values > hi))[0]
    if bad.size:
        i = int(bad[0])
        raise UnsafeStateError(f"{what}: point {i} is {values[i]:g} {unit}, outside the "
                               f"controller's {name} [{lo:g}, {hi:g}] {unit}; nothing sent")
