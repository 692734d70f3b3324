"""DynamicsModel: evaluation against scipy.signal (freqz, lfilter), validation, data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.signal

from piezodob.control import DynamicsModel
from piezodob.errors import DataError, ModelFileError, ParameterError

TS = 1e-3


def _model(**kw: object) -> DynamicsModel:
    base: dict[str, object] = dict(num=(0.2, -0.1, 0.05), den=(1.0, -1.2, 0.5), delay=2,
                                   Ts=TS)
    base.update(kw)
    return DynamicsModel(**base)  # type: ignore[arg-type]


def test_frequency_response_matches_freqz_with_the_delay() -> None:
    g = _model()
    f = np.linspace(0.0, 499.0, 57)
    # freqz of z^-d B / A: the numerator with d leading zeros
    b = np.concatenate([np.zeros(g.delay), g.num])
    _, h = scipy.signal.freqz(b, g.den, worN=f, fs=1.0 / TS)
    np.testing.assert_allclose(g.frequency_response(f), h, rtol=1e-12, atol=1e-15)
    assert g.frequency_response(3.0).shape == ()


def test_response_matches_lfilter_and_dc_gain() -> None:
    g = _model()
    u = np.random.default_rng(1).standard_normal(300)
    b = np.concatenate([np.zeros(g.delay), g.num])
    np.testing.assert_allclose(g.response(u), scipy.signal.lfilter(b, g.den, u),
                               rtol=0, atol=1e-14)
    assert g.dc_gain == pytest.approx(0.15 / 0.3, rel=1e-15)
    assert g.frequency_response(0.0) == pytest.approx(g.dc_gain, rel=1e-14)
    # a step settles at the DC gain
    assert g.response(np.ones(2000))[-1] == pytest.approx(g.dc_gain, rel=1e-12)
    # shorter than the delay: all zeros
    assert g.response([1.0]).tolist() == [0.0]


def test_from_transfer_moves_leading_zeros_into_the_delay() -> None:
    # ZOH of 1/(s+1): num = [0, 1-e], den = [1, -e]
    e = np.exp(-TS)
    num, den, _ = scipy.signal.cont2discrete(([1.0], [1.0, 1.0]), TS, method="zoh")
    g = DynamicsModel.from_transfer(num.ravel(), den, TS, delay=1)
    assert g.delay == 2
    assert g.num == pytest.approx((1 - e,), rel=1e-12)
    assert g.den == pytest.approx((1.0, -e), rel=1e-15)
    g2 = DynamicsModel.from_transfer([0.0, 2.0], [2.0, -1.0], TS)
    assert (g2.num, g2.den, g2.delay) == ((1.0,), (1.0, -0.5), 1)


def test_uncertainty_interpolates_in_log_frequency() -> None:
    g = _model(bound_freq_hz=(1.0, 100.0), bound_rel=(0.01, 0.21))
    # log-midpoint 10 Hz: halfway
    assert g.uncertainty(10.0) == pytest.approx(0.11, rel=1e-12)
    np.testing.assert_allclose(g.uncertainty([0.0, 0.5, 1.0, 100.0, 400.0]),
                               [0.01, 0.01, 0.01, 0.21, 0.21])
    assert _model().uncertainty([1.0, 2.0]).tolist() == [0.0, 0.0]


def test_dict_round_trip_is_exact_through_json() -> None:
    g = _model(num=(0.1 + 0.2, 1 / 3), bound_freq_hz=(1.0, 3.0), bound_rel=(0.1, 0.2))
    back = DynamicsModel.from_dict(json.loads(json.dumps(g.to_dict())), "x")
    assert back == g


@pytest.mark.parametrize("kw, match", [
    (dict(den=(2.0, -0.5)), r"den\[0\] must be 1"),
    (dict(den=(1.0, -1.5)), "pole of modulus 1.5"),
    (dict(den=(1.0, -1.0)), "pole of modulus 1"),
    (dict(num=(0.0, 1.0)), r"num\[0\] must be nonzero"),
    (dict(num=(1.0, float("nan"))), r"num\[1\]"),
    (dict(num=()), "num must have at least 1"),
    (dict(delay=-1), "delay must be >= 0"),
    (dict(Ts=0.0), r"Ts must be in"),
    (dict(Ts=2.0), r"Ts must be in"),
    (dict(bound_freq_hz=(1.0, 2.0), bound_rel=(0.1,)), "same length"),
    (dict(bound_freq_hz=(2.0, 1.0), bound_rel=(0.1, 0.1)), "strictly ascending"),
    (dict(bound_freq_hz=(1.0,), bound_rel=(-0.1,)), r"bound_rel\[0\] must be finite and > 0"),
    (dict(bound_freq_hz=(0.0,), bound_rel=(0.1,)), r"bound_freq_hz\[0\]"),
])
def test_validation_names_the_field(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        _model(**kw)


def test_from_dict_errors_name_where_and_key() -> None:
    good = _model().to_dict()
    with pytest.raises(ModelFileError, match=r"m\.json: missing key 'Ts'"):
        DynamicsModel.from_dict({k: v for k, v in good.items() if k != "Ts"}, "m.json")
    with pytest.raises(ModelFileError, match="unknown key 'zz'"):
        DynamicsModel.from_dict({**good, "zz": 1}, "m.json")
    with pytest.raises(ModelFileError, match=r"m.json.num: must be a list"):
        DynamicsModel.from_dict({**good, "num": "1"}, "m.json")
    with pytest.raises(ModelFileError, match=r"m.json.delay: must be an integer"):
        DynamicsModel.from_dict({**good, "delay": 1.0}, "m.json")
    with pytest.raises(ModelFileError, match=r"m\.json: .*pole"):
        DynamicsModel.from_dict({**good, "den": [1.0, -2.0]}, "m.json")
    with pytest.raises(ModelFileError, match="must be an object"):
        DynamicsModel.from_dict([], "m.json")  # type: ignore[arg-type]
    with pytest.raises(DataError, match="f_hz"):
        _model().frequency_response([np.nan])
