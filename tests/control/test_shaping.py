"""Reference shaping (piezodob.control.shaping): the feedforward table and its file, the
Shaped wrapper's semantics (the inner controller given r + delta, the loop's target kept),
and the repetitive controller (theory first: the internal-model property)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from piezodob.control import (
    FeedforwardTable,
    LinearFeedback,
    OpenLoop,
    Repetitive,
    Shaped,
    load_table,
    save_table,
)
from piezodob.errors import DataError, ParameterError, PiezodobTypeError
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.plants import PiezoActuator
from piezodob.sim import MultiSine, simulate

REF = MultiSine(60e-6, [40e-6], [3.0])
RNG = np.random.default_rng(7)


def _table(n: int = 40, periodic: bool = True) -> FeedforwardTable:
    return FeedforwardTable(RNG.normal(size=(n, 3)) * [1e-7, 1e-4, 1e-1], 1e-3, periodic,
                            {"method": "test", "iterations": 3})


def test_row_semantics() -> None:
    """Row of tick k: delta[k % n] periodic, else delta[k] for k < n and zeros after."""
    t = _table(5, periodic=True)
    for k in range(12):
        assert np.array_equal(t.row(k), t.delta[k % 5])
    t = _table(5, periodic=False)
    for k in range(12):
        assert np.array_equal(t.row(k), t.delta[k] if k < 5 else np.zeros(3))
    with pytest.raises(ParameterError):
        t.row(-1)


def test_table_validation() -> None:
    with pytest.raises(DataError, match="shape"):
        FeedforwardTable(np.zeros((4, 2)), 1e-3, True)
    with pytest.raises(DataError, match=r"delta\[1, 2\] \(delta_dd\).*at most 1e\+12"):
        FeedforwardTable(np.array([[0, 0, 0], [0, 0, 2e12]]), 1e-3, True)
    with pytest.raises(DataError, match=r"delta\[2, 1\]"):
        FeedforwardTable(np.array([[0, 0, 0]] * 2 + [[0, np.nan, 0]]), 1e-3, True)
    with pytest.raises(ParameterError, match="Ts"):
        FeedforwardTable(np.zeros((4, 3)), 0.0, True)
    with pytest.raises(PiezodobTypeError, match="periodic"):
        FeedforwardTable(np.zeros((4, 3)), 1e-3, 1)  # type: ignore[arg-type]


def test_save_load_bit_for_bit(tmp_path: Path) -> None:
    """Floats written with repr: the reloaded table is the same bit for bit (the extremes
    included); magnitudes below 2**-126, signed zeros and subnormals, are stored as +0.0."""
    d = RNG.normal(size=(64, 3)) * 1e-6
    d[0] = [-0.0, 5e-324, 1e12]
    d[1] = [0.1 + 0.2, -1e-300, 2.0**-126]
    d[2] = [-1.0, -1e6, np.nextafter(2.0**-126, 0)]
    t = FeedforwardTable(d, 1e-3 / 3, False, {"scenario": "x", "rms": [1.5, 2.5]})
    save_table(t, tmp_path / "t.json")
    u = load_table(tmp_path / "t.json")
    assert u.delta.tobytes() == t.delta.tobytes()
    assert t.delta[0].tobytes() == np.array([0.0, 0.0, 1e12]).tobytes()
    assert t.delta[1, 1:].tolist() == [0.0, 2.0**-126] and t.delta[2, 2] == 0.0
    assert u.Ts == t.Ts and u.periodic is False and dict(u.meta) == dict(t.meta)
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["format"] == "piezodob-feedforward" and data["version"] == 1


@pytest.mark.parametrize(("edit", "match"), [
    (lambda d: d.update(format="other"), "key 'format'"),
    (lambda d: d.update(version=2), "key 'version'"),
    (lambda d: d.pop("Ts"), "key 'Ts' is missing"),
    (lambda d: d.update(Ts=-1.0), "key 'Ts'"),
    (lambda d: d.update(periodic="yes"), "key 'periodic'"),
    (lambda d: d["delta"].__setitem__(3, [0.0, 1.0]), "key 'delta', row 3"),
    (lambda d: d["delta"][5].__setitem__(2, "x"), r"row 5, column 2 \(delta_dd\)"),
    (lambda d: d.update(n_rows=7), "key 'n_rows'"),
    (lambda d: d.update(delta=[]), "key 'delta'"),
])
def test_bad_files_name_file_key_index(tmp_path: Path, edit, match: str) -> None:
    save_table(_table(8), tmp_path / "t.json")
    data = json.loads((tmp_path / "t.json").read_text())
    edit(data)
    (tmp_path / "t.json").write_text(json.dumps(data))
    with pytest.raises(DataError, match=match) as info:
        load_table(tmp_path / "t.json")
    assert "t.json" in str(info.value)


def test_bad_files_json_and_nan(tmp_path: Path) -> None:
    p = tmp_path / "t.json"
    p.write_text("{")
    with pytest.raises(DataError, match="invalid JSON"):
        load_table(p)
    save_table(_table(4), p)
    p.write_text(p.read_text().replace("[", "[NaN, ", 2).replace("[NaN, ", "[", 1))
    with pytest.raises(DataError, match=r"t\.json"):
        load_table(p)
    with pytest.raises(DataError, match="cannot read"):
        load_table(tmp_path / "missing.json")


def test_shaped_validation() -> None:
    inner = build_controller("pid-ff", probe_model())
    with pytest.raises(PiezodobTypeError, match="built-in"):
        Shaped(object(), _table())
    with pytest.raises(ParameterError, match="itself a reference-shaping"):
        Shaped(Shaped(inner, _table()), _table())
    with pytest.raises(ParameterError, match="period"):
        Shaped(inner, FeedforwardTable(np.zeros((3, 3)), 2e-3, True))
    with pytest.raises(ParameterError, match="one coordinate"):
        Shaped(LinearFeedback(kp=1.0, n_coords=2), _table())


@pytest.mark.parametrize("name", ["ff", "pid-ff", "mdob-smc1", "adrc-ff", "smc"])
def test_zero_table_is_the_inner_controller_bit_for_bit(name: str) -> None:
    """Shaped(inner, zeros) gives exactly the inner controller's run, in both engines;
    the loop's reference (and so its metrics) is the target."""
    inner = build_controller(name, probe_model())
    sh = Shaped(inner, FeedforwardTable.zeros(700, 1e-3))
    a = simulate(PiezoActuator(), inner, REF, 1.5)
    for engine in ("python", "auto"):
        b = simulate(PiezoActuator(), sh, REF, 1.5, engine=engine)  # type: ignore[arg-type]
        assert np.array_equal(a.v, b.v) and np.array_equal(a.y, b.y)
        assert np.array_equal(a.reference, b.reference)
        for s in inner.signal_names:
            assert np.array_equal(a.signals[s], b.signals[s], equal_nan=True), s
        assert np.array_equal(b.signals["r_shaped"], a.reference)


