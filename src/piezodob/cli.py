"""The ``piezodob`` command: parses, calls experiments/report, prints.

Exit codes: 0 success, 2 bad input or usage (one line on stderr, no traceback unless
``--debug``), 1 internal error.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import signal
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Sequence
from functools import wraps
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, TypeVar

from piezodob.errors import (
    DataError,
    ModelRangeWarning,
    ParameterError,
    PiezodobError,
    UsageError,
)

if TYPE_CHECKING:
    from piezodob.studies.montecarlo import MonteCarloStudy

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse exits 2 itself; keep one line
        raise UsageError(f"{self.prog}: {message}")


class _Progress:
    """Progress on stderr: on a terminal a one-line display rewritten in place; else
    (a log, a pipe) a whole line at most every ``interval`` seconds (the first once
    ``interval`` has passed: a command that ends sooner writes none), so that a long
    command writing to a log is not silent.

    A heartbeat thread, started by the first message, repeats the latest one with the
    clock moved on (every ``tick`` seconds on a terminal, every ``interval`` in a log)
    while a single step runs longer than that: a fit, an identification or the worker
    start-up of a study calls no callback while it runs, and its silence would
    otherwise read as a hang.  A thread rather than intermediate calls: the long steps
    are inside numpy, scipy and the C engine, where no callback reaches.  :meth:`done`
    stops it and clears the line; call it before printing any result.
    """

    #: seconds between two lines when stderr is not a terminal
    INTERVAL = 5.0
    #: seconds between two refreshes of the terminal line while nothing new is said
    TICK = 1.0

    def __init__(self, enabled: bool, interval: float = INTERVAL, *,
                 stream: Any = None, tick: float = TICK) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(self.stream.isatty())
        self.enabled = enabled
        self.interval = interval
        self.tick = tick
        self.t0 = time.monotonic()
        self.last = self.t0
        self.msg: str | None = None
        self.shown = False  # a terminal line is on screen
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._beat: threading.Thread | None = None

    def __call__(self, msg: str) -> None:
        if not self.enabled:
            return
        with self._lock:
            self.msg = msg
            self._write(time.monotonic())
        if self._beat is None:
            self._stop.clear()
            self._beat = threading.Thread(target=self._heartbeat, daemon=True,
                                          name="piezodob-progress")
            self._beat.start()

    def _write(self, now: float, gap: float | None = None) -> None:
        """Show ``self.msg`` (under the lock); in a log only ``gap`` (default
        ``interval``) seconds after the last line."""
        if self.tty:
            self.stream.write(f"\r[{now - self.t0:6.1f} s] {self.msg:<60}")
            self.shown = True
        elif now - self.last >= (self.interval if gap is None else gap):
            self.last = now
            self.stream.write(f"[{now - self.t0:6.1f} s] {self.msg}\n")
        else:
            return
        self.stream.flush()

    def _heartbeat(self) -> None:
        wait = self.tick if self.tty else max(0.05, min(self.tick, self.interval / 10))
        while not self._stop.wait(wait):
            with self._lock:
                if self.msg is not None and not self._stop.is_set():
                    self._write(time.monotonic(), max(self.interval, self.tick))

    def interject(self, line: str) -> None:
        """Write a whole ``line`` (a warning) on stderr, the progress line cleared
        first on a terminal (the heartbeat redraws it)."""
        with self._lock:
            if self.enabled and self.tty and self.shown:
                self.stream.write("\r" + " " * 72 + "\r")
                self.shown = False
            self.stream.write(line + "\n")
            self.stream.flush()

    def done(self) -> None:
        """Stop the heartbeat and clear the terminal line (idempotent)."""
        beat, self._beat = self._beat, None
        if beat is not None:
            self._stop.set()
            beat.join()
        with self._lock:
            self.msg = None
            if self.enabled and self.tty and self.shown:
                self.stream.write("\r" + " " * 72 + "\r")
                self.stream.flush()
            self.shown = False


_Handler = TypeVar("_Handler", bound=Callable[..., int])


def _interrupt_once(signum: int, frame: Any) -> None:
    """SIGINT's handler for a command started with SIGINT ignored: the first one stops
    the command (KeyboardInterrupt), later ones are ignored again while it cleans up (a
    second Ctrl-C inside the cleanup would otherwise escape as a raw interrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def _interruptible(handler: _Handler) -> _Handler:
    """A long command (tune, montecarlo, reproduce, identify, simulate) takes Ctrl-C
    (SIGINT) even when it was started with SIGINT ignored, as a non-interactive shell
    starts its background jobs (``piezodob tune ... &`` in a script, then ``kill -INT``):
    Python keeps an inherited SIG_IGN, and the command would run to its end.  SIGINT
    then stops it like SIGTERM does (exit 130; its outputs keep their last complete
    set).  Main thread only (the signal module's rule)."""
    @wraps(handler)
    def run(*args: Any, **kwargs: Any) -> int:
        if (threading.current_thread() is not threading.main_thread()
                or signal.getsignal(signal.SIGINT) is not signal.SIG_IGN):
            return handler(*args, **kwargs)
        old = signal.signal(signal.SIGINT, _interrupt_once)
        try:
            return handler(*args, **kwargs)
        finally:
            signal.signal(signal.SIGINT, old)
    return run  # type: ignore[return-value]


def _version() -> str:
    import piezodob

    return piezodob.__version__


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="piezodob", description="Precision motion control of piezo "
                "micropositioners: reproduce the reference paper's experiments.")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.add_argument("--strict", action="store_true",
                   help="a model used beyond its identified range is an error, not a warning")
    p.add_argument("--quiet", action="store_true",
                   help="no progress on stderr (a line rewritten in place on a terminal, "
                   "else a line every 5 s)")
    p.add_argument("--version", action="version", version=f"piezodob {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("reproduce", help="run every scenario; write metrics, traces, "
                       "figures and an HTML report")
    r.add_argument("--out", default="piezodob-out", help="output directory "
                   "(default ./piezodob-out)")
    r.add_argument("--quick", action="store_true", help="shortened runs (CI, first tries)")
    r.add_argument("--workers", type=int, default=None, metavar="N",
                   help="threads for the simulations (default: the number of CPUs; "
                   "1: serial); the outputs are the same for any number")
    _add_tune_parser(sub)
    _add_learn_parser(sub)
    s = sub.add_parser("simulate", help="run one scenario (built-in name or TOML file)")
    s.add_argument("scenario", metavar="NAME_OR_FILE")
    s.add_argument("--controller", action="append", help="controller to run "
                   "(repeatable; default: the scenario's list)")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. force.magnitude_n=5")
    _add_gains_argument(s)
    s.add_argument("--out", help="write metrics.json and traces CSV here")
    s.add_argument("--plot", action="store_true", help="also write the standard figures "
                   "(tracking.png, error_nm.png, voltage.png) into --out (default "
                   "./piezodob-simulate when --out is not given)")
    s.add_argument("--quick", action="store_true", help="shortened run")
    s.add_argument("--json", action="store_true", help="print metrics as JSON")
    s.add_argument("--feedforward", metavar="inverse-dynamics|FILE",
                   help="shape every controller's reference: by the stable inverse of its "
                   "loop's dynamics, identified on the bench (inverse-dynamics; with --out "
                   "each table is written as feedforward-<controller>.json), or by a "
                   "feedforward table file (e.g. written by piezodob learn); metrics stay "
                   "against the target")
    _add_sample_options(s)
    i = sub.add_parser("identify", help="identify a PI model from a measured record (CSV: "
                       "columns v, x, optionally t); with --dynamics, a loop's linear "
                       "dynamics on a scenario's simulated bench")
    i.add_argument("data", metavar="DATA.csv", help="the record (with --dynamics: a "
                   "scenario, built-in or a .toml file)")
    i.add_argument("--operators", type=int, default=10, help="play operators (default 10)")
    i.add_argument("--model", choices=("classical", "asymmetric"), default="classical")
    i.add_argument("--out", help="write the model as JSON here")
    i.add_argument("--json", action="store_true", help="print the report as JSON")
    i.add_argument("--columns", metavar="v=COL,x=COL[,t=COL]",
                   help="the columns to read: header names or 1-based indices")
    i.add_argument("--x-unit", choices=("m", "mm", "um", "nm"),
                   help="the displacement's unit (default: the header's, else m)")
    i.add_argument("--invert-x", action="store_true",
                   help="flip the sign of x (a sensor that reads the other way)")
    i.add_argument("--lag", default="0", metavar="auto|SAMPLES|SECONDSs",
                   help="samples (or seconds, '0.015s') by which x lags v; auto: the lag "
                   "that minimises the fit residual (default 0)")
    i.add_argument("--initial-state", choices=("relaxed", "estimate", "warmup"),
                   default="estimate", help="the memory at the first sample (default "
                   "estimate; see the user guide)")
    i.add_argument("--validate", metavar="OTHER.csv",
                   help="predict another record of the stage with the fitted model")
    i.add_argument("--reoffset", action="store_true",
                   help="with --validate: re-estimate the output offset on the other record")
    i.add_argument("--accept-poor-fit", action="store_true",
                   help="write the model even when the fit is poor (RMS > 5 %% of range; "
                   "with --dynamics: an overfit)")
    _add_dynamics_arguments(i, hw=False)
    sub.add_parser("scenarios", help="list the built-in scenarios")
    e = sub.add_parser("export-c", help="write a controller as a C99 library (with a Linux "
                       "real-time harness): the engine's own C sources")
    e.add_argument("--controller", required=True, metavar="NAME")
    e.add_argument("--model", metavar="model.json",
                   help="the hysteresis model (default: the one reproduce identifies)")
    _add_gains_argument(e)
    e.add_argument("--set", action="append", default=[], metavar="GAIN=VALUE",
                   help="one gain (repeatable), over --gains")
    e.add_argument("--Ts", type=float, default=1e-3, help="sampling period [s] (1e-3)")
    e.add_argument("--delay", type=int, default=0, choices=(0, 1),
                   help="samples of computation delay on the target (0)")
    e.add_argument("--real", choices=("double", "float"), default="double",
                   help="the default PZD_REAL of the library (double)")
    e.add_argument("--out", required=True, help="the output folder")
    e.add_argument("--force", action="store_true",
                   help="write into a folder that holds other files")
    e.add_argument("--feedforward", metavar="FILE",
                   help="a feedforward table (piezodob-feedforward JSON): the controller is "
                   "given the reference shaped by it, the table baked in")
    e.add_argument("--rc-period-ticks", type=int, metavar="N",
                   help="wrap the controller in repetitive control of period N ticks")
    e.add_argument("--rc-gain", type=float, metavar="G",
                   help="the repetitive controller's learning gain (0.3)")
    e.add_argument("--rc-lead", type=int, metavar="L",
                   help="the repetitive controller's phase lead [ticks] (1)")
    _add_montecarlo_parser(sub)
    _add_analyze_parser(sub)
    _add_hw_parsers(sub)
    _add_ui_parser(sub)
    return p


