"""The shipped tuned gains transfer: on every built-in tracking scenario, no controller's
``--gains tuned`` run is worse than its defaults (issue 26, item 5).

The rule (the same as ``benchmarks/tune_shipped.py``, which made the file): on the
scenario's quick run and its own noise seed, ``tuned <= defaults (1 + tol)`` for the
RMS error, where ``tol`` is twice the relative seed-to-seed standard deviation of the
defaults' RMS error over ``SEEDS`` noise seeds, at least 1 %.  Why that tolerance: both
runs share the seed, so what separates them is the gains, but a gain change also moves
which noise samples land where in the error; a difference inside two seed-to-seed
standard deviations is not distinguishable from the noise on one seed.

How the test stays fast and as strict: ``tol`` is never below :data:`TOL_MIN`, so a
tuned run within ``1 + TOL_MIN`` of the defaults passes the rule whatever the spread;
only a pair outside it pays for the ``SEEDS`` runs of the defaults' spread (the full
rule).  A controller whose table is empty ships its defaults: nothing to compare (the
table test below checks every controller has one, and ``test_empty_table_is_defaults``
that an empty table changes no gain).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from piezodob.experiments.config import builtin_names, load_scenario
from piezodob.experiments.gains import gain_specs
from piezodob.experiments.registry import CONTROLLERS
from piezodob.studies.evaluate import TrackingSetup, evaluate
from piezodob.studies.tuning import shipped_gains

SEEDS = 8
TOL_MIN = 0.01
SCENARIOS = [n for n in builtin_names() if load_scenario(n).kind == "tracking"]
TUNED = [c for c in CONTROLLERS if gain_specs(c)]


@cache
def _setup(name: str) -> TrackingSetup:
    return TrackingSetup.from_scenario(load_scenario(name), quick=True)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_tuned_no_worse_than_defaults(scenario: str) -> None:
    setup = _setup(scenario)
    tables = shipped_gains()
    seed0 = int(setup.bench.seed)
    worse = []
    for c in TUNED:
        g = tables[c]
        if not g:  # an empty table: the defaults themselves
            continue
        ev = evaluate(setup, c, [{}, g], seeds=[seed0, seed0])
        assert not np.asarray(ev.diverged).any(), c
        d, t = (float(x) for x in ev.rms_error)
        assert np.isfinite(d) and np.isfinite(t), c
        if t <= d * (1 + TOL_MIN):  # within the smallest tolerance: passes the rule
            continue
        seeds = [seed0, *range(seed0 + 1, seed0 + SEEDS)]
        spread = np.asarray(evaluate(setup, c, [{}] * SEEDS, seeds=seeds).rms_error)
        tol = max(TOL_MIN, 2.0 * float(np.std(spread, ddof=1) / np.mean(spread)))
        if t > d * (1 + tol):
            worse.append(f"{c}: {d * 1e6:.4g} -> {t * 1e6:.4g} µm (tol {tol:.1%})")
    assert not worse, f"{scenario}: tuned worse than the defaults: {'; '.join(worse)}"


def test_every_controller_has_a_table() -> None:
    assert set(TUNED) <= set(shipped_gains())


def test_empty_table_is_defaults() -> None:
    # an empty table changes no gain: the controller runs its defaults
    setup, tables = _setup("sine"), shipped_gains()
    for c in TUNED:
        if not tables[c]:
            assert setup.gains(c, tables[c]) == setup.gains(c), c
