"""Memory and time estimates checked before large allocations and long computations.

A run whose arrays would not fit is refused up front with the estimate, instead of
swapping the machine to a halt or being killed half-way (or failing with a
``MemoryError`` after minutes).  The limit is a fraction (:data:`USABLE_FRACTION`) of
the memory available to this process when the check runs: the least of the machine's
(``MemAvailable`` of ``/proc/meminfo``; elsewhere the physical memory), the room left
under the process's own limits (``RLIMIT_AS`` minus its address space, ``RLIMIT_DATA``
minus its data segment: ``ulimit -v``, ``ulimit -d``) and the room left in its control
group (``memory.max`` minus ``memory.current``, cgroup v2; ``memory.limit_in_bytes``
minus ``memory.usage_in_bytes``, v1: a container's or a systemd unit's limit).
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


_UNBOUNDED = 1 << 62


def _read(path: str) -> bytes:
    """The first 8 KiB of a small system file (empty if unreadable): ``os.read``, a
    few times cheaper than a Python file object."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return b""
    try:
        return os.read(fd, 8192)
    except OSError:
        return b""
    finally:
        os.close(fd)


def _field_kib(text: bytes, key: bytes) -> int | None:
    """``key  N kB`` of a ``/proc`` file, in bytes (None if absent)."""
    for line in text.split(b"\n"):
        if line.startswith(key):
            try:
                return int(line.split()[1]) * 1024
            except (ValueError, IndexError):
                return None
    return None


def _machine_bytes() -> int:
    """The machine's available memory [bytes] (``MemAvailable``; else the physical
    memory; else unbounded)."""
    avail = _field_kib(_read("/proc/meminfo"), b"MemAvailable:")
    if avail is not None:
        return avail
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # no sysconf: do not refuse
        return _UNBOUNDED


#: what ``/proc/self/status`` reports for each limit: RLIMIT_AS bounds the address
#: space (VmSize), RLIMIT_DATA the private writable memory (VmData, Linux >= 4.7)
_RLIMITS = (("RLIMIT_AS", b"VmSize:"), ("RLIMIT_DATA", b"VmData:"))


def _rlimit_bytes() -> int:
    """Room left under the process's own memory limits [bytes] (unbounded if none)."""
    try:
        import resource
    except ImportError:  # not POSIX
        return _UNBOUNDED
    room = _UNBOUNDED
    status = b""
    for name, key in _RLIMITS:
        try:
            soft = resource.getrlimit(getattr(resource, name))[0]
        except (AttributeError, OSError, ValueError):
            continue
        if soft == resource.RLIM_INFINITY or soft < 0:
            continue
        status = status or _read("/proc/self/status")
        room = min(room, soft - (_field_kib(status, key) or 0))
    return room


def _read_int(path: str) -> int | None:
    try:
        return int(_read(path))
    except ValueError:  # "max" (no limit), or unreadable
        return None


def _cgroup_bytes(root: str = "/sys/fs/cgroup") -> int:
    """Room left in the process's memory control group [bytes] (unbounded if none).

    The group's directory is the path ``/proc/self/cgroup`` gives under the
    hierarchy's mount (``root`` for v2, ``root/memory`` for v1), or the mount itself
    when that path is not there (inside a cgroup namespace the mount is the group)."""
    room = _UNBOUNDED
    for line in _read("/proc/self/cgroup").decode("ascii", "replace").splitlines():
        hid, _, rest = line.partition(":")
        ctrl, _, path = rest.partition(":")
        if hid == "0" and ctrl == "":
            mount, limit, usage = root, "memory.max", "memory.current"
        elif "memory" in ctrl.split(","):
            mount = os.path.join(root, "memory")
            limit, usage = "memory.limit_in_bytes", "memory.usage_in_bytes"
        else:
            continue
        base = os.path.join(mount, path.lstrip("/")).rstrip("/")
        lim = _read_int(f"{base}/{limit}")
        if lim is None and base != mount:
            base = mount
            lim = _read_int(f"{base}/{limit}")
        if lim is None or lim >= _UNBOUNDED:  # none, or v1's "unlimited" (2**63 - page)
            continue
        room = min(room, lim - (_read_int(f"{base}/{usage}") or 0))
    return room


def available_bytes() -> int:
    """Memory available to a new allocation of this process [bytes] (best effort;
    never 0): the least of the machine's available memory and the room left under the
    process's limits (module docstring)."""
    return max(1, min(_machine_bytes(), _rlimit_bytes(), _cgroup_bytes()))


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
