"""Settings of the whole test session."""

from __future__ import annotations

import signal


def pytest_configure() -> None:
    """Deliver SIGINT to the processes the tests start, however the suite was started.

    Several tests send SIGINT to a child (``reproduce``, ``sim-controller``) and check
    that it stops cleanly.  A suite started in the background by a non-interactive
    shell (``.ci/run &``) inherits SIGINT *ignored*, its children inherit that, and
    Python does not install its Ctrl-C handler in a process that starts with SIGINT
    ignored: those children would never see the signal.  Python's own handler here is
    reset to the default in every child at ``exec``.
    """
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
