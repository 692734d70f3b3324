"""The multisine reference's evaluation: the C kernel against the numpy closed form it
replaced (prints JSON; nothing is asserted).

Usage::

    python benchmarks/bench_reference.py [--samples N] [--repeats R]

Both evaluate value, velocity and acceleration of ``MultiSine`` at ``N`` tick times
(default 75 000, the Fig. 13 run), one sine (the paper's) and three (the multisine
scenario's); medians of ``R`` interleaved repeats, and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

from piezodob.sim.reference import MultiSine


def _numpy(ref: MultiSine, t: np.ndarray) -> np.ndarray:
    """The closed form as ``MultiSine.evaluate`` computed it before the C kernel."""
    arg = np.outer(t, ref.omegas) + ref.phases
    s, c = np.sin(arg), np.cos(arg)
    out = np.empty((t.size, 3, 1))
    out[:, 0, 0] = ref.offset + s @ ref.amplitudes
    out[:, 1, 0] = c @ (ref.amplitudes * ref.omegas)
    out[:, 2, 0] = -(s @ (ref.amplitudes * ref.omegas**2))
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=75_000)
    p.add_argument("--repeats", type=int, default=21)
    args = p.parse_args(argv)
    t = np.arange(args.samples) * 1e-3
    cases = {"one sine": MultiSine(150e-6, [120e-6], [3.0]),
             "three sines": MultiSine(150e-6, [40e-6, 30e-6, 20e-6], [1.0, 5.0, 10.0])}
    out: dict[str, object] = {"samples": args.samples, "repeats": args.repeats,
                              "load1_before": round(os.getloadavg()[0], 2)}
    for name, ref in cases.items():
        times: dict[str, list[float]] = {"c": [], "numpy": []}
        ref.evaluate(t), _numpy(ref, t)
        for _ in range(args.repeats):
            for key, fn in (("c", ref.evaluate), ("numpy", lambda x, r=ref: _numpy(r, x))):
                t0 = time.perf_counter()
                fn(t)
                times[key].append(time.perf_counter() - t0)
        c, n = statistics.median(times["c"]), statistics.median(times["numpy"])
        out[name] = {"c_ms": round(c * 1e3, 3), "numpy_ms": round(n * 1e3, 3),
                     "speedup": round(n / c, 2)}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
