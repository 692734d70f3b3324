"""Studies layer: tuning, Monte Carlo, learning (ILC), the spread language, the result
store and the batch evaluator, over batches of runs of the experiments layer, local or
on Dask distributed.

The public names below are imported on first use (``from piezodob.studies import tune``
loads only what it needs), so that the command line starts fast.  (The batch evaluator
is :func:`piezodob.studies.evaluate.evaluate`: its module has the same name.)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from piezodob.studies.evaluate import Evaluation, TrackingSetup, Variant
    from piezodob.studies.tuning import tune

#: public name -> the module that defines it
_EXPORTS = {
    "Evaluation": "evaluate", "TrackingSetup": "evaluate", "Variant": "evaluate",
    "tune": "tuning",
}

__all__ = ["Evaluation", "TrackingSetup", "Variant", "tune"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'piezodob.studies' has no attribute {name!r}")
    return getattr(importlib.import_module(f"piezodob.studies.{module}"), name)


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
