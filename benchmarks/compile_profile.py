"""Where the cold compile of ``piezodob reproduce --quick`` goes (issue 9).  Prints one
JSON object.

Runs ``reproduce --quick --workers 1`` in a subprocess with a fresh, empty
``NUMBA_CACHE_DIR`` and numba's compile events recorded; reports the run's wall time
and, per compiled function, the seconds spent compiling it.  A function compiled
inside another (a controller step inlined into a loop) counts in both: the loop's
figure includes its callees'.

Run: ``python benchmarks/compile_profile.py [--top N]``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import collections, json, sys, time
from numba.core import event
t0 = time.perf_counter()
with event.install_recorder("numba:compile") as rec:
    from piezodob.cli import main
    rc = main(["--quiet", "reproduce", "--quick", "--workers", "1", "--out", sys.argv[1]])
wall = time.perf_counter() - t0
starts, total = {}, collections.Counter()
for ts, ev in rec.buffer:
    f = ev.data["dispatcher"].py_func
    name = f"{f.__module__}.{f.__qualname__}"
    key = (name, str(ev.data.get("args")))
    if ev.is_start:
        starts[key] = ts
    else:
        total[name] += ts - starts.pop(key, ts)
print(json.dumps({"rc": rc, "wall_seconds": wall,
                  "compile_seconds": dict(total.most_common())}))
"""


def main() -> None:
    top = int(sys.argv[sys.argv.index("--top") + 1]) if "--top" in sys.argv else 15
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "NUMBA_CACHE_DIR": os.path.join(tmp, "cache")}
        out = subprocess.run([sys.executable, "-c", CHILD, os.path.join(tmp, "out")],
                             env=env, capture_output=True, text=True, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    comp = res["compile_seconds"]
    print(json.dumps({"wall_seconds": round(res["wall_seconds"], 2),
                      "compile_seconds_top": {k: round(v, 2)
                                              for k, v in list(comp.items())[:top]}},
                     indent=2))


if __name__ == "__main__":
    main()
