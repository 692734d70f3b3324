"""The stage behind ``piezodob sim-controller``: piezodob's compiled plant at the
servo rate, with the wave generator, the data recorder and the position servo of a
PI E-727-class digital controller.

The plant is the one of the simulated bench (the Bouc–Wen truth, creep, sensor noise
and ADC, DAC, an external force), stepped by the compiled loop of
:mod:`piezodob.sim.piezo` in chunks of servo cycles; between chunks the loop's state
arrays persist, so the chunked run is the same loop as one long run (the force table
is re-based at each chunk, :func:`~piezodob.plants.forces.shift_force_table`; the
sensor noise is drawn chunk by chunk from one generator).  Per servo cycle:

open loop (servo off)
    the output voltage is the open-loop value (``SVA``) or the wave generator's point;
closed loop (servo on)
    a PI position servo (the ``linear-feedback`` kernel) drives the voltage so that the
    sensor reads the target (``MOV``) or the wave generator's point; its gains are set
    from the plant (:func:`servo_gains`), and switching it on is bumpless (the target
    becomes the current position, the integrator holds the current voltage).

The output is clipped to the amplifier range (the DAC), like a real controller's.
Units at this interface are the controller's: positions in µm, voltages in V, times in
servo cycles or seconds.  Nothing here knows about GCS text or sockets
(:mod:`piezodob.hw.server` does); refusals raise :class:`~piezodob.errors.GCSError`
with the code a controller reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piezodob.control.basic import KIND_LINEAR_FEEDBACK, KIND_OPEN_LOOP, LF_PARAMS
from piezodob.errors import GCSError, ParameterError
from piezodob.experiments.bench import Bench
from piezodob.hw import gcs
from piezodob.plants.forces import Force, NoForce, shift_force_table
from piezodob.plants.piezo import PS_X1
from piezodob.sim import piezo as _piezo
from piezodob.sim.loop import piezo_bench
from piezodob.sim.piezo import CHANNELS

__all__ = ["MAX_CHUNK", "MAX_WAVE_CYCLES", "MAX_WAVE_POINTS", "N_RECORD_TABLES",
           "N_WAVE_TABLES", "RECORDER_POINTS", "RECORD_OPTIONS", "SAFE_SLEW", "SERVO_TIME",
           "TRIGGER_OPTIONS", "SimulatedStage", "servo_gains", "travel", "wave_output"]

#: The servo update time of the simulated controller by default [s] (20 kHz, an E-727's)
SERVO_TIME = 50e-6
#: Points a wave table holds.
MAX_WAVE_POINTS = 262_144
#: The largest cycle count of ``WGC`` (a 32-bit count, as a controller keeps it).
MAX_WAVE_CYCLES = 2**31 - 1
#: Points each data-recorder table holds.
RECORDER_POINTS = 262_144
#: Wave tables ``1 … N_WAVE_TABLES``.
N_WAVE_TABLES = 8
#: Data-recorder tables ``1 … N_RECORD_TABLES``.
N_RECORD_TABLES = 8
#: The data-recorder options (``DRC``) the simulated controller records, with the
#: names ``DRR?`` reports.
RECORD_OPTIONS = {0: "Nothing", 1: "Commanded Position of axis",
                  2: "Actual Position of axis", 3: "Position Error of axis",
                  7: "Voltage of output channel"}
#: The data-recorder trigger sources (``DRT``) the simulated controller knows, with the
#: names ``HDR?`` lists: 0 the wave generator's start; 1 any command that changes the
#: target or the open-loop value (``MOV``, ``SVA``, ``WGO``); 2 the next command of any
#: kind, after which the trigger is 0 again; 4 at once.
TRIGGER_OPTIONS = {0: "default (wave generator start)",
                   1: "any command changing position (MOV, SVA, WGO)",
                   2: "next command, then the default again", 4: "trigger immediately"}
#: The slew rate of the ramp to the safe voltage [V/s] (the span in 0.7 s).
SAFE_SLEW = 200.0
#: Servo cycles run by one call of the compiled loop at most (bounds the time a
#: command waits for the stage).
MAX_CHUNK = 2048
#: On target: the position within this of the target [µm] ...
ON_TARGET_WINDOW_UM = 0.05
#: ... for this long [s].
ON_TARGET_SETTLE_S = 0.01

_CH_Y, _CH_V = CHANNELS.index("y"), CHANNELS.index("v")


def travel(bench: Bench) -> tuple[float, float]:
    """The stage's positions at rest at its two voltage limits [m]."""
    p = bench.plant
    return (float(p.rest_state(p.v_min)[0][PS_X1]), float(p.rest_state(p.v_max)[0][PS_X1]))


