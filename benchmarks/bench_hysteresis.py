"""Benchmark of the hysteresis layer; prints one JSON object.

Keys
----
pi_updates_per_s
    Classical PI forward evaluation, 1e6 samples x 20 operators, play-operator
    updates per second (median of repeats).  Target: >= 1e8.
pi_reference_updates_per_s, pi_reference_ratio
    The same model evaluated by a plain numpy loop (vectorised over operators,
    one Python iteration per sample) on a shorter slice, and the ratio
    compiled / reference, measured in this run.
inverse_updates_per_s
    The exact inverse over the same signal.
fit_seconds
    Classical identification of 20 operators from 1e5 samples (median).
    Target: < 0.5 s.
fit_asymmetric_seconds
    Modified-PI identification, same data, 20 operators.
compile_seconds
    First-call (JIT or cache load) time of the kernels, reported separately.

Run: ``python benchmarks/bench_hysteresis.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from _timing import median_time
from piezodob.hysteresis import PrandtlIshlinskii, fit_pi, uniform_thresholds


def _reference_pi(model: PrandtlIshlinskii, v: np.ndarray) -> np.ndarray:
    r, w = model.thresholds, model.weights
    z = np.zeros_like(r)
    out = np.empty_like(v)
    for k, vk in enumerate(v):
        z = np.maximum(vk - r, np.minimum(vk + r, z))
        out[k] = model.offset + w @ z
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    args = parser.parse_args()
    n_samples = 100_000 if args.quick else 1_000_000
    repeats = 3 if args.quick else 7
    n_ops = 20

    rng = np.random.default_rng(0)
    # random quasi-static signal with many nested reversals
    v = 50.0 + 60.0 * np.sin(np.cumsum(rng.normal(0.0, 0.01, n_samples)))
    r = uniform_thresholds(v, n_ops)
    w = np.linspace(1.0, 0.1, n_ops) * 1e-6
    model = PrandtlIshlinskii(r, w, offset=1e-6)
    inverse = model.inverse()
    y = model.apply(v)

    t0 = time.perf_counter()
    model.apply(v[:10])
    inverse.apply(y[:10])
    compile_s = time.perf_counter() - t0

    t_fwd = median_time(lambda: model.apply(v), repeats)
    t_inv = median_time(lambda: inverse.apply(y, state=model.inverse_state()), repeats)
    n_ref = 20_000
    t_ref = median_time(lambda: _reference_pi(model, v[:n_ref]), 3)
    np.testing.assert_allclose(_reference_pi(model, v[:n_ref]), y[:n_ref], rtol=1e-12)

    n_fit = 100_000
    x_fit = y[:n_fit] + rng.normal(0.0, 1e-9, n_fit)
    t_fit = median_time(lambda: fit_pi(v[:n_fit], x_fit, n_operators=n_ops), repeats)
    t_fit_asym = median_time(
        lambda: fit_pi(v[:n_fit], x_fit, n_operators=n_ops, model="asymmetric"), 1
    )

    fwd_rate = n_samples * n_ops / t_fwd
    ref_rate = n_ref * n_ops / t_ref
    print(
        json.dumps(
            {
                "n_samples": n_samples,
                "n_operators": n_ops,
                "pi_updates_per_s": fwd_rate,
                "pi_reference_updates_per_s": ref_rate,
                "pi_reference_ratio": fwd_rate / ref_rate,
                "inverse_updates_per_s": n_samples * n_ops / t_inv,
                "fit_seconds": t_fit,
                "fit_asymmetric_seconds": t_fit_asym,
                "compile_seconds": compile_s,
                "targets": {"pi_updates_per_s": 1e8, "fit_seconds": 0.5},
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
