"""The page's "Live stage" tab: one GCS controller, read through the existing client.

:class:`LiveStage` holds at most one connection (:func:`piezodob.hw.client.connect`,
then :class:`piezodob.hw.axis.Axis`); the browser polls :meth:`LiveStage.state`
through the server and never speaks GCS.  It is read-only (queries only: ``POS?``,
``VOL?``, ``MOV?``, ``SVO?``) unless armed (:meth:`LiveStage.arm`); armed, it does only
what :meth:`LiveStage.move` and :meth:`LiveStage.set_servo` say, a move being checked
against the travel the controller reports (``TMN?``/``TMX?``) before it is sent.  Any
disconnect, asked for or not (a lost link), disarms.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

from piezodob.errors import DeviceError, UsageError
from piezodob.hw.axis import Axis
from piezodob.hw.client import Link, connect

__all__ = ["LiveStage"]


class LiveStage:
    """One controller connection for the live tab (module docstring).

    Parameters
    ----------
    timeout : float, default 2
        Seconds per GCS reply.
    arm_timeout : float, default 5
        Seconds without a :meth:`state` after which the armed stage is disarmed (the
        page polls four times a second).

    Notes
    -----
    Thread-safe: every GCS exchange holds one lock (the server runs requests on a
    thread pool; a GCS link is one conversation).
    """

    def __init__(self, timeout: float = 2.0, arm_timeout: float = 5.0) -> None:
        from piezodob._validation import check_positive

        self._lock = threading.Lock()
        self._timeout = check_positive("timeout", timeout)
        self._arm_timeout = check_positive("arm_timeout", arm_timeout)
        self._seen = 0.0
        self._link: Link | None = None
        self._axis: Axis | None = None
        self._address = ""
        self._identity = ""
        self._armed = False
        self._t0 = 0.0

    @property
    def armed(self) -> bool:
        """Whether commands that move the stage are allowed."""
        return self._armed

    def connect(self, host: str, port: int, axis: str = "1") -> dict[str, Any]:
        """Connect to the controller at ``host:port`` (closing any previous
        connection); disarmed.  Reads the identity and the travel.

        Raises
        ------
        UsageError, DeviceError
            A bad address or axis; an unreachable controller (its message).
        """
        with self._lock:
            self._close()
            link = connect(host, int(port), timeout=self._timeout)
            try:
                ax = Axis(link, axis)
                self._identity = ax.identity()
                ax.travel_limits()
                ax.voltage_limits()
            except BaseException:
                link.close()
                raise
            self._link, self._axis = link, ax
            self._address = f"{host}:{int(port)}"
            self._t0 = time.monotonic()
        return self.state()

    def _close(self) -> None:
        self._armed = False
        if self._link is not None:
            try:
                self._link.close()
            finally:
                self._link, self._axis = None, None

    def disconnect(self) -> dict[str, Any]:
        """Close the connection (if any) and disarm; the state (not connected)."""
        with self._lock:
            self._close()
        return self.state()

    def _require(self) -> Axis:
        if self._axis is None:
            raise UsageError("not connected to a controller (connect first)")
        return self._axis

    def state(self) -> dict[str, Any]:
        """The present readings: ``position_um`` (``POS?``), ``voltage`` (``VOL?``),
        ``servo`` (``SVO?``), ``target_um`` (``MOV?``) and ``error_nm`` (position minus
        target, with the servo on; else ``None``), the travel and voltage limits,
        ``armed``; ``connected: False`` when there is no connection.  A failing link is
        closed (and the stage disarmed) before the error is raised.

        Raises
        ------
        DeviceError
            The controller's error or a lost connection.
        """
        with self._lock:
            if self._axis is None:
                return {"connected": False, "armed": False}
            now = time.monotonic()
            if self._armed and now - self._seen > self._arm_timeout:
                self._armed = False  # a page that stopped polling lost its arming
            self._seen = now
            ax = self._axis
            try:
                x, v, servo = ax.position_um(), ax.voltage(), ax.servo()
                target = ax.target_um() if servo else None
            except (DeviceError, OSError):
                self._close()
                raise
            return {"connected": True, "address": self._address, "identity": self._identity,
                    "t": time.monotonic() - self._t0, "position_um": x, "voltage": v,
                    "servo": servo, "target_um": target,
                    "error_nm": (x - target) * 1e3 if target is not None else None,
                    "travel_um": list(ax.travel or ()), "voltage_limits": list(ax.limits or ()),
                    "armed": self._armed}

    def arm(self, on: bool) -> dict[str, Any]:
        """Allow (``on``) or forbid the commands that move the stage.

        Raises
        ------
        UsageError
            Arming without a connection.
        """
        if not on:  # disarming never waits for a poll in progress
            self._armed = False
            return self.state()
        with self._lock:
            self._require()
            self._seen = time.monotonic()
            self._armed = True
        return self.state()

    def _armed_axis(self, what: str) -> Axis:
        ax = self._require()
        if self._armed and time.monotonic() - self._seen > self._arm_timeout:
            self._armed = False
            raise UsageError(f"{what} refused: disarmed, the page had not polled the stage "
                             f"for {self._arm_timeout:g} s; arm it again")
        if not self._armed:
            raise UsageError(f"{what} refused: the stage is not armed (read-only); arm it "
                             "first")
        return ax

    def move(self, target_um: float) -> dict[str, Any]:
        """Armed only: ``MOV`` to ``target_um``, which must lie within the travel the
        controller reports (the servo must be on: the controller refuses otherwise).

        Raises
        ------
        UsageError
            Not armed, or a target that is not a finite number within the travel.
        DeviceError
            The controller's error.
        """
        with self._lock:
            ax = self._armed_axis("move")
            lo, hi = ax.travel or ax.travel_limits()
            if isinstance(target_um, bool) or not isinstance(target_um, int | float) or not (
                    math.isfinite(target_um) and lo <= target_um <= hi):
                raise UsageError(f"move target {target_um!r} um is outside the travel "
                                 f"[{lo:g}, {hi:g}] um the controller reports")
            ax.move(float(target_um))
        return self.state()

    def set_servo(self, on: bool) -> dict[str, Any]:
        """Armed only: switch the closed loop on (bumpless: the target becomes the
        present position) or off (``SVO``).

        Raises
        ------
        UsageError
            Not armed.
        """
        with self._lock:
            self._armed_axis("servo on" if on else "servo off").set_servo(bool(on))
        return self.state()