def servo_gains(bench: Bench) -> tuple[float, float]:
    """The position servo's ``(kp, ki)`` [V/m, V/(m s)] for a bench's plant.

    With the static slope ``g`` [m/V] of the stage between its voltage limits and the
    mechanics ``m s^2 + c s + k``: an overdamped stage (real poles ``p1 < p2``) gets a
    PI whose zero cancels the slow pole, ``ki / kp = p1``, and the loop
    ``g ki / (s (s/p2 + 1))`` crosses over at ``wc = g ki = min(p2 / 4, 2 pi 100 Hz)``
    (phase margin above 75 deg); a resonant one (``zeta < 1``) gets a pure integral
    ``ki = zeta wn / (2 g)``, which keeps the loop gain at the resonance at 1/4.
    The hysteresis slope varies around ``g`` by tens of percent; both margins hold.
    """
    p = bench.plant
    x_lo, x_hi = travel(bench)
    g = (x_hi - x_lo) / (p.v_max - p.v_min)
    if not g > 0:
        raise ParameterError(f"the stage's position must rise with the voltage; slope "
                             f"{g:g} m/V between {p.v_min:g} and {p.v_max:g} V")
    disc = p.c * p.c - 4.0 * p.m * p.k
    if disc > 0:
        root = math.sqrt(disc)
        p1 = (p.c - root) / (2.0 * p.m)
        p2 = (p.c + root) / (2.0 * p.m)
        wc = min(p2 / 4.0, 2.0 * math.pi * 100.0)
        ki = wc / g
        return ki / p1, ki
    wn = math.sqrt(p.k / p.m)
    zeta = p.c / (2.0 * math.sqrt(p.k * p.m))
    return 0.0, zeta * wn / (2.0 * g)