def _manual_run(ctrl, inner, table, ref: np.ndarray, y: np.ndarray) -> None:
    """ctrl (Shaped) against inner driven by hand with r + table.row(k)."""
    s, si = ctrl.initial_state(), inner.initial_state()
    u, ui = np.zeros(1), np.zeros(1)
    sig, sigi = np.zeros(len(ctrl.signal_names)), np.zeros(len(inner.signal_names))
    nan3 = np.full(3, np.nan)
    for k in range(ref.shape[0]):
        yk = np.array([y[k], 1.0, 0.0])
        ctrl.step(s, k, yk, ref[k].reshape(3, 1).copy(), nan3, u, sig)
        rs = (ref[k] + table.row(k)).reshape(3, 1)
        inner.step(si, k, yk, rs, nan3, ui, sigi)
        assert u[0] == ui[0], k
        assert np.array_equal(sig[:-1], sigi, equal_nan=True), k
        assert sig[-1] == rs[0, 0]


@pytest.mark.parametrize("periodic", [True, False])
def test_shaped_gives_the_inner_r_plus_delta(periodic: bool) -> None:
    """Tick by tick: the wrapper's command and signals are the inner controller's on
    r + table.row(k) (beyond a non-periodic table's end: r)."""
    inner = build_controller("pid-ff", probe_model())
    table = _table(37, periodic)
    t = np.arange(120) * 1e-3
    ref = REF.evaluate(t)[:, :, 0]
    y = ref[:, 0] + RNG.normal(size=t.size) * 1e-8
    _manual_run(Shaped(inner, table), inner, table, ref, y)