# ---- real stages (piezodob hw ...; piezodob sim-controller) -----------------------------
def _add_hw_parsers(sub: argparse._SubParsersAction) -> None:
    sc = sub.add_parser("sim-controller", help="a simulated PI E-727 on TCP: the GCS subset "
                        "of the hw workflows, backed by the simulated bench in real time")
    sc.add_argument("--host", default="127.0.0.1", help="address to bind (default "
                    "127.0.0.1; others need --allow-remote)")
    sc.add_argument("--port", type=int, default=50000, help="TCP port (default 50000; 0: "
                    "any free one, printed)")
    sc.add_argument("--scenario", metavar="NAME_OR_FILE",
                    help="the bench, plant and force of a scenario (default: the default "
                    "bench, no force)")
    sc.add_argument("--servo-time", type=float, default=50e-6,
                    help="servo update time [s] (default 5e-5: 20 kHz)")
    sc.add_argument("--speed", type=float, default=1.0,
                    help="simulated seconds per wall-clock second (default 1: real time)")
    sc.add_argument("--safe-voltage", type=float, default=0.0,
                    help="voltage of the safe state [V] (default 0)")
    sc.add_argument("--seed", type=int, default=None, help="sensor-noise seed (default: "
                    "the bench's)")
    sc.add_argument("--allow-remote", action="store_true",
                    help="allow binding to a non-loopback address")
    sc.add_argument("--no-watchdog", action="store_true",
                    help="keep the stage's state when the client disconnects")
    hw = sub.add_parser("hw", help="a real stage through its PI controller (GCS over TCP): "
                        "identify, feedforward, learn, monitor")
    hs = hw.add_subparsers(dest="hw_command", required=True, parser_class=_Parser)
    common = _Parser(add_help=False)
    common.add_argument("--host", required=True, help="the controller's address")
    common.add_argument("--port", type=int, default=50000, help="TCP port (default 50000)")
    common.add_argument("--axis", default="1", help="axis identifier (default 1)")
    common.add_argument("--timeout", type=float, default=10.0,
                        help="seconds to wait for an answer (default 10)")
    common.add_argument("--client", choices=("auto", "builtin", "pipython"), default="auto",
                        help="GCS client: PIPython if installed (auto), or the built-in one")
    drive = _Parser(add_help=False)
    drive.add_argument("--allow-closed-loop", action="store_true",
                       help="switch a closed-loop axis to open loop for the run, and back")
    drive.add_argument("--allow-running", action="store_true",
                       help="stop a running wave generator first")
    drive.add_argument("--json", action="store_true", help="print the report as JSON")
    i = hs.add_parser("identify", parents=[common, drive],
                      help="play the Fig. 8 triangle in open loop, record, fit a PI model")
    i.add_argument("--out", default="hw-identify", help="output directory "
                   "(model.json, record.csv, report; default ./hw-identify)")
    i.add_argument("--range", metavar="LO:HI", help="voltage range [V] (default: the "
                   "controller's limits)")
    i.add_argument("--cycles", type=int, default=10, help="triangle cycles (default 10)")
    i.add_argument("--period", type=float, default=20.0,
                   help="period of each cycle [s] (default 20: quasi-static)")
    i.add_argument("--operators", type=int, default=10, help="play operators (default 10)")
    i.add_argument("--model", choices=("classical", "asymmetric"), default="classical")
    i.add_argument("--invert-x", action="store_true",
                   help="flip the sign of the position (a sensor that reads the other way)")
    i.add_argument("--accept-poor-fit", action="store_true",
                   help="write model.json even for a poor fit")
    _add_dynamics_arguments(i, hw=True)
    f = hs.add_parser("feedforward", parents=[common, drive],
                      help="play a model's exact inverse of a reference (and the linear "
                      "drive) in open loop; report the tracking errors")
    f.add_argument("--model", required=True, metavar="model.json")
    f.add_argument("--reference", required=True, metavar="SPEC",
                   help="e.g. sine:offset=150um,amplitude=120um,frequency=0.5 (see the "
                   "user guide: sine, multisine, triangle, steps)")
    f.add_argument("--cycles", type=int, default=3, help="periods played (default 3)")
    f.add_argument("--out", default="hw-feedforward", help="output directory (default "
                   "./hw-feedforward)")
    lr = hs.add_parser("learn", parents=[common, drive],
                       help="learn a periodic reference across wave-generator cycles: "
                       "play, record, update the table from the error, repeat")
    lr.add_argument("--reference", required=True, metavar="SPEC",
                    help="a periodic reference, as hw feedforward takes it")
    lr.add_argument("--servo", choices=("off", "on"), default="off",
                    help="off: learn the compensated command, sent as voltage through "
                    "the model's hysteresis inverse (needs --model); on: learn the "
                    "position target of the controller's servo (default off)")
    lr.add_argument("--model", metavar="model.json", help="the hw identify model (the "
                    "hysteresis; its dynamics section, if any, for the learning filter)")
    lr.add_argument("--iterations", type=int, default=10,
                    help="learning updates after iteration 0 (default 10)")
    lr.add_argument("--cycles", type=int, default=None,
                    help="periods played per iteration (default: --settle + 2)")
    lr.add_argument("--settle", type=int, default=None,
                    help="periods dropped at the start of each iteration (default 2 "
                    "with the servo off, 1 with it on)")
    lr.add_argument("--gain", type=float, default=0.8,
                    help="learning gain in (0, 2) (default 0.8)")
    lr.add_argument("--q-cutoff", type=float, default=None, metavar="HZ",
                    help="Q filter cutoff [Hz] (default: the highest that converges "
                    "robustly)")
    lr.add_argument("--no-guard", action="store_true",
                    help="no divergence guard (the limits still hold)")
    lr.add_argument("--out", default="hw-learn", help="output directory (default "
                    "./hw-learn)")
    m = hs.add_parser("monitor", parents=[common],
                      help="poll position and voltage (read-only; run it first)")
    m.add_argument("--rate", type=float, default=20.0, help="polls per second (default 20)")
    m.add_argument("--duration", type=float, default=10.0,
                   help="seconds (default 10; 0: until Ctrl-C)")
    m.add_argument("--plot", metavar="FILE.png", help="plot the polled values here")


def _add_dynamics_arguments(p: argparse.ArgumentParser, *, hw: bool) -> None:
    """The options of ``identify --dynamics`` and ``hw identify --dynamics``."""
    g = p.add_argument_group("loop dynamics (--dynamics)")
    g.add_argument("--dynamics", action="store_true",
                   help="identify the loop's linear dynamics (input: the compensated command "
                   "x_cmd, or a controller's reference; output: the position) and store "
                   "them in the model file")
    if hw:
        g.add_argument("--servo", choices=("off", "on"), default="off",
                       help="off: the hysteresis inverse of --model-file in open loop (loop "
                       "open-loop); on: the controller's own servo (loop servo; default "
                       "off)")
        g.add_argument("--model-file", metavar="model.json", dest="model_file",
                       help="the hysteresis model (servo off: its inverse drives the stage); "
                       "--out/model.json is a copy of it with the dynamics added")
    else:
        g.add_argument("--controller", default="open-loop", metavar="NAME",
                       help="the loop: open-loop (the hysteresis compensator alone) or a "
                       "built-in controller (default open-loop)")
    g.add_argument("--excitation", choices=("multisine", "chirp", "prbs"),
                   default="multisine", help="the excitation (default multisine)")
    g.add_argument("--amplitude", type=float, default=5.0, metavar="UM",
                   help="its peak [um] (default 5)")
    g.add_argument("--band", metavar="LO:HI", help="the excited band [Hz] (default 1 Hz to "
                   "0.45/Ts open loop, 0.1/Ts through a controller)")
    g.add_argument("--duration", type=float, default=8.0, metavar="S",
                   help="each record's length [s] (default 8)")
    g.add_argument("--offset", type=float, default=150.0, metavar="UM",
                   help="the operating point [um] (default 150)")


