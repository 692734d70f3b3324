"""Export layer: controllers that leave Python (C99 libraries verified back to back
against the compiled kernels).  Above ``experiments`` (it builds controllers by name
with their models and gains)."""

from piezodob.export.cexport import EXPORTED, c_sources, export_c

__all__ = ["EXPORTED", "c_sources", "export_c"]
