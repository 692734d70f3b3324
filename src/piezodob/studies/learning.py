r"""Learning the reference a loop is given, on the simulated bench (``piezodob learn``).

Iterative learning control (``method="ilc"``)
    A *trial* is one run of the scenario's bench from rest, the scenario's duration
    long.  Trial 0 runs the controller alone (exactly the run ``piezodob simulate``
    makes: the bench's noise seed, the same metrics); trial ``j >= 1`` runs
    ``Shaped(controller, table_j)`` (:mod:`piezodob.control.shaping`): the controller is
    given ``r + delta_j`` (with its two derivatives) while the error is measured against
    the target ``r``.  Trial ``j`` draws the noise seed ``bench.seed + j``, so the
    learning cannot learn the noise of one realisation.  After each trial the correction
    is updated by the learning law of :mod:`piezodob.control.ilc`,

    .. math:: \delta_{j+1} = Q\,(\delta_j + g\,L\,w\,e_j),
              \qquad e_j = r - y_j ,

    ``y_j`` the *measured* position (what a real stage's learning sees) and ``w`` the
    learning window: 0 before :data:`LEARN_FROM`, a raised-cosine ramp over
    :data:`LEARN_RAMP`, then 1 (the start from rest at 0 V is not learned; the metrics
    skip the first 0.5 s anyway).

    Before the first trial the loop's dynamics ``G`` (from the reference the controller
    is given to the measured position) are identified for that controller on the
    scenario's nominal bench (:func:`identify_loop`, with :mod:`~piezodob.experiments.dynamics_id`),
    or taken from a given model, the learning filter is designed
    (:func:`piezodob.control.ilc.design_filter`) and its monotone-convergence condition
    is checked *with the uncertainty bound* ``W`` (the model's identified bound and the
    robustness envelope of ±20 % gain and, when the model may miss a delay, one sample
    of unmodelled delay, :class:`piezodob.control.ilc.Robustness`; above the highest
    frequency of the identified bound, where the model was not validated, at least 100 %:
    :class:`BandLimited`):

    .. math:: \max_f |Q| \left(|1 - g L G| + g |L G| W\right) < 1 .

    When it fails, :func:`learn` refuses (``on_nonmonotone="refuse"``, the default:
    :class:`~piezodob.errors.ParameterError` with the peak and where it is) or warns
    (``"warn"``: :class:`ConvergenceWarning`) and learns anyway, under the guard.

    The divergence guard watches the RMS of the measured error after the first 0.5 s:
    it stops the learning when that error grew for two trials in a row (each time by
    more than ``guard_tolerance`` of the previous one: the noise's own scatter is not
    growth), or as soon as a trial's error exceeds trial 0's.  The kept table is the
    best trial's (lowest measured error; trial 0's is the zero table).

Repetitive control (``method="rc"``)
    One long run of ``iterations + 1`` periods of a periodic reference with
    ``Repetitive(controller, period, gain, lead, q)`` (:mod:`piezodob.control.shaping`,
    the internal model of the period in the loop's input); the metrics of each period
    are the iterations (period 0 is the first, still unlearned; each over its samples
    after the first 0.5 s, a period wholly within them over all of its samples, flagged
    ``in_start_skip``).  The learned table is the correction of the last period, as a
    periodic table.  Defaults: the highest gain of :data:`RC_GAINS` whose check (below)
    passes, lead :data:`RC_LEAD`, ``Q``
    :class:`~piezodob.control.shaping.Repetitive`'s 3-tap filter; it learns from
    ``LEARN_FROM + LEARN_RAMP`` on (``start_tick``: the start from rest is not part of
    the period).  Its stability condition ``|Q (1 - g z^lead G)| < 1`` (``docs/theory.md``
    §14), with the bound ``W``, is checked before the run like ILC's
    (:func:`rc_convergence`).

P/PD-type ILC
    ``law="p"`` or ``"pd"`` (``piezodob learn --law``): ``L = kp z^lead`` or ``(kp + kd
    (1 - z^-1)) z^lead`` instead of the model's inverse; the model is still identified,
    for the convergence check and the default lead.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from piezodob._validation import check_finite, check_int, check_positive
from piezodob.control.ilc import GUARD_TOLERANCE, guard_stop
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.experiments.config import WINDOW_SKIP, Scenario, ScenarioError
from piezodob.experiments.metrics import tracking_metrics
from piezodob.sim.loop import simulate
from piezodob.sim.result import SimulationResult
from piezodob.studies.evaluate import TrackingSetup, Variant

if TYPE_CHECKING:
    from piezodob.control.base import Controller
    from piezodob.control.dynamics import DynamicsModel
    from piezodob.control.ilc import ConvergenceCheck, LearningFilter, Robustness
    from piezodob.control.shaping import FeedforwardTable, Repetitive

__all__ = ["GUARD_TOLERANCE", "ILC_GAIN", "LEARN_FROM", "LEARN_RAMP", "METHODS", "RC_GAIN",
           "RC_GAINS", "RC_LEAD", "ROBUST_DELAY", "BandLimited", "ConvergenceWarning",
           "ILCRun", "LearningResult", "LearningSettings",
           "Trial", "guard_stop", "identify_loop", "iterate_ilc", "learn", "learning_window",
           "load_loop_model", "rc_convergence"]

Progress = Callable[[str], None]

#: the learning methods: iterative learning across trials, repetitive control
METHODS = ("ilc", "rc")
#: what :func:`learn` does when the convergence check fails
ON_NONMONOTONE = ("refuse", "warn")
#: the error is learned from this time on [s] (the start from rest is not)
LEARN_FROM = 0.1
#: the raised-cosine ramp of the learning window after :data:`LEARN_FROM` [s]
LEARN_RAMP = 0.1
#: most trials (or periods) one learning runs
MAX_ITERATIONS = 1000
#: the default learning gains of ILC and RC, and RC's default lead [ticks]
#: (:class:`~piezodob.control.shaping.Repetitive`: 0.3 with a lead of 1 converges around
#: every built-in controller on the default bench).  ILC's 0.6: where ``L G = 1`` the
#: error contracts by ``1 - g`` per trial and the correction's steady noise is
#: ``g / (2 - g)`` of the noise's power (:func:`piezodob.control.ilc.noise_cutoff`): 0.6
#: reaches the floor in 3-5 trials for +43 % of noise power in the learned band, 0.5 in
#: 4-6 for +33 % (``benchmarks/bench_learning.py``: the 20 Hz raster line on the resonant
#: stage 50x with 0.5, 57x with 0.6 in 10 trials; the 1 Hz triangle 1.7-1.8 nm either way)
ILC_GAIN = 0.6
RC_GAIN = 0.3
RC_LEAD = 1
#: the gains RC tries without a given one, the first whose check passes (else the last,
#: then refused or warned)
RC_GAINS = (RC_GAIN, 0.2, 0.1, 0.05)
#: samples of unmodelled delay the design tolerates when the loop model may miss one (a
#: given model, or trials on a variant of the bench it was identified on)
ROBUST_DELAY = 1
#: the noise seed of the repeat of trial 0 that measures the noise (bench seed + this:
#: beyond every trial's seed)
NOISE_SEED_OFFSET = MAX_ITERATIONS + 1


class ConvergenceWarning(UserWarning):
    """The learning law's monotone-convergence condition fails on the loop model (with
    its uncertainty bound) and the learning runs anyway (``on_nonmonotone="warn"``)."""


@dataclass(frozen=True)
class LearningSettings:
    """How :func:`learn` learns (validated here, in one place).

    Parameters
    ----------
    method : {"ilc", "rc"}, default "ilc"
        Iterative learning across trials, or repetitive control over one long run.
    law : {"inverse", "p", "pd"}, default "inverse"
        The ILC learning law (:data:`piezodob.control.ilc.LAWS`).
    iterations : int, default 10
        Learning updates (ILC: trials after trial 0; RC: periods after period 0), in
        ``[1, 1000]``.
    gain : float, optional
        The learning gain ``g`` in ``(0, 2)``: ILC's (default :data:`ILC_GAIN`), or
        RC's repetitive gain (default: the highest of :data:`RC_GAINS` that passes the
        check).
    q_cutoff_hz : float, optional
        ``Q``'s cutoff [Hz]; default: the highest for which the robust condition holds
        with a margin (:func:`piezodob.control.ilc.design_filter`).
    lead : int, optional
        Samples of lead of the P/PD laws (default: from the model) and of RC (default
        :data:`RC_LEAD`).
    kp, kd : float, default 1 and 0
        The P/PD gains.
    on_nonmonotone : {"refuse", "warn"}, default "refuse"
        What a failed convergence check does (module docstring).
    guard : bool, default True
        The divergence guard (module docstring).
    guard_tolerance : float, default GUARD_TOLERANCE
        Relative growth the guard counts, in ``[0, 1]``.
    q_order : int, default 4
        The order of ``Q``'s roll-off (:class:`piezodob.control.ilc.LearningFilter`), in
        ``[1, 64]``.
    robust_gain : float, default 0.2
        The relative gain error in ``[0, 1)`` the design and the check require besides
        the model's identified bound (:class:`piezodob.control.ilc.Robustness`).
    robust_delay : int or None, default None
        Samples of unmodelled delay they require.  ``None``: 0 when the loop model was
        identified on the very bench the trials run on (its delay is then in the model,
        and its identified bound covers the rest), 1 otherwise (a given model, or
        trials on a variant of the bench the model was identified on): an unmodelled
        sample of delay costs 36 degrees of phase at 100 Hz and 90 at 250 Hz, so
        requiring it caps ``Q`` near 170 Hz, which a stage whose mode sits near Nyquist
        needs to learn above (``docs/theory.md`` §17).

    Raises
    ------
    ParameterError
        A setting out of its range (one line naming it).
    """

    method: str = "ilc"
    law: str = "inverse"
    iterations: int = 10
    gain: float | None = None
    q_cutoff_hz: float | None = None
    lead: int | None = None
    kp: float = 1.0
    kd: float = 0.0
    on_nonmonotone: str = "refuse"
    guard: bool = True
    guard_tolerance: float = GUARD_TOLERANCE
    q_order: int = 4
    robust_gain: float = 0.2
    robust_delay: int | None = None

    def __post_init__(self) -> None:
        from piezodob.control.ilc import LAWS

        set_ = object.__setattr__
        if self.method not in METHODS:
            raise ParameterError(f"method must be one of {', '.join(METHODS)}, got "
                                 f"{self.method!r}")
        if self.law not in LAWS:
            raise ParameterError(f"law must be one of {', '.join(LAWS)}, got {self.law!r}")
        set_(self, "iterations", check_int("iterations", self.iterations, 1, MAX_ITERATIONS))
        if self.gain is not None:
            g = check_finite("gain", self.gain)
            if not 0.0 < g < 2.0:
                raise ParameterError(f"gain must be in (0, 2), got {g!r}")
            set_(self, "gain", g)
        if self.q_cutoff_hz is not None:
            set_(self, "q_cutoff_hz", check_positive("q_cutoff_hz", self.q_cutoff_hz))
        if self.lead is not None:
            set_(self, "lead", check_int("lead", self.lead, 0, 10**6))
        set_(self, "kp", check_finite("kp", self.kp))
        set_(self, "kd", check_finite("kd", self.kd))
        if self.on_nonmonotone not in ON_NONMONOTONE:
            raise ParameterError(f"on_nonmonotone must be one of {', '.join(ON_NONMONOTONE)},"
                                 f" got {self.on_nonmonotone!r}")
        if not isinstance(self.guard, bool | np.bool_):
            raise PiezodobTypeError(f"guard must be a bool, got {self.guard!r}")
        set_(self, "guard", bool(self.guard))
        tol = check_finite("guard_tolerance", self.guard_tolerance)
        if not 0.0 <= tol <= 1.0:
            raise ParameterError(f"guard_tolerance must be in [0, 1], got {tol!r}")
        set_(self, "guard_tolerance", tol)
        set_(self, "q_order", check_int("q_order", self.q_order, 1, 64))
        self.robustness()  # its own checks, naming the field

    def as_dict(self) -> dict[str, Any]:
        """The settings as a plain dict."""
        return dataclasses.asdict(self)

    def robustness(self) -> Robustness:
        """The model error the design and the check must tolerate besides the identified
        bound."""
        from piezodob.control.ilc import Robustness

        return Robustness(self.robust_gain,
                          ROBUST_DELAY if self.robust_delay is None else self.robust_delay)

    def resolved(self, model_identified_here: bool) -> LearningSettings:
        """These settings with ``robust_delay`` decided (0 for a model identified on the
        very bench the trials run on, else :data:`ROBUST_DELAY`) when it is ``None``."""
        if self.robust_delay is not None:
            return self
        return dataclasses.replace(self, robust_delay=0 if model_identified_here
                                   else ROBUST_DELAY)


@dataclass(eq=False)
class LearningResult:
    """What :func:`learn` did and measured.

    Attributes
    ----------
    scenario, controller : str
        The scenario's and the controller's names.
    settings : LearningSettings
    quick : bool
        Whether the scenario's shortened run was used.
    variant : Variant
        The true plant's variation in the trials (the model is of the nominal bench).
    model : DynamicsModel or None
        The loop model learned over.
    model_source : str
        ``"identified"`` or where the model came from.
    filter : LearningFilter or None
        The ILC law (``None`` for RC).
    check : ConvergenceCheck or None
        The convergence check made before learning.
    iterations : list of dict
        Per trial (or period): ``iteration``, ``seed``, the metrics of
        :func:`piezodob.experiments.metrics.tracking_metrics` (``rms_error_um``,
        ``max_error_um``, ...; for RC the period's) and ``measured_rms_error_um`` (what
        the guard watches), ``delta_rms_um`` and ``delta_max_um`` (the correction).
    best : int
        The iteration whose table is kept.
    stopped : str
        ``"completed"``, or why the guard stopped.
    table : FeedforwardTable
        The kept (learned) table.
    baseline, final : SimulationResult
        The run without learning and the best run (ILC) or the long run (RC).
    wall_s, cpu_s : float
        Wall-clock and CPU time of the learning (identification included) [s].
    """

    scenario: str
    controller: str
    settings: LearningSettings
    quick: bool
    variant: Variant
    model: DynamicsModel | None
    model_source: str
    filter: LearningFilter | None
    check: ConvergenceCheck | None
    iterations: list[dict[str, Any]]
    best: int
    stopped: str
    table: FeedforwardTable
    baseline: SimulationResult
    final: SimulationResult
    wall_s: float = 0.0
    cpu_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def rms_per_iteration_um(self) -> list[float]:
        """``rms_error_um`` of each iteration."""
        return [float(it["rms_error_um"]) for it in self.iterations]

    @property
    def baseline_rms_um(self) -> float:
        """The RMS error without learning [µm]: ILC, trial 0's; RC, the controller's
        alone over the same period as the best one's (``extra["baseline_periods_um"]``)."""
        periods = self.extra.get("baseline_periods_um")
        if periods is not None:
            return float(periods[self.best])
        return float(self.iterations[0]["rms_error_um"])

    @property
    def improvement(self) -> float:
        """:attr:`baseline_rms_um` over the best iteration's RMS error."""
        best = self.rms_per_iteration_um[self.best]
        return self.baseline_rms_um / best if best > 0 else math.inf

    def convergence_summary(self) -> dict[str, Any] | None:
        """The check as JSON-able numbers (with the law's gain and ``Q`` cutoff)."""
        if self.check is None:
            return None
        if self.filter is None:  # RC: its gain, lead and FIR Q
            return {**self.check.summary(), "law": "rc", "gain": self.extra.get("rc_gain"),
                    "q_cutoff_hz": None, "lead": self.extra.get("rc_lead"),
                    "q": self.extra.get("rc_q"), "refused_or_warned": not self.check.robust}
        return {**self.check.summary(), "law": self.filter.law, "gain": self.filter.gain,
                "q_cutoff_hz": self.filter.q_cutoff_hz, "lead": self.filter.lead,
                "refused_or_warned": not self.check.robust}

    def to_dict(self) -> dict[str, Any]:
        """Everything but the traces and the table, JSON-able (``metrics.json``)."""
        return {
            "scenario": self.scenario, "controller": self.controller,
            "method": self.settings.method, "law": self.settings.law,
            "quick": self.quick, "settings": self.settings.as_dict(),
            "variant": self.variant.as_dict(),
            "model": None if self.model is None else self.model.to_dict(),
            "model_source": self.model_source,
            "convergence": self.convergence_summary(),
            "iterations": self.iterations,
            "best_iteration": self.best, "stopped": self.stopped,
            "rms_error_um": self.iterations[self.best]["rms_error_um"],
            "baseline_rms_error_um": self.baseline_rms_um,
            "improvement": self.improvement,
            "wall_s": self.wall_s, "cpu_s": self.cpu_s, **self.extra,
        }


