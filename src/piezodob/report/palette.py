"""One fixed colour per controller, for every figure and page of piezodob.

A built-in controller keeps its colour in every figure (the reproduce report, the tune,
learning and Monte Carlo reports, the loop analysis, the live page): the ten built-ins
take the ten colours of matplotlib's ``tab10`` cycle, paired so that a full-order design
and its reduced-order sibling are told apart at a glance.  Any other name (a user's own
controller) gets a colour of ``tab20``'s lighter half chosen from the name itself, so it
too is the same in every figure of a run and across runs.
"""

from __future__ import annotations

import zlib

__all__ = ["BUILT_IN", "EXTRA", "color_of"]

#: the built-in controllers' colours (hex), one each, no two alike
BUILT_IN: dict[str, str] = {
    "ff": "#7f7f7f",         # grey: the feedforward alone, the reference line of a chart
    "pid-ff": "#9467bd",     # purple
    "smc": "#1f77b4",        # blue
    "dob-smc": "#ff7f0e",    # orange
    "mdob-smc": "#d62728",   # red
    "adrc-ff": "#2ca02c",    # green
    "adrc1-ff": "#bcbd22",   # olive
    "smc1": "#17becf",       # cyan
    "dob-smc1": "#8c564b",   # brown
    "mdob-smc1": "#e377c2",  # pink
}

#: colours for names that are not built in (tab20's lighter shades)
EXTRA: tuple[str, ...] = ("#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5",
                          "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5")


def color_of(name: str) -> str:
    """The colour of controller ``name`` (a hex string ``#rrggbb``).

    Parameters
    ----------
    name : str
        A controller's name as the scenarios and the command line spell it.

    Returns
    -------
    str
        Its entry of :data:`BUILT_IN`, else an entry of :data:`EXTRA` chosen by the
        name's CRC-32 (stable across runs and machines).
    """
    if name in BUILT_IN:
        return BUILT_IN[name]
    return EXTRA[zlib.crc32(name.encode("utf-8")) % len(EXTRA)]
