"""The reference-shaping kinds' C checks (pzd_ctrl_check: KIND_SHAPED, KIND_REPETITIVE):
every corrupted size, offset, count or inner kind in the wrapper's vectors is refused
with a reason before a step runs, never read out of bounds."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob._c import _control
from piezodob.control import FeedforwardTable, Shaped
from piezodob.control.shaping import (
    REPETITIVE_PARAMS,
    SHAPED_PARAMS,
    SHAPING_INNER,
    Repetitive,
)
from piezodob.experiments.registry import build_controller, probe_model

INNER = build_controller("pid-ff", probe_model())
TABLE = FeedforwardTable(np.ones((25, 3)) * 1e-7, 1e-3, True)


def _wrappers() -> list:
    return [Shaped(INNER, TABLE), Repetitive(INNER, 50, gain=0.5, lead=2)]


def _check(c, p: np.ndarray, n_s: int | None = None, n_sig: int | None = None):
    return _control.check(c.kind, p, c.initial_state().size if n_s is None else n_s,
                          len(c.signal_names) if n_sig is None else n_sig)


@pytest.mark.parametrize("c", _wrappers(), ids=["shaped", "repetitive"])
def test_the_built_vectors_pass(c) -> None:
    assert _check(c, c.params()) is None


def _corruptions(c) -> list[tuple[str, float]]:
    lay = SHAPED_PARAMS if isinstance(c, Shaped) else REPETITIVE_PARAMS
    p = c.params()
    out: list[tuple[str, float]] = []
    for i, name in enumerate(lay.names()):
        v = float(p[i])
        for bad in (-1.0, v + 0.5, 2.0**62, float("nan"), v + 10_000, float(p.size)):
            if name == "inner.kind" and bad == v + 0.5:
                continue
            out.append((name, bad))
        if name in ("inner.kind",):
            out += [(name, float(c.kind)), (name, 6.0), (name, 7.0)]
    return out


@pytest.mark.parametrize("c", _wrappers(), ids=["shaped", "repetitive"])
def test_every_corrupted_head_slot_is_refused_or_harmless(c) -> None:
    """Each head slot set to a bad value: pzd_ctrl_check refuses it (a reason), or the
    vectors are still within bounds (a value that stays consistent, e.g. a larger gain),
    and then a step runs; step() refuses what check refuses, as a ValueError."""
    lay = SHAPED_PARAMS if isinstance(c, Shaped) else REPETITIVE_PARAMS
    refused = 0
    for name, bad in _corruptions(c):
        p = c.params()
        p[lay.index(name)] = bad
        why = _check(c, p)
        s = c.initial_state()
        args = (s, 0, np.array([1e-6, 1.0, 0.0]), np.zeros((3, 1)), np.full(3, np.nan),
                np.zeros(1), np.zeros(len(c.signal_names)))
        if why is not None:
            refused += 1
            assert isinstance(why, str) and why
            with pytest.raises(ValueError, match=f"kind {c.kind}"):
                _control.step(c.kind, p, *args)
        else:
            for k in range(3):
                _control.step(c.kind, p, args[0], k, *args[2:])
    assert refused >= len(lay.names()) * 3


@pytest.mark.parametrize("c", _wrappers(), ids=["shaped", "repetitive"])
def test_short_vectors_are_refused(c) -> None:
    p = c.params()
    n_s, n_sig = c.initial_state().size, len(c.signal_names)
    assert _check(c, p[:-1]) is not None  # the table / inner params cut short
    assert _check(c, p, n_s=n_s - 1) is not None
    assert _check(c, p, n_sig=n_sig - 1) is not None
    assert _check(c, p[:3]) is not None
    assert _check(c, p, n_s=0, n_sig=0) is not None


def test_an_inner_wrapper_kind_is_refused() -> None:
    c = Shaped(INNER, TABLE)
    p = c.params()
    for kind in (6.0, 7.0, -1.0, 99.0):
        p[SHAPED_PARAMS.index("inner.kind")] = kind
        assert "kind" in _check(c, p)


def test_inner_offsets_relative_to_its_block() -> None:
    """The inner's own stored offsets (its compensator block) are relative to its
    parameters' start: the same inner vector is checked through the wrapper, and a
    compensator offset corrupted inside it is caught there."""
    c = Shaped(INNER, TABLE)
    p = c.params()
    p0 = int(p[SHAPING_INNER.index("p0")])
    assert _control.check(INNER.kind, p[p0:p0 + INNER.params().size],
                          INNER.initial_state().size, len(INNER.signal_names)) is None
    from piezodob.control.pid import PID_PARAMS

    i_cb = PID_PARAMS.index("cb.n_ops")
    p[p0 + i_cb] = 1e6
    assert "compensator" in _check(c, p)


def test_repetitive_rings_and_lengths_checked() -> None:
    c = Repetitive(INNER, 50, gain=0.5, lead=2)
    p = c.params()
    lay = REPETITIVE_PARAMS
    for name, value in (("period", 3.0), ("lu", 10.0), ("le", 10.0), ("e0", 2.0),
                        ("u0", float(p[lay.index("e0")])), ("lead", 49.0), ("m", 40.0),
                        ("Ts", 0.0), ("limit", -1.0), ("gain", float("inf")),
                        ("inner.s0", 3.0)):
        q = p.copy()
        q[lay.index(name)] = value
        assert _check(c, q) is not None, name


@pytest.mark.parametrize("c", _wrappers(), ids=["shaped", "repetitive"])
def test_random_corruptions_never_read_out_of_bounds(c) -> None:
    """400 random corruptions of the head and of the inner controller's head (any slot,
    values from a mix of plausible and absurd ones), with random state and signal sizes:
    refused by the check, or a step that runs (a crash would end the test process)."""
    rng = np.random.default_rng(11)
    p0 = int(c.params()[SHAPING_INNER.index("p0")])
    n_head = p0 + 40
    values = [0.0, 1.0, -1.0, 0.5, 2.0**31, 2.0**53, -(2.0**62), np.nan, np.inf, 1e300]
    n_s0, n_sig0 = c.initial_state().size, len(c.signal_names)
    refused = ran = 0
    for _ in range(400):
        p = c.params()
        for i in rng.choice(n_head, size=rng.integers(1, 4), replace=False):
            p[i] = (float(rng.choice(values)) if rng.random() < 0.5
                    else float(p[i] + rng.integers(-3, 4)))
        n_s = int(n_s0 + rng.integers(-3, 3))
        n_sig = int(n_sig0 + rng.integers(-2, 2))
        if _check(c, p, n_s=max(n_s, 0), n_sig=max(n_sig, 0)) is not None:
            refused += 1
            continue
        s = np.zeros(max(n_s, 0))
        s[:min(n_s, n_s0)] = c.initial_state()[:min(n_s, n_s0)]
        for k in range(3):
            _control.step(c.kind, p, s, k, np.array([1e-6, 1.0, 0.0]), np.zeros((3, 1)),
                          np.full(3, np.nan), np.zeros(1), np.zeros(max(n_sig, 0)))
        ran += 1
    assert refused > 100 and ran > 10


@pytest.mark.parametrize("c", _wrappers(), ids=["shaped", "repetitive"])
def test_a_corrupted_state_position_is_brought_into_range(c) -> None:
    """The row / ring positions are read from the state, which the caller owns: NaN,
    negative, huge or fractional values are taken as 0 (or truncated), never indexed."""
    p = c.params()
    for bad in (np.nan, -5.0, 1e9, -np.inf, 2.5, 2.0**63):
        s = c.initial_state()
        s[:3 if isinstance(c, Repetitive) else 1] = bad
        u = np.zeros(1)
        _control.step(c.kind, p, s, 0, np.array([1e-6, 1.0, 0.0]), np.zeros((3, 1)),
                      np.full(3, np.nan), u, np.zeros(len(c.signal_names)))
        assert np.isfinite(u[0])