def learning_window(t: np.ndarray) -> np.ndarray:
    """The weight ``w(t)`` of the error the learning uses (module docstring): 0 before
    :data:`LEARN_FROM`, ``(1 - cos(pi s / LEARN_RAMP)) / 2`` over the ramp, then 1."""
    s = np.clip((np.asarray(t, dtype=float) - LEARN_FROM) / LEARN_RAMP, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(math.pi * s))


def _measured_error(res: SimulationResult) -> np.ndarray:
    """``r - y`` (target minus measured) [m]; samples without a valid measurement
    (a dropout, a NaN) give 0: nothing is learned from them."""
    e = np.asarray(res.reference, dtype=float) - np.asarray(res.y, dtype=float)
    if e.ndim > 1:
        e = e[:, 0]
    return np.where(np.isfinite(e), e, 0.0)


def _measured_rms_um(res: SimulationResult, start: float = WINDOW_SKIP) -> float:
    e = _measured_error(res)[res.t >= start]
    return float(np.sqrt(np.mean(e**2))) * 1e6 if e.size else math.nan


@dataclass(frozen=True, eq=False)
class _Bench:
    """One learning's fixed parts: the setup, the variant, the controller."""

    setup: TrackingSetup
    variant: Variant
    controller: Controller

    def run(self, controller: Controller, seed: int,
            duration: float | None = None) -> SimulationResult:
        s, b, v = self.setup, self.setup.bench, self.variant
        return simulate(s.plant(v), controller, s.reference,
                        s.duration if duration is None else duration,
                        sensor=s.sensor(v), dac=b.dac, Ts=b.Ts, n_sub=b.n_sub,
                        delay=s.delay(v), seed=seed, force=s.force, faults=s.faults)

    def metrics(self, res: SimulationResult) -> dict[str, Any]:
        """The metrics ``piezodob simulate`` computes for this run."""
        s = self.setup
        return tracking_metrics(res, s.data.get("windows", {}), s.reference.peak_to_peak,
                                s.reference)


