r"""Learning across wave-generator cycles on a real stage (``piezodob hw learn``).

What PI's Dynamic Digital Linearization does on an E-727, done from the host with the
learning law of :mod:`piezodob.control.ilc`: play a periodic wave table, read the data
recorder, update the table from the error, repeat.  Each *iteration* is one play of
``cycles`` periods of the table (after a ramp from where the stage is, as
:func:`~piezodob.hw.workflows.play_table` plays every table); the first ``settle``
periods carry the start-up and are dropped; the error of the steady periods,

.. math:: e_j = r - y_j ,

(target minus recorded position, averaged over the steady periods for the update,
every steady point for the metrics), updates the correction of one period,

.. math:: \delta_{j+1} = Q\,(\delta_j + g\,L\,e_j)
          \qquad(\text{circular: one period of a periodic signal}),

and the next table is built from ``r + delta_{j+1}``:

servo off (open loop)
    ``r + delta`` is the hysteresis-compensated command ``x_cmd``, sent as voltage
    through the identified model's exact inverse (as ``hw feedforward`` sends it, its
    lag led in iteration 0: iteration 0 *is* ``hw feedforward``'s inverse table);
servo on (closed loop)
    ``r + delta`` is the position target table of the controller's own servo (what DDL
    refines); iteration 0 plays ``r`` itself: the controller's servo alone.

The learning filter ``L``, ``Q``:

- with the loop's identified dynamics (the model file's ``dynamics`` section: loop
  ``"open-loop"`` with the servo off, ``"servo"`` with it on; or given):
  the model-inverse law, ``Q``'s cutoff the highest for which the robust convergence
  condition holds (:func:`~piezodob.control.ilc.design_filter`);
- without: a P-type law ``L = kp z^lead``, designed after iteration 0 on a first-order
  lag with one sample of delay fitted to that iteration's steady response (its DC gain
  from the mean, its time constant from the phase at the reference's fundamental:
  :func:`first_order_fit`); ``kp`` (the inverse of the fit's gain at DC or at the
  fundamental) and the lead (16 from 0 to 1.5 x the fit's lag at the fundamental) are the
  pair that leaves the least error after ten iterations at the reference's first five
  harmonics (the robust contraction, and the fixed point where ``Q < 1``), ``Q``'s
  cutoff the highest that converges robustly with them.

With the servo off the mean of the error also drifts from one iteration to the next:
the creep of the open-loop stage (its slow modes, minutes to hours), which no
repeating correction removes.  The learning law is an integrator across iterations,
which leaves a steady drift ``d`` per iteration a steady mean error
``d / (g L(0) G(0))``; a drift term ``p`` adds a second one at DC,
``p_{j+1} = p_j + h L(0) mean(e_j)``, ``delta_{j+1} = Q (delta_j + g L e_j) + p_{j+1}``
(``h`` = :data:`DRIFT_GAIN`, from iteration :data:`DRIFT_FROM` on), so that a steady
drift leaves none (at DC the iteration-domain loop's poles are the roots of
``z^2 - (2 - g - h) z + (1 - g)`` with ``g`` and ``h`` times ``L(0) G(0)``: 0.5 and
0.4 for the defaults and ``L(0) G(0) = 1``, at most 0.78 in modulus for ``L(0) G(0)``
from 0.5 to 1.5).  With the servo on the
controller's own integrator removes the drift.

The first ``settle`` periods of each iteration (default 2 with the servo off, 1 with
it on) are dropped: after the pause between iterations (the record read, the next
table uploaded) the creep's fast modes and the hysteresis take more than a period to
settle.

Either way the monotone-convergence check (:func:`~piezodob.control.ilc.convergence`,
with the model's bound and ±20 % gain, one sample of delay) runs before any learned
table is sent, and is reported; a law that does not converge on its own model is
refused, and one that converges on it but not robustly (a ``q_cutoff_hz`` or ``gain``
beyond what the design would choose) runs with a warning, under the guard.

Limits: every table sent stays within the axis's limits: the voltage limits with the
servo off, the travel (``TMN?``/``TMX?``) with it on.  A command beyond them is
clipped (reported per iteration: points clipped and the largest clip), and the
correction is projected onto what was sent (with the servo off, ``x_cmd`` becomes the
model's response to the clipped voltages), so that clipping never winds the
correction up.

The divergence guard stops the learning as soon as the recorded error grew for two
iterations in a row (each time by more than :data:`GUARD_TOLERANCE` of the previous
one plus the iteration's non-repeating part, ``nonrepeatable_rms_um``: the noise's
scatter is not growth), or exceeds iteration 0's; the table kept and
written is the best iteration's.  The stage is restored on any exit (the
:func:`~piezodob.hw.axis.driven` session: exceptions, Ctrl-C, faults).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from piezodob.control.ilc import GUARD_TOLERANCE, guard_stop
from piezodob.errors import DataError, ModelRangeWarning, UsageError
from piezodob.hw.axis import Axis, Session, driven
from piezodob.hw.tables import parse_reference, table_rate
from piezodob.hw.workflows import RAMP_S, play_table
from piezodob.report.csvtext import write_csv

if TYPE_CHECKING:
    from piezodob.control.dynamics import DynamicsModel
    from piezodob.control.ilc import ConvergenceCheck, LearningFilter
    from piezodob.hysteresis.base import PlayHysteresis

__all__ = ["GUARD_TOLERANCE", "MAX_ITERATIONS", "LearnOutcome", "first_order_fit", "learn"]

Progress = Callable[[str], None]

#: The most learning iterations of one run.
MAX_ITERATIONS = 200
#: The learning gain by default (model inverse; P-type).
DEFAULT_GAIN = 0.8
#: The gain of the drift term by default (servo off: module docstring) ...
DRIFT_GAIN = 0.3
#: ... and the first iteration whose error it integrates (the first updates move the
#: table by microns, and the hysteresis's mean with it: that is not the creep's drift).
DRIFT_FROM = 3


def _quiet(msg: str) -> None:
    pass


@dataclass(frozen=True, eq=False)
class LearnOutcome:
    """What :func:`learn` measured and learned (``report`` is ``report.json``).

    Attributes
    ----------
    report : dict
        The report (settings, convergence check, per-iteration metrics, the best).
    iterations : list of dict
        Per iteration: ``iteration``, ``rms_error_um``, ``max_error_um`` (over every
        steady point), the clipping, the correction's size.
    t : ndarray
        Times of one period's points [s].
    r : ndarray
        The reference over one period [m].
    delta : ndarray
        The best iteration's correction of one period [m].
    table : ndarray
        What the best iteration sent for one steady period: voltages [V] (servo off)
        or targets [µm] (servo on).
    y : ndarray
        The best iteration's recorded position over its steady periods, averaged [m].
    best : int
        The best iteration.
    """

    report: dict[str, Any]
    iterations: list[dict[str, Any]]
    t: np.ndarray
    r: np.ndarray
    delta: np.ndarray
    table: np.ndarray
    y: np.ndarray
    best: int


def first_order_fit(command: np.ndarray, y: np.ndarray, Ts: float) -> DynamicsModel:
    """The first-order lag with one sample of delay,
    ``G(z) = K (1 - a) z^-1 / (1 - a z^-1)``, fitted to one period: the DC gain ``K``
    the ratio of the means of ``y`` and ``command``, ``a`` such that ``G``'s phase at
    the period's fundamental is the measured one (``a = 0`` if the measured lag is at
    most the one sample's).

    Parameters
    ----------
    command, y : ndarray
        One steady period of the loop's input and the recorded position [m].
    Ts : float
        Their sample time [s].

    Raises
    ------
    DataError
        If the period has no fundamental (a constant command) or the measured gain is
        not positive.
    """
    from piezodob.control.dynamics import DynamicsModel

    n = command.size
    C, Y = np.fft.rfft(command), np.fft.rfft(y)
    if abs(C[1]) <= 1e-6 * max(abs(C[0]), 1e-300) or abs(C[1]) == 0.0:
        raise DataError("the reference has no fundamental to fit the loop's lag on")
    K = float((Y[0] / C[0]).real) if abs(C[0]) > 0 else float(abs(Y[1] / C[1]))
    if not (math.isfinite(K) and K > 0):
        raise DataError(f"the loop's measured DC gain is {K:g}, not positive")
    phase = float(np.angle(Y[1] / C[1]))  # measured, in (-pi, pi]
    f0 = 1.0 / (n * Ts)

    def model(a: float) -> DynamicsModel:
        return DynamicsModel((K * (1.0 - a),), (1.0, -a) if a > 0 else (1.0,), 1, Ts)

    def lag(a: float) -> float:
        return float(np.angle(model(a).frequency_response(np.array([f0]))[0]))

    if phase >= lag(0.0):
        return model(0.0)
    lo, hi = 0.0, 1.0 - 1e-9  # the lag grows with a, to about -pi/2 - one sample's
    if phase <= lag(hi):
        return model(hi)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if lag(mid) > phase:
            lo = mid
        else:
            hi = mid
    return model(0.5 * (lo + hi))


def _p_type(fit: DynamicsModel, gain: float, f0: float
            ) -> tuple[LearningFilter, list[tuple[int, float, float]]]:
    """The P-type law on a first-order fit: of ``kp = 1 / K`` or ``1 / |G(f0)|`` and
    16 leads from 0 to 1.5 x the fit's lag at the fundamental ``f0``, the pair that
    leaves the least error after ten iterations (the robust contraction's, and the
    fixed point's where ``Q < 1``) at the first five harmonics of ``f0`` (where a
    periodic error lives),
    ``Q``'s cutoff the highest that converges robustly; the candidates' ``(lead,
    cutoff, contraction)``."""
    from piezodob.control.ilc import convergence, design_filter
    from piezodob.errors import ParameterError

    g0 = complex(fit.frequency_response(np.array([f0]))[0])
    lag = -math.atan2(g0.imag, g0.real) / (2.0 * math.pi * f0 * fit.Ts)
    harmonics = f0 * np.arange(1, 6)
    best: tuple[float, LearningFilter] | None = None
    tried: list[tuple[int, float, float]] = []
    for kp in (1.0 / fit.dc_gain, 1.0 / abs(g0)):
        for lead in np.unique(np.round(np.linspace(0.0, max(2.0, 1.5 * lag), 16))):
            try:
                filt = design_filter(fit, law="p", gain=gain, kp=kp, lead=int(lead))
            except ParameterError:
                continue
            # the error left after ten iterations: the contraction's, and the fixed
            # point's where Q < 1 (e = (1 - Q) / (1 - Q (1 - g L G)) of the repeating
            # error)
            rho_r = convergence(filt, fit, f_hz=harmonics).rho_robust
            q = filt.q_response(harmonics)
            lg = filt.learning_response(harmonics) * fit.frequency_response(harmonics)
            rest = np.abs(1.0 - q) / np.abs(1.0 - q * (1.0 - filt.gain * lg))
            rho = float(np.max(rho_r**10 + rest))
            tried.append((int(lead), filt.q_cutoff_hz, rho))
            if best is None or rho < best[0] - 1e-9:
                best = (rho, filt)
    if best is None:
        raise DataError(f"no P-type law with gain {gain:g} converges on the loop measured "
                        f"in iteration 0 (first-order fit, DC gain {fit.dc_gain:.4g}); "
                        "lower --gain")
    return best[1], tried


def _file_dynamics(model_path: str | Path | None, servo: str) -> DynamicsModel | None:
    """The loop's dynamics in the model file's ``dynamics`` section, if any (the loop
    ``hw identify --dynamics`` stores: :data:`piezodob.hw.workflows.HW_LOOPS`)."""
    if model_path is None:
        return None
    from piezodob.experiments.modelio import load_all_dynamics
    from piezodob.hw.workflows import HW_LOOPS

    entry = load_all_dynamics(model_path).get(HW_LOOPS[servo])
    return None if entry is None else entry[0]


def _warn_not_robust(check: ConvergenceCheck, progress: Progress) -> None:
    """Say so when a law converges on its model but not for every loop within the bound
    (a ``--q-cutoff`` or ``--gain`` beyond what the design would choose): it runs, under
    the guard."""
    if not check.robust:
        progress(f"learn: warning: the law converges on its model but not robustly (max "
                 f"|Q| (|1 - g L G| + g |L G| W) = {check.peak_robust:.3g} at "
                 f"{check.f_peak_hz:.3g} Hz): a model error within the bound may make it "
                 "diverge; the guard watches")


def _inward(lo: float, hi: float) -> tuple[float, float]:
    """``[lo, hi]`` rounded inwards to multiples of 1e-6 (what ``%.6f`` sends)."""
    return math.ceil(lo * 1e6 - 1e-6) / 1e6, math.floor(hi * 1e6 + 1e-6) / 1e6


class _Plant:
    """How one iteration's table is made from ``r + delta`` and clipped (module
    docstring), for the servo off (through the hysteresis inverse) or on."""

    def __init__(self, session: Session, axis: Axis, hysteresis: PlayHysteresis | None,
                 cycles: int) -> None:
        self.closed = session.closed_loop
        self.cycles = cycles
        self.hysteresis = hysteresis
        # the limits rounded inwards to the 6 decimals a table is sent with (µm, V)
        if self.closed:
            lo, hi = axis.travel or axis.travel_limits()
            self.lo, self.hi = _inward(lo, hi)
            self.lo, self.hi = self.lo * 1e-6, self.hi * 1e-6  # [m]
        else:
            self.lo, self.hi = _inward(session.v_lo, session.v_hi)  # [V]

    def table(self, command: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, float]:
        """``(table sent, the command it realises (one period) [m], points clipped,
        largest clip [V or µm])`` for one period's ``command`` [m]."""
        n = command.size
        tiled = np.tile(command, self.cycles)
        if self.closed:
            sent = np.clip(tiled, self.lo, self.hi)
            clip = np.abs(sent - tiled)
            real = sent[-n:]
            return sent * 1e6, real, int(np.count_nonzero(clip)), float(clip.max()) * 1e6
        if self.hysteresis is None:  # pragma: no cover - learn() refuses it before
            raise UsageError("the servo off needs the hysteresis model")
        v = np.asarray(self.hysteresis.inverse().apply(tiled), dtype=np.float64)
        sent = np.clip(v, self.lo, self.hi)
        clip = np.abs(sent - v)
        count = int(np.count_nonzero(clip))
        if count:  # what the clipped voltages realise, by the model
            real = np.asarray(self.hysteresis.apply(sent), dtype=np.float64)[-n:]
        else:
            real = command
        return sent, real, count, float(clip.max())


