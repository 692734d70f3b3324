"""What the paper claims, and whether this run bears it out: the narrative of
``report.html``, computed from the run's own metrics.

Each :class:`Claim` states what the paper (or the README's explanation of why the
baselines beat the proposed controller) says, the test it is put to, the numbers of
this run it rests on and the metrics they come from (their paths in ``metrics.json``).
Its verdict is computed here, from those numbers: a claim that this run contradicts
says so, and one whose metric the run lacks says that.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["Claim", "claims", "narrative_html"]

#: the reduced-order designs (``S = e``, first-order model)
REDUCED = ("adrc1-ff", "smc1", "dob-smc1", "mdob-smc1")
#: the baselines the README says beat the proposed controller on the sine
BASELINES = ("pid-ff", "dob-smc", "adrc-ff")
PROPOSED = "mdob-smc"


@dataclass(frozen=True)
class Claim:
    """One claim and this run's verdict on it.

    Parameters
    ----------
    topic : str
        A short heading.
    statement : str
        What is claimed, with the test it is put to (a threshold or a comparison).
    evidence : str
        This run's numbers (empty when a metric is missing).
    metrics : tuple of str
        The paths in ``metrics.json`` the evidence rests on.
    holds : bool or None
        The verdict (``None``: the run lacks a metric).
    why : str, optional
        The explanation that goes with the claim.
    """

    topic: str
    statement: str
    evidence: str
    metrics: tuple[str, ...]
    holds: bool | None
    why: str = ""


def _get(metrics: Mapping[str, Any], path: str) -> float | None:
    """The finite number at the dotted ``path`` of ``metrics``
    (``scenarios.sine.controllers.ff.rms_error_um``), else None."""
    node: Any = metrics
    for key in path.split("."):
        if not isinstance(node, Mapping) or key not in node:
            return None
        node = node[key]
    if isinstance(node, bool) or not isinstance(node, int | float) or not math.isfinite(node):
        return None
    return float(node)


def _ctrl(scen: str, ctrl: str, window: str | None = None) -> str:
    base = f"scenarios.{scen}.controllers.{ctrl}"
    return f"{base}.windows.{window}.rms_error_um" if window else f"{base}.rms_error_um"


def _um(v: float) -> str:
    return f"{v:.3g} µm"


def _budget_row(metrics: Mapping[str, Any], scen: str, cause: str,
                how: str | None = None) -> dict[str, Any] | None:
    rows = metrics.get("error_budget", {}).get("scenarios", {}).get(scen, [])
    for r in rows:
        if r.get("cause") == cause and (how is None or r.get("how") == how):
            return dict(r)
    return None


def _times(a: float, b: float) -> str:
    """`` (a/b x)`` for a positive ``b``, else nothing."""
    return f" ({a / b:.3g}x)" if b > 0 else ""


def _claim(topic: str, statement: str, paths: tuple[str, ...], metrics: Mapping[str, Any],
           test: Callable[..., tuple[bool, str]], why: str = "") -> Claim:
    vals = [_get(metrics, p) for p in paths]
    if any(v is None for v in vals):
        missing = [p for p, v in zip(paths, vals, strict=True) if v is None]
        return Claim(topic, statement, f"not measured in this run ({', '.join(missing)})",
                     paths, None, why)
    holds, evidence = test(*vals)
    return Claim(topic, statement, evidence, paths, bool(holds), why)


def claims(metrics: Mapping[str, Any]) -> list[Claim]:
    """The claims of the paper and of the README's explanation, judged on ``metrics``
    (the contents of ``metrics.json`` written by ``piezodob reproduce``)."""
    out: list[Claim] = []
    ident = "scenarios.identification"
    out.append(_claim(
        "Identification",
        "The PI model fits the quasi-static identification data, and predicts the "
        "validation record with minor loops, within 1 % RMS of the output range.",
        (f"{ident}.fit_rms_pct", f"{ident}.validation_rms_pct"), metrics,
        lambda f, v: (f < 1.0 and v < 1.0,
                      f"fit {f:.3g} %, validation {v:.3g} % of the range")))
    out.append(_claim(
        "Inverse compensation",
        "Driving the actuator through the model's exact inverse cuts the hysteresis of "
        "the major loop at least tenfold.",
        (f"{ident}.hysteresis_pct_open_loop", f"{ident}.hysteresis_pct_compensated"),
        metrics,
        lambda o, c: (c <= 0 or o / c >= 10.0,
                      f"{o:.3g} % open loop, {c:.3g} % compensated{_times(o, c)}")))
    out.append(_claim(
        "Observer switched on (Fig. 12)",
        f"In force-dob-late, switching on the modified observer reduces {PROPOSED}'s "
        "error under the force at least tenfold.",
        (_ctrl("force-dob-late", PROPOSED, "force_no_dob"),
         _ctrl("force-dob-late", PROPOSED, "force_dob")), metrics,
        lambda a, b: (b <= 0 or a / b >= 10.0,
                      f"{_um(a)} without the observer, {_um(b)} with it{_times(a, b)}")))
    out.append(_claim(
        "Force rejected (Fig. 13)",
        f"In force-dob-on, {PROPOSED} tracks as well during the force as before it "
        "(within 10 %).",
        (_ctrl("force-dob-on", PROPOSED, "before_force"),
         _ctrl("force-dob-on", PROPOSED, "during_force")), metrics,
        lambda a, b: (b <= 1.1 * a, f"{_um(b)} during the force, {_um(a)} before it")))
    out.append(_claim(
        "Better than the conventional SMC",
        f"During the force of force-dob-on, {PROPOSED} is at least tenfold better than "
        "smc (no observer).",
        (_ctrl("force-dob-on", "smc", "during_force"),
         _ctrl("force-dob-on", PROPOSED, "during_force")), metrics,
        lambda s, p: (p <= 0 or s / p >= 10.0,
                      f"smc {_um(s)}, {PROPOSED} {_um(p)}{_times(s, p)}")))
    out += _baseline_claims(metrics)
    out.append(_best_claim(metrics))
    return out


def _baseline_claims(metrics: Mapping[str, Any]) -> list[Claim]:
    """The README's "baselines beat the proposed controller, and why"."""
    out: list[Claim] = []
    row = metrics.get("scenarios", {}).get("sine", {}).get("controllers", {})
    present = [c for c in BASELINES if c in row]
    # the proposed controller and at least one baseline, else "not measured" (all paths)
    paths = tuple(_ctrl("sine", c) for c in (
        (PROPOSED, *present) if PROPOSED in row and present else (PROPOSED, *BASELINES)))
    why = ("The dominant error is the hysteresis-model residual, which the observer treats "
           "as a disturbance; at L = 20 1/s it follows it slowly (Theorem 2: |d - d_hat| "
           "<= |d'| / L, and on the surface |e| <= |d - d_hat| / (eta1 lambda)), while "
           "pid-ff's integral action and dob-smc's boundary-layer gain give more loop gain "
           "at the residual's frequencies.")

    def beaten(p: float, *others: float) -> tuple[bool, str]:
        better = [f"{n} {_um(v)}" for n, v in zip(present, others, strict=True) if v < p]
        worse = [f"{n} {_um(v)}" for n, v in zip(present, others, strict=True) if v >= p]
        text = f"{PROPOSED} {_um(p)}; better: {', '.join(better) or 'none'}"
        if worse:
            text += f"; not better: {', '.join(worse)}"
        return bool(better), text

    out.append(_claim(
        "Baselines beat the proposed controller",
        f"With Table 1's gains, at least one baseline ({', '.join(BASELINES)}) tracks the "
        f"sine better than {PROPOSED}.", paths, metrics, beaten, why))
    causes = metrics.get("error_budget", {}).get("scenarios", {}).get("sine", [])
    resid = _budget_row(metrics, "sine", "hysteresis-model residual")
    if resid is None:
        out.append(Claim("The hysteresis-model residual dominates",
                         f"In {PROPOSED}'s error budget on the sine, the hysteresis-model "
                         "residual is the largest cause.", "not measured in this run",
                         ("error_budget.scenarios.sine",), None))
    else:
        others = [r for r in causes if r["cause"] not in ("baseline", resid["cause"])
                  and not r["cause"].startswith("(law change)")
                  and r["cause"] != "observer bandwidth"]
        worst_other = min(others, key=lambda r: r["change_pct"], default=None)
        holds = worst_other is None or resid["change_pct"] < worst_other["change_pct"]
        ev = (f"removing it: {resid['change_pct']:+.0f} % "
              f"({_um(resid['rms_error_um'])})")
        if worst_other is not None:
            ev += (f"; the next cause ({worst_other['cause']}): "
                   f"{worst_other['change_pct']:+.0f} %")
        out.append(Claim(
            "The hysteresis-model residual dominates",
            f"In {PROPOSED}'s error budget on the sine, removing the hysteresis-model "
            "residual (a truth equal to the identified model) removes more error than "
            "removing any other cause of the bench (noise, creep, sampling, velocity).", ev,
            ("error_budget.scenarios.sine[*].change_pct",), bool(holds),
            "The observer sees the residual as a disturbance and follows it with its "
            "bandwidth L: what it has not followed yet is the tracking error."))
    obs = _budget_row(metrics, "sine", "observer bandwidth")
    if obs is not None:
        out.append(Claim(
            "A faster observer helps",
            f"Raising the observer gain fivefold ({obs['how']}) at least halves "
            f"{PROPOSED}'s error on the sine.",
            f"{obs['change_pct']:+.0f} % ({_um(obs['rms_error_um'])})",
            ("error_budget.scenarios.sine[cause=observer bandwidth].change_pct",),
            obs["change_pct"] <= -50.0,
            "Theorem 2 bounds the observer's error by |d'| / L; L Ts = 0.1 at L = 100 "
            "is still well inside the stability limit 1."))
    fast = _budget_row(metrics, "sine", "sampling and hold, ideal sensor")
    ideal = _budget_row(metrics, "sine", "sensor noise and quantization")
    if fast is not None and ideal is not None:
        a, b = fast["rms_error_um"], ideal["rms_error_um"]
        out.append(Claim(
            "Sampling is not the cause",
            "With an ideal sensor, a 10x faster loop tracks the sine no better than the "
            "1 kHz loop (within 10 %).",
            f"Ts = 0.1 ms {_um(a)}, 1 kHz {_um(b)} (both with an ideal sensor)",
            ("error_budget.scenarios.sine[cause=sampling and hold, ideal sensor]"
             ".rms_error_um",
             "error_budget.scenarios.sine[cause=sensor noise and quantization]"
             ".rms_error_um"), a >= 0.9 * b,
            "With the real 16-bit sensor a faster loop is worse: the velocity difference "
            "quotient turns the 6.9 nm ADC steps into ten times larger velocity noise."))
    out.append(_claim(
        "The error grows with the reference speed",
        f"{PROPOSED}'s error on the multisine is larger than on the sine.",
        (_ctrl("sine", PROPOSED), _ctrl("multisine", PROPOSED)), metrics,
        lambda s, m: (m > s, f"sine {_um(s)}, multisine {_um(m)}")))
    return out