#: the excitation of the loop identification: peak amplitude [m], periods of the
#: multisine, its period [s]
IDENT_AMPLITUDE = 1e-6
IDENT_PERIODS = 4
IDENT_PERIOD = 0.5


def identify_loop(setup: TrackingSetup, controller: str,
                  gains: Mapping[str, float] | None = None) -> DynamicsModel:
    """The loop's dynamics ``G`` for ``controller``, identified on the scenario's nominal
    bench (:mod:`piezodob.experiments.dynamics_id`).

    A multisine of :data:`IDENT_AMPLITUDE` peak, periodic in :data:`IDENT_PERIOD`, from
    ``2 / IDENT_PERIOD`` to 0.45 of the sampling rate, around the middle of the
    scenario's reference, is played through the loop (:func:`~piezodob.experiments.
    dynamics_id.bench_record`); a chirp over the same band, with another noise seed, is
    the validation record; the model (order, delay, uncertainty bound) is
    :func:`~piezodob.experiments.dynamics_id.identify_record`'s.

    Parameters
    ----------
    setup : TrackingSetup
        The scenario's setup (bench, hysteresis model, gains).
    controller : str
        The controller whose loop is identified.
    gains : mapping, optional
        Its gains over the scenario's.

    Returns
    -------
    DynamicsModel
    """
    from piezodob.experiments import dynamics_id as di

    Ts = setup.bench.Ts
    t = np.arange(round(setup.duration / Ts)) * Ts
    x = setup.reference.evaluate(t)[:, 0, 0]
    offset = 0.5 * (float(x.min()) + float(x.max()))
    period = round(IDENT_PERIOD / Ts)
    band = (2.0 / IDENT_PERIOD, 0.45 / Ts)
    exc = di.multisine(Ts, f_min=band[0], f_max=band[1], period=period,
                       periods=IDENT_PERIODS, amplitude=IDENT_AMPLITUDE)
    val = di.chirp(Ts, f_min=band[0], f_max=band[1], duration=IDENT_PERIODS * IDENT_PERIOD,
                   amplitude=IDENT_AMPLITUDE)
    g = setup.gains(controller, gains)
    rec = di.bench_record(setup.bench, setup.model, exc, loop=controller, offset=offset,
                          gains=g)
    rec2 = di.bench_record(setup.bench, setup.model, val, loop=controller, offset=offset,
                           gains=g, seed=setup.bench.seed + 1)
    return di.identify_record(rec, rec2).model


