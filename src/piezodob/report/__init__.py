"""Report layer: figures (matplotlib, headless) and the self-contained HTML report.

``piezodob reproduce`` is :func:`piezodob.report.reproduce.reproduce` (its module has
the same name, so it is not re-exported here); its ``report.html`` judges the paper's
claims on the run's metrics (:mod:`piezodob.report.narrative`) and takes extra sections
(:class:`piezodob.report.html.ReportSection`, ``render_report(..., extra=[...])``).  The
figure functions are imported on first use, so that importing the package does not load
matplotlib.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from piezodob.report.figures import comparison_figure, identification_figure, tracking_figure
    from piezodob.report.html import render_report

_EXPORTS = {"comparison_figure": "figures", "identification_figure": "figures",
            "tracking_figure": "figures", "render_report": "html"}

__all__ = ["comparison_figure", "identification_figure", "render_report", "tracking_figure"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'piezodob.report' has no attribute {name!r}")
    return getattr(importlib.import_module(f"piezodob.report.{module}"), name)
