"""The live tuning page, ``piezodob ui``: a local web page over the batch engine and the
GCS client.

:mod:`piezodob.ui.engine` runs a short closed loop and the loop's Bode plot and margins
for the gains the page's sliders give; :mod:`piezodob.ui.live` reads (and, armed, moves)
a controller through :mod:`piezodob.hw.client`; :mod:`piezodob.ui.app` is the Starlette
app behind a per-run token, served by uvicorn on loopback.  The page itself is static
HTML, JavaScript and CSS in ``piezodob/ui/static``, with uPlot bundled (no CDN).
"""

from __future__ import annotations

__all__: list[str] = []