def _check_model(model: DynamicsModel, setup: TrackingSetup) -> None:
    from piezodob.control.dynamics import DynamicsModel

    if not isinstance(model, DynamicsModel):
        raise PiezodobTypeError(f"model must be a DynamicsModel, got {type(model).__name__}")
    if not math.isclose(model.Ts, setup.bench.Ts, rel_tol=1e-12):
        raise ParameterError(f"the loop model's Ts = {model.Ts:g} s differs from the "
                             f"scenario's bench Ts = {setup.bench.Ts:g} s")


#: the relative error assumed beyond the highest frequency of a model's identified bound
#: (where the model was not validated): 100 %, so that ``Q`` stops learning there
OUT_OF_BAND_BOUND = 1.0


@dataclass(frozen=True, eq=False)
class BandLimited:
    """A loop model whose uncertainty is at least :data:`OUT_OF_BAND_BOUND` above the
    highest frequency of its identified bound (a model without a bound is left as it is:
    its only uncertainty is the robustness envelope).  What the learning design and the
    convergence check use (:class:`piezodob.control.ilc.LoopModel`).

    Parameters
    ----------
    model : DynamicsModel
        The identified (or given) loop model.
    """

    model: DynamicsModel

    @property
    def Ts(self) -> float:  # noqa: N802 - the sampling period's usual name
        """Sampling period [s]."""
        return self.model.Ts

    def frequency_response(self, f_hz: Any) -> np.ndarray:
        """The model's complex response at ``f_hz`` [Hz]."""
        return self.model.frequency_response(f_hz)

    def uncertainty(self, f_hz: Any) -> np.ndarray:
        """The identified bound, and at least :data:`OUT_OF_BAND_BOUND` beyond it."""
        f = np.asarray(f_hz, dtype=float)
        w = np.asarray(self.model.uncertainty(f), dtype=float)
        if not self.model.bound_freq_hz:
            return w
        return np.where(f > self.model.bound_freq_hz[-1], np.maximum(w, OUT_OF_BAND_BOUND), w)