@pytest.mark.parametrize("name", ["pid-ff", "mdob-smc1", "adrc1-ff"])
def test_shaped_python_and_compiled_engines_agree_bit_for_bit(name: str) -> None:
    inner = build_controller(name, probe_model())
    sh = Shaped(inner, _table(333, periodic=False))
    a = simulate(PiezoActuator(), sh, REF, 1.0, engine="python")
    b = simulate(PiezoActuator(), sh, REF, 1.0, engine="compiled")
    assert a.params["engine"] == "python" and b.params["engine"] == "compiled"
    assert a.v.tobytes() == b.v.tobytes() and a.y.tobytes() == b.y.tobytes()
    for s in sh.signal_names:
        assert a.signals[s].tobytes() == b.signals[s].tobytes(), s
    c = simulate(PiezoActuator(), inner, REF, 1.0)
    assert not np.array_equal(a.v, c.v)  # the table shapes it
    assert np.array_equal(a.reference, c.reference)


# --- repetitive control -------------------------------------------------------------------
# The theory (docs/theory.md, "Repetitive control"): with T(z) the loop's dynamics from the
# reference it is given to the measurement and S = 1 - T, the error at a harmonic
# z = exp(j w), w = 2 pi h / N (z^N = 1), settles to
#     E = S R (1 - Q) / (1 - Q (1 - g z^lead T))
# (zero where Q = 1: the internal model), and the learning converges when
#     rho = max_w |Q (1 - g z^lead T)| < 1.
# The loop below has a closed form: a first-order discrete plant y_{k+1} = a y_k + b x_k
# (b = 1 - a) under LinearFeedback x = g_ff r~ + kp e~ + ki Ts sum e~ (e~ = r~ - y).
A_POLE, KP, KI, TS = 0.9, 0.5, 20.0, 1e-3


def _loop_t(w: np.ndarray) -> np.ndarray:
    z = np.exp(1j * w)
    P = (1 - A_POLE) / z / (1 - A_POLE / z)
    C = KP + KI * TS / (1 - 1 / z)
    return P * (1.0 + C) / (1 + P * C)


def _q_of(q: tuple[float, ...], w: np.ndarray) -> np.ndarray:
    m = (len(q) - 1) // 2
    return np.real(sum(qj * np.exp(1j * j * w) for j, qj in zip(range(-m, m + 1), q,
                                                                strict=True)))


def _poly_t() -> tuple[np.ndarray, np.ndarray]:
    """T = Tn / Td, coefficients of z^-i."""
    Pn, Pd = np.array([0.0, 1 - A_POLE]), np.array([1.0, -A_POLE])
    Cn, Cd = np.array([KP + KI * TS, -KP]), np.array([1.0, -1.0])
    Tn = np.convolve(Pn, np.polyadd(Cd[::-1], Cn[::-1])[::-1])
    Td = np.polyadd(np.convolve(Pd, Cd)[::-1], np.convolve(Pn, Cn)[::-1])[::-1]
    return Tn, Td


def _pole_radius(N: int, q: tuple[float, ...], g: float, lead: int) -> float:
    """The largest |pole| of the whole loop (the RC and the feedback): the roots of
    Td - z^-N Q Td + g z^-N Q z^lead Tn, a polynomial in w = z^-1 (poles z = 1/w)."""
    Tn, Td = _poly_t()
    m = (len(q) - 1) // 2
    deg = N + m + Td.size + Tn.size
    c = np.zeros(deg)
    c[:Td.size] += Td
    for j, qj in zip(range(-m, m + 1), q, strict=True):
        c[N - j:N - j + Td.size] -= qj * Td
        c[N - j - lead:N - j - lead + Tn.size] += g * qj * Tn
    w = np.roots(c[::-1][np.argmax(c[::-1] != 0):])
    return float(1.0 / np.abs(w).min())