def _parse_band(text: str | None) -> tuple[float, float] | None:
    return _parse_pair(text, "--band", "in Hz", positive=True)


def _print_dynamics(args: argparse.Namespace, loop: str, res: Any, info: dict[str, Any],
                    written: str | None) -> None:
    import math

    from piezodob.experiments.dynamics_id import describe_table

    if args.json:
        print(json.dumps({"loop": loop, "model": res.model.to_dict(), **res.summary(),
                          "identified_from": info, "written": written}, indent=2))
        return
    g, s = res.model, res.selected
    val = ("-" if math.isnan(s.validation_pct) else f"{s.validation_pct:.3g} %")
    print(f"{loop}: G = z^-{g.delay} B/A, n = {g.order[0]}, m = {g.order[1]}; DC gain "
          f"{g.dc_gain:.4g}; simulation error {s.fit_pct:.3g} % (fit), {val} (validation) "
          f"of the output's RMS; bound {min(g.bound_rel):.3g}..{max(g.bound_rel):.3g} over "
          f"{g.bound_freq_hz[0]:.3g}..{g.bound_freq_hz[-1]:.3g} Hz")
    print(describe_table(res))
    for w in res.warnings:
        print(f"warning: {w}")
    if written:
        print(f"dynamics of {loop} written to {written}")


def _cmd_identify_dynamics(args: argparse.Namespace, progress: _Progress) -> int:
    import math

    from piezodob.experiments.bench import bench_from
    from piezodob.experiments.config import gains_for, load_scenario
    from piezodob.experiments.dynamics_id import OPEN_LOOP, identify_bench_dynamics
    from piezodob.experiments.modelio import add_dynamics, load_model, save_model
    from piezodob.experiments.registry import CONTROLLERS
    from piezodob.experiments.runner import model_for

    loop = args.controller
    if loop != OPEN_LOOP and loop not in CONTROLLERS:
        raise UsageError(f"--controller: expected open-loop or one of {', '.join(CONTROLLERS)}"
                         f", got {loop!r}")
    for name, v in (("--amplitude", args.amplitude), ("--duration", args.duration)):
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"{name} must be > 0, got {v!r}")
    if not math.isfinite(args.offset):
        raise UsageError(f"--offset must be finite, got {args.offset!r}")
    band = _parse_band(args.band)
    sc = load_scenario(args.data)
    bench = bench_from(sc.section("bench"), sc.section("plant"))
    merge = args.out is not None and Path(args.out).exists()
    # the loop compensates the hysteresis model the dynamics are stored beside
    hyst = (load_model(args.out) if merge else
            model_for(sc.data, None, bench, sc.source, sc.folder, progress=progress))
    gains = gains_for(sc.data, "ff" if loop == OPEN_LOOP else loop)
    progress(f"identify --dynamics {sc.name}: {loop}, {args.excitation} records of "
             f"{args.duration:g} s on the simulated bench, then the fit")
    try:
        res, info = identify_bench_dynamics(
            bench, hyst, loop=loop, excitation=args.excitation,
            amplitude=args.amplitude * 1e-6, band=band, duration=args.duration,
            offset=args.offset * 1e-6, gains=gains)
    except (DataError, ParameterError) as exc:
        raise UsageError(f"identify --dynamics {args.data}: {exc}") from None
    progress.done()
    info["scenario"] = sc.name
    if res.overfit and not args.accept_poor_fit:
        raise UsageError(f"identify --dynamics {args.data} ({loop}): {res.warnings[-1]}; "
                         "nothing written (--accept-poor-fit writes it anyway)")
    written = None
    if args.out:
        if merge:
            add_dynamics(args.out, loop, res.model, info)
        else:
            save_model(hyst, args.out, extra={"source": f"scenario {sc.name}"},
                       dynamics={loop: (res.model, info)})
        written = str(args.out)
    _print_dynamics(args, loop, res, info, written)
    return 0


def _cmd_sim_controller(args: argparse.Namespace) -> int:


    from piezodob.experiments.bench import bench_from
    from piezodob.hw.server import SimController
    from piezodob.hw.stage import SimulatedStage
    from piezodob.plants.forces import Force, NoForce

    force: Force = NoForce()
    if args.scenario:
        from piezodob.experiments.config import load_scenario
        from piezodob.experiments.runner import force_of

        sc = load_scenario(args.scenario)
        bench = bench_from(sc.section("bench"), sc.section("plant"))
        force = force_of(sc.data)
    else:
        bench = bench_from({})
    stage = SimulatedStage(bench, force, servo_time=args.servo_time,
                           safe_voltage=args.safe_voltage,
                           seed=bench.seed if args.seed is None else args.seed)
    srv = SimController(stage, args.host, args.port, speed=args.speed,
                        allow_remote=args.allow_remote, watchdog=not args.no_watchdog)
    host, port = srv.address
    print(f"piezodob sim-controller: listening on {host}:{port} (E-727-class, axis 1, "
          f"servo {args.servo_time * 1e6:g} us, speed {args.speed:g}x"
          f"{', scenario ' + args.scenario if args.scenario else ''}); Ctrl-C stops",
          file=sys.stderr, flush=True)
    try:
        srv.start()
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("piezodob sim-controller: stopped", file=sys.stderr)
        return 0
    finally:
        srv.stop()


def _parse_range(text: str | None) -> tuple[float, float] | None:
    return _parse_pair(text, "--range", "in volts", positive=False)


def _parse_pair(text: str | None, option: str, unit: str, *, positive: bool
                ) -> tuple[float, float] | None:
    """``LO:HI`` of an option as two finite floats with ``LO < HI`` (and ``0 < LO`` when
    ``positive``); ``None`` stays ``None``."""
    import math

    if text is None:
        return None
    lo, sep, hi = text.partition(":")
    try:
        out = (float(lo), float(hi))
    except ValueError:
        raise UsageError(f"{option}: expected LO:HI {unit}, got {text!r}") from None
    ordered = (0.0 < out[0] < out[1]) if positive else (out[0] < out[1])
    if not sep or not ordered or not all(math.isfinite(v) for v in out):
        raise UsageError(f"{option}: expected LO:HI with {'0 < ' if positive else ''}LO < HI, "
                         f"got {text!r}")
    return out