def _design(settings: LearningSettings, dyn: DynamicsModel, noise_hz: float | None = None
            ) -> tuple[LearningFilter, ConvergenceCheck]:
    """The learning filter and its convergence check; refuse or warn on failure.
    ``noise_hz``: with the automatic cutoff, at most this (where learning stops paying
    against the noise: :func:`piezodob.control.ilc.noise_cutoff`)."""
    from piezodob.control.ilc import convergence, design_filter

    model = BandLimited(dyn)
    filt = design_filter(model, law=settings.law,  # type: ignore[arg-type]
                         gain=ILC_GAIN if settings.gain is None else settings.gain,
                         q_cutoff_hz=settings.q_cutoff_hz,
                         q_order=settings.q_order, kp=settings.kp, kd=settings.kd,
                         lead=settings.lead, robustness=settings.robustness())
    if settings.q_cutoff_hz is None and noise_hz is not None and noise_hz < filt.q_cutoff_hz:
        filt = dataclasses.replace(filt, q_cutoff_hz=noise_hz)
    check = convergence(filt, model, robustness=settings.robustness())
    _enforce(check, f"the {filt.law} learning law (gain {filt.gain:g}, Q cutoff "
             f"{filt.q_cutoff_hz:.4g} Hz)", "lower the gain or the Q cutoff", settings)
    return filt, check


def _enforce(check: ConvergenceCheck, what: str, advice: str,
             settings: LearningSettings) -> None:
    """Refuse (ParameterError) or warn (ConvergenceWarning) when ``check`` fails."""
    if check.robust:
        return
    msg = (f"{what} does not converge monotonically on the loop model with its "
           f"uncertainty bound: max |Q| (|1 - g L G| + g |L G| W) = {check.peak_robust:.3g}"
           f" >= 1 at {check.f_peak_hz:.4g} Hz (nominal max |Q (1 - g L G)| = "
           f"{check.peak:.3g})")
    if settings.on_nonmonotone == "refuse":
        raise ParameterError(f"{msg}; {advice}, or allow it (on_nonmonotone='warn', "
                             "--allow-nonmonotone)")
    warnings.warn(ConvergenceWarning(f"{msg}; learning anyway, under the guard"),
                  stacklevel=4)


def rc_convergence(rc: Repetitive, model: DynamicsModel,
                   robustness: Robustness | None = None) -> ConvergenceCheck:
    """The stability check of repetitive control on a loop model: §13's conditions with
    ``L = z^lead`` and RC's zero-phase FIR ``Q(f) = sum_j q_j e^{-j 2 pi f Ts j}``
    (``docs/theory.md`` §14: ``|Q (1 - g z^lead G)| < 1``, and with the bound ``W``).

    The ``|1 - g L G|`` and ``g |L G| W`` terms are
    :func:`piezodob.control.ilc.convergence`'s for the P-law ``kp = 1, lead`` (its own
    ``Q`` divided out), the model seen through :class:`BandLimited`.

    Parameters
    ----------
    rc : Repetitive
        The plug-in (its gain, lead and ``q``).
    model : DynamicsModel
        The loop model.
    robustness : Robustness, optional
        Default ``Robustness()``.

    Returns
    -------
    ConvergenceCheck
    """
    from piezodob.control.ilc import ConvergenceCheck, LearningFilter, convergence

    p_law = LearningFilter(model.Ts, "p", rc.gain,  # its gain must be in (0, 2)
                           0.5 / model.Ts, kp=1.0, lead=rc.lead)
    base = convergence(p_law, BandLimited(model), robustness=robustness)
    q = np.asarray(rc.q, dtype=float)
    m = (q.size - 1) // 2
    w = 2.0 * math.pi * base.f_hz * model.Ts
    q_fir = np.abs(np.exp(-1j * np.outer(w, np.arange(-m, m + 1))) @ q)
    scale = q_fir / p_law.q_response(base.f_hz)
    return ConvergenceCheck(base.f_hz, base.rho * scale, base.rho_robust * scale, base.bound)


