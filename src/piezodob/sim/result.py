"""``SimulationResult``: the named signals of one run, with export and a plot."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._io import atomic_write
from piezodob.errors import DataError

__all__ = ["SimulationResult"]


@dataclass(eq=False)
class SimulationResult:
    """Signals of a sampled-data run, one row per tick ``k`` (``t_k = k Ts``).

    Position-like signals have shape ``(N,)`` for a single-coordinate plant
    and ``(N, m)`` otherwise.

    Attributes
    ----------
    t : ndarray
        Tick times ``k * Ts`` [s].
    reference : ndarray
        Reference ``x_d(t_k)``.
    x, xdot : ndarray
        True position and velocity at ``t_k``.
    y : ndarray
        Measured (noisy, quantized) position at ``t_k``: what the controller saw.
    u : ndarray
        Controller command at ``t_k`` (before DAC and saturation).
    v : ndarray
        Applied input, held over ``[t_k, t_{k+1})`` (after DAC, saturation and the
        optional one-sample delay).
    actuator_force : ndarray
        Piezo only: ``k X_s`` at ``t_k^+`` (hysteretic force of eq. 26) [N].
    external_force : ndarray
        The external/physical disturbance force at ``t_k`` (``f_ext`` plus the
        reaction of an unmodelled mode; for general plants the ``d(t)`` input).
    signals : dict of ndarray
        What the controller exposes (``signal_names``), per tick.
    params : dict
        Description of the run (plant, controller, sampling, sensor, DAC).
    seed : int
        Seed of the noise generator.
    version : str
        piezodob version that produced it.
    status : str
        ``"ok"`` or ``"diverged"`` (then the arrays stop at the last good tick).
    message : str
        Empty or the divergence message.
    injected_faults : ndarray of int
        Per tick, the code of the measurement fault injected (0 none; see
        :mod:`piezodob.sim.faults`); all zeros when none were scheduled (empty for
        general plants).
    window_metrics : ndarray or None
        Piezo: the in-kernel metric sums, one row per metric window, columns
        :data:`piezodob.sim.piezo.WINDOW_METRICS` (accumulated over every tick,
        whatever was recorded); ``None`` for general plants.

    Channels not kept (``simulate(record=...)``) are empty arrays; with
    ``simulate(decimate=D)`` every array has one row per ``D`` ticks.
    """

    t: np.ndarray
    reference: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    y: np.ndarray
    u: np.ndarray
    v: np.ndarray
    actuator_force: np.ndarray
    external_force: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    version: str = ""
    status: str = "ok"
    message: str = ""
    injected_faults: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    window_metrics: np.ndarray | None = None

    _BASE = ("t", "reference", "x", "xdot", "y", "u", "v", "actuator_force", "external_force")

    @property
    def error(self) -> np.ndarray:
        """True tracking error ``x - x_d``."""
        return self.x - self.reference

    def lumped_disturbance(self, control_force: np.ndarray | None = None) -> np.ndarray:
        """True lumped disturbance ``d`` of the paper's eq. 31 at each tick [N].

        The controller's nominal model is ``m x'' + c x' + k x = u - d``; the truth is
        ``m x'' + c x' + k x = k X_s - f_ext`` (same ``m, c, k``), so

            ``d = u - k X_s + f_ext``

        collects the hysteresis-compensation error, creep, the external force and the
        reaction of an unmodelled mode, exactly as a disturbance observer should see it.

        Parameters
        ----------
        control_force : array_like, optional
            The controller's force ``u`` per tick [N]; default the controller's
            ``"u_force"`` signal.

        Raises
        ------
        DataError
            If no force is given and the controller exposes no ``"u_force"``, or the
            length differs from the run's.
        """
        if control_force is None:
            if "u_force" not in self.signals:
                raise DataError(
                    "lumped_disturbance needs the controller's force: pass control_force "
                    f"or use a controller exposing 'u_force' (signals: {sorted(self.signals)})"
                )
            control_force = self.signals["u_force"]
        u = np.asarray(control_force, dtype=np.float64)
        if u.shape != self.actuator_force.shape:
            raise DataError(
                f"control_force must have shape {self.actuator_force.shape}, got {u.shape}"
            )
        return u - self.actuator_force + self.external_force

    def truncated(self, n: int) -> SimulationResult:
        """The first ``n`` ticks (used to keep the partial result of a diverged run)."""
        kw = {name: getattr(self, name)[:n] for name in self._BASE}
        return SimulationResult(
            **kw, signals={k: v[:n] for k, v in self.signals.items()}, params=self.params,
            seed=self.seed, version=self.version, status=self.status, message=self.message,
            injected_faults=self.injected_faults[:n], window_metrics=self.window_metrics,
        )

    def columns(self) -> dict[str, np.ndarray]:
        """Every signal as a flat column (``name`` or ``name[i]`` for coordinates)."""
        cols: dict[str, np.ndarray] = {}
        items = [(n, getattr(self, n)) for n in self._BASE] + list(self.signals.items())
        for name, a in items:
            if a.ndim == 1:
                cols[name] = a
            else:
                for i in range(a.shape[1]):
                    cols[f"{name}[{i}]"] = a[:, i]
        return cols

    def _meta(self) -> dict[str, Any]:
        return {"params": self.params, "seed": self.seed, "version": self.version,
                "status": self.status, "message": self.message}

    def to_npz(self, path: str | Path) -> Path:
        """Write every signal and the metadata (as JSON) to ``path`` atomically."""
        cols = self.columns()
        meta = np.array(json.dumps(self._meta(), default=str))

        def write(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                np.savez(fh, __meta__=meta, **cols)  # type: ignore[arg-type]

        return atomic_write(path, write)

    def to_csv(self, path: str | Path) -> Path:
        """Write every signal as CSV columns to ``path`` atomically (metadata in a
        leading ``#`` comment line)."""
        cols = self.columns()
        names = list(cols)
        data = np.column_stack([cols[n] for n in names]) if names else np.empty((0, 0))

        def write(tmp: str) -> None:
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write("# " + json.dumps(self._meta(), default=str) + "\n")
                np.savetxt(fh, data, delimiter=",", header=",".join(names), comments="",
                           fmt="%.17g")

        return atomic_write(path, write)

    def plot(self, *, scale: float = 1e6, unit: str = "µm"):
        """Figure with position and reference, tracking error and applied input.

        Returns the :class:`matplotlib.figure.Figure` (positions shown in ``unit``,
        metres times ``scale``).
        """
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8, 7), layout="constrained")
        ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
        ax1.plot(self.t, self.reference * scale, "k--", lw=1, label="reference")
        ax1.plot(self.t, self.x * scale, lw=1, label="position")
        ax1.set_ylabel(f"position [{unit}]")
        ax1.legend(loc="best")
        ax2.plot(self.t, self.error * scale, lw=1)
        ax2.set_ylabel(f"error [{unit}]")
        ax3.step(self.t, self.v, where="post", lw=1)
        ax3.set_ylabel("input")
        ax3.set_xlabel("time [s]")
        for ax in (ax1, ax2, ax3):
            ax.grid(True, alpha=0.3)
        return fig