def wave_output(points: np.ndarray, cycles: np.ndarray, rate: int,
                interpolation: int) -> np.ndarray:
    """The wave generator's output at servo ``cycles`` after its start (endless): point
    ``i = cycle // rate`` (modulo the table), held (``interpolation`` 0) or linearly
    interpolated towards the next point, the last one towards the first (1)."""
    L = points.size
    i = (cycles // rate) % L
    if interpolation == 1:
        frac = (cycles % rate) / rate
        return points[i] + (points[(i + 1) % L] - points[i]) * frac
    return points[i].astype(np.float64)


@dataclass
class _WaveGenerator:
    """Wave generator 1's settings and, while it runs, its table and start."""

    table: int = 0  # WSL; 0: none selected
    cycles: int = 0  # WGC; 0: endless
    rate: int = 1  # WTR table rate [servo cycles per point]
    interpolation: int = 0  # WTR: 0 hold, 1 linear
    mode: int = 0  # WGO; 0: stopped
    start: int = 0  # servo cycle it started at
    points: np.ndarray | None = None  # the table as it was at WGO


class SimulatedStage:
    """A piezo axis under an E-727-class controller (module docstring).

    Parameters
    ----------
    bench : Bench
        The simulated bench (plant, sensor, DAC; its ``Ts`` is not used: the stage
        runs at ``servo_time``).
    force : Force, optional
        External force on the stage (none by default).
    servo_time : float, default :data:`SERVO_TIME`
        Servo update time [s].
    safe_voltage : float, default 0
        The open-loop voltage of :meth:`go_safe` [V], within the amplifier range.
    seed : int, default 0
        Seed of the sensor noise.
    """

    def __init__(self, bench: Bench, force: Force | None = None, *,
                 servo_time: float = SERVO_TIME, safe_voltage: float = 0.0,
                 seed: int = 0) -> None:
        plant = bench.plant
        if not (math.isfinite(servo_time) and 1e-6 <= servo_time <= 1e-2):
            raise ParameterError(f"servo_time must be within [1e-6, 1e-2] s, got "
                                 f"{servo_time!r}")
        if not (math.isfinite(safe_voltage) and plant.v_min <= safe_voltage <= plant.v_max):
            raise ParameterError(f"safe_voltage must be within the amplifier range "
                                 f"[{plant.v_min:g}, {plant.v_max:g}] V, got {safe_voltage!r}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not (
                0 <= seed < 2**128):
            raise ParameterError(f"seed must be an integer in [0, 2**128), got "
                                 f"{str(seed)[:40]}")
        self.servo_time = float(servo_time)
        self.safe_voltage = float(safe_voltage)
        self.v_min, self.v_max = float(plant.v_min), float(plant.v_max)
        self.tmin_um, self.tmax_um = (x * 1e6 for x in travel(bench))
        self._bench, _ = piezo_bench(plant, bench.sensor, bench.dac, force or NoForce(),
                                     self.servo_time, bench.n_sub, False, False, "auto", 1)
        self._ftab = self._bench.ftab
        self._noise_rms = bench.sensor.noise_rms
        self._rng = np.random.default_rng(seed)
        kp, ki = servo_gains(bench)
        self._servo_p = LF_PARAMS.pack(u0=0.0, g_ff=0.0, kp=kp, ki=ki, Ts=self.servo_time)
        self._servo_s = np.zeros(1)
        self._ki = ki
        v0 = self.safe_voltage
        s, h = plant.rest_state(v0)
        n_sig = 1  # linear-feedback's "error"; the open loop has none (the slot is unused)
        self._chan = np.full(CHANNELS.size + n_sig, -1, dtype=np.int64)
        self._chan[_CH_Y], self._chan[_CH_V] = 0, 1
        self._run = _piezo.PiezoRun(
            s, plant.truth_state(v0, h), _piezo.LOOP_STATE.pack(v_prev=v0, v_pending=v0),
            _piezo.initial_sample(v0), np.full(3, np.nan), np.empty(1), np.zeros(n_sig),
            np.empty(2 * bench.n_sub + 1), np.zeros((MAX_CHUNK, 2)), self._chan,
            np.zeros((0, 2), dtype=np.int64), np.zeros((0, _piezo.WINDOW_METRICS.size)))
        self._zeros_i = np.zeros(MAX_CHUNK, dtype=np.int64)
        self._zeros_f = np.zeros(MAX_CHUNK)
        self.tick = 0
        self.servo = False
        self.sva = v0
        self.target_um = 0.0
        self._last_off_target = 0
        self.voltage = v0  # the output of the last servo cycle [V]
        self._last_wave_value = 0.0  # the wave generator's last point output
        self._slew_to: float | None = None  # go_safe's ramp target [V]
        self.waves: dict[int, np.ndarray] = {}
        self.wg = _WaveGenerator()
        # data recorder
        self.rec_config: dict[int, tuple[str, int]] = {1: ("1", 2), 2: ("1", 7)}
        self.rec_trigger = 0
        self.rec_rate = 1
        self._rec = np.zeros((N_RECORD_TABLES + 1, RECORDER_POINTS))
        self._rec_tables: dict[int, tuple[str, int]] = {}
        self._rec_start: int | None = None
        self._rec_count = 0
        self._rec_rate_used = 1
        self.advance(1)  # a first sample (the open loop's arrays checked by the C loop)
        # the servo's arrays too, now (zero cycles), not at the first SVO in the clock thread
        none = _piezo.PiezoSchedule(self._zeros_f[:0], self._zeros_i[:0], self._zeros_f[:0],
                                    np.zeros((0, 3, 1)))
        _piezo.piezo_loop(KIND_LINEAR_FEEDBACK, 0, self._bench, none, self._run,
                          self._servo_p, self._servo_s)

    # ---- time ------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Time since start [s]."""
        return self.tick * self.servo_time

    def advance_to(self, t: float) -> int:
        """Run the servo cycles due by time ``t`` [s]; return how many ran."""
        n = math.floor(t / self.servo_time + 1e-9) - self.tick
        return self.advance(n) if n > 0 else 0

    def advance(self, n: int) -> int:
        """Run ``n`` servo cycles."""
        done = 0
        while done < n:
            k = min(MAX_CHUNK, n - done)
            self._chunk(k)
            done += k
        return done

    # ---- what the controller reports -------------------------------------------------
    @property
    def position_um(self) -> float:
        """The sensor's last reading [µm]."""
        return float(self._run.y[0]) * 1e6

    @property
    def moving(self) -> bool:
        """A wave runs, the watchdog's ramp runs, or the servo is off target (``#5``)."""
        return bool(self.wg.mode or self._slew_to is not None
                    or (self.servo and not self.on_target))

    @property
    def on_target(self) -> bool:
        """Closed loop, no wave running, and within the window long enough."""
        settle = round(ON_TARGET_SETTLE_S / self.servo_time)
        return (self.servo and self.wg.mode == 0
                and self.tick - self._last_off_target >= settle)

    # ---- commands ----------------------------------------------------------------------
    def set_servo(self, on: bool) -> None:
        """Servo on (bumpless: target = position, integrator = voltage) or off (the
        open-loop value becomes the present voltage)."""
        if on == self.servo:
            return
        if self.wg.mode:  # its table is in the other mode's units
            raise GCSError(gcs.E_WAVE_GENERATOR_ACTIVE, "SVO")
        if on:
            self._slew_to = None
            self.target_um = self.position_um
            self._servo_s[0] = self.voltage / self._ki
            self._last_off_target = self.tick
        else:
            self.sva = self.voltage
        self.servo = on

    def set_open_loop(self, v: float, apply: bool = True) -> None:
        """``SVA``: the open-loop voltage [V] (``apply=False``: only check it)."""
        if self.servo:
            raise GCSError(gcs.E_OPENLOOP_VALUE_SET_WHEN_SERVO_ON, "SVA")
        if self.wg.mode:
            raise GCSError(gcs.E_WAVE_GENERATOR_ACTIVE, "SVA")
        if not self.v_min <= v <= self.v_max:
            raise GCSError(gcs.E_VOLTAGE_OUT_OF_LIMITS, "SVA")
        if not apply:
            return
        self.sva = v
        self._slew_to = None
        self._trigger(1)

    def move(self, x_um: float, apply: bool = True) -> None:
        """``MOV``: the closed-loop target [µm] (``apply=False``: only check it)."""
        if not self.servo:
            raise GCSError(gcs.E_MOVE_WITHOUT_SERVO, "MOV")
        if self.wg.mode:
            raise GCSError(gcs.E_WAVE_GENERATOR_ACTIVE, "MOV")
        if not self.tmin_um <= x_um <= self.tmax_um:
            raise GCSError(gcs.E_POS_OUT_OF_LIMITS, "MOV")
        if not apply:
            return
        self.target_um = x_um
        self._last_off_target = self.tick
        self._trigger(1)

    def define_wave(self, table: int, append: bool, points: np.ndarray) -> None:
        """``WAV``: a segment, the table's new content or appended to it."""
        self._check_table(table)
        if not np.isfinite(points).all():  # a sum or a segment that overflowed
            raise GCSError(gcs.E_WAV_PARAMETER_OUT_OF_LIMIT, "WAV")
        old = self.waves.get(table) if append else None
        new = points if old is None else np.concatenate([old, points])
        if new.size > MAX_WAVE_POINTS:
            raise GCSError(gcs.E_WAV_LENGTH_EXCEEDS_LIMIT, "WAV")
        self.waves[table] = new

    def start_wave(self, mode: int) -> None:
        """``WGO 1 mode``: 0 stops, 1 starts now."""
        if mode == 0:
            self._stop_wave()
            return
        if mode != 1:
            raise GCSError(gcs.E_WGO_BIT_NOT_SUPPORTED, "WGO")
        wg = self.wg
        if wg.table == 0:
            raise GCSError(gcs.E_NO_WAVE_SELECTED, "WGO")
        pts = self.waves.get(wg.table)
        if pts is None or pts.size == 0:
            raise GCSError(gcs.E_WAV_NOT_DEFINED, "WGO")
        if not self.servo and (pts.min() < self.v_min or pts.max() > self.v_max):
            raise GCSError(gcs.E_VOLTAGE_OUT_OF_LIMITS, "WGO")
        if self.servo and (pts.min() < self.tmin_um or pts.max() > self.tmax_um):
            raise GCSError(gcs.E_POS_OUT_OF_LIMITS, "WGO")
        wg.points = pts.copy()
        wg.start = self.tick
        wg.mode = 1
        self._slew_to = None
        self._trigger(0)

    def select_wave(self, table: int, apply: bool = True) -> None:
        """``WSL 1 table`` (0 deselects; ``apply=False``: only check it)."""
        if table != 0:
            self._check_table(table)
        if self.wg.mode:
            raise GCSError(gcs.E_WAVE_GENERATOR_ACTIVE, "WSL")
        if apply:
            self.wg.table = table

    def set_cycles(self, n: int, apply: bool = True) -> None:
        """``WGC 1 n`` (0: endless; at most :data:`MAX_WAVE_CYCLES`; ``apply=False``:
        only check it)."""
        if not 0 <= n <= MAX_WAVE_CYCLES:
            raise GCSError(gcs.E_PARAM_OUT_OF_RANGE, "WGC")
        if apply:
            self.wg.cycles = n

    def set_table_rate(self, rate: int, interpolation: int) -> None:
        """``WTR 1 rate interpolation``."""
        if rate < 1 or rate > 65535 or interpolation not in (0, 1):
            raise GCSError(gcs.E_PARAM_OUT_OF_RANGE, "WTR")
        if self.wg.mode:
            raise GCSError(gcs.E_WAVE_GENERATOR_ACTIVE, "WTR")
        self.wg.rate, self.wg.interpolation = rate, interpolation

    def configure_record(self, table: int, source: str, option: int) -> None:
        """``DRC table source option``."""
        if not 1 <= table <= N_RECORD_TABLES:
            raise GCSError(gcs.E_INVALID_RECORDER_CHAN, "DRC")
        if option not in RECORD_OPTIONS:
            raise GCSError(gcs.E_INVALID_RECORDER_SRC_OPT, "DRC")
        if source != "1":
            raise GCSError(gcs.E_INVALID_RECORDER_SRC_CHAN, "DRC")
        self.rec_config[table] = (source, option)

    def set_trigger(self, source: int) -> None:
        """``DRT 0 source 0``: a source of :data:`TRIGGER_OPTIONS` (4 starts a record
        now; 2 waits for :meth:`next_command`)."""
        if source not in TRIGGER_OPTIONS:
            raise GCSError(gcs.E_PARAM_OUT_OF_RANGE, "DRT")
        self.rec_trigger = source
        if source == 4:
            self._start_record()

    def next_command(self) -> None:
        """A command arrived: with trigger source 2 a record starts, and the trigger is
        the default (0) again."""
        if self.rec_trigger == 2:
            self.rec_trigger = 0
            self._start_record()

    def set_record_rate(self, rate: int) -> None:
        """``RTR rate`` [servo cycles per recorded point]."""
        if rate < 1 or rate > 65535:
            raise GCSError(gcs.E_PARAM_OUT_OF_RANGE, "RTR")
        self.rec_rate = rate

    @property
    def recorded(self) -> int:
        """Points in the data-recorder tables."""
        return self._rec_count

    @property
    def record_period(self) -> float:
        """Time between recorded points of the present record [s]."""
        return self._rec_rate_used * self.servo_time

    def record_names(self, tables: list[int]) -> list[str]:
        """``DRR?`` names of ``tables`` as the present record was configured."""
        out = []
        for t in tables:
            src, opt = self._rec_tables.get(t, self.rec_config.get(t, ("1", 0)))
            out.append(f"{RECORD_OPTIONS[opt]} {src}")
        return out

    def read_record(self, tables: list[int], start: int, n: int) -> np.ndarray:
        """``DRR?``: ``n`` points from ``start`` (1-based) of ``tables``,
        ``(points, tables)``; fewer if fewer were recorded."""
        for t in tables:
            if not 1 <= t <= N_RECORD_TABLES:
                raise GCSError(gcs.E_INVALID_RECORDER_CHAN, "DRR?")
        if start < 1 or n < 0:
            raise GCSError(gcs.E_PARAM_OUT_OF_RANGE, "DRR?")
        stop = min(self._rec_count, start - 1 + n)
        if stop <= start - 1:
            return np.zeros((0, len(tables)))
        return self._rec[tables, start - 1:stop].T.copy()

    def go_safe(self) -> None:
        """Stop the wave generator, switch the servo off and ramp the voltage to the safe
        one at :data:`SAFE_SLEW` (an ``SVA`` ends the ramp)."""
        self._stop_wave()
        if self.servo:
            self.sva = self.voltage
        self.servo = False
        self._slew_to = self.safe_voltage

    # ---- internals ---------------------------------------------------------------------
    def _check_table(self, table: int) -> None:
        if not 1 <= table <= N_WAVE_TABLES:
            raise GCSError(gcs.E_WAV_INDEX_ERROR, "WAV")

    def _stop_wave(self) -> None:
        if self.wg.mode:  # the output stays where the wave left it
            if self.servo:
                self.target_um = self._last_wave_value
            else:
                self.sva = self.voltage
        self.wg.mode = 0
        self.wg.points = None

    def _trigger(self, source: int) -> None:
        """Start a record if the trigger is ``source`` (1 also fires on a WGO)."""
        if self.rec_trigger == source or (self.rec_trigger == 1 and source == 0):
            self._start_record()

    def _start_record(self) -> None:
        self._rec_tables = dict(self.rec_config)
        self._rec_start = self.tick
        self._rec_count = 0
        self._rec_rate_used = self.rec_rate

    def _wave_values(self, pts: np.ndarray, j0: int, n: int) -> tuple[np.ndarray, int]:
        """The generator's output for cycles ``j0 … j0+n-1`` and how many of them it
        still ran (with a finite cycle count, the last point of the last cycle is held,
        not interpolated towards the first, and held after the end)."""
        wg = self.wg
        r0 = j0 - wg.start
        rel = np.arange(r0, r0 + n)
        vals = wave_output(pts, rel, wg.rate, wg.interpolation)
        if wg.cycles == 0:
            return vals, n
        # in Python integers: cycles x points x rate can exceed 64 bits
        running = max(0, min(n, wg.cycles * pts.size * wg.rate - r0))
        hold = (wg.cycles * pts.size - 1) * wg.rate - r0  # the last point holds from here
        if hold < n:
            vals[max(0, hold):] = pts[-1]
        return vals, running

    def _chunk(self, n: int) -> None:
        j0 = self.tick
        ref = np.zeros((n, 3, 1))
        pts = self.wg.points if self.wg.mode else None
        if pts is not None:
            vals, running = self._wave_values(pts, j0, n)
            self._last_wave_value = float(vals[-1])
        elif self._slew_to is not None and not self.servo:
            step = SAFE_SLEW * self.servo_time
            k = np.arange(1, n + 1)
            d = self._slew_to - self.sva
            vals, running = self.sva + np.sign(d) * np.minimum(k * step, abs(d)), n
            vals[k * step >= abs(d)] = self._slew_to  # exactly there at the end
            self.sva = float(vals[-1])
            if self.sva == self._slew_to:
                self._slew_to = None
        else:
            vals, running = np.full(n, self.target_um if self.servo else self.sva), n
        if self.servo:
            kind, cs, cp = KIND_LINEAR_FEEDBACK, self._servo_s, self._servo_p
            ref[:, 0, 0] = vals * 1e-6
        else:
            kind, cs, cp = KIND_OPEN_LOOP, np.zeros(0), vals
        noise = (self._rng.standard_normal(n) * self._noise_rms if self._noise_rms > 0
                 else self._zeros_f[:n])
        sc = _piezo.PiezoSchedule(noise, self._zeros_i[:n], self._zeros_f[:n], ref)
        b = self._bench
        if self._ftab.shape[0]:
            b = b._replace(ftab=shift_force_table(self._ftab, j0 * self.servo_time))
        done = _piezo.piezo_loop(kind, n, b, sc, self._run, cp, cs)
        rec = self._run.rec
        if done < n:  # a non-finite state (not with a finite bench): the record says so
            rec[done:n] = np.nan
        y_um = rec[:n, 0] * 1e6
        v = rec[:n, 1]
        target = ref[:, 0, 0] * 1e6
        self.tick = j0 + n
        if done > 0:
            self.voltage = float(v[done - 1])
        if self.servo:
            off = np.nonzero(np.abs(y_um - target) > ON_TARGET_WINDOW_UM)[0]
            if off.size:
                self._last_off_target = j0 + int(off[-1]) + 1
        if pts is not None and running < n:  # the last cycle ended in this chunk
            self._stop_wave()
        if self._rec_start is not None:
            self._record(j0, n, target, y_um, v)

    def _record(self, j0: int, n: int, target: np.ndarray, y_um: np.ndarray,
                v: np.ndarray) -> None:
        start, rate = self._rec_start or 0, self._rec_rate_used
        first = max(0, -((j0 - start) // -rate) * rate + start - j0)  # next due cycle
        sel = np.arange(first, n, rate)
        room = RECORDER_POINTS - self._rec_count
        sel = sel[:room]
        if sel.size == 0:
            return
        c0 = self._rec_count
        for t, (_, opt) in self._rec_tables.items():
            row = self._rec[t, c0:c0 + sel.size]
            if opt == 1:
                row[:] = target[sel]
            elif opt == 2:
                row[:] = y_um[sel]
            elif opt == 3:
                row[:] = target[sel] - y_um[sel]
            elif opt == 7:
                row[:] = v[sel]
            else:
                row[:] = 0.0
        self._rec_count = c0 + sel.size