def _iteration(j: int, seed: int, metrics: dict[str, Any], res: SimulationResult,
               delta: np.ndarray) -> dict[str, Any]:
    return {"iteration": j, "seed": seed, **metrics,
            "measured_rms_error_um": _measured_rms_um(res),
            "delta_rms_um": float(np.sqrt(np.mean(delta**2))) * 1e6,
            "delta_max_um": float(np.max(np.abs(delta))) * 1e6}


def _table(delta: np.ndarray, Ts: float, periodic: bool,
           meta: dict[str, Any]) -> FeedforwardTable:
    from piezodob.control.ilc import derivatives
    from piezodob.control.shaping import FeedforwardTable

    return FeedforwardTable(derivatives(delta, Ts, periodic=periodic), Ts, periodic, meta)


def learn(scenario: Scenario | str, controller_name: str, *, method: str = "ilc",
          iterations: int = 10, law: str = "inverse", gain: float | None = None,
          q_cutoff_hz: float | None = None, lead: int | None = None, kp: float = 1.0,
          kd: float = 0.0, model: DynamicsModel | None = None,
          on_nonmonotone: str = "refuse", guard: bool = True,
          guard_tolerance: float = GUARD_TOLERANCE, q_order: int = 4,
          robust_gain: float = 0.2, robust_delay: int | None = None, quick: bool = False,
          variant: Variant | None = None, gains: Mapping[str, float] | None = None,
          setup: TrackingSetup | None = None,
          progress: Progress | None = None) -> LearningResult:
    """Learn the loop's input correction for one controller on a scenario's bench.

    Parameters
    ----------
    scenario : Scenario or str
        A tracking scenario (or a built-in name / TOML path).
    controller_name : str
        A built-in controller (:data:`piezodob.experiments.registry.CONTROLLERS`).
    method : {"ilc", "rc"}, default "ilc"
        Module docstring.
    iterations : int, default 10
        Learning updates (trials after the first, or periods after the first).
    law, gain, q_cutoff_hz, lead, kp, kd, on_nonmonotone, guard, guard_tolerance
        :class:`LearningSettings` (as are ``q_order``, ``robust_gain``, ``robust_delay``).
    model : DynamicsModel, optional
        The loop model (e.g. from a ``model.json``); default identified for the
        controller on the scenario's nominal bench.
    quick : bool, default False
        The scenario's shortened run.
    variant : Variant, optional
        The true plant of the trials as a variation of the scenario's (robustness:
        ``Variant(m=1.2, delay=True)``); the model stays the nominal bench's.
    gains : mapping, optional
        The controller's gains over the scenario's.
    setup : TrackingSetup, optional
        The scenario's setup, if already built (it identifies the hysteresis model).
    progress : callable, optional
        Called with a short message per trial.

    Returns
    -------
    LearningResult

    Raises
    ------
    ParameterError
        A bad setting, a non-tracking scenario, a failed convergence check with
        ``on_nonmonotone="refuse"``, or (RC) a reference without a period of a whole
        number of ticks.
    """
    from piezodob.experiments.config import load_scenario
    from piezodob.experiments.runner import resolve_controllers

    wall0, cpu0 = time.perf_counter(), time.process_time()
    settings = LearningSettings(
        method=method, law=law, iterations=iterations, gain=gain, q_cutoff_hz=q_cutoff_hz,
        lead=lead, kp=kp, kd=kd, on_nonmonotone=on_nonmonotone, guard=guard,
        guard_tolerance=guard_tolerance, q_order=q_order, robust_gain=robust_gain,
        robust_delay=robust_delay)
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if not isinstance(sc, Scenario):
        raise PiezodobTypeError(f"scenario must be a Scenario or a name, got "
                                f"{type(sc).__name__}")
    if sc.kind != "tracking":
        raise ScenarioError(f"{sc.source}: learning needs a tracking scenario, got kind "
                            f"{sc.kind!r}")
    resolve_controllers(sc, [controller_name])
    v = Variant() if variant is None else variant
    if not isinstance(v, Variant):
        raise PiezodobTypeError(f"variant must be a Variant, got {type(v).__name__}")
    if progress:
        progress(f"{sc.name}: setup (hysteresis identification)")
    st = setup if setup is not None else TrackingSetup.from_scenario(sc, quick=quick,
                                                                     progress=progress)
    bench = _Bench(st, v, st.controller(controller_name, gains))
    if model is None:
        if progress:
            progress(f"{sc.name}: identifying the loop's dynamics for {controller_name}")
        model, source = identify_loop(st, controller_name, gains), "identified"
    else:
        source = "given"
    _check_model(model, st)
    settings = settings.resolved(source == "identified" and v == Variant())
    meta = {"scenario": sc.name, "controller": controller_name, "method": method,
            "law": law if method == "ilc" else "rc", "quick": quick, "Ts": st.bench.Ts}
    runner = _learn_ilc if method == "ilc" else _learn_rc
    result = runner(sc, controller_name, settings, bench, model, source, meta, quick,
                    progress)
    result.wall_s = time.perf_counter() - wall0
    result.cpu_s = time.process_time() - cpu0
    return result