def _metrics(e: np.ndarray) -> dict[str, float]:
    return {"rms_error_um": float(np.sqrt(np.mean(e * e)) * 1e6),
            "max_error_um": float(np.max(np.abs(e)) * 1e6)}


def learn(axis: Axis, reference: str, out: str | Path, *,
          servo: Literal["off", "on"] = "off", iterations: int = 10,
          model_path: str | Path | None = None, dynamics: DynamicsModel | None = None,
          cycles: int | None = None, settle: int | None = None,
          gain: float = DEFAULT_GAIN,
          q_cutoff_hz: float | None = None,
          drift_gain: float = DRIFT_GAIN, guard: bool = True,
          guard_tolerance: float = GUARD_TOLERANCE,
          allow_closed_loop: bool = False, allow_running: bool = False,
          progress: Progress = _quiet) -> LearnOutcome:
    """Learn a periodic reference on the stage (module docstring); write
    ``learned.csv``, ``table.json`` (when :mod:`piezodob.control.shaping` is there),
    ``record.csv``, ``report.json`` and ``report.md`` into ``out``.

    Parameters
    ----------
    axis : Axis
        The axis.
    reference : str
        The reference (:mod:`piezodob.hw.tables` language, as ``hw feedforward``).
    out : path
        Output directory.
    servo : {"off", "on"}, default "off"
        Learn the compensated command in open loop (needs ``model_path``), or the
        position target of the controller's servo.
    iterations : int, default 10
        Learning updates (iterations after iteration 0), in ``[1, MAX_ITERATIONS]``.
    model_path : path, optional
        A model file of ``hw identify`` (the hysteresis; with a ``dynamics`` section,
        the loop's dynamics too).
    dynamics : DynamicsModel, optional
        The loop's dynamics (over the file's).
    cycles : int, optional
        Periods per iteration; default ``settle + 2``.
    settle : int, optional
        The first ``settle`` periods of each iteration carry the start-up (the ramp,
        the hysteresis and creep after the pause between iterations): dropped, the
        error is that of the others (``1 <= settle < cycles``).  Default 2 with the
        servo off (the creep's fast modes, relaxed in the pause, take more than a
        period to settle), 1 with it on.
    gain : float, default 0.8
        The learning gain ``g`` in ``(0, 2)``.
    q_cutoff_hz : float, optional
        ``Q``'s cutoff [Hz]; default the highest that converges robustly.
    drift_gain : float, default :data:`DRIFT_GAIN`
        The servo-off drift term's gain in ``[0, 1)`` (module docstring; 0: none).
    guard, guard_tolerance
        The divergence guard (module docstring).
    allow_closed_loop, allow_running, progress
        As :func:`~piezodob.hw.workflows.identify` (with the servo on, a closed-loop
        axis is what is wanted: allowed).

    Returns
    -------
    LearnOutcome

    Raises
    ------
    UsageError
        For a bad setting (before anything moves).
    DataError
        If no learning law converges on the loop.
    DeviceError
        On a fault of the controller or the link (the stage restored, nothing
        written).
    """
    from piezodob.control.ilc import convergence, design_filter, update
    from piezodob.errors import ParameterError

    if servo not in ("off", "on"):
        raise UsageError(f"--servo must be 'on' or 'off', got {servo!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or not (
            1 <= iterations <= MAX_ITERATIONS):
        raise UsageError(f"--iterations must be an integer in [1, {MAX_ITERATIONS}], got "
                         f"{iterations!r}")
    if settle is None:
        settle = 2 if servo == "off" else 1
    if cycles is None:
        cycles = (settle + 2) if isinstance(settle, int) else 3
    if isinstance(cycles, bool) or not isinstance(cycles, int) or not 2 <= cycles <= 100:
        raise UsageError(f"--cycles must be an integer in [2, 100] (the first is the "
                         f"start-up), got {cycles!r}")
    if isinstance(settle, bool) or not isinstance(settle, int) or not 1 <= settle < cycles:
        raise UsageError(f"--settle must be an integer in [1, cycles - 1 = {cycles - 1}], "
                         f"got {settle!r}")
    if not (isinstance(gain, int | float) and math.isfinite(gain) and 0 < gain < 2):
        raise UsageError(f"--gain must be in (0, 2), got {gain!r}")
    if not (isinstance(drift_gain, int | float) and math.isfinite(drift_gain)
            and 0 <= drift_gain < 1):
        raise UsageError(f"drift_gain must be in [0, 1), got {drift_gain!r}")
    if not (math.isfinite(guard_tolerance) and 0 <= guard_tolerance <= 1):
        raise UsageError(f"guard_tolerance must be in [0, 1], got {guard_tolerance!r}")
    spec = parse_reference(reference)
    hysteresis, lag, v_range = None, 0.0, None
    if servo == "off":
        if model_path is None:
            raise UsageError("--servo off learns the compensated command: it needs the "
                             "hysteresis model (--model model.json of hw identify)")
        from piezodob.experiments.modelio import load_model, load_model_meta

        hysteresis = load_model(model_path)
        meta = load_model_meta(model_path)
        lag = float((meta.get("lag") or {}).get("seconds") or 0.0)
        v_range = tuple(meta.get("input_range") or ()) or None
    elif model_path is not None:
        from piezodob.experiments.modelio import load_model

        load_model(model_path)  # a readable model file, or refused now
    model = dynamics if dynamics is not None else _file_dynamics(model_path, servo)
    point_time = model.Ts if model is not None else 1e-3
    filt: LearningFilter | None = None
    check: ConvergenceCheck | None = None
    law: dict[str, Any] = {}
    if model is not None:  # designed and checked before anything moves
        try:
            filt = design_filter(model, law="inverse", gain=gain, q_cutoff_hz=q_cutoff_hz)
        except ParameterError as exc:
            raise DataError(f"the learning law does not converge on the model's "
                            f"dynamics: {exc}") from None
        check = convergence(filt, model)
        if not check.monotone:
            raise DataError(f"the learning law does not converge on the model's dynamics "
                            f"(max |Q (1 - g L G)| = {check.peak:.3g} at "
                            f"{check.f_peak_hz:.3g} Hz); lower --gain or the Q cutoff")
        law = {"law": "inverse", "model": "the model file's dynamics" if dynamics is None
               else "given"}
        _warn_not_robust(check, progress)
    with driven(axis, allow_closed_loop=allow_closed_loop or servo == "on",
                allow_running=allow_running, closed_loop=servo == "on") as session:
        rate = table_rate(cycles * spec.period + 2 * RAMP_S, session.servo_time,
                          axis.max_wave_points(), point_time)
        dt = rate * session.servo_time
        if model is not None and not math.isclose(dt, model.Ts, rel_tol=1e-9):
            raise UsageError(f"the dynamics' sample time {model.Ts:g} s is not a table "
                             f"point time of this controller (servo {session.servo_time:g}"
                             f" s; a {spec.period * cycles:g} s table needs {dt:g} s)")
        n = round(spec.period / dt)
        if n < 4 or abs(n * dt - spec.period) > 1e-9 * spec.period:
            raise UsageError(f"--reference {reference!r}: the period {spec.period:g} s must "
                             f"be a whole number (>= 4) of table points of {dt:g} s")
        t = np.arange(n) * dt
        r = spec.reference.evaluate(t)[:, 0, 0]
        plant = _Plant(session, axis, hysteresis, cycles)
        # iteration 0: hw feedforward's inverse table (the lag led), or the servo alone
        delta = (spec.reference.evaluate(t + lag)[:, 0, 0] - r) if servo == "off" else (
            np.zeros(n))
        progress(f"learn: {reference}, servo {servo}, {cycles} periods of {spec.period:g} s "
                 f"per iteration, points {dt * 1e3:g} ms apart")
        iters: list[dict[str, Any]] = []
        history: list[float] = []
        best, best_delta, best_sent, best_y = 0, delta, np.zeros(n), np.zeros(n)
        stopped = "completed"
        record_y = np.zeros(0)
        drift = 0.0
        try:
            for j in range(iterations + 1):
                sent, real, n_clip, clip_max = plant.table(r + delta)
                delta = real - r  # projected onto what is sent
                if servo == "off" and v_range is not None and len(v_range) == 2 and (
                        sent.min() < v_range[0] - 1e-9 or sent.max() > v_range[1] + 1e-9):
                    warnings.warn(f"iteration {j}: the table spans {sent.min():.4g}.."
                                  f"{sent.max():.4g} V, beyond the model's identified range "
                                  f"{v_range[0]:.4g}..{v_range[1]:.4g} V", ModelRangeWarning,
                                  stacklevel=2)
                _, pos, _ = play_table(axis, session, sent, rate,
                                       what=f"learning iteration {j}", progress=progress)
                y_all = pos * 1e-6
                steady = y_all[n * settle: n * cycles].reshape(cycles - settle, n)
                e_all = r[None, :] - steady
                e = e_all.mean(axis=0)
                it = {"iteration": j, **_metrics(e_all.ravel()),
                      "mean_period_rms_error_um": float(np.sqrt(np.mean(e * e)) * 1e6),
                      "mean_error_um": float(np.mean(e) * 1e6),
                      "nonrepeatable_rms_um": float(np.sqrt(np.mean((e_all - e) ** 2))
                                                    * 1e6),
                      "clipped_points": n_clip,
                      f"clipped_max_{'um' if servo == 'on' else 'V'}": clip_max,
                      "delta_rms_um": float(np.sqrt(np.mean(delta**2)) * 1e6),
                      "delta_max_um": float(np.max(np.abs(delta)) * 1e6)}
                iters.append(it)
                history.append(it["rms_error_um"])
                if j == 0 or history[-1] < history[best]:
                    best, best_delta = j, delta
                    best_sent, best_y, record_y = sent[-n:], steady.mean(axis=0), y_all
                progress(f"learn: iteration {j}/{iterations}: RMS "
                         f"{it['rms_error_um']:.4g} um, max {it['max_error_um']:.4g} um"
                         + (f" ({n_clip} points clipped)" if n_clip else ""))
                if j > 0 and guard and (why := guard_stop(
                        history, guard_tolerance,
                        [it["nonrepeatable_rms_um"] for it in iters], what="iteration")):
                    stopped = why
                    break
                if j == iterations:
                    break
                if filt is None:  # the P-type law, from iteration 0's steady response
                    fit = first_order_fit(r + delta, steady.mean(axis=0), dt)
                    filt, tried = _p_type(fit, gain, 1.0 / spec.period) if (
                        q_cutoff_hz is None) else (design_filter(
                            fit, law="p", gain=gain, kp=1.0 / fit.dc_gain,
                            q_cutoff_hz=q_cutoff_hz), [])
                    check = convergence(filt, fit)
                    law = {"law": "p", "model": "first-order fit to iteration 0",
                           "fit_dc_gain": fit.dc_gain, "fit_den": list(fit.den),
                           "kp": filt.kp, "lead_samples": filt.lead,
                           "leads_tried": [{"lead": a, "q_cutoff_hz": b,
                                            "harmonics_rho_robust": c}
                                           for a, b, c in tried]}
                    if not check.monotone:
                        raise DataError(f"the P-type law does not converge on the loop "
                                        f"measured in iteration 0 (max |Q (1 - g L G)| = "
                                        f"{check.peak:.3g}); lower --gain")
                    _warn_not_robust(check, progress)
                delta = update(filt, delta, e, periodic=True)
                if servo == "off" and j >= DRIFT_FROM and drift_gain > 0:
                    # the open loop's creep: the mean drifts from one iteration to the
                    # next; its iteration-domain integral (module docstring)
                    drift += drift_gain * float(filt.learning_response(np.zeros(1))[0].real
                                                ) * float(np.mean(e))
                    delta = delta + drift
        except KeyboardInterrupt:
            stopped = "interrupted (Ctrl-C)"
            if not iters:
                raise
    report: dict[str, Any] = {
        "controller": session.identity, "reference": reference, "servo": servo,
        "cycles": cycles, "settle": settle, "period_s": spec.period, "sample_time_s": dt,
        "points_per_period": n, "model": None if model_path is None else str(model_path),
        "lag_led_s": lag, "gain": gain,
        "limits": ({"travel_um": list(axis.travel or ())} if servo == "on"
                   else {"voltage_V": [session.v_lo, session.v_hi]}),
        **({"filter": {**law, "q_cutoff_hz": filt.q_cutoff_hz, "q_order": filt.q_order}}
           if filt is not None else {}),
        **({"convergence": check.summary()} if check is not None else {}),
        "iterations": iters, "best_iteration": best, "stopped": stopped,
        "rms_error_um": iters[best]["rms_error_um"],
        "max_error_um": iters[best]["max_error_um"],
        "baseline_rms_error_um": iters[0]["rms_error_um"],
        "rms_improvement": iters[0]["rms_error_um"] / max(iters[best]["rms_error_um"],
                                                           1e-300),
        "clipped_points_total": int(sum(it["clipped_points"] for it in iters)),
        "reference_peak_to_peak_um": float(np.ptp(r) * 1e6)}
    _write(out, report, t, r, best_delta, best_sent, best_y, record_y, dt, servo,
           session.identity)
    outcome = LearnOutcome(report, iters, t, r, best_delta, best_sent, best_y, best)
    if stopped.startswith("interrupted"):
        raise KeyboardInterrupt
    return outcome


