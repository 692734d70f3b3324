"""Identification from real-looking records (issue 13): each stumble of a real record
reproduced on synthetic data with a known answer, and what identify does about it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from piezodob.cli import main
from piezodob.errors import DataError
from piezodob.hysteresis import PrandtlIshlinskii, fit_pi
from piezodob.hysteresis.lag import estimate_lag
from piezodob.hysteresis.signals import decreasing_triangle

# the thresholds identify places on these records (span 100 V, 8 operators: r_i = 6.25 i),
# so that the fits can be exact
R = np.arange(8) * 6.25
W = np.array([1.0, 0.3, 0.25, 0.2, 0.15, 0.1, 0.05, 0.02]) * 1e-6
TRUE = PrandtlIshlinskii(R, W, offset=3e-6)


def _seg(a: float, b: float, n: int = 300) -> np.ndarray:
    return np.linspace(a, b, n)[1:]


def _on_a_branch() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A record cut from a longer one: relaxed, up to 100 V, down to 40 V, then recorded
    (it starts on a descending branch)."""
    hist = np.concatenate([[0.0], _seg(0, 100), _seg(100, 40)])
    rec = np.concatenate([[40.0], _seg(40, 10), _seg(10, 110), _seg(110, 20), _seg(20, 90),
                          _seg(90, 30)])
    _, z = TRUE.apply(hist, return_state=True)
    return rec, np.asarray(TRUE.apply(rec, state=z)), z


def _csv(path: Path, v: np.ndarray, x: np.ndarray, t: np.ndarray | None = None,
         header: str = "v,x") -> Path:
    cols = [v, x] if t is None else [t, v, x]
    np.savetxt(path, np.column_stack(cols), delimiter=",",
               header=header if t is None else "t," + header, comments="")
    return path


def test_estimated_initial_state_recovers_weights_and_state() -> None:
    v, x, z = _on_a_branch()
    relaxed = fit_pi(v, x, thresholds=R)
    assert relaxed.report.max_error_pct > 5.0  # the first branch spoils the relaxed fit
    fit = fit_pi(v, x, thresholds=R, initial_state="estimate")
    np.testing.assert_allclose(fit.model.weights, W, rtol=1e-6)
    assert fit.model.offset == pytest.approx(3e-6, rel=1e-6)
    np.testing.assert_allclose(fit.initial_state, z, rtol=0, atol=1e-6 * 100.0)
    assert fit.report.rms_error_pct < 1e-6 and fit.report.max_error_pct < 1e-6


def test_warmup_settles_the_memory_on_the_first_cycle() -> None:
    v, x, _ = _on_a_branch()
    fit = fit_pi(v, x, thresholds=R, initial_state="warmup")
    # the first cycle (to the second reversal, sample 2 * 299) is left out
    assert fit.first_sample == 2 * 299 + 1
    assert fit.report.rms_error_pct < 1e-6 and fit.report.n_samples == v.size - 599


def test_report_gives_the_error_without_the_first_branch() -> None:
    v, x, _ = _on_a_branch()
    rep = fit_pi(v, x, thresholds=R).report
    assert rep.max_error_pct_settled < rep.max_error_pct


@pytest.mark.parametrize("lag", [0, 5, 17, 40])
def test_lag_is_recovered_within_one_sample_with_1nm_noise(lag: int) -> None:
    _, v = decreasing_triangle(0.0, 100.0, 4, 2.0, 1e-3)
    x = np.asarray(TRUE.apply(v))
    rng = np.random.default_rng(lag)
    xm = np.concatenate([np.full(lag, x[0]), x[: x.size - lag]]) + 1e-9 * rng.standard_normal(
        x.size)
    assert abs(estimate_lag(v, xm, 80).lag - lag) <= 1


def test_flipped_sign_and_butterfly_are_refused_with_the_remedy() -> None:
    v, x, _ = _on_a_branch()
    with pytest.raises(DataError, match=r"x falls as v rises \(correlation -0\.\d+ between v "
                       r"and x\): flip the sign of x \(piezodob identify --invert-x\)"):
        fit_pi(v, -x)
    vb = np.concatenate([np.linspace(-100, 100, 500), np.linspace(100, -100, 500)])
    with pytest.raises(DataError, match="butterfly loop"):
        fit_pi(vb, 1e-6 * np.abs(vb) + 1e-8 * vb)