@dataclass(frozen=True, eq=False)
class Trial:
    """What one trial returned to :func:`iterate_ilc`.

    Attributes
    ----------
    error : ndarray
        The measured error ``r - y`` of the trial, ``(n,)`` [m] (before the learning
        window).
    watched : float
        The figure the guard watches and the best trial is chosen by (the measured
        RMS error after the start skip).
    info : dict
        Anything else to keep (the trial's metrics, its run).
    """

    error: np.ndarray
    watched: float
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class ILCRun:
    """The trials of :func:`iterate_ilc`: ``trials[j]`` ran with ``deltas[j]``
    (``deltas[0]`` is zeros), ``best`` has the lowest watched error, ``stopped`` says
    why the iterations ended."""

    trials: list[Trial]
    deltas: list[np.ndarray]
    best: int
    stopped: str


def iterate_ilc(trial: Callable[[int, np.ndarray], Trial], filt: LearningFilter, n: int,
                iterations: int, *, weight: np.ndarray | None = None, guard: bool = True,
                guard_tolerance: float = GUARD_TOLERANCE,
                progress: Progress | None = None, first: Trial | None = None) -> ILCRun:
    """Iterate trials and learning updates (the ILC loop, whatever runs a trial).

    Trial ``j`` is ``trial(j, delta_j)`` with ``delta_0 = 0`` and ``delta_{j+1} =
    update(filt, delta_j, weight * e_j, periodic=False)``
    (:func:`piezodob.control.ilc.update`); after each trial the guard
    (:func:`guard_stop`) may stop the iterations.

    Parameters
    ----------
    trial : callable
        ``trial(j, delta) -> Trial``.
    filt : LearningFilter
        The learning law.
    n : int
        Ticks of a trial.
    iterations : int
        Learning updates (``iterations + 1`` trials unless the guard stops).
    weight : ndarray, optional
        The learning window ``(n,)`` (default all ones).
    guard : bool, default True
        Whether the guard may stop the iterations.
    guard_tolerance : float
        Relative growth the guard counts.
    progress : callable, optional
        Called after each trial with a short message.
    first : Trial, optional
        Trial 0 if it has already run (``trial(0, zeros)``).

    Returns
    -------
    ILCRun
    """
    from piezodob.control.ilc import update

    w = np.ones(n) if weight is None else np.asarray(weight, dtype=float)
    delta = np.zeros(n)
    trials, deltas = [trial(0, delta) if first is None else first], [delta]
    best, stopped = 0, "completed"
    for j in range(1, iterations + 1):
        delta = update(filt, delta, w * trials[-1].error, periodic=False)
        trials.append(trial(j, delta))
        deltas.append(delta)
        if progress:
            progress(f"trial {j}/{iterations}: measured RMS {trials[-1].watched:.4g} um")
        if trials[-1].watched < trials[best].watched:
            best = j
        if guard and (why := guard_stop([t.watched for t in trials], guard_tolerance)):
            stopped = why
            break
    return ILCRun(trials, deltas, best, stopped)


def _learn_ilc(sc: Scenario, name: str, settings: LearningSettings, bench: _Bench,
               model: DynamicsModel, source: str, meta: dict[str, Any], quick: bool,
               progress: Progress | None) -> LearningResult:
    from piezodob.control.ilc import noise_cutoff
    from piezodob.control.shaping import Shaped

    Ts, seed0 = bench.setup.bench.Ts, bench.setup.bench.seed
    n = round(bench.setup.duration / Ts)
    window = learning_window(np.arange(n) * Ts)

    def trial(j: int, delta: np.ndarray) -> Trial:
        ctrl = (bench.controller if j == 0
                else Shaped(bench.controller, _table(delta, Ts, False, meta)))
        res = bench.run(ctrl, seed0 + j)
        it = _iteration(j, seed0 + j, bench.metrics(res), res, delta)
        return Trial(_measured_error(res), it["measured_rms_error_um"],
                     {"iteration": it, "run": res})

    first, noise_hz = trial(0, np.zeros(n)), None  # None: no cap
    if settings.q_cutoff_hz is None:
        # trial 0 again under other noise: where the repeating error is above the noise
        if progress:
            progress(f"{sc.name}: trial 0 again, for the noise")
        again = _measured_error(bench.run(bench.controller, seed0 + NOISE_SEED_OFFSET))
        noise_hz = noise_cutoff(window * first.error, window * again, Ts,
                                gain=ILC_GAIN if settings.gain is None else settings.gain)
    filt, check = _design(settings, model, noise_hz)
    meta = {**meta, "noise_cutoff_hz": noise_hz}
    sub = None if progress is None else (lambda m: progress(f"{sc.name}: {m}"))
    run = iterate_ilc(trial, filt, n, settings.iterations, weight=window,
                      guard=settings.guard, guard_tolerance=settings.guard_tolerance,
                      progress=sub, first=first)
    iters = [t.info["iteration"] for t in run.trials]
    table = _table(run.deltas[run.best], Ts, False, {**meta, "iteration": run.best})
    return LearningResult(sc.name, name, settings, quick, bench.variant, model, source,
                          filt, check, iters, run.best, run.stopped, table,
                          run.trials[0].info["run"], run.trials[run.best].info["run"])


