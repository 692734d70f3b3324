"""``piezodob reproduce``: every scenario, then metrics.json, traces, figures, report.

Outputs (one consistent set: written into a staging directory inside ``DIR`` and moved
into place when the run has finished, ``DIR/manifest.json`` last; a second run into
``DIR`` is refused while one is running; see :func:`piezodob._io.output_set`)::

    DIR/metrics.json           schema in docs/metrics.md (with the error budget, the
                               fault-injection results and, under "tuned", the tracking
                               scenarios run with the shipped tuned gains)
    DIR/traces/<scenario>.csv  t, reference and, per controller, x, v (and d_hat)
    DIR/figures/*.png          fig08 ... fig13, the controller comparison, (when
                               tuned gains are shipped) default vs tuned overlays and
                               the loop analysis (analysis-bode_loop.png,
                               analysis-disturbance.png)
    DIR/report.html            self-contained (figures embedded): the paper's claims
                               judged on this run's metrics
                               (:mod:`piezodob.report.narrative`), the tables with each
                               row's best marked, the figures, default vs tuned, the
                               loop analysis of mdob-smc and the sine's two best

After the identification, every simulation (each controller of each tracking
scenario, the error-budget variants, the fault scenarios) is independent: they are
all submitted at once to a pool of ``workers`` threads
(:func:`piezodob.experiments.runner.iter_jobs`), and the main thread writes each
scenario's traces and figures as soon as its runs are done, while the others run.
Results are used in a fixed order, so the outputs are the same for any number of
workers.  The error budget's baseline is the scenario's own ``mdob-smc`` run.
"""

from __future__ import annotations

import dataclasses
import io
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

import piezodob
from piezodob._io import atomic_write, output_set
from piezodob.errors import ParameterError
from piezodob.experiments.bench import bench_from
from piezodob.experiments.budget import budget_jobs, budget_metrics, budget_rows
from piezodob.experiments.config import load_scenario
from piezodob.experiments.gains import with_gain_tables
from piezodob.experiments.identification import IdentificationOutcome
from piezodob.experiments.metrics import fault_metrics
from piezodob.experiments.runner import (
    Job,
    TrackingOutcome,
    default_workers,
    iter_jobs,
    jsonable,
    model_for,
    run_scenario,
    tracking_jobs,
    tracking_outcome,
)
from piezodob.report.csvtext import write_csv
from piezodob.report.figures import (
    best_controllers,
    comparison_figure,
    identification_figure,
    overlay_figure,
    tracking_figure,
)
from piezodob.report.html import (
    ReportSection,
    budget_table,
    faults_table,
    figure_html,
    markdown_table,
    render_report,
    table_html,
    tuned_table,
)
from piezodob.report.narrative import narrative_html
from piezodob.studies.tuning import SHIPPED_FILE, shipped_gains

__all__ = ["METRICS_VERSION", "TRACKING_SCENARIOS", "reproduce", "write_traces"]

METRICS_VERSION = 1
TRACKING_SCENARIOS = ("sine", "multisine", "force-dob-late", "force-dob-on", "triangle",
                      "staircase")
BUDGET_SCENARIOS = ("sine", "force-dob-on")
BUDGET_CONTROLLER = "mdob-smc"
FAULT_SCENARIOS = ("faults-nan", "faults-dropout", "faults-stuck", "faults-spike",
                   "faults-saturation")
#: (label, file, scenario, title, with the voltage) of the tracking figures
FIGURES = (
    ("fig09 sine", "fig09_sine.png", "sine", "Fig. 9: x_d = 150 + 120 sin 3t µm", False),
    ("fig10 multisine", "fig10_multisine.png", "multisine",
     "Fig. 10: multi-frequency tracking", False),
    ("fig11 control input", "fig11_control_input.png", "multisine",
     "Fig. 11: control input, multi-frequency tracking", True),
    ("fig12 force, observer late", "fig12_force_dob_late.png", "force-dob-late",
     "Fig. 12: force at 23 s, observer switched on at 47 s", False),
    ("fig13 force, observer on", "fig13_force_dob_on.png", "force-dob-on",
     "Fig. 13: force from 25 s to 50 s, observer on", False),
)
FIGURE_CONTROLLERS = ("ff", "smc", "mdob-smc")
#: the best controllers of a scenario (lowest RMS error) drawn beside those, each with
#: its error in nm at its own scale
FIGURE_BEST = 2
#: the scenario whose controllers (the paper's and its two best) the loop analysis shows
LOOP_SCENARIO = "sine"
#: its figures in the report (``piezodob analyze --out`` draws all five): the loop with
#: its margins and the force's path to the error
LOOP_FIGURES = ("bode_loop", "disturbance")

