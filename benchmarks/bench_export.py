"""Step cost of every exported C controller next to the engine's (the same C law inside
:func:`piezodob._c._control.step_loop`), and the code size of the float object
(issue 14).  Prints one JSON object.

For each built-in controller: the C step (``-O2``, double and float) timed by a native
driver over ``N`` ticks of stimuli (a sine with noise), in ns per step (median of 3);
the engine's step timed in ``step_loop`` (its synthetic measurement, the reference
held); ``size`` of the float object file (text + data).  Target: under 1 us per step here.

Run: ``python benchmarks/bench_export.py [--quick]``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from piezodob._c._control import step_loop
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.export import EXPORTED, c_sources
from piezodob.export.sil import STRICT_FLAGS, c_compiler

DRIVER = r"""
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdio.h>
#include <time.h>
#include "piezodob_ctrl.h"
int main(int argc, char **argv)
{
    long n = 0, k;
    struct timespec a, b;
    pzd_state_t s;
    PZD_REAL acc = 0;
    double best = 1e30;
    int rep;
    if (argc > 1) { sscanf(argv[1], "%ld", &n); }
    for (rep = 0; rep < 3; ++rep) {
        pzd_init(&s, &PZD_PARAMS);
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (k = 0; k < n; ++k) { /* the stimuli in double, cast once (-Wconversion) */
            double t = 1e-3 * (double)k;
            PZD_REAL r = (PZD_REAL)(60e-6 + 40e-6 * sin(3 * t));
            PZD_REAL y = (PZD_REAL)((double)r + 1e-9 * sin(0.7 * (double)k));
            acc += pzd_step(&s, &PZD_PARAMS, y, 1, r, (PZD_REAL)(120e-6 * cos(3 * t)),
                            (PZD_REAL)(-360e-6 * sin(3 * t)));
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        {
            double ns = ((double)(b.tv_sec - a.tv_sec) * 1e9
                         + (double)(b.tv_nsec - a.tv_nsec)) / (double)n;
            if (ns < best) { best = ns; }
        }
    }
    printf("%.6g %.17g\n", best, (double)acc);
    return 0;
}
"""


def main() -> None:
    n = 20_000 if "--quick" in sys.argv else 1_000_000
    cc = c_compiler()
    if cc is None:
        print(json.dumps({"error": "no C compiler"}))
        return
    size = shutil.which("size")
    out: dict[str, dict[str, float | int | None]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in EXPORTED:
            ctrl = build_controller(name, probe_model())
            d = Path(tmp) / name
            d.mkdir()
            for fname, text in c_sources(ctrl, name).items():
                (d / fname).parent.mkdir(parents=True, exist_ok=True)
                (d / fname).write_text(text)
            (d / "drive.c").write_text(DRIVER)
            row: dict[str, float | int | None] = {}
            for real in ("double", "float"):
                exe = d / f"drive_{real}"
                subprocess.run([cc, *STRICT_FLAGS, "-O2", f"-DPZD_REAL={real}", "-o", str(exe),
                                str(d / "drive.c"), str(d / "piezodob_ctrl.c"), "-lm"],
                               check=True, capture_output=True)
                res = subprocess.run([str(exe), str(n)], check=True, capture_output=True,
                                     text=True)
                row[f"c_{real}_ns_per_step"] = float(res.stdout.split()[0])
            subprocess.run([cc, *STRICT_FLAGS, "-O2", "-DPZD_REAL=float", "-c",
                            str(d / "piezodob_ctrl.c"), "-o", str(d / "ctrl.o")], check=True)
            if size:
                text = subprocess.run([size, str(d / "ctrl.o")], capture_output=True,
                                      text=True, check=True).stdout.splitlines()[1].split()
                row["float_object_text_bytes"] = int(text[0])
                row["float_object_data_bytes"] = int(text[1])
            p, kind = ctrl.params(), int(ctrl.kind)
            ref, u, sig = np.array([60e-6, 0.0, 0.0]), np.zeros(1), np.zeros(8)
            best = 1e30
            for _ in range(3):
                s = ctrl.initial_state()
                t0 = time.perf_counter()
                step_loop(kind, p, s, n, ref, 40e-6, u, sig)
                best = min(best, (time.perf_counter() - t0) / n * 1e9)
            row["engine_ns_per_step"] = best
            out[name] = row
    print(json.dumps({"n_steps": n, "controllers": out}, indent=2))


if __name__ == "__main__":
    main()