def test_cli_sign_units_lag_and_report(tmp_path: Path, capsys) -> None:
    _, v = decreasing_triangle(0.0, 100.0, 4, 2.0, 1e-3)
    x = np.asarray(TRUE.apply(v))
    lag = 12
    xm = np.concatenate([np.full(lag, x[0]), x[: x.size - lag]])
    t = np.arange(v.size) * 1e-3
    f = _csv(tmp_path / "rec.csv", v, -xm * 1e6, t, header="V [V],X [um]")
    assert main(["identify", str(f)]) == 2
    assert "--invert-x" in capsys.readouterr().err
    out = tmp_path / "m.json"
    assert main(["identify", str(f), "--invert-x", "--lag", "auto", "--operators", "8",
                 "--json", "--out", str(out)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["lag_samples"] == lag and rep["lag_seconds"] == pytest.approx(0.012)
    assert rep["rms_error_pct"] < 0.01 and rep["x_unit"] == "um"
    saved = json.loads(out.read_text())
    assert saved["lag"] == {"samples": lag, "seconds": pytest.approx(0.012)}
    assert saved["output_range"][1] == pytest.approx(float(x.max()), rel=1e-9)  # in metres
    assert saved["sampling"]["dt"] == pytest.approx(1e-3)


def test_cli_poor_fit_is_not_a_success(tmp_path: Path, capsys) -> None:
    """A strongly lagged record fitted without its lag: exit 2, the likely reasons, and
    nothing written; --accept-poor-fit writes it anyway."""
    _, v = decreasing_triangle(0.0, 100.0, 4, 0.2, 1e-3)  # fast: 0.2 s per cycle
    x = np.asarray(TRUE.apply(v))
    lag = 40
    xm = np.concatenate([np.full(lag, x[0]), x[: x.size - lag]])
    f = _csv(tmp_path / "rec.csv", v, xm)
    out = tmp_path / "m.json"
    assert main(["identify", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "poor fit: RMS error" in err and "x lags v by about 40 samples" in err
    assert "--lag auto" in err
    assert not out.exists()
    assert main(["identify", str(f), "--out", str(out), "--accept-poor-fit"]) == 0
    assert out.exists()
    capsys.readouterr()
    assert main(["identify", str(f), "--lag", "auto", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["lag_samples"] == lag


def test_cli_validates_on_another_record_with_an_offset_drift(tmp_path: Path, capsys) -> None:
    v, x, _ = _on_a_branch()
    f = _csv(tmp_path / "a.csv", v, x)
    # another recording of the stage: another history, and the sensor's zero moved 0.7 um
    hist = np.concatenate([[0.0], _seg(0, 80), _seg(80, 60)])
    v2 = np.concatenate([[60.0], _seg(60, 5), _seg(5, 105), _seg(105, 15)])
    _, z = TRUE.apply(hist, return_state=True)
    x2 = np.asarray(TRUE.apply(v2, state=z)) + 0.7e-6
    g = _csv(tmp_path / "b.csv", v2, x2)
    assert main(["identify", str(f), "--validate", str(g), "--operators", "8", "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)["validation"]
    assert main(["identify", str(f), "--validate", str(g), "--reoffset", "--operators", "8",
                 "--json"]) == 0
    val = json.loads(capsys.readouterr().out)["validation"]
    assert val["offset_change"] == pytest.approx(0.7e-6, rel=1e-6)
    assert val["rms_error_pct"] < 1e-6 < 0.1 < plain["rms_error_pct"]


def test_a_model_used_beyond_its_identified_range_warns(tmp_path: Path, capsys) -> None:
    v = np.concatenate([np.linspace(0, 3.6, 200), np.linspace(3.6, 0.2, 200),
                        np.linspace(0.2, 3.0, 200)])
    x = np.asarray(PrandtlIshlinskii(np.array([0.0, 0.5, 1.0]),
                                     np.array([10e-6, 3e-6, 2e-6])).apply(v))
    f = _csv(tmp_path / "small.csv", v, x)
    assert main(["identify", str(f), "--out", str(tmp_path / "model.json")]) == 0
    scen = tmp_path / "mine.toml"
    scen.write_text('name = "mine"\nkind = "tracking"\nduration = 1.0\n'
                    'controllers = ["ff"]\n[reference]\noffset_um = 150.0\n'
                    'amplitudes_um = [100.0]\nomegas = [3.0]\n[model]\nfile = "model.json"\n')
    capsys.readouterr()
    assert main(["simulate", str(scen)]) == 0
    err = capsys.readouterr().err
    assert "piezodob: warning: " in err and "identified input range [0, 3.6] V" in err
    assert "beyond the model's identified output range" in err
    assert main(["--strict", "simulate", str(scen)]) == 2
    assert "amplifier range [-20, 120] V reaches beyond" in capsys.readouterr().err