def _best_claim(metrics: Mapping[str, Any]) -> Claim:
    """The reduced-order designs track best (the README's "Best tracking")."""
    row = metrics.get("scenarios", {}).get("sine", {}).get("controllers", {})
    vals = {c: _get(metrics, _ctrl("sine", c)) for c in row}
    ok = {c: v for c, v in vals.items() if v is not None}
    statement = (f"On the sine, a reduced-order design ({', '.join(REDUCED)}) tracks best, "
                 f"at least tenfold better than {PROPOSED} with its defaults.")
    if not ok or PROPOSED not in ok:
        return Claim("Best tracking: reduced-order designs", statement,
                     "not measured in this run", ("scenarios.sine.controllers",), None)
    best = min(ok, key=lambda c: ok[c])
    holds = best in REDUCED and ok[best] > 0 and ok[PROPOSED] / ok[best] >= 10.0
    return Claim("Best tracking: reduced-order designs", statement,
                 f"best: {best} {_um(ok[best])}; {PROPOSED} {_um(ok[PROPOSED])} "
                 f"({ok[PROPOSED] / ok[best]:.3g}x)" if ok[best] > 0 else f"best: {best}",
                 ("scenarios.sine.controllers.*.rms_error_um",), bool(holds),
                 "With Table 1 the actuator is over-damped (poles near -24 and -1476 rad/s): "
                 "the reduced-order designs neglect the fast mass pole and need no velocity "
                 "from a 6.9 nm-quantised position.")


