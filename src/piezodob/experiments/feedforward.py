r"""Feedforward for scenarios: the inverse of the loop's identified dynamics, or a table.

A tracking scenario's ``[feedforward]`` table (or ``piezodob simulate --feedforward``)
shapes the reference every controller of the run is given
(:class:`~piezodob.control.shaping.Shaped`); the metrics stay against the target.

``kind = "inverse-dynamics"``
    For each controller, the loop's dynamics ``G`` (from the reference the controller is
    given to the measured position) are identified on the simulated bench
    (:func:`identify_loop`), inverted stably (:func:`piezodob.control.inversion.
    inverse_table`) over the run's reference, and the table shapes that controller's
    reference.
``kind = "table"``
    A table file (:func:`piezodob.control.shaping.load_table`: learned by ``piezodob
    learn``, computed by a stable inversion, ...) replayed for every controller run.

The identification (:func:`identify_loop`) is a *best linear approximation* of a loop
that is not linear (the hysteresis compensator's residual, the saturations): the loop
is played random-phase multisines around the reference's mean, with analytic
derivatives (the rows the controllers get from every built-in reference), an amplitude
per line that gives the reference's own velocity scale; the empirical response of each
realisation (:func:`piezodob.experiments.dynamics_id.empirical_response`: whole periods
after the first, averaged) is averaged over the realisations (which averages out the
nonlinear distortion, that the periods alone cannot), and a rational ``G`` is fitted to
it in the frequency domain (Sanathanan-Koerner iterations, relative error, the band up
to ``f_max_hz``); the order is selected on one more realisation.  ``G(1) = 1`` is
imposed: every built-in closed loop passes constants exactly (integral action, or the
disturbance observer's estimate of a constant), and the open loop's DC error is the
hysteresis model's, which the inverse of a linear model cannot fix; an identified
``G(1) != 1`` would move every set point by ``1 / G(1) - 1``.  ``weighting =
"reference"`` weighs each line by the run's reference amplitude there (the run's error
is the model's relative error times the reference, line by line), imposes ``G(1) = 1``
inside the fit and selects the order by parsimony on the weighted validation error
(docs/theory.md §15: better for loops that are nearly linear, worse for the others).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._validation import check_int, check_positive, describe
from piezodob.control.dynamics import DynamicsModel
from piezodob.control.inversion import DEFAULT_ZERO_RADIUS, METHODS, inverse_table
from piezodob.control.shaping import FeedforwardTable, load_table
from piezodob.errors import DataError, ParameterError, ScenarioError

__all__ = ["DEFAULT_METHOD", "FEEDFORWARD_KINDS", "WEIGHTINGS", "FeedforwardSpec",
           "LoopIdentification", "feedforward_table", "identify_loop", "spec_from"]

#: what a scenario's ``[feedforward].kind`` may be
FEEDFORWARD_KINDS = ("inverse-dynamics", "table")
#: the inversion a scenario uses unless it says otherwise (docs/theory.md)
DEFAULT_METHOD = "exact"
#: how the identification weighs its lines (:func:`identify_loop`)
WEIGHTINGS = ("uniform", "reference")
#: candidate orders ``(n, m, d)`` of the frequency-domain fit
_ORDERS = tuple((n, n, 0) for n in range(2, 7)) + tuple((n, n - 1, 1) for n in range(2, 7))
#: the shortest and longest period of the identification multisine [s] (its resolution
#: is 1 / period)
_PERIOD_S = 0.4
_MAX_PERIOD_S = 4.0
#: below this frequency the multisine's amplitude stops growing as 1 / f [Hz]
_KNEE_HZ = 10.0
#: the smallest weight of a line in the fit and the order's selection (relative to the
#: line where the reference has most amplitude): a line the run does not excite still
#: counts for a little, so that the model stays sane where the reference is quiet
_WEIGHT_FLOOR = 0.01
#: an order is selected if no order with fewer parameters is within this fraction of
#: its validation error
_PARSIMONY = 0.05


@dataclass(frozen=True)
class FeedforwardSpec:
    """A scenario's feedforward, validated (:func:`spec_from`).

    Parameters
    ----------
    kind : {"inverse-dynamics", "table"}
        See the module docstring.
    file : pathlib.Path, optional
        ``kind = "table"``: the table file.
    method : {"exact", "zpetc"}, default :data:`DEFAULT_METHOD`
        The inversion (:func:`piezodob.control.inversion.design_inverse`).
    zero_radius : float, default 0.9
        Zeros inside it are inverted causally.
    preview : int, optional
        Samples of reference the inverse may look ahead (default: the whole run).
    robust : bool, default False
        Apply the inverse's correction only where the identified model is trusted
        (:func:`piezodob.control.inversion.trust_weight`).
    f_max_hz : float, default 150
        The identification's band: ``(1 / 0.4 s, f_max_hz]``.
    realisations : int, default 3
        Random-phase multisines averaged (one more validates the order).
    periods : int, default 4
        Periods of each played after the first (the transient).
    weighting : {"uniform", "reference"}, default "uniform"
        How the identification weighs its lines (:func:`identify_loop`).
    """

    kind: str
    file: Path | None = None
    method: str = DEFAULT_METHOD
    zero_radius: float = DEFAULT_ZERO_RADIUS
    preview: int | None = None
    robust: bool = False
    f_max_hz: float = 150.0
    realisations: int = 3
    periods: int = 4
    weighting: str = "uniform"

    def __post_init__(self) -> None:
        if self.kind not in FEEDFORWARD_KINDS:
            raise ParameterError(f"feedforward kind must be one of "
                                 f"{', '.join(FEEDFORWARD_KINDS)}, got {describe(self.kind)}")
        if (self.kind == "table") != (self.file is not None):
            raise ParameterError("feedforward kind 'table' needs a file (and only it does)")
        if self.method not in METHODS:
            raise ParameterError(f"feedforward method must be one of {', '.join(METHODS)}, "
                                 f"got {describe(self.method)}")
        rho = check_positive("zero_radius", self.zero_radius)
        if rho > 1.0:
            raise ParameterError(f"zero_radius must be in (0, 1], got {rho!r}")
        if not isinstance(self.robust, bool):
            raise ParameterError(f"robust must be true or false, got {describe(self.robust)}")
        if self.preview is not None:
            check_int("preview", self.preview, minimum=0)
        check_positive("f_max_hz", self.f_max_hz)
        check_int("realisations", self.realisations, minimum=1, maximum=100)
        check_int("periods", self.periods, minimum=2, maximum=1000)
        if self.weighting not in WEIGHTINGS:
            raise ParameterError(f"feedforward weighting must be one of "
                                 f"{', '.join(WEIGHTINGS)}, got {describe(self.weighting)}")

    def describe(self) -> dict[str, Any]:
        """What ran, for metrics and reports."""
        if self.kind == "table":
            return {"kind": "table", "file": str(self.file)}
        return {"kind": self.kind, "method": self.method, "zero_radius": self.zero_radius,
                "preview": self.preview, "robust": self.robust,
                "weighting": self.weighting}


#: the keys of [feedforward] per kind
_KEYS = {"inverse-dynamics": ("method", "zero_radius", "preview", "robust", "f_max_hz",
                              "realisations", "periods", "weighting"),
         "table": ("file",)}


def spec_from(data: Mapping[str, Any], source: str, folder: Path | None
              ) -> FeedforwardSpec | None:
    """The scenario's ``[feedforward]`` as a :class:`FeedforwardSpec` (``None`` without
    one); a relative ``file`` is relative to ``folder`` (the scenario file's).

    Raises
    ------
    ScenarioError
        Naming the source and the key.
    """
    ff = data.get("feedforward")
    if ff is None:
        return None
    kind = ff.get("kind")
    if kind not in FEEDFORWARD_KINDS:
        raise ScenarioError(f"{source}: key 'feedforward.kind': expected one of "
                            f"{', '.join(FEEDFORWARD_KINDS)}, got {describe(kind)}")
    for key in ff:
        if key != "kind" and key not in _KEYS[kind]:
            raise ScenarioError(f"{source}: key 'feedforward.{key}' does not apply to "
                                f"feedforward kind {kind!r}; its keys: "
                                f"{', '.join(_KEYS[kind])}")
    kw: dict[str, Any] = {k: v for k, v in ff.items() if k not in ("kind", "file")}
    if kind == "table":
        if "file" not in ff:
            raise ScenarioError(f"{source}: missing key 'feedforward.file' (feedforward "
                                "kind 'table')")
        path = Path(ff["file"])
        if not path.is_absolute() and folder is not None:
            path = folder / path
        kw["file"] = path
    try:
        return FeedforwardSpec(kind, **kw)
    except (ParameterError, TypeError) as exc:
        raise ScenarioError(f"{source}: [feedforward]: {exc}") from None


# ---- identification on the simulated bench ---------------------------------------------

@dataclass(frozen=True, eq=False)
class LoopIdentification:
    """A loop's dynamics as :func:`identify_loop` found them.

    Attributes
    ----------
    model : DynamicsModel
        ``G``, ``G(1) = 1``, with the validation realisation's relative error as its
        bound.
    order : tuple of int
        ``(n, m, d)`` selected.
    validation_rel : float
        RMS of ``|G_val - G| / |G|`` over the band on the validation realisation.
    f_hz, G_emp : numpy.ndarray
        The averaged empirical response.
    candidates : list of dict
        Each order tried: ``n, m, d, validation_rel, validation_weighted`` (``inf``:
        unstable).
    validation_weighted : float
        The same RMS weighted by the run's reference (:func:`_line_weights`): what
        selects the order.
    weights : numpy.ndarray
        The lines' weights in the fit and the selection.
    """

    model: DynamicsModel
    order: tuple[int, int, int]
    validation_rel: float
    f_hz: np.ndarray
    G_emp: np.ndarray
    candidates: list[dict[str, Any]] = field(default_factory=list)
    validation_weighted: float = math.nan
    weights: np.ndarray | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-ready: the model, the order, the validation error."""
        return {"source": "simulated bench", "order": list(self.order),
                "validation_rel_rms": self.validation_rel,
                "validation_weighted_rms": self.validation_weighted,
                "model": self.model.to_dict(),
                "band_hz": [float(self.f_hz[0]), float(self.f_hz[-1])]}


def _fit_sk(f: np.ndarray, H: np.ndarray, Ts: float, n: int, m: int, d: int,
            weight: np.ndarray | None = None, constrained: bool = True,
            iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Sanathanan-Koerner fit of ``z^-d B / A`` to ``H`` at ``f``.

    Private helper (a frequency-domain fit; piezodob.experiments.dynamics_id fits in the
    time domain): linear least squares on ``weight (H A - z^-d B) / (A_prev |H|)``
    (the relative error, weighted per line), iterated.  ``constrained``: ``B(1) =
    A(1)`` (``G(1) = 1``) is a constraint of the least squares (``b_m`` eliminated),
    not a rescaling after it, which would move ``1 - G`` by the fit's DC error at the
    low frequencies where ``1 - G`` is smallest (theory §15)."""
    q = np.exp(-2j * np.pi * f * Ts)
    w = (np.ones(f.size) if weight is None else weight) / np.maximum(np.abs(H), 1e-12)
    a_prev = np.ones(f.size, complex)
    a, b = np.ones(1), np.zeros(m + 1)
    # unknowns a_1..a_n, b_0..b_m; constrained: b_m = 1 + sum(a_i) - sum_{j<m} b_j, so
    # H - z^-(d+m) = sum a_i (z^-(d+m) - H z^-i) + sum_{j<m} b_j (z^-(d+j) - z^-(d+m))
    qm = q ** (d + m) if constrained else np.zeros(f.size, complex)
    n_b = m if constrained else m + 1
    for _ in range(iterations):
        cols = ([qm - H * q**i for i in range(1, n + 1)]
                + [q ** (d + j) - qm for j in range(n_b)])
        M = np.array(cols).T * (w / a_prev)[:, None]
        rhs = (H - qm) * w / a_prev
        th = np.linalg.lstsq(np.r_[M.real, M.imag], np.r_[rhs.real, rhs.imag], rcond=None)[0]
        a = np.r_[1.0, th[:n]]
        b = th[n:]
        if constrained:
            b = np.r_[b, float(np.sum(a)) - float(np.sum(b))]
        a_prev = np.polyval(a[::-1], q)
    return b, a


def _line_weights(reference: Any, duration: float, Ts: float, f: np.ndarray) -> np.ndarray:
    """How much each identification line matters to the run: the reference's amplitude
    spectrum summed over the line's band ``(f_k - df/2, f_k + df/2]`` (from its analytic
    velocity, ``|R| = |V| / (2 pi f)``: no leakage from a record that does not end where
    it starts), relative to the largest, floored at :data:`_WEIGHT_FLOOR`.

    With the exact inverse of ``G`` and the loop ``G (1 + Delta)``, the run's error is
    ``-Delta R`` line by line (theory §15): a line's relative model error costs in
    proportion to the reference's amplitude there."""
    t = np.arange(round(duration / Ts) + 1) * Ts
    v = np.asarray(reference.evaluate(t), dtype=float)[:, 1, 0]
    V = np.fft.rfft(v)
    fr = np.fft.rfftfreq(v.size, Ts)
    R2 = np.zeros(fr.size)
    R2[1:] = np.abs(V[1:]) ** 2 / (2 * np.pi * fr[1:]) ** 2
    df = float(f[1] - f[0]) if f.size > 1 else float(f[0])
    edges = np.asarray(np.searchsorted(fr, np.r_[f - df / 2, f[-1] + df / 2],
                                       side="right"))
    cum = np.r_[0.0, np.cumsum(R2)]
    E = cum[edges[1:]] - cum[edges[:-1]]
    top = float(np.max(E)) if E.size else 0.0
    if not top > 0.0:
        return np.ones(f.size)
    out: np.ndarray = np.maximum(np.sqrt(E / top), _WEIGHT_FLOOR)
    return out


def _excitation(reference: Any, duration: float, Ts: float, f_max: float,
                seed: int) -> tuple[Any, int]:
    """A random-phase multisine around the reference's mean, the reference's velocity
    scale, lines every ``1 / period`` up to ``f_max`` (analytic derivatives), the period
    from the reference's lowest significant frequency, in [0.4, 4] s."""
    from piezodob.sim.reference import MultiSine

    t = np.arange(round(duration / Ts) + 1) * Ts
    rows = reference.evaluate(t)
    x, v = rows[:, 0, 0], rows[:, 1, 0]
    # the period: long enough for a line at the reference's lowest significant frequency
    # (below it lies 1 % of its acceleration's energy: the transients, where the loop's
    # dynamics matter), within [0.4, 4] s
    V = np.abs(np.fft.rfft(rows[:, 2, 0] - np.mean(rows[:, 2, 0])))[1:] ** 2
    period = _PERIOD_S
    if V.size and float(np.sum(V)) > 0.0:
        k_low = int(np.argmax(np.cumsum(V) >= 0.01 * float(np.sum(V)))) + 1
        period = min(max(_PERIOD_S, t.size * Ts / k_low), _MAX_PERIOD_S)
    P = round(period / Ts)
    df = 1.0 / (P * Ts)
    f = np.arange(1, int(min(f_max, 0.45 / Ts) / df) + 1) * df
    if f.size == 0:
        raise ParameterError(f"feedforward f_max_hz {f_max:g} is below the identification's "
                             f"resolution {df:g} Hz")
    v_rms = 0.5 * float(np.max(np.abs(v))) or 1e-3
    amp = v_rms / (2 * np.pi * np.maximum(f, _KNEE_HZ)) / math.sqrt(f.size)
    amp *= min(1.0, 0.25 * (float(np.ptp(x)) or 1e-5) / float(np.sum(amp)))
    rng = np.random.default_rng(seed)
    ms = MultiSine(float(np.mean(x)), amp, 2 * np.pi * f, rng.uniform(0, 2 * np.pi, f.size))
    return ms, P


def identify_loop(bench: Any, hysteresis: Any, controller: str, *, reference: Any,
                  duration: float, gains: Mapping[str, Any] | None = None,
                  f_max_hz: float = 150.0, realisations: int = 3, periods: int = 4,
                  seed: int = 1, weighting: str = "uniform") -> LoopIdentification:
    """Identify a loop's dynamics ``G`` on the simulated bench (module docstring).

    Parameters
    ----------
    bench : Bench
        The simulated bench.
    hysteresis : PlayHysteresis
        The model the controller compensates.
    controller : str
        A built-in controller's name (``"ff"``: the open loop).
    reference : Reference
        The run's reference (its mean and velocity scale set the excitation's).
    duration : float
        The run's duration [s] (the span of ``reference`` looked at).
    gains : mapping, optional
        The controller's gains.
    f_max_hz : float, default 150
        The band's upper end [Hz].
    realisations : int, default 3
        Multisines averaged; one more validates the order.
    periods : int, default 4
        Periods of each, after the transient.
    seed : int, default 1
        Seed of the phases.
    weighting : {"uniform", "reference"}, default "uniform"
        ``"uniform"``: every line alike, the fit rescaled to ``G(1) = 1``, the order
        of the smallest validation error.  ``"reference"``: each line weighted by the
        run's reference amplitude there (:func:`_line_weights`), ``G(1) = 1`` a
        constraint of the fit, the order of the fewest parameters within
        :data:`_PARSIMONY` of the smallest weighted validation error (theory §15).

    Returns
    -------
    LoopIdentification

    Raises
    ------
    DataError
        No stable fit.
    ParameterError
        An unknown ``weighting``.
    """
    from piezodob.experiments.dynamics_id import empirical_response

    if weighting not in WEIGHTINGS:
        raise ParameterError(f"weighting must be one of {', '.join(WEIGHTINGS)}, got "
                             f"{describe(weighting)}")
    from piezodob.experiments.registry import build_controller
    from piezodob.sim import simulate

    Ts = bench.Ts
    emps = []
    for i in range(realisations + 1):
        ms, P = _excitation(reference, duration, Ts, f_max_hz, seed + i)
        settle = math.ceil(1.0 / (P * Ts))  # periods dropped: the start from rest
        ctrl = build_controller(controller, hysteresis, Ts=Ts, delay=int(bench.delay),
                                gains=dict(gains or {}))
        n = (settle + periods + 1) * P
        res = simulate(bench.plant, ctrl, ms, n * Ts, **bench.kwargs())
        k0 = settle * P
        u, y = res.reference[k0:k0 + (periods + 1) * P], res.y[k0:k0 + (periods + 1) * P]
        emps.append(empirical_response(u, y, Ts, period=P))
    f = emps[0].f_hz
    H = np.mean([e.G for e in emps[:-1]], axis=0)
    Hv = emps[-1].G
    by_reference = weighting == "reference"
    wt = (_line_weights(reference, duration, Ts, f) if by_reference
          else np.ones(f.size))
    cands: list[dict[str, Any]] = []
    fits: list[tuple[float, DynamicsModel, tuple[int, int, int], float]] = []
    for n, m, d in _ORDERS:
        b, a = _fit_sk(f, H, Ts, n, m, d, weight=wt, constrained=by_reference)
        try:
            g = DynamicsModel.from_transfer(b, a, Ts, delay=d)
            g = DynamicsModel(tuple(np.asarray(g.num) / g.dc_gain), g.den, g.delay, Ts)
        except (ParameterError, ZeroDivisionError):
            cands.append({"n": n, "m": m, "d": d, "validation_rel": math.inf,
                          "validation_weighted": math.inf})
            continue
        rel = np.abs(g.frequency_response(f) - Hv) / np.abs(g.frequency_response(f))
        err = float(np.sqrt(np.mean(rel**2)))
        # the selection: the error the model would leave on this run (-Delta R)
        werr = float(np.sqrt(np.sum((wt * rel) ** 2) / np.sum(wt**2)))
        cands.append({"n": n, "m": m, "d": d, "validation_rel": err,
                      "validation_weighted": werr})
        if math.isfinite(werr):
            fits.append((werr, g, (n, m, d), err))
    if not fits:
        raise DataError(f"loop {controller!r}: no stable fit of its dynamics (orders "
                        f"{_ORDERS})")
    # parsimony: the fewest parameters within _PARSIMONY of the best (a higher order
    # that gains less fits the realisations' nonlinear scatter, typically with a
    # nearly cancelling, nearly undamped pole-zero pair whose inverse rings)
    # ("uniform": the smallest validation error, as before the weighting existed)
    top = min(x[0] for x in fits)
    tol = _PARSIMONY if by_reference else 0.0
    werr, g, order, err = min((x for x in fits if x[0] <= (1.0 + tol) * top),
                              key=lambda x: ((x[2][0] + x[2][1]) if by_reference else 0,
                                             x[0]))
    rel = np.maximum(np.abs(g.frequency_response(f) - Hv) / np.abs(g.frequency_response(f)),
                     1e-4)
    model = DynamicsModel(g.num, g.den, g.delay, Ts, tuple(f.tolist()), tuple(rel.tolist()))
    return LoopIdentification(model, order, err, f, H, cands, werr, wt)


def feedforward_table(spec: FeedforwardSpec, bench: Any, hysteresis: Any, controller: str,
                      reference: Any, duration: float, *,
                      gains: Mapping[str, Any] | None = None,
                      dynamics: DynamicsModel | None = None
                      ) -> tuple[FeedforwardTable, dict[str, Any]]:
    """The table that shapes ``controller``'s reference, and what was done (for the
    metrics' ``feedforward`` entry).

    ``kind = "table"``: the file, loaded (its ``Ts`` must be the bench's).
    ``kind = "inverse-dynamics"``: ``dynamics`` if given (a model file's, with
    ``G(1) = 1`` imposed), else :func:`identify_loop` on the bench; then
    :func:`~piezodob.control.inversion.inverse_table` over ``duration``.

    Raises
    ------
    DataError, ParameterError
        A table file that cannot be read, of another period; no stable fit.
    """
    info = spec.describe()
    if spec.kind == "table":
        if spec.file is None:  # FeedforwardSpec refuses it; for the type checker
            raise ParameterError("feedforward kind 'table' needs a file")
        table = load_table(spec.file)
        if not math.isclose(table.Ts, bench.Ts, rel_tol=1e-9):
            raise ParameterError(f"{spec.file}: the table's Ts {table.Ts!r} s is not the "
                                 f"bench's {bench.Ts!r} s")
        info["rows"] = table.n_rows
        info["periodic"] = table.periodic
        info["table_meta"] = dict(table.meta)
        return table, info
    if dynamics is None:
        ident = identify_loop(bench, hysteresis, controller, reference=reference,
                              duration=duration, gains=gains, f_max_hz=spec.f_max_hz,
                              realisations=spec.realisations, periods=spec.periods,
                              weighting=spec.weighting)
        dynamics = ident.model
        info["identification"] = ident.summary()
    else:  # a model file's: G(1) = 1 imposed as on the bench's (module docstring)
        info["identification"] = {"source": "model file", "model": dynamics.to_dict(),
                                  "dc_gain_identified": dynamics.dc_gain}
        dynamics = DynamicsModel(tuple(np.asarray(dynamics.num) / dynamics.dc_gain),
                                 dynamics.den, dynamics.delay, dynamics.Ts,
                                 dynamics.bound_freq_hz, dynamics.bound_rel)
    table = inverse_table(dynamics, reference, duration, bench.Ts,
                          method=spec.method,  # type: ignore[arg-type]
                          preview=spec.preview, zero_radius=spec.zero_radius,
                          robust=spec.robust, meta={"controller": controller})
    info["lead"] = table.meta["lead"]
    return table, info
