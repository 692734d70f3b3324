"""The hardware workflows: identification (paper Fig. 8) and inverse-hysteresis
feedforward (Figs. 5/7) on a real stage through its controller's wave generator and
data recorder, and a monitor.

No host loop runs at the servo rate: a voltage table is uploaded, played in open loop
by the controller at its servo rate and recorded by its data recorder, then read
back (:class:`~piezodob.hw.axis.Axis`).  Each run is a :func:`~piezodob.hw.axis.driven`
session (limits read and enforced, state restored on any exit), and writes its
outputs as one atomic set (nothing is left half-written on an error).

Table points are about 1 ms apart (``WTR`` rate ``round(1 ms / servo time)``, more
if the table would not fit), linearly interpolated by the controller; the recorder
samples once per table point, in step with it, so recorded voltage ``k`` is table
point ``k`` and recorded position ``k`` the sensor reading in the same servo cycle.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from piezodob.errors import (
    DataError,
    DeviceError,
    DeviceTimeoutError,
    ModelFileError,
    ModelRangeWarning,
    ParameterError,
    UnsafeStateError,
    UsageError,
)
from piezodob.hw.axis import Axis, Session, driven
from piezodob.hw.tables import feedforward_tables, parse_reference, ramp, table_rate
from piezodob.report.csvtext import write_csv
from piezodob.report.figures import stage_feedforward_figure, stage_identification_figure

__all__ = ["HW_LOOPS", "DynamicsOutcome", "FeedforwardOutcome", "IdentifyOutcome",
           "feedforward", "identify", "identify_dynamics", "monitor", "play_table"]

#: Seconds of the ramp from the present voltage to a table's first point.
RAMP_S = 0.5
#: Seconds the identification holds its first voltage before the triangle, so that
#: the creep of the stage's earlier history has mostly settled (dropped from the record).
SETTLE_S = 10.0
#: The largest lag of the stage behind the identification triangle, as a phase of its
#: fundamental [rad], for the run to count as quasi-static (else a warning).
MAX_LAG_PHASE = 0.05
#: The most play operators a fit may have (refused before the run).
MAX_OPERATORS = 500
#: Seconds between progress lines.
PROGRESS_EVERY = 2.0

Progress = Callable[[str], None]


def _quiet(msg: str) -> None:
    pass


def play_table(axis: Axis, session: Session, table: np.ndarray, rate: int, *, what: str,
               dwell: float = 0.0, progress: Progress = _quiet, poll: float = 0.05
               ) -> tuple[float, np.ndarray, np.ndarray]:
    """Play ``table`` [V], one point every ``rate`` servo cycles, once in open loop
    after a ramp from the present voltage and ``dwell`` seconds at its first point, and
    record it; return ``(sample time [s], position [µm], voltage [V])`` of the table's
    points (the ramp's and the dwell's are dropped).  In a closed-loop session
    (``session.closed_loop``) the table is of position targets [µm], the ramp from the
    present target, and the checks against the travel.

    Raises
    ------
    DeviceError
        If the controller reports an error or the record is short.
    """
    dt = rate * session.servo_time
    n_ramp = max(1, round(RAMP_S / dt)) + round(dwell / dt)
    closed = session.closed_loop
    here = axis.target_um if closed else axis.voltage
    start = here()
    lead = ramp(start, float(table[0]), max(1, round(RAMP_S / dt)))
    full = np.concatenate([lead, np.full(n_ramp - lead.size, table[0]), table])
    (axis.check_positions if closed else axis.check_voltages)(full, what)
    axis.upload_wave(full, positions=closed)
    axis.configure_record(rate)
    now = here()
    if abs(now - start) > 1.0:  # the ramp starts where the stage was
        unit = "um" if closed else "V"
        raise UnsafeStateError(f"{what}: the {'target' if closed else 'voltage'} moved "
                               f"from {start:.4g} to {now:.4g} {unit} during the upload; "
                               "nothing played")
    axis.play(rate, cycles=1, interpolation=1)
    total = full.size * dt
    t0 = last = time.monotonic()
    deadline = t0 + 3.0 * total + 30.0  # a controller plays in real time
    while axis.wave_running():
        now = time.monotonic()
        if now > deadline:
            raise DeviceTimeoutError(f"{what}: the wave generator still runs "
                                     f"{now - t0:.0f} s after the start of a "
                                     f"{total:.1f} s table")
        if now - last >= PROGRESS_EVERY:
            n = axis.recorded()
            progress(f"{what}: {min(100.0, 100.0 * n / full.size):.0f} % of {total:.1f} s "
                     f"played ({now - t0:.0f} s)")
            last = now
        time.sleep(poll)
    n = axis.recorded()
    if n < full.size:
        raise DeviceError(f"{what}: the recorder holds {n} points, {full.size} expected")
    dt_rec, pos, vol = axis.read_record(full.size)
    if not math.isclose(dt_rec, dt, rel_tol=1e-6):
        raise DeviceError(f"{what}: the record's sample time is {dt_rec:g} s, "
                          f"{dt:g} s expected")
    return dt, pos[n_ramp:], vol[n_ramp:]


def _csv(path: Path, header: list[str], cols: list[np.ndarray]) -> None:
    write_csv(path, np.column_stack(cols), header)


def _markdown(title: str, rows: list[tuple[str, str]]) -> str:
    return (f"# {title}\n\n| quantity | value |\n|---|---|\n"
            + "".join(f"| {k} | {v} |\n" for k, v in rows))


@dataclass(frozen=True, eq=False)
class IdentifyOutcome:
    """What :func:`identify` measured and fitted (``report`` is ``report.json``)."""

    report: dict[str, Any]
    t: np.ndarray
    v: np.ndarray
    x: np.ndarray
    poor: bool


def identify(axis: Axis, out: str | Path, *, v_range: tuple[float, float] | None = None,
             cycles: int = 10, period: float = 20.0, operators: int = 10,
             model: Literal["classical", "asymmetric"] = "classical",
             invert_x: bool = False, allow_closed_loop: bool = False,
             allow_running: bool = False, accept_poor_fit: bool = False,
             progress: Progress = _quiet) -> IdentifyOutcome:
    """Identify the stage: play the decreasing triangle, record, fit, write
    ``model.json``, ``record.csv`` (``t [s], v [V], x [um]``, readable by
    ``piezodob identify``) and ``report.json``/``report.md`` into ``out``.

    Parameters
    ----------
    axis : Axis
        The axis.
    out : path
        Output directory.
    v_range : (float, float), optional
        Voltage range [V]; by default the controller's limits.
    cycles, period : int, float
        Triangle cycles and their period [s] (20 s: quasi-static for stages whose
        mechanics settle in well under a second).
    operators, model, invert_x
        The fit (:func:`~piezodob.experiments.fitrecord.fit_record`; ``invert_x`` for
        a sensor that reads the other way).
    allow_closed_loop, allow_running : bool
        See :func:`~piezodob.hw.axis.driven`.
    accept_poor_fit : bool
        Write ``model.json`` even for a poor fit (the record and report are always
        written).
    progress : callable
        Progress lines (stderr in the command line).

    Returns
    -------
    IdentifyOutcome

    Raises
    ------
    DataError
        If the record cannot be fitted (``record.csv`` and ``report.json`` are written
        first).
    """
    from piezodob._io import output_set
    from piezodob.experiments.csvdata import VXRecord
    from piezodob.experiments.fitrecord import fit_prediction, fit_record
    from piezodob.experiments.modelio import save_model
    from piezodob.hysteresis import decreasing_triangle

    if cycles < 1 or not (math.isfinite(period) and period > 0):
        raise UsageError(f"cycles must be >= 1 and period > 0, got {cycles}, {period!r}")
    if not 1 <= operators <= MAX_OPERATORS:  # before the run, not after it
        raise UsageError(f"--operators must be within [1, {MAX_OPERATORS}] (10 to 50 are "
                         f"typical), got {operators}")
    with driven(axis, allow_closed_loop=allow_closed_loop,
                allow_running=allow_running) as session:
        lo, hi = v_range if v_range is not None else (session.v_lo, session.v_hi)
        if not session.v_lo <= lo < hi <= session.v_hi:
            raise UsageError(f"--range {lo:g}:{hi:g} V must lie within the controller's "
                             f"limits [{session.v_lo:g}, {session.v_hi:g}] V")
        rate = table_rate(cycles * period + 2 * RAMP_S + SETTLE_S, session.servo_time,
                          axis.max_wave_points())
        dt = rate * session.servo_time
        _, table = decreasing_triangle(lo, hi, cycles, period, dt)
        progress(f"identify: {session.identity}; servo {session.servo_time * 1e6:g} us; "
                 f"triangle {lo:g}..{hi:g} V, {cycles} x {period:g} s, points "
                 f"{dt * 1e3:g} ms apart")
        dt, pos, vol = play_table(axis, session, table, rate, what="identification",
                                  dwell=SETTLE_S, progress=progress)
    t = np.arange(pos.size) * dt
    rec = VXRecord(vol, pos * 1e-6, t, "um", ",", {"t": "t", "v": "v", "x": "x"})
    report: dict[str, Any] = {
        "controller": session.identity, "servo_time_s": session.servo_time,
        "voltage_limits_V": [session.v_lo, session.v_hi], "range_V": [lo, hi],
        "cycles": cycles, "period_s": period, "sample_time_s": dt, "samples": pos.size,
        "model": model, "invert_x": invert_x}
    try:
        progress(f"identify: record of {pos.size} samples played; fitting it (the lag "
                 "search, then the model: tens of seconds on a long record)")
        res = fit_record(rec, operators=operators, model=model, initial_state="estimate",
                         lag="auto", invert_x=invert_x, progress=progress)
    except (DataError, ParameterError) as exc:  # keep the record: it cost a run
        report["fit_error"] = str(exc)
        with output_set(out, {"command": "hw identify"}, prune=True) as stage:
            _csv(stage / "record.csv", ["t [s]", "v [V]", "x [um]"], [t, vol, pos])
            (stage / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        raise DataError(f"the record cannot be fitted: {exc}; the record and the report "
                        f"are in {out}") from None
    poor = bool(res.poor)
    lag_s = res.lag_seconds or 0.0
    # quasi-static: the stage's lag, as a phase of the triangle's fundamental
    phase = 2.0 * math.pi * lag_s / period
    report.update({**res.report(), "poor_fit": res.poor,
                   "model_written": not poor or accept_poor_fit,
                   "lag_phase_rad": phase, "quasi_static": phase <= MAX_LAG_PHASE})
    if phase > MAX_LAG_PHASE:
        warnings.warn(f"the stage lags the triangle by {phase:.3g} rad (lag {lag_s:.3g} s "
                      f"over a {period:g} s period): not quasi-static; a longer --period "
                      "would identify the hysteresis without the dynamics", stacklevel=2)
    x_model = fit_prediction(res.fit, rec.v)
    fig = stage_identification_figure(t, vol, rec.x * (-1 if invert_x else 1), x_model)
    with output_set(out, {"command": "hw identify"}, prune=True) as stage:
        _csv(stage / "record.csv", ["t [s]", "v [V]", "x [um]"], [t, vol, pos])
        if not poor or accept_poor_fit:
            save_model(res.fit.model, stage / "model.json",
                       extra={"source": "piezodob hw identify",
                              "controller": session.identity}, meta=res.meta)
        (stage / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        fig.savefig(stage / "identification.png", format="png", dpi=90)
        rows = [("controller", session.identity), ("range", f"{lo:g} .. {hi:g} V"),
                ("samples", f"{pos.size} at {dt * 1e3:g} ms"),
                ("fit RMS error", f"{res.fit.report.rms_error_pct:.3f} % of range"),
                ("fit max error", f"{res.fit.report.max_error_pct:.3f} % of range"),
                ("lag", f"{res.fit.lag} samples ({phase:.3g} rad of the triangle)"),
                ("poor fit", "; ".join(res.poor) or "no")]
        (stage / "report.md").write_text(_markdown("Identification on the stage", rows)
                                         + "\n![identification](identification.png)\n")
    return IdentifyOutcome(report, t, vol, pos * 1e-6, poor)


@dataclass(frozen=True, eq=False)
class DynamicsOutcome:
    """What :func:`identify_dynamics` measured and fitted (``report`` is
    ``report.json``; ``result`` the :class:`~piezodob.experiments.dynamics_id.
    DynamicsIdentification`)."""

    report: dict[str, Any]
    result: Any
    loop: str


#: the loop names :func:`identify_dynamics` stores (``piezodob hw learn`` reads them)
HW_LOOPS = {"off": "open-loop", "on": "servo"}


def identify_dynamics(axis: Axis, out: str | Path, model_path: str | Path, *,
                      servo: Literal["off", "on"] = "off", excitation: str = "multisine",
                      amplitude_um: float = 5.0, band: tuple[float, float] | None = None,
                      duration: float = 8.0, offset_um: float = 150.0,
                      allow_closed_loop: bool = False, allow_running: bool = False,
                      accept_poor_fit: bool = False, progress: Progress = _quiet
                      ) -> DynamicsOutcome:
    """Identify the stage's loop dynamics: play an excitation and another realisation
    of its spectrum through the wave generator, record, fit
    (:func:`~piezodob.experiments.dynamics_id.identify_dynamics`), write ``model.json``
    (the hysteresis model of ``model_path`` with the loop's dynamics added),
    ``record.csv`` and ``report.json``/``report.md`` into ``out``.

    With the servo off the table is the voltage of the hysteresis inverse of
    ``offset + excitation`` (the loop's input: the compensated command ``x_cmd``; loop
    ``"open-loop"``); with it on, the position targets of the controller's own servo
    (loop ``"servo"``).  A periodic excitation is preceded by its last period (dropped).

    Parameters
    ----------
    axis : Axis
        The axis.
    out : path
        Output directory.
    model_path : path
        The hysteresis model (of ``hw identify``).
    servo : {"off", "on"}
        The loop.
    excitation, amplitude_um, band, duration, offset_um
        The excitation (:func:`~piezodob.experiments.dynamics_id.make_excitation`):
        kind, peak [µm], band [Hz] (default 1 Hz to 0.45 / dt servo off, 0.1 / dt on),
        each record's length [s], operating point [µm].
    allow_closed_loop, allow_running, progress
        As :func:`identify`.
    accept_poor_fit : bool
        Write the dynamics even when flagged as an overfit.

    Returns
    -------
    DynamicsOutcome
    """
    from piezodob._io import output_set
    from piezodob.experiments.dynamics_id import (
        DynamicsRecord,
        default_band,
        identify_record,
        make_excitation,
    )
    from piezodob.experiments.modelio import add_dynamics, load_model

    if servo not in HW_LOOPS:
        raise UsageError(f"--servo must be 'on' or 'off', got {servo!r}")
    for name, v in (("--amplitude", amplitude_um), ("--duration", duration)):
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"{name} must be > 0, got {v!r}")
    loop = HW_LOOPS[servo]
    hyst = load_model(model_path)
    closed = servo == "on"
    with driven(axis, allow_closed_loop=allow_closed_loop or closed,
                allow_running=allow_running, closed_loop=closed) as session:
        rate = table_rate(duration * 1.25 + 2 * RAMP_S + SETTLE_S, session.servo_time,
                          axis.max_wave_points())
        dt = rate * session.servo_time
        lo, hi = band if band is not None else default_band(dt, loop)
        hi = min(hi, 0.5 / dt)
        records = []
        for variant in (0, 1):
            ex = make_excitation(excitation, dt, f_min=lo, f_max=hi, duration=duration,
                                 amplitude=amplitude_um * 1e-6, variant=variant)
            warm = ex.u[ex.u.size - ex.period:] if ex.period else np.zeros(0)
            u = offset_um * 1e-6 + np.concatenate([warm, ex.u])  # the loop's input [m]
            table = u * 1e6 if closed else np.asarray(hyst.inverse().apply(u), float)
            progress(f"identify --dynamics: {session.identity}; {loop}, {excitation} "
                     f"{amplitude_um:g} um over {lo:.3g}..{hi:.3g} Hz, {duration:g} s, "
                     f"points {dt * 1e3:g} ms apart (record {variant + 1} of 2)")
            _, pos, vol = play_table(axis, session, table, rate,
                                     what=f"dynamics record {variant + 1}",
                                     dwell=SETTLE_S if variant == 0 else 1.0,
                                     progress=progress)
            k0 = warm.size
            records.append((DynamicsRecord(u[k0:], pos[k0:] * 1e-6, dt, offset_um * 1e-6,
                                           ex.period, ex.band), vol[k0:]))
    (r1, v1), (r2, v2) = records
    progress("identify --dynamics: records played; fitting the loop's orders")
    try:
        res = identify_record(r1, r2)
    except (DataError, ParameterError) as exc:
        raise DataError(f"the records cannot be fitted: {exc}") from None
    info = {"loop": loop, "source": "piezodob hw identify --dynamics",
            "controller": session.identity, "servo": servo, "excitation": excitation,
            "amplitude_um": amplitude_um, "band_hz": [lo, hi], "offset_um": offset_um,
            "sample_time_s": dt, "samples": int(r1.u.size),
            **{k: v for k, v in res.summary().items() if k != "table"}}
    report = {**info, "table": res.summary()["table"], "model_file": str(model_path),
              "dynamics": res.model.to_dict(),
              "model_written": not res.overfit or accept_poor_fit}
    t = np.arange(r1.u.size) * dt
    with output_set(out, {"command": "hw identify --dynamics"}, prune=True) as stage:
        _csv(stage / "record.csv", ["t [s]", "u [um]", "x [um]", "v [V]", "u2 [um]",
                                    "x2 [um]", "v2 [V]"],
             [t, r1.u * 1e6, r1.y * 1e6, v1, r2.u * 1e6, r2.y * 1e6, v2])
        if report["model_written"]:
            (stage / "model.json").write_bytes(Path(model_path).read_bytes())
            add_dynamics(stage / "model.json", loop, res.model, info)
        (stage / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        g = res.model
        rows = [("controller", session.identity), ("loop", loop),
                ("excitation", f"{excitation}, {amplitude_um:g} um, {lo:.3g}..{hi:.3g} Hz"),
                ("order (n, m), delay", f"{g.order}, {g.delay}"),
                ("DC gain", f"{g.dc_gain:.4g}"),
                ("fit / validation error", f"{res.selected.fit_pct:.3g} % / "
                 f"{res.selected.validation_pct:.3g} % of the output's RMS"),
                ("bound", f"{min(g.bound_rel):.3g} .. {max(g.bound_rel):.3g}"),
                ("warnings", "; ".join(res.warnings) or "none")]
        (stage / "report.md").write_text(_markdown("Loop dynamics on the stage", rows))
    return DynamicsOutcome(report, res, loop)


@dataclass(frozen=True, eq=False)
class FeedforwardOutcome:
    """What :func:`feedforward` measured (``report`` is ``report.json``); positions
    [m], voltages [V], per table point."""

    report: dict[str, Any]
    t: np.ndarray
    x_d: np.ndarray
    x_inverse: np.ndarray
    v_inverse: np.ndarray
    x_linear: np.ndarray
    v_linear: np.ndarray


def _errors(x: np.ndarray, xd: np.ndarray, k0: int) -> dict[str, float]:
    e = (x - xd)[k0:]
    return {"rms_error_um": float(np.sqrt(np.mean(e * e)) * 1e6),
            "max_error_um": float(np.max(np.abs(e)) * 1e6)}


def feedforward(axis: Axis, model_path: str | Path, reference: str, out: str | Path, *,
                cycles: int = 3, allow_closed_loop: bool = False,
                allow_running: bool = False, progress: Progress = _quiet
                ) -> FeedforwardOutcome:
    """Play the model's exact inverse of a reference, and the straight-line drive for
    comparison, in open loop; write ``record.csv``, ``report.json``, ``report.md``.

    The errors are measured after the first period (the first one carries the
    start-up from rest).  The identified lag (in the model file) is led.

    Parameters
    ----------
    axis : Axis
        The axis.
    model_path : path
        A model file of ``piezodob identify`` or ``hw identify``.
    reference : str
        The reference (:mod:`piezodob.hw.tables` language).
    out : path
        Output directory.
    cycles : int, default 3
        Periods played (>= 2).
    allow_closed_loop, allow_running, progress
        As :func:`identify`.

    Returns
    -------
    FeedforwardOutcome
    """
    from piezodob._io import output_set
    from piezodob.experiments.modelio import load_model, load_model_meta

    if cycles < 2:
        raise UsageError(f"--cycles must be >= 2 (the first is the start-up), got {cycles}")
    spec = parse_reference(reference)
    model = load_model(model_path)
    meta = load_model_meta(model_path)  # validated field by field
    lag = float((meta.get("lag") or {}).get("seconds") or 0.0)
    v_range = tuple(meta.get("input_range") or ())
    with driven(axis, allow_closed_loop=allow_closed_loop,
                allow_running=allow_running) as session:
        if len(v_range) != 2:
            v_range = (session.v_lo, session.v_hi)
        tol = 1e-6 * (session.v_hi - session.v_lo)
        if v_range[0] < session.v_lo - tol or v_range[1] > session.v_hi + tol:
            raise ModelFileError(f"{model_path}: key 'input_range': [{v_range[0]:.6g}, "
                                 f"{v_range[1]:.6g}] V reaches beyond the controller's "
                                 f"limits [{session.v_lo:g}, {session.v_hi:g}] V: a model "
                                 "of another stage or amplifier")
        rate = table_rate(cycles * spec.period + 2 * RAMP_S, session.servo_time,
                          axis.max_wave_points())
        dt = rate * session.servo_time
        xd, v_inv, v_lin = feedforward_tables(model, spec, dt, cycles,
                                              (float(v_range[0]), float(v_range[1])), lag)
        for name, v in (("inverse", v_inv), ("linear", v_lin)):
            axis.check_voltages(v, f"the {name} table of {reference!r}")
            if v.min() < v_range[0] - 1e-9 or v.max() > v_range[1] + 1e-9:
                warnings.warn(f"the {name} table spans {v.min():.4g}..{v.max():.4g} V, "
                              f"beyond the model's identified range {v_range[0]:.4g}.."
                              f"{v_range[1]:.4g} V", ModelRangeWarning, stacklevel=2)
        progress(f"feedforward: {reference}, {cycles} periods of {spec.period:g} s, lag "
                 f"{lag * 1e3:.3g} ms led")
        _, x_inv, vr_inv = play_table(axis, session, v_inv, rate, what="inverse feedforward",
                                      progress=progress)
        _, x_lin, vr_lin = play_table(axis, session, v_lin, rate, what="linear drive",
                                      progress=progress)
    k0 = round(spec.period / dt)
    xi, xl = x_inv * 1e-6, x_lin * 1e-6
    inv, lin = _errors(xi, xd, k0), _errors(xl, xd, k0)
    report: dict[str, Any] = {
        "controller": session.identity, "reference": reference, "cycles": cycles,
        "period_s": spec.period, "sample_time_s": dt, "lag_led_s": lag,
        "model": str(model_path), "inverse": inv, "linear": lin,
        "rms_improvement": lin["rms_error_um"] / max(inv["rms_error_um"], 1e-300),
        "reference_peak_to_peak_um": float(np.ptp(xd) * 1e6)}
    t = np.arange(xd.size) * dt
    with output_set(out, {"command": "hw feedforward"}, prune=True) as stage:
        _csv(stage / "record.csv", ["t [s]", "x_d [um]", "x_inverse [um]", "v_inverse [V]",
                                    "x_linear [um]", "v_linear [V]"],
             [t, xd * 1e6, x_inv, vr_inv, x_lin, vr_lin])
        (stage / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        rows = [("controller", session.identity), ("reference", reference),
                ("RMS error, inverse", f"{inv['rms_error_um']:.4g} um"),
                ("max error, inverse", f"{inv['max_error_um']:.4g} um"),
                ("RMS error, linear", f"{lin['rms_error_um']:.4g} um"),
                ("max error, linear", f"{lin['max_error_um']:.4g} um"),
                ("improvement (RMS)", f"{report['rms_improvement']:.3g} x")]
        fig = stage_feedforward_figure(t, xd, xi, xl)
        fig.savefig(stage / "feedforward.png", format="png", dpi=90)
        (stage / "report.md").write_text(_markdown("Inverse feedforward on the stage", rows)
                                         + "\n![feedforward](feedforward.png)\n")
    return FeedforwardOutcome(report, t, xd, xi, vr_inv, xl, vr_lin)


def monitor(axis: Axis, *, rate: float = 20.0, duration: float = 10.0,
            echo: Callable[[str], None] = print) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poll position and voltage ``rate`` times a second for ``duration`` seconds (0:
    until Ctrl-C), echoing ``t [s]  position [um]  voltage [V]`` lines; returns the
    three columns.  Read-only: nothing is sent but queries."""
    if not (math.isfinite(rate) and 0 < rate <= 200):
        raise UsageError(f"--rate must be within (0, 200] Hz, got {rate!r}")
    if not (math.isfinite(duration) and duration >= 0):
        raise UsageError(f"--duration must be >= 0, got {duration!r}")
    ts: list[float] = []
    xs: list[float] = []
    vs: list[float] = []
    echo(f"# {axis.identity()}; servo {'on' if axis.servo() else 'off'}")
    echo("# t [s]  position [um]  voltage [V]")
    t0 = time.monotonic()
    try:
        k = 0
        while duration == 0 or time.monotonic() - t0 < duration:
            x, v = axis.position_um(), axis.voltage()
            t = time.monotonic() - t0
            ts.append(t)
            xs.append(x)
            vs.append(v)
            echo(f"{t:8.3f}  {x:12.5f}  {v:9.4f}")
            k += 1
            time.sleep(max(0.0, t0 + k / rate - time.monotonic()))
    except KeyboardInterrupt:
        pass
    return np.array(ts), np.array(xs), np.array(vs)