def _write(out: str | Path, report: dict[str, Any], t: np.ndarray, r: np.ndarray,
           delta: np.ndarray, sent: np.ndarray, y: np.ndarray, record_y: np.ndarray,
           dt: float, servo: str, identity: str) -> None:
    from piezodob._io import output_set

    unit = "target [um]" if servo == "on" else "v [V]"
    with output_set(out, {"command": "hw learn"}, prune=True) as stage:
        write_csv(stage / "learned.csv",
                  np.column_stack([t, r * 1e6, delta * 1e6, (r + delta) * 1e6, sent,
                                   y * 1e6]),
                  ["t [s]", "r [um]", "delta [um]", "command [um]", unit, "y [um]"])
        write_csv(stage / "record.csv",
                  np.column_stack([np.arange(record_y.size) * dt, record_y * 1e6]),
                  ["t [s]", "x [um]"])
        try:
            from piezodob.control.ilc import derivatives
            from piezodob.control.shaping import FeedforwardTable, save_table
        except ImportError:
            pass
        else:
            meta = {"source": "piezodob hw learn", "controller": identity, "servo": servo,
                    "reference": report["reference"], "iteration": report["best_iteration"]}
            save_table(FeedforwardTable(derivatives(delta, dt, periodic=True), dt, True,
                                        meta), stage / "table.json")
        (stage / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        rows = [("controller", identity), ("reference", report["reference"]),
                ("servo", servo), ("iterations", str(len(report["iterations"]) - 1)),
                ("RMS error, iteration 0", f"{report['baseline_rms_error_um']:.4g} um"),
                ("RMS error, best (iteration "
                 f"{report['best_iteration']})", f"{report['rms_error_um']:.4g} um"),
                ("max error, best", f"{report['max_error_um']:.4g} um"),
                ("improvement (RMS)", f"{report['rms_improvement']:.3g} x"),
                ("stopped", report["stopped"]),
                ("points clipped (all iterations)", str(report["clipped_points_total"]))]
        if "convergence" in report:
            c = report["convergence"]
            mono = "monotone" if c["monotone"] else "NOT monotone"
            rows.append(("convergence check", f"max rho {c['peak_rho']:.3g}, robust "
                         f"{c['peak_rho_robust']:.3g} ({mono})"))
        if "filter" in report:
            rows.append(("learning law", f"{report['filter']['law']}, Q cutoff "
                         f"{report['filter']['q_cutoff_hz']:.3g} Hz"))
        curve = "\n".join(f"| {it['iteration']} | {it['rms_error_um']:.4g} | "
                          f"{it['max_error_um']:.4g} | {it['clipped_points']} |"
                          for it in report["iterations"])
        (stage / "report.md").write_text(
            "# Learning on the stage\n\n| quantity | value |\n|---|---|\n"
            + "".join(f"| {k} | {v} |\n" for k, v in rows)
            + "\n## Error per iteration\n\n| iteration | RMS [um] | max [um] | clipped |\n"
            "|---|---|---|---|\n" + curve + "\n")
