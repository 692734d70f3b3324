r"""Stable inversion of a loop's identified dynamics: the input ``u`` with ``G u ~= r``.

The loop's dynamics (:class:`~piezodob.control.dynamics.DynamicsModel`)

.. math:: G(z) = z^{-d}\,\frac{B(z^{-1})}{A(z^{-1})}, \qquad
          B(z^{-1}) = b_0 \prod_i (1 - z_i z^{-1}),

map the reference a controller is given to the measured position.  Knowing the whole
future reference ``r``, the inverse ``F`` gives the shaped input ``u = F r``; the
derivation, the error bounds and the preview needed are in ``docs/theory.md``
("Stable inversion of the loop's dynamics").  ``F`` has four factors:

the delay
    ``z^{d}``: ``u`` leads ``r`` by ``d`` samples (``u_k`` uses ``r_{k+d}``);
the minimum-phase zeros
    ``|z_i| < 1``: ``1 / B_s`` run forward in time (causal), together with the poles,
    ``A`` (a causal FIR);
the non-minimum-phase zeros
    ``|z_i| > 1``: ``1 / B_o`` expanded in positive powers of ``z`` -- the unstable part
    of ``1 / B`` run backwards in time from the end of the record (stable in reversed
    time), which inverts them exactly (``method="exact"``, the default); or, with
    ``method="zpetc"``, Tomizuka's zero-phase error tracking ``B_u(z) / B_u(1)^2`` (a
    non-causal FIR of ``m_u`` samples of lead): ``G F = |B_u(e^{j w})|^2 / B_u(1)^2``,
    real and >= 0 (the phase cancelled exactly, the gain exact at DC and falling
    towards the zeros' frequencies);
the zeros on or near the unit circle
    at high frequency (``zero_radius <= |z_i| <= 1 / zero_radius`` with ``Re z_i <= 0``:
    the ``z = -1`` zero a ZOH discretisation gives, a fit's zero near it) and any on the
    circle: zero phase as above, by both methods (an exact inverse would ring at the
    zero's frequency, undamped on the circle, where the model is least certain).  A
    low-frequency zero near the circle (``Re z_i > 0``, a near pole-zero cancellation
    of a slow mode) is inverted exactly by both: zero phase would divide by
    ``B_u(1)^2 ~ 0``.

Boundary conditions: before the first sample the reference is held at ``r_0`` and the
loop is at rest there (steady state); past the last sample ``r`` is held at its last
value (:func:`inverse_table` evaluates the reference itself beyond the table, so there
the hold only matters beyond the preview it needs).  ``preview`` limits how far ahead
``u_k`` looks: at least :attr:`Inverse.lead` samples (the delay and the FIR leads, which
are exact), and with ``method="exact"`` the rest truncates the backward-run factor's
impulse response (its tail bounds the error, :meth:`Inverse.truncation_error`).

Every factor is LTI, so ``F`` commutes with differentiation: applied to the samples of
``r'`` and ``r''`` it gives those of ``(F r)'`` and ``(F r)''`` exactly (``F`` is a
convergent sum of shifts by multiples of ``Ts``, each of which commutes with ``d/dt``);
:func:`inverse_table` builds the derivative rows of the table that way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from piezodob._validation import (
    as_finite_1d,
    check_finite,
    check_int,
    check_positive,
    describe,
)
from piezodob.control.dynamics import DynamicsModel
from piezodob.control.shaping import MAX_ROWS, FeedforwardTable
from piezodob.errors import DataError, ParameterError, PiezodobTypeError

__all__ = ["DEFAULT_ZERO_RADIUS", "METHODS", "Inverse", "design_inverse", "inverse_table",
           "stable_inverse", "trust_weight"]

#: the ways the zeros outside ``zero_radius`` are handled
METHODS = ("zpetc", "exact")
Method = Literal["zpetc", "exact"]

#: default radius below which a zero is inverted causally (see the module docstring)
DEFAULT_ZERO_RADIUS = 0.9

#: distance from the unit circle within which a zero has no bounded inverse
_ON_CIRCLE = 1e-9

#: relative size below which an impulse response's tail is negligible (double precision)
_NEGLIGIBLE = 1e-17


def _poly(roots: np.ndarray) -> np.ndarray:
    """``prod (1 - root x)``'s coefficients in ascending powers of ``x`` (real: the roots
    come in conjugate pairs)."""
    return np.real(np.poly(roots)) if roots.size else np.ones(1)


def _slowest(roots: np.ndarray) -> float:
    """The largest modulus among ``roots`` (0 for none)."""
    return float(np.max(np.abs(roots))) if roots.size else 0.0


def _decay_length(rho: float, order: int, tol: float = _NEGLIGIBLE) -> int:
    """Samples after which a response whose modes decay as ``rho^k`` (of multiplicity up
    to ``order``) is below ``tol`` of its start: ``ln(tol) / ln(rho)`` with room for the
    polynomial factor of repeated roots."""
    if rho <= 0.0 or order == 0:
        return 0
    return math.ceil((math.log(tol) - 2.0 * order) / math.log(rho)) + 4 * order


@dataclass(frozen=True)
class Inverse:
    r"""The factors of a model's stable inverse ``F`` (made by :func:`design_inverse`).

    ``F(z) = z^{d + m_u + m_o} A(z^{-1}) \tilde B_u(z^{-1})
    / (gain\, B_s(z^{-1})\, C(z))`` with ``\tilde B_u`` the reversed coefficients of
    ``B_u`` (so that ``z^{m_u} \tilde B_u(z^{-1}) = B_u(z)``) and ``C(z) =
    \prod_{B_o} (1 - z / z_i)``, the backward-run factor.

    Attributes
    ----------
    model : DynamicsModel
        The inverted model.
    method : {"zpetc", "exact"}
        How the zeros outside the unit circle are handled.
    zero_radius : float
        How near the circle a high-frequency zero is compensated by zero phase.
    a : tuple of float
        ``A(z^{-1})``, the model's denominator (a causal FIR of ``F``).
    b_s : tuple of float
        ``B_s(z^{-1})``, monic: the causally inverted (minimum-phase) zeros.
    b_u : tuple of float
        ``B_u(z^{-1})``, monic: the zeros compensated by zero-phase error tracking.
    c : tuple of float
        ``C(z)`` in ascending powers of ``z``, monic: the zeros inverted by the backward
        run (``method="exact"`` only; else ``(1.0,)``).
    gain : float
        ``b_0 B_u(1)^2 prod_{B_o} (-z_i)``: ``u`` is divided by it.
    """

    model: DynamicsModel
    method: str
    zero_radius: float
    a: tuple[float, ...]
    b_s: tuple[float, ...]
    b_u: tuple[float, ...]
    c: tuple[float, ...]
    gain: float

    @property
    def lead(self) -> int:
        """Samples of future reference the finite part of ``F`` needs: ``d + m_u +
        m_o`` (the delay, the zero-phase FIR's lead, the backward run's shift)."""
        return self.model.delay + len(self.b_u) - 1 + len(self.c) - 1

    @property
    def backward_rate(self) -> float:
        """How fast the backward-run factor's response decays into the past:
        ``max 1 / |z_i|`` over the zeros it inverts (0 if none)."""
        return _slowest(np.roots(self.c)) if len(self.c) > 1 else 0.0

    def backward_response(self, n: int) -> np.ndarray:
        """The first ``n`` samples ``h_0, h_1, ...`` of ``1 / C(z) = sum_j h_j z^j`` (the
        backward-run factor's impulse response into the future)."""
        import scipy.signal  # here: its import (0.3-0.7 s) would delay every command

        n = check_int("n", n, minimum=1)
        imp = np.zeros(n)
        imp[0] = 1.0
        out: np.ndarray = scipy.signal.lfilter([1.0], self.c, imp)
        return out

    def truncation_error(self, preview: int) -> float:
        """Bound of ``|u_k - u_k^{preview}| / max|x|`` when ``u_k`` may look only
        ``preview`` samples ahead: the l1 norm of the backward factor's impulse response
        beyond ``preview - lead`` samples, divided by ``|gain|`` (``x`` the reference
        filtered by the causal factors ``A tilde(B_u) / B_s``); 0 without a backward
        factor.

        Raises
        ------
        ParameterError
            ``preview < lead``.
        """
        L = _check_preview(self, preview)
        if len(self.c) == 1:
            return 0.0
        n_all = L + 1 + _decay_length(self.backward_rate, len(self.c) - 1)
        h = self.backward_response(n_all)
        return float(np.sum(np.abs(h[L + 1:])) / abs(self.gain))

    def preview_for(self, tol: float) -> int:
        """The shortest preview whose :meth:`truncation_error` is at most ``tol`` (the
        lead alone when there is no backward factor).

        Parameters
        ----------
        tol : float
            Relative bound, ``> 0``.
        """
        tol = check_positive("tol", tol)
        if len(self.c) == 1:
            return self.lead
        n_all = _decay_length(self.backward_rate, len(self.c) - 1, min(tol, 1e-3) * 1e-3)
        h = np.abs(self.backward_response(max(n_all, 1)))
        tail = np.cumsum(h[::-1])[::-1] / abs(self.gain)  # tail[j] = sum_{i >= j} |h_i|
        ok = np.flatnonzero(tail <= tol)
        L = int(ok[0]) - 1 if ok.size else n_all
        return self.lead + max(L, 0)

    def frequency_response(self, f_hz: npt.ArrayLike) -> np.ndarray:
        """``F(e^{j 2 pi f Ts})`` at ``f_hz`` [Hz] (complex, same shape; the full
        non-causal inverse, no truncation)."""
        f = np.asarray(f_hz, dtype=float)
        q = np.exp(-2j * np.pi * f * self.model.Ts)  # z^-1
        z = 1.0 / q

        def ev(c: tuple[float, ...], x: np.ndarray) -> np.ndarray:
            out: np.ndarray = np.polyval(np.asarray(c[::-1]), x)
            return out

        out: np.ndarray = (z ** self.lead * ev(self.a, q) * ev(self.b_u[::-1], q)
                           / (self.gain * ev(self.b_s, q) * ev(self.c, z)))
        return out


def _check_method(method: object) -> str:
    if method not in METHODS:
        raise ParameterError(f"method must be one of {', '.join(METHODS)}, got "
                             f"{method!r}")
    return str(method)


def _check_preview(inv: Inverse, preview: object) -> int:
    """The backward factor's truncation ``preview - lead`` (``>= 0``)."""
    p = check_int("preview", preview, minimum=0)
    if p < inv.lead:
        raise ParameterError(
            f"preview must be >= {inv.lead} samples (the delay {inv.model.delay} and the "
            f"inverse's lead {inv.lead - inv.model.delay}), got {p}")
    return p - inv.lead


def design_inverse(model: DynamicsModel, *, method: Method = "exact",
                   zero_radius: float = DEFAULT_ZERO_RADIUS) -> Inverse:
    """Factor ``model``'s inverse (see the module docstring).

    Parameters
    ----------
    model : DynamicsModel
        The loop's dynamics.
    method : {"zpetc", "exact"}, default "exact"
        ``"exact"``: the zeros outside the circle inverted exactly by the backward run;
        ``"zpetc"``: by zero-phase error tracking.  Both: the high-frequency zeros on
        or near the circle by zero phase (module docstring).
    zero_radius : float, default :data:`DEFAULT_ZERO_RADIUS`
        In ``(0, 1]``: how near the circle a high-frequency zero is compensated by zero
        phase.  ``1``: only zeros on the circle (with ``"exact"``: the exact stable
        inverse of any model without zeros on the circle).

    Returns
    -------
    Inverse

    Raises
    ------
    ParameterError
        A bad ``method`` or ``zero_radius``.
    PiezodobTypeError
        ``model`` not a :class:`DynamicsModel`.
    """
    if not isinstance(model, DynamicsModel):
        raise PiezodobTypeError(f"model must be a DynamicsModel, got {type(model).__name__}")
    method = _check_method(method)  # type: ignore[assignment]
    rho = check_finite("zero_radius", zero_radius)
    if not 0.0 < rho <= 1.0:
        raise ParameterError(f"zero_radius must be in (0, 1], got {rho!r}")
    zeros = model.zeros
    mod = np.abs(zeros)
    # zero phase for the zeros of the annulus in the left half plane (high frequency:
    # above a quarter of the sampling rate), any on the circle, and (ZPETC) every zero
    # outside it; a low-frequency zero inside the annulus is inverted exactly (its
    # inverse is slow but accurate, while zero phase would divide by B_u(1)^2 ~ 0)
    on_circle = np.abs(mod - 1.0) <= _ON_CIRCLE
    high = (mod >= rho) & (zeros.real <= 0.0)
    near = (high & (mod <= 1.0 / rho)) | on_circle
    if method == "zpetc":
        near |= mod > 1.0
    inside = ~near & (mod < 1.0)
    outside = ~near & ~inside
    b_s, b_u = _poly(zeros[inside]), _poly(zeros[near])
    z_o = zeros[outside]
    c = _poly(1.0 / z_o)
    if not abs(float(np.sum(b_u))) > 1e-12:
        raise ParameterError(f"the model has a zero at z = 1 (zeros "
                             f"{describe(zeros.tolist())}): G(1) = 0, the loop passes no "
                             "constant, and has no inverse")
    gain = model.num[0] * float(np.sum(b_u)) ** 2 * float(np.real(np.prod(-z_o)))
    return Inverse(model, method, rho, tuple(model.den), tuple(b_s.tolist()),
                   tuple(b_u.tolist()), tuple(c.tolist()), float(gain))


def _causal_reach(inv: Inverse) -> int:
    """Samples after which the causal factors ``A tilde(B_u) / B_s`` have forgotten
    their input (to double precision)."""
    rate = _slowest(np.roots(inv.b_s)) if len(inv.b_s) > 1 else 0.0
    return _decay_length(rate, len(inv.b_s) - 1) + len(inv.a) + len(inv.b_u)


def _apply(inv: Inverse, r: np.ndarray, preview: int | None) -> np.ndarray:
    """``F r`` over ``r``'s samples, ``r`` held before and after (steady state)."""
    n = r.size
    L = None if preview is None else _check_preview(inv, preview)
    if len(inv.c) == 1:  # nothing to truncate: the finite part is exact
        L = None
    lead = inv.lead + (L or 0)
    # the end held for the lead, and (for the backward run, which starts at rest on the
    # held end) until the causal factors have settled there
    settle = _causal_reach(inv) if L is None and len(inv.c) > 1 else 0
    x = np.concatenate([r, np.full(lead + settle, r[-1])])

    def causal(b: Sequence[float] | np.ndarray, a: Sequence[float] | np.ndarray,
               s: np.ndarray) -> np.ndarray:
        import scipy.signal  # here: its import would delay every command

        if len(b) == 1 and len(a) == 1:
            return s * (b[0] / a[0])
        zi = scipy.signal.lfilter_zi(b, a) * s[0]  # at rest on s[0] before the start
        out, _ = scipy.signal.lfilter(b, a, s, zi=zi)
        return np.asarray(out)

    x = causal(inv.a, [1.0], x)
    x = causal(inv.b_u[::-1], [1.0], x)
    x = causal([1.0], inv.b_s, x)
    if len(inv.c) > 1:
        if L is None:  # the backward run, from rest on the held end
            x = causal([1.0], inv.c, x[::-1])[::-1]
        else:  # its impulse response truncated to L + 1 future samples
            h = inv.backward_response(L + 1)
            x = causal(h[::-1], [1.0], x)
    return x[lead:lead + n] / inv.gain


def stable_inverse(model: DynamicsModel, r: npt.ArrayLike, *, preview: int | None = None,
                   method: Method = "exact",
                   zero_radius: float = DEFAULT_ZERO_RADIUS) -> np.ndarray:
    """The input ``u`` with ``G u ~= r``, given the whole reference ``r``.

    ``u_k`` leads ``r`` by the model's delay, the minimum-phase zeros are inverted
    causally, the others as ``method`` says (module docstring; ``docs/theory.md``).
    Before ``r_0`` the reference is held and the loop at rest; past the last sample it
    is held (so ``u``'s last samples see a reference that stops).

    Parameters
    ----------
    model : DynamicsModel
        The loop's dynamics.
    r : array_like, shape (n,)
        The reference at the ticks [m] (or any of its derivatives: ``F`` is linear and
        commutes with them).
    preview : int, optional
        Samples of ``r`` ahead of ``k`` that ``u_k`` may use, ``>= Inverse.lead``;
        default: all of them (exact).  Only the backward run is truncated by it.
    method : {"zpetc", "exact"}, default "exact"
        See :func:`design_inverse`.
    zero_radius : float, default :data:`DEFAULT_ZERO_RADIUS`
        See :func:`design_inverse`.

    Returns
    -------
    numpy.ndarray, shape (n,)

    Raises
    ------
    DataError
        ``r`` not 1-D, empty or not finite.
    ParameterError
        A bad ``method``, ``zero_radius`` or a ``preview`` shorter than the lead.

    Examples
    --------
    A pure delay of two samples: ``u`` is ``r`` two samples early (the end held).

    >>> g = DynamicsModel(num=(1.0,), den=(1.0,), delay=2, Ts=1e-3)
    >>> stable_inverse(g, [0.0, 1.0, 2.0, 3.0]).tolist()
    [2.0, 3.0, 3.0, 3.0]
    """
    inv = design_inverse(model, method=method, zero_radius=zero_radius)
    return _apply(inv, as_finite_1d("r", r), preview)


def trust_weight(model: DynamicsModel, f_hz: npt.ArrayLike) -> np.ndarray:
    r"""The weight ``Q(f)`` of the robust inverse: ``x^2 / (1 + x^2)``, ``x = |1 - G| /
    (W |G|)``, ``W`` the model's relative uncertainty (:meth:`DynamicsModel.uncertainty`;
    1 everywhere without one).

    The correction ``F r - r`` is worth applying where the model says the loop differs
    from 1 (``|1 - G|``) by more than the model is uncertain (``W |G|``); where it does
    not, the model cannot tell the loop's error from its own and the inverse could add
    more error than it removes (``docs/theory.md`` §15).
    """
    f = np.asarray(f_hz, dtype=float)
    g = model.frequency_response(f)
    w = model.uncertainty(f) * np.abs(g)
    x2 = (np.abs(1.0 - g) / np.where(w > 0, w, 1.0)) ** 2
    out: np.ndarray = np.where(w > 0, x2 / (1.0 + x2), 1.0)
    return out


def _trusted(model: DynamicsModel, delta: np.ndarray) -> np.ndarray:
    """The columns of ``delta`` filtered by :func:`trust_weight` (zero phase: in the
    frequency domain, each column padded with its end values by ``n + 16`` samples at each
    end, about three times its length)."""
    n = delta.shape[0]
    pad = n + 16
    x = np.concatenate([np.repeat(delta[:1], pad, axis=0), delta,
                        np.repeat(delta[-1:], pad, axis=0)])
    m = 1 << math.ceil(math.log2(x.shape[0]))
    f = np.fft.rfftfreq(m, model.Ts)
    q = trust_weight(model, f)
    X = np.fft.rfft(x, n=m, axis=0)
    y = np.fft.irfft(X * q[:, None], n=m, axis=0)
    out: np.ndarray = y[pad:pad + n]
    return out


def inverse_table(model: DynamicsModel, reference: Any, duration: float, Ts: float, *,
                  method: Method = "exact", preview: int | None = None,
                  zero_radius: float = DEFAULT_ZERO_RADIUS, periodic: bool = False,
                  robust: bool = False,
                  meta: Mapping[str, Any] | None = None) -> FeedforwardTable:
    """The feedforward table that shapes ``reference`` by ``model``'s stable inverse.

    ``delta = F r - r`` on the value row, and the same on the derivative rows (``F r' -
    r'``, ``F r'' - r''``: ``F`` commutes with differentiation), at the ticks ``k Ts``,
    ``k = 0 .. n - 1``.  The reference is evaluated beyond the table's ends as far as
    ``F`` reaches (until its responses have decayed below double precision), so the
    boundary holds of :func:`stable_inverse` do not enter the table.

    Parameters
    ----------
    model : DynamicsModel
        The loop's dynamics (its ``Ts`` must be ``Ts``).
    reference : Reference
        One coordinate (``evaluate(t) -> (N, 3, 1)``).
    duration : float
        ``[s]``: ``n = round(duration / Ts) + 1`` rows, one more than the ticks
        ``0 .. N - 1`` a run of that duration has (``simulate`` never reads the last);
        with ``periodic``, ``duration`` is the period and ``n = round(duration
        / Ts)``.
    Ts : float
        The sampling period [s].
    method, preview, zero_radius
        See :func:`stable_inverse`.
    periodic : bool, default False
        A table that repeats (the reference must repeat every ``n`` ticks; then the
        table is the inverse's periodic steady state).
    robust : bool, default False
        Apply the correction only where the model is trusted: ``delta`` filtered by
        :func:`trust_weight` (zero phase, every row alike: it commutes with ``d/dt``).
    meta : mapping, optional
        Added to the table's ``meta`` (which says ``kind``, ``method``, ``preview``,
        ``zero_radius``, ``lead`` and the ``model``).

    Returns
    -------
    FeedforwardTable

    Raises
    ------
    ParameterError
        ``Ts`` unlike the model's, a bad duration, method, preview or zero radius, a
        reference of more than one coordinate, too many rows.
    """
    ts = check_positive("Ts", Ts)
    if not math.isclose(ts, model.Ts, rel_tol=1e-9, abs_tol=0.0):
        raise ParameterError(f"Ts must be the model's sampling period {model.Ts!r} s, got "
                             f"{ts!r}")
    dur = check_positive("duration", duration)
    n = round(dur / ts) + (0 if periodic else 1)
    if not 1 <= n <= MAX_ROWS:
        raise ParameterError(f"duration / Ts must give 1 to {MAX_ROWS} rows, got {n}")
    if int(getattr(reference, "n_coords", 1)) != 1:
        raise ParameterError(f"reference must have one coordinate (a DynamicsModel is "
                             f"single-input single-output), got {reference.n_coords}")
    inv = design_inverse(model, method=method, zero_radius=zero_radius)
    L = None if preview is None else _check_preview(inv, preview)
    # how far the inverse reaches: back (its causal factors), ahead (lead + backward run)
    back = _causal_reach(inv)
    ahead = inv.lead + (L if L is not None else
                        _decay_length(inv.backward_rate, len(inv.c) - 1))
    k = np.arange(-back, n + ahead + 1)
    rows = np.asarray(reference.evaluate(k * ts), dtype=float)
    if rows.ndim != 3 or rows.shape[0] != k.size or rows.shape[1] < 3:
        raise DataError(f"reference.evaluate gave shape {rows.shape}, expected "
                        f"({k.size}, 3, 1)")
    full = np.empty((k.size, 3))
    for j in range(3):
        s = rows[:, j, 0]
        full[:, j] = _apply(inv, s, preview) - s
    if robust and model.bound_rel:  # (without a bound the weight is 1)
        full = _trusted(model, full)
    delta = full[back:back + n]
    info: dict[str, Any] = {"kind": "inverse-dynamics", "method": inv.method,
                            "preview": preview, "zero_radius": inv.zero_radius,
                            "robust": bool(robust),
                            "lead": inv.lead, "model": model.to_dict()}
    info.update(meta or {})
    return FeedforwardTable(delta, ts, bool(periodic), info)