Progress = Callable[[str], None]


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def _write_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def _write_png(path: Path, fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    data = buf.getvalue()
    _write_bytes(path, data)
    return data


def _loop_section(out: Path, metrics: dict[str, Any]) -> ReportSection:
    """The loop analysis (:mod:`piezodob.report.analysis`) of the paper's controller and
    the two best of the sine (``figures/analysis-*.png`` beside the report)."""
    from piezodob.report.analysis import analysis_section, loop_analysis

    sine = metrics["scenarios"].get(LOOP_SCENARIO, {}).get("controllers", {})
    names = [c for c in dict.fromkeys([BUDGET_CONTROLLER, *best_controllers(sine, 2)])
             if c != "ff"]
    body, figs = analysis_section([loop_analysis(LOOP_SCENARIO, c) for c in names],
                                  heading="", variants=False, figures=LOOP_FIGURES)
    for name, png in figs.items():
        _write_bytes(out / "figures" / name, png)
    return ReportSection(f"Loop analysis: {', '.join(names)} on {LOOP_SCENARIO}", body)


def write_traces(path: Path, outcome: TrackingOutcome) -> None:
    """t, reference and, per controller, x, v (and d_hat), as CSV (``"%.10g"``)."""
    first = next(iter(outcome.results.values()))
    cols = {"t": first.t, "reference_um": first.reference * 1e6}
    for name, r in outcome.results.items():
        cols[f"{name}:x_um"] = r.x * 1e6
        cols[f"{name}:v_V"] = r.v
        if "d_hat" in r.signals:
            cols[f"{name}:d_hat_N"] = r.signals["d_hat"]
    write_csv(path, np.column_stack(list(cols.values())), list(cols))


def _switches(data: dict[str, Any]) -> list[float]:
    s = []
    f = data.get("force") or {}
    if "t_on" in f:
        s.append(f["t_on"])
    if f.get("t_off", float("inf")) != float("inf"):
        s.append(f["t_off"])
    if data.get("observer", {}).get("on"):
        s.append(data["observer"]["on"])
    return s


class _Plan:
    """The simulation jobs of a reproduction, in the order their results are used:
    tracking scenarios, error budgets, fault scenarios."""

    def __init__(self) -> None:
        self.jobs: list[Job[Any]] = []
        self.n_tracking = 0

    def add(self, jobs: list[Job[Any]]) -> slice:
        first = len(self.jobs)
        self.jobs += jobs
        return slice(first, len(self.jobs))

    def start_order(self) -> list[int]:
        """Tracking runs first, in order (their traces and figures are made while
        the rest runs), then the others longest first (no long run left for last)."""
        rest = sorted(range(self.n_tracking, len(self.jobs)), key=lambda i: -self.jobs[i].cost)
        return [*range(self.n_tracking), *rest]


def _scenario(name: str, quick: bool, model: Any) -> tuple[dict[str, Any], Any, Any]:
    """A built-in scenario's timed data, bench and model (as ``run_scenario`` has them)."""
    sc = load_scenario(name)
    data = sc.timed(quick)
    bench = bench_from(data.get("bench", {}), data.get("plant"))
    return data, bench, model_for(data, model, bench, sc.source)


def reproduce(out_dir: str | Path, *, quick: bool = False,
              progress: Progress | None = None, workers: int | None = None,
              extra_sections: Callable[[dict[str, Any]], Sequence[ReportSection]]
              | None = None) -> dict[str, Any]:
    """Run every scenario and write the outputs; return the metrics dictionary.

    Parameters
    ----------
    out_dir : str or Path
        Output directory (created if needed); see the module docstring.
    quick : bool, default False
        Shortened runs.
    progress : callable, optional
        Called with a short message as each step starts (from worker threads too,
        one call at a time).
    workers : int, optional
        Threads for the simulations (default ``os.cpu_count()``; 1 runs everything
        in the calling thread).  The outputs are the same for any number.
    extra_sections : callable, optional
        Called with the metrics once every run is done; the sections it returns
        (:class:`~piezodob.report.html.ReportSection`, e.g. the loop analysis) are
        appended to ``report.html``.

    Returns
    -------
    dict
        The metrics (as in metrics.json) and ``"markdown"``, the results tables.

    Raises
    ------
    ValueError
        ``workers < 1``.
    """
    n_workers = default_workers() if workers is None else int(workers)
    if n_workers < 1:
        raise ParameterError(f"workers must be >= 1, got {workers}")
    info = {"command": "reproduce", "quick": quick, "piezodob_version": piezodob.__version__}
    with output_set(out_dir, info) as stage:
        return _reproduce_into(stage, quick, progress, n_workers, extra_sections)


def _reproduce_into(out: Path, quick: bool, progress: Progress | None, n_workers: int,
                    extra_sections: Callable[[dict[str, Any]], Sequence[ReportSection]]
                    | None = None) -> dict[str, Any]:
    """The body of :func:`reproduce`, writing into the staging directory ``out``."""
    (out / "figures").mkdir(parents=True, exist_ok=True)
    (out / "traces").mkdir(parents=True, exist_ok=True)
    metrics: dict[str, Any] = {"version": METRICS_VERSION,
                               "piezodob_version": piezodob.__version__,
                               "quick": quick, "scenarios": {}}
    ident = cast(IdentificationOutcome, run_scenario(
        load_scenario("identification"), quick=quick, progress=progress,
        workers=n_workers))
    metrics["scenarios"]["identification"] = ident.metrics

    # every simulation left is independent of the others: plan them all, run them on
    # the pool, and use the results in order while the later ones run
    plan = _Plan()
    tracking = []
    for name in TRACKING_SCENARIOS:
        data, bench, model = _scenario(name, quick, ident.model)
        names = list(data["controllers"])
        tracking.append((name, data, bench, model, names,
                         plan.add(tracking_jobs(data, bench, model, names))))
    plan.n_tracking = len(plan.jobs)
    budgets = []
    for name, data, bench, model, names, _ in tracking:
        if name not in BUDGET_SCENARIOS:
            continue
        # the budget's baseline is the scenario's own run of the controller if that
        # had the same bench, model and no faults
        reuse = (BUDGET_CONTROLLER in names and model is ident.model
                 and not data.get("fault"))
        budgets.append((name, data, bench, reuse, plan.add(budget_jobs(
            data, bench, ident.model, BUDGET_CONTROLLER, baseline=not reuse))))
    faults = []
    for name in FAULT_SCENARIOS:
        data, bench, model = _scenario(name, quick, ident.model)
        names = list(data["controllers"])
        faults.append((name, data, names, plan.add(tracking_jobs(data, bench, model, names))))
    tuned = _tuned_plan(plan, tracking)

    pngs: dict[str, bytes] = {}
    outcomes: dict[str, TrackingOutcome] = {}
    with iter_jobs(plan.jobs, n_workers, progress, start_order=plan.start_order()) as results:

        taken = 0

        def take(sl: slice) -> list[Any]:  # the plan's results, consumed in plan order
            nonlocal taken
            if sl.start != taken:
                raise RuntimeError(f"reproduce: results {sl} taken out of order")
            taken = sl.stop
            return [next(results) for _ in range(sl.start, sl.stop)]

        pngs["fig08 identification"] = _write_png(
            out / "figures" / "fig08_identification.png", identification_figure(ident.traces))
        for name, data, _, _, names, sl in tracking:
            oc = tracking_outcome(data, names, take(sl))
            outcomes[name] = oc
            metrics["scenarios"][name] = {"title": data.get("title", name),
                                          "controllers": oc.metrics}
            write_traces(out / "traces" / f"{name}.csv", oc)
            for label, fname, scen, title, volt in FIGURES:
                if scen == name:
                    pngs[label] = _write_png(out / "figures" / fname, tracking_figure(
                        oc, title, [c for c in FIGURE_CONTROLLERS if c in oc.results], volt,
                        _switches(data), best=best_controllers(oc.metrics, FIGURE_BEST)))
        # every tracking metric is in: the comparison too, while the rest runs
        pngs["controller comparison"] = _write_png(
            out / "figures" / "comparison.png", comparison_figure(metrics["scenarios"]))
        budget = {}
        for name, data, bench, reuse, sl in budgets:
            runs = take(sl)
            if reuse:
                runs.insert(0, budget_metrics(data, outcomes[name].results[BUDGET_CONTROLLER]))
            budget[name] = budget_rows(bench, ident.model, runs)
        metrics["error_budget"] = {"controller": BUDGET_CONTROLLER, "scenarios": budget}
        metrics["faults"] = {}
        for name, data, names, sl in faults:
            oc = tracking_outcome(data, names, take(sl))
            span = data.get("fault") or {"t_start": data["force"]["t_on"],
                                         "t_end": data["force"]["t_off"]}
            metrics["faults"][name] = {
                c: fault_metrics(r, span["t_start"], span["t_end"], -20.0, 120.0)
                | {"windows": oc.metrics[c]["windows"]} for c, r in oc.results.items()}

        metrics["tuned"], tuned_runs = _tuned_metrics(tuned, take)
        tuned_pngs = _overlays(out, outcomes, tuned_runs)

    figures = {label: pngs[label] for label in ("fig08 identification",
                                                *(f[0] for f in FIGURES),
                                                "controller comparison")}
    _write_text(out / "metrics.json", json.dumps(jsonable(metrics), indent=2) + "\n")
    sections = [(f"Error budget, {BUDGET_CONTROLLER}, {name}",
                 budget_table(rows, mark_best=True)) for name, rows in budget.items()]
    sections.append(("Fault injection", faults_table(metrics["faults"], mark_best=True)))
    extra = [_tuned_section(metrics, tuned_pngs), _loop_section(out, metrics)]
    if extra_sections is not None:
        extra += list(extra_sections(metrics))
    _write_text(out / "report.html", render_report(
        metrics, figures, sections, narrative=narrative_html(metrics), extra=extra))
    metrics["markdown"] = markdown_table(metrics) + "\n\n" + "\n\n".join(
        f"Error budget, {BUDGET_CONTROLLER}, {name}:\n\n{budget_table(rows)}"
        for name, rows in budget.items()) + "\n\nFault injection:\n\n" + faults_table(
        metrics["faults"]) + "\n\nDefault and tuned gains (RMS error [µm], default → tuned):" \
        "\n\n" + tuned_table(metrics)
    return metrics


def _tuned_plan(plan: _Plan, tracking: list[Any]) -> list[tuple[str, list[str], slice]]:
    """Jobs running each tracking scenario's controllers with the shipped tuned gains
    (:func:`piezodob.studies.tuning.shipped_gains`), after every other job."""
    tables = shipped_gains()
    out = []
    for name, data, bench, model, names, _ in tracking:
        # an empty table ships the controller's defaults: its runs would repeat the default
        # ones (the table says "default -> default" without running them twice)
        tnames = [c for c in names if tables.get(c)]
        if not tnames:
            continue
        tdata = with_gain_tables(data, {c: tables[c] for c in tnames})
        jobs = [dataclasses.replace(j, label=f"{j.label} (tuned)")
                for j in tracking_jobs(tdata, bench, model, tnames)]
        out.append((name, tnames, plan.add(jobs)))
    return out


def _tuned_metrics(tuned: list[tuple[str, list[str], slice]],
                   take: Callable[[slice], list[Any]]
                   ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """metrics.json's ``tuned`` entry (the gains used and each run's metrics) and the
    runs themselves (scenario -> controller -> SimulationResult)."""
    tables = shipped_gains()
    used = sorted({c for _, names, _ in tuned for c in names})
    scen = {}
    runs: dict[str, dict[str, Any]] = {}
    for name, names, sl in tuned:
        got = take(sl)
        scen[name] = {"controllers": {c: m for c, (_, m) in zip(names, got, strict=True)}}
        runs[name] = {c: r for c, (r, _) in zip(names, got, strict=True)}
    return ({"gains_file": f"piezodob/experiments/{SHIPPED_FILE}",
             "gains": {c: tables[c] for c in used}, "scenarios": scen}, runs)


def _overlays(out: Path, outcomes: dict[str, TrackingOutcome],
              tuned_runs: dict[str, dict[str, Any]]) -> dict[str, bytes]:
    """One default-vs-tuned figure per controller with shipped tuned gains, on the
    first tracking scenario it ran on (``figures/tuned_<controller>.png``)."""
    pngs: dict[str, bytes] = {}
    done: set[str] = set()
    for scen, runs in tuned_runs.items():
        for c, r in runs.items():
            if c in done or c not in outcomes[scen].results:
                continue
            done.add(c)
            pngs[f"{c} on {scen}: default and tuned gains"] = _write_png(
                out / "figures" / f"tuned_{c}.png", overlay_figure(
                    outcomes[scen].results[c], r, f"{c} on {scen}: default and tuned gains",
                    c))
    return pngs


def _tuned_section(metrics: dict[str, Any], pngs: dict[str, bytes]) -> ReportSection:
    """The report's default-vs-tuned section: a sentence when no tuned gains are
    shipped (no empty table or figure), else the table and the overlays."""
    heading = "Default and tuned gains"
    if not metrics.get("tuned", {}).get("scenarios"):
        return ReportSection(heading, (
            f"<p>No tuned gains are shipped with this release: "
            f"<code>piezodob/experiments/{SHIPPED_FILE}</code> holds empty tables "
            "(each controller's tuned candidate lost to its defaults on some built-in "
            "scenario; the file's header lists the losses), so <code>--gains tuned</code> "
            "runs the defaults and there is nothing to overlay. <code>piezodob tune</code> "
            "tunes for your own workload.</p>"))
    body = ("<p>RMS error [µm], default → tuned, with the shipped tuned gains "
            f"(<code>piezodob/experiments/{SHIPPED_FILE}</code>); each row's best tuned "
            "value is marked.</p>" + table_html(tuned_table(metrics, mark_best=True)))
    return ReportSection(heading, body + "\n" + "\n".join(
        figure_html(n, p) for n, p in pngs.items()))