def _cmd_hw(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob.hw.axis import Axis
    from piezodob.hw.client import connect
    from piezodob.hw.workflows import feedforward, identify, monitor

    if args.hw_command == "learn":  # bad settings exit 2 before the connection
        from piezodob.hw.tables import parse_reference

        parse_reference(args.reference)
        if args.servo == "off" and args.model is None:
            raise UsageError("hw learn --servo off needs --model (the hw identify "
                             "model: the hysteresis inverse the command is sent through)")
    link = connect(args.host, args.port, timeout=args.timeout, client=args.client)
    try:
        axis = Axis(link, args.axis)
        if args.hw_command == "monitor":
            t, x, v = monitor(axis, rate=args.rate, duration=args.duration)
            if args.plot and t.size:
                from piezodob._io import atomic_write
                from piezodob.report.figures import monitor_figure

                fig = monitor_figure(t, x, v)
                atomic_write(args.plot, lambda tmp: fig.savefig(tmp, format="png", dpi=90))
            return 0
        if args.hw_command == "identify" and args.dynamics:
            from piezodob.hw.workflows import identify_dynamics

            if args.model_file is None:
                raise UsageError("hw identify --dynamics needs --model-file model.json (the "
                                 "hysteresis model: its inverse drives the stage with the "
                                 "servo off, and the dynamics are stored beside it)")
            dyn = identify_dynamics(
                axis, args.out, args.model_file, servo=args.servo,
                excitation=args.excitation, amplitude_um=args.amplitude,
                band=_parse_band(args.band), duration=args.duration, offset_um=args.offset,
                allow_closed_loop=args.allow_closed_loop, allow_running=args.allow_running,
                accept_poor_fit=args.accept_poor_fit, progress=progress)
            progress.done()
            written = str(Path(args.out) / "model.json") if dyn.report["model_written"] \
                else None
            _print_dynamics(args, dyn.loop, dyn.result, dyn.report, written)
            if not dyn.report["model_written"]:
                raise UsageError(f"hw identify --dynamics: {dyn.result.warnings[-1]}; the "
                                 f"records and report are in {args.out}, model.json was not "
                                 "written (--accept-poor-fit)")
            return 0
        if args.hw_command == "identify":
            res = identify(axis, args.out, v_range=_parse_range(args.range),
                           cycles=args.cycles, period=args.period, operators=args.operators,
                           model=args.model, invert_x=args.invert_x,
                           allow_closed_loop=args.allow_closed_loop,
                           allow_running=args.allow_running,
                           accept_poor_fit=args.accept_poor_fit, progress=progress)
            progress.done()
            rep = res.report
            if args.json:
                print(json.dumps(rep, indent=2))
            else:
                print(f"{rep['model']} PI, {rep['operators']} operators: RMS error "
                      f"{rep['rms_error_pct']:.3f} % / max {rep['max_error_pct']:.3f} % of "
                      f"range, lag {rep['lag_samples']} samples; written to {args.out}")
            if res.poor and not args.accept_poor_fit:
                raise UsageError(
                    f"poor fit: RMS error {rep['rms_error_pct']:.2f} % of range; likely: "
                    f"{'; or '.join(rep['poor_fit'])}; the record and report are in "
                    f"{args.out}, model.json was not written (--accept-poor-fit)")
            return 0
        if args.hw_command == "learn":
            from piezodob.hw.learn import learn

            learned = learn(axis, args.reference, args.out, servo=args.servo,
                            iterations=args.iterations, model_path=args.model,
                            cycles=args.cycles, settle=args.settle, gain=args.gain,
                            q_cutoff_hz=args.q_cutoff, guard=not args.no_guard,
                            allow_closed_loop=args.allow_closed_loop,
                            allow_running=args.allow_running, progress=progress)
            progress.done()
            rep = learned.report
            if args.json:
                print(json.dumps(rep, indent=2))
            else:
                for it in rep["iterations"]:
                    print(f"iteration {it['iteration']:3d}: RMS {it['rms_error_um']:.4g} um, "
                          f"max {it['max_error_um']:.4g} um"
                          + (f", {it['clipped_points']} points clipped"
                             if it["clipped_points"] else ""))
                print(f"best: iteration {rep['best_iteration']}, RMS "
                      f"{rep['rms_error_um']:.4g} um ({rep['rms_improvement']:.3g}x lower "
                      f"than iteration 0); {rep['stopped']}; written to {args.out}")
            return 0
        ff = feedforward(axis, args.model, args.reference, args.out, cycles=args.cycles,
                         allow_closed_loop=args.allow_closed_loop,
                         allow_running=args.allow_running, progress=progress)
        progress.done()
        rep = ff.report
        if args.json:
            print(json.dumps(rep, indent=2))
        else:
            print(f"tracking error, inverse feedforward: RMS {rep['inverse']['rms_error_um']:.4g}"
                  f" um, max {rep['inverse']['max_error_um']:.4g} um; linear drive: RMS "
                  f"{rep['linear']['rms_error_um']:.4g} um, max "
                  f"{rep['linear']['max_error_um']:.4g} um; written to {args.out}")
        return 0
    finally:
        link.close()


# ---- Monte Carlo (piezodob montecarlo; piezodob simulate --sample) ---------------------
def _add_montecarlo_parser(sub: argparse._SubParsersAction) -> None:
    m = sub.add_parser("montecarlo", help="N closed-loop runs on plants and benches drawn "
                       "from a spread; Parquet store, summary and report")
    m.add_argument("scenario", metavar="NAME_OR_FILE")
    m.add_argument("--controller", required=True, help="controller to run")
    m.add_argument("--n", type=int, required=True, metavar="N", help="number of runs")
    m.add_argument("--spread", required=True, metavar="SPREAD.toml|default",
                   help="spread file, or 'default' (+-20%% m, c, k; hysteresis +-5%%; "
                   "noise x0.5-2; delay 0 or 1 sample)")
    m.add_argument("--seed", type=int, default=0, help="the study's seed (default 0)")
    m.add_argument("--batch", type=int, default=None, metavar="B",
                   help="runs per batch (default: about 0.3 s of work each)")
    m.add_argument("--gains", metavar="FILE.toml|tuned", help="gains over the scenario's "
                   "(a tuner's [gains.<controller>] output)")
    m.add_argument("--resume", action="store_true", help="continue the study in --out, "
                   "skipping its finished batches")
    m.add_argument("--dask", metavar="local|ADDRESS", help="run on Dask distributed: "
                   "'local' starts a LocalCluster, or a scheduler address tcp://host:port")
    m.add_argument("--workers", type=int, default=None, metavar="W",
                   help="worker processes (default: the number of CPUs)")
    m.add_argument("--quick", action="store_true", help="the scenario's shortened run")
    m.add_argument("--out", default="piezodob-montecarlo", metavar="DIR",
                   help="store and report directory (default ./piezodob-montecarlo)")
    m.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def _add_sample_options(s: argparse.ArgumentParser) -> None:
    s.add_argument("--sample", type=int, default=None, metavar="I",
                   help="re-run sample I of a Monte Carlo study (with --spread, --seed)")
    s.add_argument("--spread", default=None, metavar="SPREAD.toml|default",
                   help="the study's spread (with --sample)")
    s.add_argument("--seed", type=int, default=0, help="the study's seed (with --sample)")


def _mc_gains(arg: str | None, controller: str) -> dict[str, float] | None:
    if arg is None:
        return None
    tables = _gain_tables(arg)
    if controller not in tables:
        raise UsageError(f"--gains {arg}: no [gains.{controller}] table; it has "
                         f"{', '.join(sorted(tables)) or 'none'}")
    return dict(tables[controller])


def _mc_study(args: argparse.Namespace, n: int, batch: int | None = None
              ) -> MonteCarloStudy:
    from piezodob.experiments.config import load_scenario
    from piezodob.studies.montecarlo import MonteCarloStudy
    from piezodob.studies.spread import load_spread

    sc = load_scenario(args.scenario)
    spread = load_spread(args.spread)
    gains = _mc_gains(getattr(args, "gains", None), args.controller)
    return MonteCarloStudy(sc, args.controller, n, spread, seed=args.seed, batch_size=batch,
                           quick=args.quick, gains=gains)


@_interruptible
def _cmd_montecarlo(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob._io import atomic_write
    from piezodob.experiments.runner import dumps
    from piezodob.report.montecarlo import write_montecarlo_report
    from piezodob.studies.mcstore import MANIFEST
    from piezodob.studies.montecarlo import MAX_SEED, parse_dask_address, run_montecarlo

    if args.n < 1:
        raise UsageError(f"--n must be >= 1, got {_short_int(args.n)}")
    if not 0 <= args.seed <= MAX_SEED:
        raise UsageError(f"--seed must be in [0, 2**63 - 1], got {_short_int(args.seed)}")
    if args.dask is not None and args.dask != "local":
        parse_dask_address(args.dask)  # its form, before any work
    if args.batch is not None and args.batch < 1:
        raise UsageError(f"--batch must be >= 1, got {args.batch}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    batch = args.batch
    out = Path(args.out)
    if batch is None and args.resume and (out / MANIFEST).is_file():
        try:  # resume with the batch size the store was written with
            batch = json.loads((out / MANIFEST).read_text())["identity"]["batch_size"]
        except (ValueError, KeyError, TypeError, OSError):
            batch = None
    study = _mc_study(args, args.n, batch)
    res = run_montecarlo(study, out, resume=args.resume, workers=args.workers,
                         dask=args.dask, progress=progress,
                         extra={"spread_arg": args.spread, "gains_arg": args.gains,
                                "command": " ".join(["piezodob", *sys.argv[1:]])})
    progress(f"montecarlo: writing the summary and the report to {out}")
    summary = res.summary
    text = dumps(summary) + "\n"
    atomic_write(out / "summary.json", lambda tmp: Path(tmp).write_text(text))
    report = write_montecarlo_report(out, summary, res.columns)
    progress.done()
    if args.json:
        print(json.dumps(json.loads(dumps(summary))))
    else:
        m = summary["metrics"].get("rms_error_um", {})

        def fmt(key: str) -> str:
            v = m.get(key)
            return "-" if v is None else f"{v:.4g}"

        print(f"{summary['completed']} runs of {study.controller} on {summary['scenario']} "
              f"(spread {summary['spread']}): RMS error P50 {fmt('p50')} / P95 "
              f"{fmt('p95')} / P99 {fmt('p99')} / max {fmt('max')} um (runs that did not "
              f"diverge); diverged {summary['diverged']}, saturated {summary['saturated']}")
        print(f"written: {out / 'samples'}, {out / 'summary.json'}, {report}")
    return 0


def _cmd_simulate_sample(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob.experiments.metrics import tracking_metrics
    from piezodob.experiments.runner import dumps
    from piezodob.studies.montecarlo import sample_metrics, worker_setup

    if args.sample is None or args.spread is None:
        raise UsageError("--sample and --spread go together (re-run one Monte Carlo sample)")
    from piezodob.studies.montecarlo import MAX_SEED

    if args.sample < 0:
        raise UsageError(f"--sample must be >= 0, got {_short_int(args.sample)}")
    if not 0 <= args.seed <= MAX_SEED:
        raise UsageError(f"--seed must be in [0, 2**63 - 1], got {_short_int(args.seed)}")
    if not args.controller or len(args.controller) != 1:
        raise UsageError("--sample needs exactly one --controller")
    if args.set:
        raise UsageError("--sample re-runs a study's sample; --set would change it")
    args.controller = args.controller[0]
    study = _mc_study(args, args.sample + 1)
    info = sample_metrics(study, args.sample)
    setup = worker_setup(study.scenario, study.quick)
    from piezodob.studies.evaluate import Variant

    res = setup.run(study.controller, study.gains, Variant(**info["variant"]),
                    info["noise_seed"])
    progress.done()
    metrics = {"version": 1, "quick": args.quick, "scenarios": {setup.name: {"controllers": {
        study.controller: tracking_metrics(res, setup.data.get("windows", {}),
                                           setup.reference.peak_to_peak,
                                           setup.reference)}}},
        "montecarlo": {"spread": study.spread.name, "seed": study.seed, **info}}
    if args.out:
        from piezodob._io import atomic_write, output_set

        text = dumps(metrics) + "\n"
        with output_set(args.out, {"command": "simulate --sample", "scenario": setup.name,
                                   "sample": args.sample}) as stage:
            res.to_csv(stage / f"{setup.name}-sample{args.sample}.csv")
            atomic_write(stage / "metrics.json", lambda tmp: Path(tmp).write_text(text))
    if args.json:
        print(dumps(metrics))
    else:
        row = info["row"]
        print(f"sample {args.sample}: RMS error {row['rms_error_m'] * 1e6:.6g} um, max "
              f"{row['max_error_m'] * 1e6:.6g} um, diverged {row['diverged']}; variant "
              + ", ".join(f"{k}={v}" for k, v in info["variant"].items()))
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from piezodob.experiments.config import builtin_names, load_scenario

    for name in builtin_names():
        sc = load_scenario(name)
        print(f"{name:16s} {sc.data.get('title', '')}")
    return 0


def _cmd_export_c(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob.experiments.gains import check_gains
    from piezodob.experiments.modelio import load_model
    from piezodob.export import export_c

    gains: dict[str, float] = {}
    if args.gains:
        gains.update(_gain_tables(args.gains).get(args.controller, {}))
    for item in args.set:
        key, sep, value = item.partition("=")
        try:
            gains[key.strip()] = float(value)
        except ValueError:
            raise UsageError(f"--set {item!r}: expected GAIN=NUMBER") from None
        if not sep:
            raise UsageError(f"--set {item!r}: expected GAIN=NUMBER")
    if gains:
        gains = check_gains(args.controller, gains, "--set/--gains")
    model = load_model(args.model) if args.model else None
    table = None
    if args.feedforward:
        from piezodob.control.shaping import load_table

        table = load_table(args.feedforward)
    paths = export_c(args.controller, args.out, model=model, gains=gains or None, Ts=args.Ts,
                     delay=args.delay, real=args.real, force=args.force, feedforward=table,
                     rc_period_ticks=args.rc_period_ticks, rc_gain=args.rc_gain,
                     rc_lead=args.rc_lead)
    progress.done()
    print(f"{args.controller} exported: {', '.join(str(p) for p in paths.values())}")
    return 0


def _parse_columns(text: str | None) -> dict[str, str] | None:
    if not text:
        return None
    out = {}
    for part in text.split(","):
        key, sep, col = part.partition("=")
        if not sep or not col.strip():
            raise UsageError(f"--columns: expected v=COL,x=COL[,t=COL], got {text!r}")
        out[key.strip().lower()] = col.strip()
    return out


@_interruptible
def _cmd_identify(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob.experiments.csvdata import read_record
    from piezodob.experiments.fitrecord import fit_record, validate_record
    from piezodob.experiments.modelio import save_model

    if args.dynamics:
        return _cmd_identify_dynamics(args, progress)

    if args.operators < 1:
        raise UsageError(f"--operators must be >= 1, got {args.operators}")
    if args.reoffset and not args.validate:
        raise UsageError("--reoffset applies to --validate")
    columns = _parse_columns(args.columns)
    progress(f"identify: reading {args.data}")
    rec = read_record(args.data, columns=columns, x_unit=args.x_unit)
    other = (read_record(args.validate, columns=columns, x_unit=args.x_unit)
             if args.validate else None)
    try:
        res = fit_record(rec, operators=args.operators, model=args.model,
                         initial_state=args.initial_state, lag=args.lag,
                         invert_x=args.invert_x, progress=progress)
    except (DataError, ParameterError) as exc:
        raise UsageError(f"{args.data}: {exc}") from None
    info: dict[str, Any] = {"model": args.model, "initial_state": args.initial_state,
                            **res.report(), "x_unit": rec.x_unit,
                            "delimiter": rec.delimiter, "columns": rec.columns}
    if other is not None:
        progress(f"identify: predicting {args.validate} with the fitted model")
        try:
            info["validation"] = {"file": str(args.validate), **validate_record(
                res, other, invert_x=args.invert_x, reoffset=args.reoffset)}
        except (DataError, ParameterError) as exc:
            raise UsageError(f"{args.validate}: {exc}") from None
    progress.done()
    if res.poor and not args.accept_poor_fit:
        raise UsageError(
            f"{args.data}: poor fit: RMS error {res.fit.report.rms_error_pct:.2f} % of range "
            f"(above 5 %); likely: {'; or '.join(res.poor)}; nothing written (pass "
            "--accept-poor-fit to write the model anyway)")
    if args.out:
        save_model(res.fit.model, args.out, extra=info, meta=res.meta)
        info["written"] = str(args.out)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        lag = (f"lag {res.fit.lag} samples" + (f" ({res.lag_seconds:.4g} s)"
                                                if res.lag_seconds is not None else ""))
        print(f"{args.model} PI, {res.fit.model.n_operators} operators, {lag}, initial state "
              f"{args.initial_state}: {res.fit.report}")
        if "validation" in info:
            val = info["validation"]
            print(f"validation on {args.validate}: RMS {val['rms_error_pct']:.3f} % / max "
                  f"{val['max_error_pct']:.3f} % of range"
                  + (f", offset change {val['offset_change'] * 1e6:.4g} um"
                     if args.reoffset else ""))
        if res.poor:
            print(f"poor fit; likely: {'; or '.join(res.poor)}")
        if args.out:
            print(f"model written to {args.out}")
    return 0


@_interruptible
def _cmd_simulate(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob._io import atomic_write, output_set
    from piezodob.experiments.config import apply_overrides, load_scenario
    from piezodob.experiments.runner import TrackingOutcome, dumps, run_scenario
    from piezodob.report.html import markdown_table

    if args.sample is not None or args.spread is not None:
        if args.feedforward:
            raise UsageError("--feedforward applies to a plain run, not to --sample/--spread")
        return _cmd_simulate_sample(args, progress)
    sc = load_scenario(args.scenario)
    if sc.kind == "identification" and (args.controller or args.gains or args.feedforward):
        raise UsageError(f"{args.scenario} is an identification scenario: it runs no "
                         "controller (--controller, --gains and --feedforward apply to "
                         "tracking scenarios)")
    if args.feedforward:  # before --set, which may tune it (feedforward.method=...)
        sc = _with_feedforward(sc, args.feedforward)
    if args.set:
        sc = apply_overrides(sc, args.set)
    if args.gains:
        sc = _with_gains(sc, args.gains, args.controller)
    if args.plot and sc.kind == "identification":
        raise UsageError(f"--plot: {args.scenario} is an identification scenario (the "
                         "standard figures are of a tracking run)")
    if args.plot and not args.out:
        args.out = "piezodob-simulate"
    outcome = run_scenario(sc, quick=args.quick, controllers=args.controller,
                           progress=progress)
    progress.done()
    if isinstance(outcome, TrackingOutcome):
        metrics = {"version": 1, "quick": args.quick,
                   "scenarios": {sc.name: {"controllers": outcome.metrics}}}
        if sc.feedforward is not None:
            metrics["scenarios"][sc.name]["feedforward"] = sc.feedforward.describe()
    else:
        metrics = {"version": 1, "quick": args.quick,
                   "scenarios": {sc.name: outcome.metrics}}
    if args.out:
        text = dumps(metrics) + "\n"
        with output_set(args.out, {"command": "simulate", "scenario": sc.name,
                                   "quick": args.quick}) as stage:
            if isinstance(outcome, TrackingOutcome):
                from piezodob.report.reproduce import write_traces

                write_traces(stage / f"{sc.name}.csv", outcome)
                if sc.feedforward is not None and sc.feedforward.kind == "inverse-dynamics":
                    from piezodob.control.shaping import save_table

                    for name, table in outcome.tables.items():  # for export-c --feedforward
                        save_table(table, stage / f"feedforward-{name}.json")
                if args.plot:
                    from piezodob.report.figures import write_standard_figures

                    write_standard_figures(stage, outcome, sc.name)
            atomic_write(stage / "metrics.json", lambda tmp: Path(tmp).write_text(text))
    print(dumps(metrics) if args.json else markdown_table(metrics))
    if not args.json and isinstance(outcome, TrackingOutcome) and sc.feedforward is not None:
        print(_feedforward_line(sc.feedforward, outcome.metrics))
    return 0


def _with_feedforward(sc: Any, value: str) -> Any:
    """The scenario with ``--feedforward inverse-dynamics|FILE`` as its ``[feedforward]``
    (inverse-dynamics keeps the scenario's own inversion settings)."""
    from piezodob.experiments.config import parse_scenario

    data = dict(sc.data)
    own = dict(data.get("feedforward", {}))
    if value == "inverse-dynamics":
        keep = {k: v for k, v in own.items() if k not in ("kind", "file")} \
            if own.get("kind") == "inverse-dynamics" else {}
        data["feedforward"] = {"kind": "inverse-dynamics", **keep}
    else:
        path = Path(value)
        if not path.is_file():
            raise UsageError(f"--feedforward {value}: no such table file (or give "
                             "'inverse-dynamics')")
        data["feedforward"] = {"kind": "table", "file": str(path.resolve())}
    return parse_scenario(data, f"{sc.source} (with --feedforward {value})", sc.folder)


def _feedforward_line(spec: Any, metrics: dict[str, Any]) -> str:
    """One line saying which feedforward ran (and, identified, each loop's order)."""
    d = spec.describe()
    if d["kind"] == "table":
        return f"feedforward: table {d['file']}"
    orders = []
    for name, m in metrics.items():
        ident = m.get("feedforward", {}).get("identification", {})
        if "order" in ident:
            n, nm, dl = ident["order"]
            orders.append(f"{name} (n={n}, m={nm}, d={dl}, validation "
                          f"{100 * ident['validation_rel_rms']:.1f} %)")
        else:
            orders.append(f"{name} ({ident.get('source', '?')})")
    return (f"feedforward: inverse-dynamics ({d['method']}); loop models: "
            + ", ".join(orders))


@_interruptible
def _cmd_reproduce(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob.report.reproduce import reproduce

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    metrics = reproduce(args.out, quick=args.quick, progress=progress, workers=args.workers)
    progress.done()
    print(metrics["markdown"])
    print(f"\nwritten: {Path(args.out) / 'metrics.json'}, {Path(args.out) / 'report.html'}")
    return 0


# ---- gains: piezodob tune, simulate --gains ---------------------------------------------
def _add_gains_argument(s: argparse.ArgumentParser) -> None:
    s.add_argument("--gains", metavar="tuned|FILE.toml",
                   help="run with the shipped tuned gains ('tuned') or the [gains.<controller>]"
                   " tables of a file (e.g. written by piezodob tune)")


def _add_tune_parser(sub: Any) -> None:
    t = sub.add_parser("tune", help="tune a controller's gains on a tracking scenario or a "
                       "workload of several (differential evolution over batch runs)")
    t.add_argument("scenario", metavar="NAME_OR_FILE", nargs="?", default=None,
                   help="one tracking scenario (default: --on, --workload, or the built-in "
                   "workload: sine 10 s, staircase, force-dob-on quick)")
    t.add_argument("--on", metavar="S1,S2,...", default=None,
                   help="a workload of these scenarios, each of weight 1")
    t.add_argument("--workload", metavar="FILE.toml", default=None,
                   help="a workload file: [[scenario]] tables with name, weight, set, quick, "
                   "error")
    t.add_argument("--rate-budget", type=float, default=None, metavar="V_PER_S",
                   help="penalise an RMS voltage rate above this budget [V/s] (default: no "
                   "rate penalty; closed loops need 90-4000 V/s on the built-in scenarios)")
    t.add_argument("--controller", required=True, metavar="NAME", help="controller to tune")
    t.add_argument("--params", metavar="P1,P2,...",
                   help="gains to tune (default: every declared gain of the controller)")
    t.add_argument("--bounds", action="append", default=[], metavar="NAME=LO:HI",
                   help="search bounds replacing the declared ones (repeatable)")
    t.add_argument("--budget", type=int, default=2000, metavar="N",
                   help="candidate evaluations (default 2000)")
    t.add_argument("--robust", metavar="default|delay-mck|VARIANTS.toml",
                   help="cost = P95 over plant variants: 'default' (delay, ±20 %% m, c, k, "
                   "hysteresis ±5 %%, noise x0.5-2), 'delay-mck' (delay, ±20 %% m, c, k), "
                   "a file of [[variant]] tables, or a Monte Carlo spread file (16 "
                   "variants drawn with --seed); default none (every result is checked "
                   "with the unannounced delay and ±20 %% m, c, k anyway)")
    t.add_argument("--seed", type=int, default=0, help="optimiser seed (default 0)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. duration=10")
    t.add_argument("--quick", action="store_true", help="the scenario's shortened run")
    t.add_argument("--threads", type=int, default=None, metavar="N",
                   help="threads of the batch runs (default: one per CPU; no effect on "
                   "the result)")
    t.add_argument("--out", default="piezodob-tune", help="output directory (default "
                   "./piezodob-tune): <controller>.toml, tune.json, table.md, figures, "
                   "report.html")
    t.add_argument("--json", action="store_true", help="print the result as JSON")


def _gain_tables(spec: str) -> dict[str, dict[str, float]]:
    from piezodob.studies.tuning import read_gains_file, shipped_gains

    return shipped_gains() if spec == "tuned" else read_gains_file(spec)


def _with_gains(sc: Any, spec: str, controllers: list[str] | None) -> Any:
    """The scenario with the ``[gains.<controller>]`` tables of ``spec`` over its own."""
    from piezodob.experiments.config import parse_scenario
    from piezodob.experiments.gains import with_gain_tables

    tables = _gain_tables(spec)
    for c in controllers or []:
        if c not in tables and c != "ff":
            raise UsageError(f"--gains {spec}: no [gains.{c}] table (it has: "
                             f"{', '.join(tables)})")
    return parse_scenario(with_gain_tables(sc.data, tables),
                          f"{sc.source} (with --gains {spec})", sc.folder)


def _short_int(n: int) -> str:
    """An integer for a one-line message (a huge one shortened)."""
    text = str(n)
    return text if len(text) <= 24 else f"{text[:10]}...({len(text)} digits)"


@_interruptible
def _cmd_tune(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob.experiments.runner import dumps
    from piezodob.report.tuning import before_after_table, write_outputs
    from piezodob.studies.tuning import (
        DEFAULT_WORKLOAD,
        MAX_SEED,
        ROBUST_SETS,
        WorkloadEntry,
        WorkloadSpec,
        build_workload,
        load_variants,
        load_workload,
        population_size,
        resolve_params,
        tune,
        workload_from_names,
    )

    bounds = {}
    for item in args.bounds:
        name, sep, rng = item.partition("=")
        if not sep or not name.strip():
            raise UsageError(f"--bounds {item!r}: expected NAME=LO:HI (e.g. lam=50:800)")
        bounds[name.strip()] = rng
    params = None if args.params is None else args.params.split(",")
    space = resolve_params(args.controller, params, bounds)  # before any simulation
    pop = population_size(len(space.specs))
    if args.budget < pop:
        raise UsageError(f"--budget {args.budget} is smaller than one population of {pop} "
                         f"candidates for {len(space.specs)} parameters; give at least {pop}")
    if args.threads is not None and args.threads < 1:
        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    if not 0 <= args.seed <= MAX_SEED:
        raise UsageError(f"--seed must be in [0, 2**32 - 1] (the optimiser's seeds), got "
                         f"{_short_int(args.seed)}")
    given = [n for n, v in (("NAME_OR_FILE", args.scenario), ("--on", args.on),
                            ("--workload", args.workload)) if v is not None]
    if len(given) > 1:
        raise UsageError(f"piezodob tune: give one of a scenario, --on or --workload, got "
                         f"{' and '.join(given)}")
    if args.rate_budget is not None and not (math.isfinite(args.rate_budget)
                                             and args.rate_budget > 0):
        raise UsageError(f"--rate-budget must be a number > 0 [V/s], got {args.rate_budget}")
    robust: Any = None
    if args.robust is not None:
        robust = (args.robust if args.robust in ROBUST_SETS
                  else load_variants(args.robust, seed=args.seed))
    if args.workload is not None:
        spec = load_workload(args.workload)
    elif args.on is not None:
        spec = workload_from_names(args.on)
    elif args.scenario is not None:
        spec = WorkloadSpec(args.scenario, (WorkloadEntry(args.scenario),))
    else:
        spec = DEFAULT_WORKLOAD
    workload = build_workload(spec, overrides=args.set, quick=args.quick, progress=progress)
    result = tune(workload.setups[0] if len(workload.setups) == 1 else workload,
                  args.controller, list(space.names), budget=args.budget,
                  robust=robust, seed=args.seed, threads=args.threads, progress=progress,
                  bounds={n: (s.lo, s.hi) for n, s in zip(space.names, space.specs,
                                                           strict=True)},
                  rate_max=args.rate_budget)
    progress(f"tune: writing the report and figures to {args.out}")
    where = ([args.scenario] if args.scenario is not None
             else ["--on", args.on] if args.on is not None
             else ["--workload", args.workload] if args.workload is not None else [])
    command = " ".join(shlex.quote(a) for a in [
        "piezodob", "tune", *where, "--controller", args.controller,
        "--params", ",".join(space.names), *(f"--bounds={b}" for b in args.bounds),
        "--budget", str(args.budget), *(["--robust", args.robust] if args.robust else []),
        *(["--rate-budget", f"{args.rate_budget:g}"] if args.rate_budget else []),
        "--seed", str(args.seed), *(f"--set={x}" for x in args.set),
        *(["--quick"] if args.quick else [])])
    paths = write_outputs(result, args.out, command, setup=workload.setups[0],
                          threads=args.threads)
    progress.done()
    if args.json:  # the table (stdout, table.md) lists the warnings otherwise
        for w in result.warnings:
            print(f"piezodob: warning: {w}", file=sys.stderr)
        print(dumps(result.to_dict() | {"written": {k: str(v) for k, v in paths.items()}}))
    else:
        print(before_after_table(result))
        print(f"\nwritten: {', '.join(str(p) for p in paths.values())}")
    return 0


# ---- loop analysis: piezodob analyze ---------------------------------------------------
def _add_analyze_parser(sub: Any) -> None:
    a = sub.add_parser("analyze", help="a controller's linearised loop on a scenario's "
                       "bench: margins, Bode of L, S, T and disturbance to error, Nyquist, "
                       "step; nominal, +-20 %% m, c, k corners, one-sample delay")
    a.add_argument("scenario", metavar="NAME_OR_FILE", help="a tracking scenario")
    a.add_argument("--controller", required=True, metavar="NAME",
                   help="a built-in feedback controller")
    _add_gains_argument(a)
    a.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. plant.m=2.4")
    a.add_argument("--out", metavar="DIR", help="write report.html, margins.json and the "
                   "figures (PNG) here")
    a.add_argument("--json", action="store_true", help="print the margins as one JSON object")


def _cmd_analyze(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob.experiments.config import apply_overrides, load_scenario
    from piezodob.experiments.registry import CONTROLLERS
    from piezodob.report.analysis import loop_analysis

    if args.controller not in CONTROLLERS or args.controller == "ff":
        raise UsageError(f"--controller {args.controller}: "
                         + ("the feedforward alone has no loop" if args.controller == "ff"
                            else "unknown") + "; choose one of "
                         + ", ".join(c for c in CONTROLLERS if c != "ff"))
    sc = load_scenario(args.scenario)
    if args.set:
        sc = apply_overrides(sc, args.set)
    gains = _mc_gains(args.gains, args.controller)
    progress("linearising the loop")
    analysis = loop_analysis(sc, args.controller, gains)
    result = analysis.to_dict()
    if args.out:
        from piezodob.report.analysis import write_analysis_report

        progress("drawing the figures")
        command = " ".join(shlex.quote(a) for a in [
            "piezodob", "analyze", args.scenario, "--controller", args.controller,
            *(["--gains", args.gains] if args.gains else []),
            *(f"--set={x}" for x in args.set), "--out", args.out])
        paths = write_analysis_report(analysis, args.out, command)
        result["written"] = {k: str(v) for k, v in paths.items()}
    progress.done()
    if args.json:
        print(json.dumps(result))
        return 0

    def fmt(x: float | None, spec: str) -> str:
        return "-" if x is None else format(x, spec)

    print(f"{args.controller} on {result['scenario']} (m {result['plant']['m']:g} kg, c "
          f"{result['plant']['c']:g} N s/m, k {result['plant']['k']:g} N/m, Ts "
          f"{result['Ts'] * 1e3:g} ms, delay {result['delay']}, told {result['told_delay']})")
    print(f"{'loop':30s} {'PM [deg]':>9s} {'GM':>7s} {'DM [samples]':>13s} "
          f"{'crossover [Hz]':>15s} {'stable':>7s}")
    rows = [("nominal", result["nominal"])]
    rows += [(f"m {c['m']:g}, c {c['c']:g}, k {c['k']:g}", c) for c in result["corners"]]
    if result["delayed"] is not None:
        rows.append(("+1 sample delay (unannounced)", result["delayed"]))
        rows += [(f"m {c['m']:g}, c {c['c']:g}, k {c['k']:g}, +1", c)
                 for c in result["corners_delayed"]]
    for label, m in rows:
        print(f"{label:30s} {fmt(m['phase_margin_deg'], '9.1f')} "
              f"{fmt(m['gain_margin'], '7.2f')} "
              f"{fmt(m['delay_margin_samples'] if m['stable'] else None, '13.2f')} "
              f"{fmt(m['crossover_hz'], '15.1f')} {'yes' if m['stable'] else 'NO':>7s}")
    print("(an unstable loop has no delay margin: -)")
    if args.out:
        print(f"written: {', '.join(result['written'].values())}")
    return 0


# ---- learning: piezodob learn ----------------------------------------------------------
def _add_learn_parser(sub: Any) -> None:
    lp = sub.add_parser("learn", help="learn a controller's input correction on a tracking "
                        "scenario (iterative learning across trials, or repetitive "
                        "control); write the table, metrics.json and report.html")
    lp.add_argument("scenario", metavar="NAME_OR_FILE")
    lp.add_argument("--controller", required=True, metavar="NAME",
                    help="the feedback controller the learning shapes the reference of")
    lp.add_argument("--method", choices=("ilc", "rc"), default="ilc",
                    help="ilc: learning across trials from rest (default); rc: repetitive "
                    "control over one long run of a periodic reference")
    lp.add_argument("--law", choices=("inverse", "p", "pd"), default="inverse",
                    help="ILC learning law: the loop model's inverse (default), P-type or "
                    "PD-type")
    lp.add_argument("--iterations", type=int, default=10, metavar="N",
                    help="learning updates: trials after the first (ilc) or periods after "
                    "the first (rc); default 10")
    lp.add_argument("--gain", type=float, default=None,
                    help="learning gain (default 0.6 for ilc; rc: the highest of 0.3, 0.2, "
                    "0.1, 0.05 that passes the check)")
    lp.add_argument("--q-cutoff", type=float, default=None, metavar="HZ",
                    help="Q filter cutoff [Hz] (default: the highest that converges "
                    "robustly)")
    lp.add_argument("--q-order", type=int, default=4, metavar="N",
                    help="order of the Q filter's roll-off (default 4)")
    lp.add_argument("--robust-gain", type=float, default=0.2, metavar="FRACTION",
                    help="relative gain error the learning must tolerate besides the "
                    "model's identified bound (default 0.2)")
    lp.add_argument("--robust-delay", type=int, default=None, metavar="SAMPLES",
                    help="samples of unmodelled delay it must tolerate (default 0 when "
                    "the loop's dynamics are identified on the scenario's bench, 1 with "
                    "--model)")
    lp.add_argument("--lead", type=int, default=None, metavar="SAMPLES",
                    help="lead of the P/PD laws (default: from the loop model) and of rc "
                    "(default 1)")
    lp.add_argument("--kp", type=float, default=1.0, help="P gain of --law p/pd (1)")
    lp.add_argument("--kd", type=float, default=0.0, help="D gain of --law pd (0)")
    lp.add_argument("--model", metavar="model.json",
                    help="take the controller's loop dynamics from this model file (as "
                    "identify --dynamics --controller C stores them; default: identify "
                    "them on the scenario's bench)")
    lp.add_argument("--allow-nonmonotone", action="store_true",
                    help="learn (under the guard, with a warning) even when the convergence "
                    "check fails; default: refuse")
    lp.add_argument("--no-guard", action="store_true",
                    help="run every iteration even when the error grows")
    _add_gains_argument(lp)
    lp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key, e.g. reference.period=0.1")
    lp.add_argument("--quick", action="store_true", help="the scenario's shortened run")
    lp.add_argument("--out", default="piezodob-learn", help="output directory (default "
                    "./piezodob-learn): feedforward.json, metrics.json, table.md, "
                    "report.html")
    lp.add_argument("--json", action="store_true", help="print the result as JSON")


@_interruptible
def _cmd_learn(args: argparse.Namespace, progress: _Progress) -> int:
    from piezodob.experiments.config import apply_overrides, load_scenario
    from piezodob.experiments.runner import dumps, resolve_controllers
    from piezodob.report.learning import iteration_table, write_outputs
    from piezodob.studies.learning import LearningSettings, learn, load_loop_model

    settings = LearningSettings(  # refuse bad settings before any simulation
        method=args.method, law=args.law, iterations=args.iterations, gain=args.gain,
        q_cutoff_hz=args.q_cutoff, lead=args.lead, kp=args.kp, kd=args.kd,
        on_nonmonotone="warn" if args.allow_nonmonotone else "refuse",
        guard=not args.no_guard, q_order=args.q_order, robust_gain=args.robust_gain,
        robust_delay=args.robust_delay)
    sc = load_scenario(args.scenario)
    if args.set:
        sc = apply_overrides(sc, args.set)
    if sc.kind != "tracking":
        raise UsageError(f"{args.scenario}: learning needs a tracking scenario, got kind "
                         f"{sc.kind!r}")
    if args.gains:
        sc = _with_gains(sc, args.gains, [args.controller])
    resolve_controllers(sc, [args.controller])  # an unknown name before the model file
    model = None if args.model is None else load_loop_model(args.model, args.controller)
    result = learn(sc, args.controller, model=model, quick=args.quick, progress=progress,
                   **{k: v for k, v in settings.as_dict().items()})
    progress(f"learn: writing the report and figures to {args.out}")
    opts = [("--method", args.method), ("--law", args.law),
            ("--iterations", args.iterations), ("--gain", args.gain),
            ("--q-cutoff", args.q_cutoff), ("--q-order", args.q_order),
            ("--robust-gain", args.robust_gain), ("--robust-delay", args.robust_delay),
            ("--lead", args.lead), ("--kp", args.kp),
            ("--kd", args.kd), ("--model", args.model), ("--gains", args.gains)]
    command = " ".join(shlex.quote(str(a)) for a in [
        "piezodob", "learn", args.scenario, "--controller", args.controller,
        *(x for o, v in opts if v is not None for x in (o, v)),
        *(f"--set={x}" for x in args.set),
        *(["--allow-nonmonotone"] if args.allow_nonmonotone else []),
        *(["--no-guard"] if args.no_guard else []), *(["--quick"] if args.quick else [])])
    paths = write_outputs(result, args.out, command)
    progress.done()
    if args.json:
        print(dumps(result.to_dict() | {"written": {k: str(v) for k, v in paths.items()}}))
    else:
        print(iteration_table(result))
        conv = result.convergence_summary()
        if conv is not None:
            q = ("FIR " + str(conv["q"]) if conv["q_cutoff_hz"] is None
                 else f"cutoff {conv['q_cutoff_hz']:.4g} Hz")
            print(f"\nconvergence check ({conv['law']}, gain {conv['gain']:g}, Q "
                  f"{q}): max |Q(1 - gLG)| = {conv['peak_rho']:.3g},"
                  f" with the bound {conv['peak_rho_robust']:.3g}: "
                  f"{'monotone' if conv['robust'] else 'NOT monotone'}")
        print(f"{result.stopped}; kept iteration {result.best}: RMS "
              f"{result.iterations[result.best]['rms_error_um']:.4g} um "
              f"({result.improvement:.3g}x lower than without learning)")
        print(f"\nwritten: {', '.join(str(p) for p in paths.values())}")
    return 0


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like SIGINT (exit code 143)."""


# ---- the live tuning page (piezodob ui) -------------------------------------------------
def _add_ui_parser(sub: argparse._SubParsersAction) -> None:
    u = sub.add_parser("ui", help="the live tuning page in the browser: gain sliders, the "
                       "time response and Bode plot, a live stage (loopback, a token)")
    u.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; others need --allow-remote)")
    u.add_argument("--port", type=int, default=0, help="TCP port (default 0: any free one)")
    u.add_argument("--allow-remote", action="store_true",
                   help="allow a non-loopback --host (the token, sent in clear over HTTP, is "
                   "then the only protection)")
    u.add_argument("--no-browser", action="store_true", help="do not open a browser")
    u.add_argument("--scenario", metavar="NAME", help="the scenario the page starts with")


def _cmd_ui(args: argparse.Namespace) -> int:
    import webbrowser

    from piezodob.hw.server import is_loopback
    from piezodob.ui.app import UIServer

    server = UIServer(args.host, args.port, allow_remote=args.allow_remote,
                      scenario=args.scenario)
    if not is_loopback(args.host):
        print(f"piezodob ui: warning: serving on {args.host}, not loopback: anyone who can "
              "reach it and sees the URL controls the page (and an armed stage)",
              file=sys.stderr, flush=True)
    print(f"piezodob ui: {server.url}", flush=True)
    print("piezodob ui: open the address above; Ctrl-C stops", file=sys.stderr, flush=True)
    if not args.no_browser:
        threading.Timer(0.5, webbrowser.open, (server.url,)).start()
    try:
        server.serve_forever()  # uvicorn stops gracefully on Ctrl-C / SIGTERM ...
    except KeyboardInterrupt:  # ... and raises the signal again once it has
        pass
    print("piezodob ui: stopped", file=sys.stderr)
    return 0


def _on_sigterm(signum: int, frame: object) -> None:
    raise _Terminated


def _interrupt_behind(exc: BaseException) -> KeyboardInterrupt | None:
    """The SIGINT or SIGTERM that ``exc`` was raised while handling, if any.

    A signal that lands while Python imports a compiled module (a lazy ``import
    scipy.optimize``, say) surfaces as that module's ``ImportError: initialization
    failed``, with the interrupt as its context: it is still an interruption, not a bug.
    """
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def _interrupted(exc: KeyboardInterrupt, argv: Sequence[str]) -> int:
    command = next((a for a in argv if not a.startswith("-")), "")
    if command == "montecarlo":  # a store, not an output set: nothing is discarded
        what = ("the study's store keeps every finished batch; rerun the same command "
                "with --resume to run only the missing ones")
    else:
        what = "the output directory holds its last complete set of outputs"
    print(f"piezodob: interrupted; {what}", file=sys.stderr)
    return 143 if isinstance(exc, _Terminated) else 130


#: the BLAS libraries' thread-count variables the command sets to 1 unless the user set them
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


def _one_blas_thread() -> None:
    """Run BLAS on one thread unless the user chose otherwise: piezodob's matrices are
    small (a 3x3 ``expm``, 2x2 to 20x20 solves) and its parallelism is its own (worker
    threads, Dask processes), so BLAS threads only spin on the other cores: with them,
    ``reproduce --quick`` took a median 12.2 s of CPU with two BLAS threads against 9.4 s
    with one (``benchmarks/bench_commands.py``, load 0.4-1.0).  Takes
    effect only before numpy is first imported (the console script; not a ``main()``
    called from a Python session that has numpy)."""
    import os

    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``piezodob`` console script; returns the exit code.

    BLAS runs on one thread unless ``OPENBLAS_NUM_THREADS`` (``MKL_``, ``BLIS_``) is set
    (:data:`BLAS_THREAD_VARIABLES`).

    SIGTERM is handled like SIGINT: the run stops, its staged outputs are discarded and
    the output directory keeps its previous complete set (exit 143; 130 for SIGINT).
    """
    _one_blas_thread()
    if threading.current_thread() is not threading.main_thread():
        return _main(argv)
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _main(argv)
    finally:
        signal.signal(signal.SIGTERM, old)


def _check_out(command: str, out: str) -> None:
    """Refuse an unusable ``--out`` before any work: empty, or not a writable
    directory (a file for ``identify``) or a path that can become one."""
    import os

    if not out:
        raise UsageError(f"piezodob {command}: --out must not be empty")
    p = Path(out)
    if command == "identify":  # a file
        if p.exists() and not p.is_file():
            raise UsageError(f"--out {out}: exists and is not a regular file")
        parent = p.parent
        if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
            raise UsageError(f"--out {out}: directory {parent} does not exist or is not "
                             "writable")
        return
    if p.exists() and not p.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    probe = p
    while not probe.exists():  # the nearest existing ancestor must be writable
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: {probe} is not a writable directory")


def _one_line_warning(message: Warning | str, category: type[Warning], filename: str,
                      lineno: int, file: Any = None, line: str | None = None) -> None:
    print(f"piezodob: warning: {str(message).splitlines()[0]}", file=sys.stderr)


def _dispatch(args: argparse.Namespace) -> int:
    progress = _Progress(enabled=not (getattr(args, "json", False) or args.quiet))
    if progress.tty and args.command not in ("scenarios", "sim-controller", "ui") and \
            getattr(args, "hw_command", None) != "monitor":  # those print as they go
        # the imports and the setup before a command's first word take seconds on a
        # loaded machine: the heartbeat's clock covers them (on a terminal; a log's
        # first line waits for the command's own first message, and a bad input's
        # error stays the only line)
        progress(f"piezodob {args.command}: starting")
    if warnings.showwarning is _one_line_warning:  # a warning does not land on the line
        def show(message: Warning | str, category: type[Warning], filename: str,
                 lineno: int, file: Any = None, line: str | None = None) -> None:
            progress.interject(f"piezodob: warning: {str(message).splitlines()[0]}")

        warnings.showwarning = show
    try:
        return _run_command(args, progress)
    finally:  # an error's message, too, starts on a clear line
        progress.done()


def _run_command(args: argparse.Namespace, progress: _Progress) -> int:
    if args.command == "tune":
        return _cmd_tune(args, progress)
    if args.command == "learn":
        return _cmd_learn(args, progress)
    if args.command == "scenarios":
        return _cmd_scenarios(args)
    if args.command == "identify":
        return _cmd_identify(args, progress)
    if args.command == "simulate":
        return _cmd_simulate(args, progress)
    if args.command == "montecarlo":
        return _cmd_montecarlo(args, progress)
    if args.command == "export-c":
        return _cmd_export_c(args, progress)
    if args.command == "sim-controller":
        return _cmd_sim_controller(args)
    if args.command == "hw":
        return _cmd_hw(args, progress)
    if args.command == "ui":
        return _cmd_ui(args)
    if args.command == "analyze":
        return _cmd_analyze(args, progress)
    return _cmd_reproduce(args, progress)


def _main(argv: Sequence[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    try:
        args = _parser().parse_args(argv)
        if getattr(args, "out", None) is not None:
            _check_out(args.command, args.out)
        with warnings.catch_warnings():
            if args.strict:
                warnings.simplefilter("error", ModelRangeWarning)
            else:
                warnings.showwarning = _one_line_warning
            return _dispatch(args)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except KeyboardInterrupt as exc:
        return _interrupted(exc, argv)
    except BrokenPipeError:  # the reader went away (`piezodob scenarios | head`): quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a shell reports it
    except (PiezodobError, OSError, ModelRangeWarning) as exc:  # the user's input, the disk
        if (interrupt := _interrupt_behind(exc)) is not None:
            return _interrupted(interrupt, argv)
        if debug:
            traceback.print_exc()
        print(f"piezodob: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
              file=sys.stderr)
        return 2
    except Exception as exc:  # anything else is a bug of piezodob's
        if (interrupt := _interrupt_behind(exc)) is not None:
            return _interrupted(interrupt, argv)
        if debug:
            traceback.print_exc()
        first = str(exc).splitlines()[0] if str(exc) else ""
        print(f"piezodob: internal error ({type(exc).__name__}: {first}) - please report; "
              "rerun with --debug for the traceback", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
