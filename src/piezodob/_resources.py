"""Memory and time estimates checked before large allocations and long computations.

A run whose arrays would not fit is refused up front with the estimate, instead of
swapping the machine to a halt or being killed half-way.  The limit is a fraction
(:data:`USABLE_FRACTION`) of the memory the operating system reports as available
when the check runs (``MemAvailable`` of ``/proc/meminfo``; elsewhere the physical
memory).
"""

from __future__ import annotations

import math
import os

from piezodob.errors import ResourceError

__all__ = ["UNCHECKED_BYTES", "USABLE_FRACTION", "ResourceError", "available_bytes",
           "check_memory", "check_time", "format_bytes", "format_seconds"]

#: share of the available memory one request may use
USABLE_FRACTION = 0.8
#: requests below this size are not checked: they fit wherever Python runs, and reading
#: the system's figure costs tens of microseconds, more than a short simulation
UNCHECKED_BYTES = 1 << 20


def available_bytes() -> int:
    """Memory available to a new allocation [bytes] (best effort; never 0)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return max(1, int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    try:
        return max(1, os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # no sysconf: do not refuse
        return 1 << 62


def format_bytes(n: float) -> str:
    """``n`` bytes as a short human-readable size (``1.5 GiB``)."""
    if not math.isfinite(n) or n >= 1024.0**6:
        return "more than 1024 PiB"
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover - excluded above


def check_memory(nbytes: float, what: str,
                 hint: str = "shorten the run or raise Ts") -> None:
    """Refuse a request of about ``nbytes`` bytes that will not fit.

    Parameters
    ----------
    nbytes : float
        The estimate.
    what : str
        What needs it, for the message (e.g. ``"simulate: 2e9 ticks with 15 recorded
        channels"``).
    hint : str
        What the user can do, for the message.

    Raises
    ------
    ResourceError
        If ``nbytes`` exceeds :data:`USABLE_FRACTION` of the available memory (requests
        under :data:`UNCHECKED_BYTES` are let through without asking the system).
    """
    if nbytes < UNCHECKED_BYTES:
        return
    avail = available_bytes()
    if nbytes > USABLE_FRACTION * avail:
        raise ResourceError(f"{what} needs about {format_bytes(nbytes)} of memory; "
                            f"{format_bytes(avail)} is available: {hint}")


def format_seconds(t: float) -> str:
    """``t`` seconds as a short human-readable duration (``7.5 min``)."""
    if not math.isfinite(t) or t >= 86400.0 * 365:
        return "more than a year"
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if t >= size:
            return f"{t / size:.3g} {unit}"
    return f"{t:.3g} s"


def check_time(seconds: float, limit: float | None, what: str, hint: str) -> None:
    """Refuse a computation estimated to take more than ``limit`` seconds.

    Parameters
    ----------
    seconds : float
        The estimate (for a machine like the 2-core reference machine).
    limit : float or None
        The most the caller accepts; ``None`` accepts anything.
    what, hint : str
        What it is and what the user can do, for the message.

    Raises
    ------
    ResourceError
        If ``seconds > limit``.
    """
    if limit is not None and seconds > limit:
        raise ResourceError(f"{what} would take about {format_seconds(seconds)} (estimate; "
                            f"the limit is {format_seconds(limit)}): {hint}")
