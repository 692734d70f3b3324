"""Settings of the whole test session."""

from __future__ import annotations

import os
import signal
import tempfile


def pytest_configure() -> None:
    """Deliver SIGINT to the processes the tests start, however the suite was started;
    keep the identified-model cache in a fresh folder.

    Several tests send SIGINT to a child (``reproduce``, ``sim-controller``) and check
    that it stops cleanly.  A suite started in the background by a non-interactive
    shell (``.ci/run &``) inherits SIGINT *ignored*, its children inherit that, and
    Python does not install its Ctrl-C handler in a process that starts with SIGINT
    ignored: those children would never see the signal.  Python's own handler here is
    reset to the default in every child at ``exec``.
    """
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    # the identified-model cache of the session (and of the commands it starts) in a
    # fresh folder, not the user's ~/.cache/piezodob: a test neither reads a model an
    # earlier run left nor leaves one behind (tests of the cache set their own folder)
    os.environ["PIEZODOB_CACHE_DIR"] = tempfile.mkdtemp(prefix="piezodob-cache-")