def _period_ticks(reference: Any, Ts: float) -> int:
    """The reference's period in ticks (a whole number of them), for RC."""
    from piezodob.sim.reference import MultiSine, TriangleScan

    if isinstance(reference, TriangleScan):
        period = reference.period
    elif isinstance(reference, MultiSine) and len(reference.omegas) == 1:
        period = 2.0 * math.pi / float(reference.omegas[0])
    else:
        raise ParameterError(f"repetitive control needs a periodic reference (a triangle "
                             f"or a single sine), got {type(reference).__name__}")
    n = round(period / Ts)
    if n < 2 or abs(n * Ts - period) > 1e-9 * max(period, 1.0):
        raise ParameterError(f"repetitive control needs a period of a whole number of "
                             f"ticks; the reference's {period:g} s is {period / Ts:.6g} "
                             f"ticks of {Ts:g} s")
    return n


def _learn_rc(sc: Scenario, name: str, settings: LearningSettings, bench: _Bench,
              model: DynamicsModel, source: str, meta: dict[str, Any], quick: bool,
              progress: Progress | None) -> LearningResult:
    st = bench.setup
    Ts, seed0 = st.bench.Ts, st.bench.seed
    N = _period_ticks(st.reference, Ts)

    from piezodob.control.shaping import Repetitive
    from piezodob.experiments.scan_metrics import reference_metrics

    periods = settings.iterations + 1
    lead = settings.lead if settings.lead is not None else RC_LEAD
    for gain in (RC_GAINS if settings.gain is None else (settings.gain,)):
        rc = Repetitive(bench.controller, N, gain, lead,
                        start_tick=round((LEARN_FROM + LEARN_RAMP) / Ts))
        check = rc_convergence(rc, model, settings.robustness())
        if check.robust:  # the default: the highest of RC_GAINS that passes
            break
    _enforce(check, f"repetitive control (gain {gain:g}, lead {lead}, q {rc.q})",
             "lower the gain or change the lead", settings)
    if progress:
        progress(f"{sc.name}: one run of {periods} periods with repetitive control")
    duration = periods * N * Ts
    res = bench.run(rc, seed0, duration=duration)
    baseline = bench.run(bench.controller, seed0, duration=duration)
    iters: list[dict[str, Any]] = []
    e_true = res.x - res.reference
    e_meas = _measured_error(res)
    skip = round(WINDOW_SKIP / Ts)
    # each period after the start skip, as always; a period wholly within it: all of it
    slices = [slice(p * N if (p + 1) * N <= skip else max(p * N, skip), (p + 1) * N)
              for p in range(periods)]
    for p, sl in enumerate(slices):
        t = res.t[sl]
        e = e_true[sl] if e_true.ndim == 1 else e_true[sl, 0]
        em = e_meas[sl]
        rm = reference_metrics(t, res.x[sl], res.reference[sl], st.reference, start=t[0])
        iters.append({"iteration": p, "seed": seed0, "start_s": float(t[0]),
                      "in_start_skip": sl.start == p * N and (p + 1) * N <= skip,
                      "rms_error_um": float(np.sqrt(np.mean(e**2))) * 1e6,
                      "max_error_um": float(np.max(np.abs(e))) * 1e6, **rm,
                      "measured_rms_error_um": float(np.sqrt(np.mean(em**2))) * 1e6})
    e_base = baseline.x - baseline.reference
    base_periods = [float(np.sqrt(np.mean(e_base[sl] ** 2))) * 1e6 for sl in slices]
    rms = [it["measured_rms_error_um"] for it in iters]
    best = int(np.argmin(rms))
    corr = _rc_correction(res, N)
    table = _table(corr, Ts, True, {**meta, "period_ticks": N})
    return LearningResult(sc.name, name, settings, quick, bench.variant, model, source,
                          None, check, iters, best, "completed", table, baseline, res,
                          extra={"period_ticks": N, "rc_lead": lead, "rc_gain": gain,
                                 "rc_q": list(rc.q),
                                 "baseline_periods_um": base_periods})


def _rc_correction(res: SimulationResult, N: int) -> np.ndarray:
    """The repetitive correction ``u`` of the last period: the shaped reference the
    plug-in records (``r_shaped``) minus the target."""
    from piezodob.control.shaping import R_SHAPED

    r = np.asarray(res.reference, dtype=float)
    u = np.asarray(res.signals[R_SHAPED], dtype=float) - (r if r.ndim == 1 else r[:, 0])
    return np.where(np.isfinite(u), u, 0.0)[-N:]


def load_loop_model(path: str | Path, controller: str) -> DynamicsModel:
    """The loop model of ``controller`` stored in a model file (``model.json`` with a
    ``dynamics`` section, :func:`piezodob.experiments.modelio.load_dynamics`: written by
    ``piezodob identify --dynamics --controller C``).

    Raises
    ------
    ModelFileError
        Naming the file: not a model file, no dynamics of that loop (the loops it has),
        a malformed entry.
    """
    from piezodob.experiments.modelio import load_dynamics

    return load_dynamics(path, controller)
