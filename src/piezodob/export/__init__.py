"""Export layer: controllers that leave Python (C99 libraries made of the engine's own C
sources, :mod:`piezodob.export.csource`).  Above ``experiments`` (it builds controllers by name
with their models and gains)."""

from piezodob.export.cexport import EXPORTED, c_sources, export_c

__all__ = ["EXPORTED", "c_sources", "export_c"]
