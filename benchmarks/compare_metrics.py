"""Compare two ``metrics.json`` files (e.g. ``piezodob reproduce --quick`` before and
after a change): every number that differs, with its relative difference; prints JSON
(``n_floats``, the floating-point values compared; ``n_different``, ``max_relative``,
the largest differences).

Run: ``python benchmarks/compare_metrics.py A/metrics.json B/metrics.json``.
"""

from __future__ import annotations

import json
import math
import sys
from typing import Any


def _walk(a: Any, b: Any, path: str, out: list[dict[str, Any]]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append({"path": f"{path}/{k}", "only_in": "A" if k in a else "B"})
            else:
                _walk(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (u, v) in enumerate(zip(a, b, strict=True)):
            _walk(u, v, f"{path}[{i}]", out)
    elif isinstance(a, float) and isinstance(b, float):
        if a != b and not (math.isnan(a) and math.isnan(b)):
            rel = abs(a - b) / max(abs(a), abs(b), 1e-300)
            out.append({"path": path, "a": a, "b": b, "relative": rel})
    elif a != b:
        out.append({"path": path, "a": a, "b": b})


def _n_floats(a: Any) -> int:
    """The floating-point values in a parsed JSON document."""
    if isinstance(a, dict):
        return sum(_n_floats(v) for v in a.values())
    if isinstance(a, list):
        return sum(_n_floats(v) for v in a)
    return int(isinstance(a, float))


def main() -> None:
    with open(sys.argv[1], encoding="utf-8") as fa, open(sys.argv[2], encoding="utf-8") as fb:
        a, b = json.load(fa), json.load(fb)
    diffs: list[dict[str, Any]] = []
    _walk(a, b, "", diffs)
    rel = [d["relative"] for d in diffs if "relative" in d]
    worst = sorted(diffs, key=lambda d: -d.get("relative", math.inf))[:10]
    print(json.dumps({"n_floats": _n_floats(a), "n_different": len(diffs),
                      "max_relative": max(rel, default=0.0), "largest": worst}, indent=2))


if __name__ == "__main__":
    main()