def narrative_html(metrics: Mapping[str, Any]) -> str:
    """The report's "What the paper claims, and this run" section: each claim with its
    verdict, evidence and metrics, computed from ``metrics``."""
    cs = claims(metrics)
    n_ok = sum(c.holds is True for c in cs)
    n_bad = sum(c.holds is False for c in cs)
    e = html.escape
    quick = (" This is a quick run (shortened experiments): its numbers differ from a full "
             "run's, and a claim may fail here that holds there." if metrics.get("quick")
             else "")
    parts = ["<h2>What the paper claims, and what this run shows</h2>",
             f"<p>Each verdict is computed from this run's metrics: {n_ok} of {len(cs)} "
             f"claims hold, {n_bad} do not.{quick}</p>"]
    for c in cs:
        cls, verdict = ({True: ("holds", "holds in this run"),
                         False: ("fails", "does NOT hold in this run"),
                         None: ("unknown", "not measured in this run")})[c.holds]
        parts.append(
            f"<div class='claim {cls}'><p><b>{e(c.topic)}</b>: "
            f"<span class='verdict'>{verdict}</span></p>"
            f"<p>{e(c.statement)}</p><p>Evidence: {e(c.evidence)}. Metric: "
            + ", ".join(f"<code>{e(p)}</code>" for p in c.metrics) + ".</p>"
            + (f"<p>Why: {e(c.why)}</p>" if c.why else "") + "</div>")
    return "\n".join(parts)