def _hand_loop(rc, r: np.ndarray, plant=None) -> np.ndarray:
    """Drive rc (around LinearFeedback) on the first-order plant (or ``plant(x_hist, k)``
    giving y_k); returns the errors r_k - y_k."""
    s = rc.initial_state()
    u, sig = np.zeros(1), np.zeros(len(rc.signal_names))
    nan3 = np.full(3, np.nan)
    y, xs, e = 0.0, [], np.empty(r.shape[0])
    for k in range(r.shape[0]):
        if plant is not None:
            y = plant(xs, k)
        rc.step(s, k, np.array([y, 1.0, 0.0]), r[k].reshape(3, 1).copy(), nan3, u, sig)
        e[k] = r[k, 0] - y
        xs.append(u[0])
        if plant is None:
            y = A_POLE * y + (1 - A_POLE) * u[0]
    return e


def _periodic_ref(N: int, n_ticks: int, harmonics=((1, 1e-6, 0.3), (3, 0.4e-6, -1.0))):
    """Rows r, r', r'' of a sum of harmonics of the period N, exactly periodic (one period
    computed, then repeated: sin(w k Ts) itself drifts by the rounding of its argument)."""
    k = np.arange(N)
    r = np.zeros((N, 3))
    for h, amp, ph in harmonics:
        w = 2 * np.pi * h / (N * TS)
        r[:, 0] += amp * np.sin(w * k * TS + ph)
        r[:, 1] += amp * w * np.cos(w * k * TS + ph)
        r[:, 2] -= amp * w * w * np.sin(w * k * TS + ph)
    return np.tile(r, (-(-n_ticks // N), 1))[:n_ticks]


@pytest.mark.parametrize(("q", "g", "lead"), [((1.0,), 1.0, 1), ((0.25, 0.5, 0.25), 1.0, 2),
                                              ((0.1, 0.2, 0.4, 0.2, 0.1), 0.5, 1)])
def test_internal_model_steady_error_is_the_closed_form(q, g, lead) -> None:
    """On a period-N reference the error settles to S R (1 - Q) / (1 - Q (1 - g z^l T))
    at each harmonic: exactly zero with Q = 1 (the internal-model principle), the
    closed form with a low-pass Q.  The convergence condition rho < 1 and the loop's
    pole radius are computed first; the run lasts until the transient, which decays as
    radius^k, is below 1e-12 of the amplitude (the tolerance, 1e-9 of it, leaves three
    decades for the transient's constant)."""
    N = 40
    w = np.linspace(1e-4, np.pi, 4001)
    rho = np.abs(_q_of(q, w) * (1 - g * np.exp(1j * w * lead) * _loop_t(w))).max()
    radius = _pole_radius(N, q, g, lead)
    assert rho < 1 and radius < 1
    n_ticks = int(np.ceil(np.log(1e-12) / np.log(radius))) + N
    harm = ((1, 1e-6, 0.3), (3, 0.4e-6, -1.0))
    r = _periodic_ref(N, n_ticks, harm)
    rc = Repetitive(LinearFeedback(kp=KP, ki=KI, Ts=TS, g_ff=1.0), N, gain=g, lead=lead, q=q,
                    limit=1.0)
    e = _hand_loop(rc, r)
    k = np.arange(n_ticks - N, n_ticks)
    expect = np.zeros(N)
    for h, amp, ph in harm:
        wh = 2 * np.pi * h / N
        z = np.exp(1j * wh)
        T = _loop_t(np.array([wh]))[0]
        Q = _q_of(q, np.array([wh]))[0]
        R = amp * np.exp(1j * (ph - np.pi / 2))  # the phasor of amp sin(w k + ph)
        E = (1 - T) * (1 - Q) / (1 - Q * (1 - g * z**lead * T)) * R
        expect += np.real(E * np.exp(1j * wh * k))
    np.testing.assert_allclose(e[-N:], expect, rtol=0, atol=1e-9 * 1e-6)
    if len(q) == 1:
        assert np.abs(e[-N:]).max() <= 1e-9 * 1e-6
    else:  # the low-pass Q leaves the closed form's error, not zero
        assert np.abs(expect).max() > 1e-3 * 1e-6


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_deadbeat_on_a_pure_delay_checks_the_rings_indexing(delay: int) -> None:
    """Plant y_k = x_{k-d}, inner x = r~ (LinearFeedback g_ff = 1), gain 1, lead d, Q = 1:
    e_k = r_k - r_{k-d} - u_{k-d} and u_k = u_{k-N} + e_{k-N+d} give e_k = 0 from the second
    period on (an index off by one anywhere would leave an error of the reference's
    increments).  In floats each e_k is a few roundings of values <= 2 max|r|:
    |e_k| <= 16 eps max|r| bounds it generously."""
    N = 25
    r = _periodic_ref(N, 8 * N)
    rc = Repetitive(LinearFeedback(kp=0.0, Ts=TS, g_ff=1.0), N, gain=1.0, lead=delay, q=(1.0,),
                    limit=1.0)

    def plant(xs, k):
        return xs[k - delay] if k >= delay else 0.0

    e = _hand_loop(rc, r, plant)
    tol = 16 * np.finfo(float).eps * np.abs(r[:, 0]).max()
    assert np.abs(e[N + delay + 1:]).max() <= tol
    assert np.abs(e[:N]).max() > 1e3 * tol  # the first period is not learned yet


def _rc_reference(r: np.ndarray, y: np.ndarray, valid: np.ndarray, N: int, g: float,
                  lead: int, q: tuple[float, ...], limit: float, start: int = 0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The recursion with plain arrays (no rings): rows r~, r~', r~'' per tick, and
    u_1..u_n."""
    m = (len(q) - 1) // 2
    n = r.shape[0]
    off = N + m + 2  # u_{-off}.. and e_{-off}.. are zero
    u = np.zeros(n + off + 2)
    e = np.zeros(n + off + 2)
    out = np.zeros((n, 3))
    for k in range(n):
        ek = r[k, 0] - y[k] if (k >= start and np.isfinite(y[k]) and valid[k] != 0) else 0.0
        e[k + off] = ek if (np.isfinite(ek) and abs(ek) <= limit) else 0.0
        acc = 0.0
        for j in range(-m, m + 1):
            acc += q[j + m] * (u[k + 1 - N + j + off] + g * e[k + 1 - N + j + lead + off])
        acc = 0.0 if not np.isfinite(acc) else min(max(acc, -limit), limit)
        u[k + 1 + off] = acc
        uk, ukm1 = u[k + off], u[k - 1 + off]
        out[k] = [r[k, 0] + uk, r[k, 1] + (acc - ukm1) / (2.0 * TS),
                  r[k, 2] + (acc - 2.0 * uk + ukm1) / (TS * TS)]
    return out, u[off + 1:off + n + 1]


@pytest.mark.parametrize("start", [0, 37])
def test_repetitive_is_its_recursion_bit_for_bit(start: int) -> None:
    """Tick by tick against the recursion written with plain arrays: r_shaped is r~, and
    an InverseFeedforward with delay 1 and no feedback (x_cmd = r~ + Ts (r~' + Ts r~''/2))
    sees r~' and r~''; NaN and invalid samples, errors beyond the limit, and the ticks
    before start_tick, count as zero error; the limit clamps."""
    N, g, lead, q, limit = 30, 0.7, 2, (0.1, 0.25, 0.3, 0.25, 0.1), 0.4e-6
    inner = build_controller("ff", probe_model(), delay=1)
    rc = Repetitive(inner, N, gain=g, lead=lead, q=q, limit=limit, start_tick=start)
    n = 200
    r = _periodic_ref(N, n)
    # a repeating lag of 0.3 um (below the limit: learned, until the clamp) and noise;
    # a few samples beyond the limit (not learned)
    y = r[:, 0] - 0.3e-6 + RNG.normal(size=n) * 0.05e-6
    y[[20, 120]] += 2e-6
    valid = np.ones(n)
    y[50:53] = np.nan
    valid[90:95] = 0.0
    want, u_want = _rc_reference(r, y, valid, N, g, lead, q, limit, start)
    assert not np.any(want[:start + N - lead - 2, 0] - r[:start + N - lead - 2, 0])
    s = rc.initial_state()
    u, sig = np.zeros(1), np.zeros(len(rc.signal_names))
    ix, ir = rc.signal_names.index("x_cmd"), rc.signal_names.index("r_shaped")
    clamped = 0
    for k in range(n):
        rc.step(s, k, np.array([y[k], valid[k], 0.0]), r[k].reshape(3, 1).copy(),
                np.full(3, np.nan), u, sig)
        assert sig[ir] == want[k, 0], k
        assert sig[ix] == want[k, 0] + TS * (want[k, 1] + 0.5 * TS * want[k, 2]), k
        clamped += abs(want[k, 0] - r[k, 0]) == limit
    assert clamped > 0
    assert np.array_equal(rc.learned(s), u_want[-N:])  # u_{n-N+1}..u_n


def test_repetitive_validation() -> None:
    inner = build_controller("pid-ff", probe_model())
    with pytest.raises(ParameterError, match="shorter than m \\+ lead \\+ 1"):
        Repetitive(inner, 3, lead=2, q=(0.25, 0.5, 0.25))
    with pytest.raises(ParameterError, match="symmetric"):
        Repetitive(inner, 100, q=(0.2, 0.5, 0.3))
    with pytest.raises(ParameterError, match="odd number"):
        Repetitive(inner, 100, q=(0.5, 0.5))
    with pytest.raises(ParameterError, match="sum to at most 1"):
        Repetitive(inner, 100, q=(0.5, 0.5, 0.5))
    with pytest.raises(ParameterError, match="gain"):
        Repetitive(inner, 100, gain=2.5)
    with pytest.raises(ParameterError, match="limit"):
        Repetitive(inner, 100, limit=0.0)
    with pytest.raises(PiezodobTypeError, match="period_ticks"):
        Repetitive(inner, 100.0)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="period Ts"):
        Repetitive(OpenLoop(np.zeros(3)), 100)
    with pytest.raises(ParameterError, match="itself a reference-shaping"):
        Repetitive(Repetitive(inner, 100), 100)


def _sine_at_rest(N: int) -> MultiSine:
    """A period-N reference that starts at rest at 0 (the stage's rest): 120 - 100 cos +
    a third harmonic, [m]."""
    w = 2 * np.pi / (N * 1e-3)
    return MultiSine(120e-6, [100e-6, 20e-6], [w, 3 * w], [-np.pi / 2, 0.3])


def test_repetitive_reaches_the_sensor_floor_on_the_bench() -> None:
    """pid-ff on the default bench, a 1 Hz reference with its third harmonic: the bare
    loop's error is hundreds of nm; with repetitive control the steady error of the true
    position falls to the floor of what the loop measures, the sensor's noise and ADC
    quantization sqrt(sigma^2 + lsb^2 / 12) (2.2 nm here), which it cannot see: the
    closed-form residual of the low-pass Q at 1-3 Hz, |S (1 - Q) R| / |1 - Q (1 - g z^l T)|
    with 1 - Q ~ (w Ts)^2 / 4 ~ 1e-4, is below 0.1 nm."""
    from piezodob.sim import Sensor

    N = 1000
    ref = _sine_at_rest(N)
    inner = build_controller("pid-ff", probe_model())
    base = simulate(PiezoActuator(), inner, ref, 6 * N * 1e-3)
    rc = simulate(PiezoActuator(), Repetitive(inner, N, gain=0.3, lead=2), ref, 25 * N * 1e-3)
    e_base = float(np.sqrt(np.mean((base.x - base.reference)[-2 * N:] ** 2)))
    e_rc = float(np.sqrt(np.mean((rc.x - rc.reference)[-3 * N:] ** 2)))
    s = Sensor()
    floor = float(np.hypot(s.noise_rms, (s.hi - s.lo) / (2**s.bits - 1) / np.sqrt(12)))
    assert e_rc <= floor, (e_rc, floor)
    assert e_base >= 50 * e_rc, (e_base, e_rc)


@pytest.mark.parametrize("name", ["pid-ff", "mdob-smc1", "adrc-ff"])
def test_repetitive_python_and_compiled_engines_agree_bit_for_bit(name: str) -> None:
    inner = build_controller(name, probe_model())
    rc = Repetitive(inner, 200, gain=0.3, lead=1)
    ref = _sine_at_rest(200)
    a = simulate(PiezoActuator(), rc, ref, 0.6, engine="python")
    b = simulate(PiezoActuator(), rc, ref, 0.6, engine="compiled")
    assert a.params["engine"] == "python" and b.params["engine"] == "compiled"
    assert a.v.tobytes() == b.v.tobytes()
    for s in rc.signal_names:
        assert a.signals[s].tobytes() == b.signals[s].tobytes(), s
    assert not np.array_equal(a.signals["r_shaped"], a.reference)


def test_wrappers_pickle_and_run_in_a_batch() -> None:
    """The wrappers pickle (Dask, processes) and run in simulate_batch (one kind, one
    layout: tables of one size, one period), each run the single run's."""
    import pickle

    from piezodob.sim import simulate_batch

    inner = build_controller("pid-ff", probe_model())
    for cs in ([Shaped(inner, _table(50)) for _ in range(2)],
               [Repetitive(inner, 100, gain=g) for g in (0.1, 0.3)]):
        b = simulate_batch(PiezoActuator(), cs, REF, 0.3, seeds=[0, 0])
        for i, c in enumerate(cs):
            d = pickle.loads(pickle.dumps(c))
            a = simulate(PiezoActuator(), d, REF, 0.3)
            assert np.array_equal(a.v, simulate(PiezoActuator(), c, REF, 0.3).v)
            assert b.rms_error[i] == pytest.approx(
                float(np.sqrt(np.mean((a.x - a.reference) ** 2))), rel=1e-6)


def test_a_control_affine_loop_refuses_the_shaping_wrappers() -> None:
    """The wrappers shape coordinate 0 of the piezo loop's reference; the XY stage's loop
    says so instead of failing at tick 0."""
    from piezodob.control import OpenLoop, Shaped
    from piezodob.control.shaping import FeedforwardTable
    from piezodob.plants.examples import xy_stage
    from piezodob.sim.reference import Constant

    ctrl = Shaped(OpenLoop(np.zeros(10)), FeedforwardTable.zeros(10, 1e-3))
    with pytest.raises(ParameterError, match="control-affine plant's loop does not run it"):
        simulate(xy_stage(), ctrl, Constant(np.array([1e-6, 1e-6])), 0.05)


def test_repetitive_does_not_learn_a_spike() -> None:
    """A sample whose error exceeds the correction's limit (a 1 mm spike) counts as zero
    error, as an invalid sample does: the learned period is the same as without it."""
    inner = build_controller("ff", probe_model(), delay=1)
    N, n = 30, 200
    r = _periodic_ref(N, n)
    y = r[:, 0] + RNG.normal(size=n) * 0.1e-6
    spiked = y.copy()
    spiked[77] += 1e-3

    def learned(ys: np.ndarray) -> np.ndarray:
        rc = Repetitive(inner, N, gain=0.5, lead=1, limit=1e-6)
        s = rc.initial_state()
        u, sig = np.zeros(1), np.zeros(len(rc.signal_names))
        for k in range(n):
            rc.step(s, k, np.array([ys[k], 1.0, 0.0]), r[k].reshape(3, 1).copy(),
                    np.full(3, np.nan), u, sig)
        return rc.learned(s)

    clean = learned(np.where(np.arange(n) == 77, r[:, 0], y))  # zero error at tick 77
    assert np.array_equal(learned(spiked), clean)
