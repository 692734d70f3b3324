"""Play operator and classical PI against hand-computed values; PI properties."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.errors import DataError, ParameterError
from piezodob.hysteresis import PrandtlIshlinskii, play
from tests.hysteresis.strategies import polyline

V_HAND = np.array([0.0, 0.5, 2.0, 1.5, 0.5, -1.0, 0.0])


def test_play_hand_values() -> None:
    # r = 1, z_-1 = 0: z_k = max(v_k - 1, min(v_k + 1, z_{k-1}))
    np.testing.assert_array_equal(play(V_HAND, 1.0), [0, 0, 1, 1, 1, 0, 0])


def test_play_initial_consistency() -> None:
    # eq. 27: y(0) = max(x0 - r, min(x0 + r, y0))
    assert play([5.0], 1.0, z0=0.0)[0] == 4.0
    assert play([5.0], 1.0, z0=4.5)[0] == 4.5
    assert play([-5.0], 2.0, z0=0.0)[0] == -3.0


def test_play_zero_threshold_is_identity() -> None:
    v = np.random.default_rng(0).normal(size=50)
    np.testing.assert_array_equal(play(v, 0.0), v)


def test_pi_hand_values() -> None:
    model = PrandtlIshlinskii([0.0, 1.0], [1.0, 0.5], offset=0.1)
    # y = 0.1 + v + 0.5 * play_1(v)
    expected = 0.1 + V_HAND + 0.5 * np.array([0, 0, 1, 1, 1, 0, 0])
    np.testing.assert_allclose(model.apply(V_HAND), expected, rtol=0, atol=1e-15)


def test_step_matches_apply_and_does_not_mutate() -> None:
    model = PrandtlIshlinskii([0.0, 0.7, 2.0], [1.0, 0.4, 0.2], offset=-0.3)
    v = np.random.default_rng(1).normal(size=40).cumsum()
    y_all = model.apply(v)
    z = model.initial_state()
    for k, vk in enumerate(v):
        before = z.copy()
        yk, z_new = model.step(vk, z)
        np.testing.assert_array_equal(z, before)
        assert yk == y_all[k]
        z = z_new


def test_split_evaluation_continues_exactly() -> None:
    model = PrandtlIshlinskii([0.0, 0.7, 2.0], [1.0, 0.4, 0.2])
    v = np.random.default_rng(2).normal(size=300).cumsum()
    y_all, z_all = model.apply(v, return_state=True)
    y1, z1 = model.apply(v[:123], return_state=True)
    y2, z2 = model.apply(v[123:], state=z1, return_state=True)
    np.testing.assert_array_equal(np.concatenate([y1, y2]), y_all)
    np.testing.assert_array_equal(z2, z_all)


MODEL = PrandtlIshlinskii(np.linspace(0.0, 6.0, 13), np.linspace(1.0, 0.1, 13), offset=0.5)


def test_wiping_out() -> None:
    # Two histories that differ only by minor loops inside [0, 10]; once the input
    # exceeds the dominating maximum 10, the minor loops are wiped out: the states
    # (and so all future outputs) are identical.
    _, za = MODEL.apply(polyline([0, 10, 2, 8, 3, 7, 12]), return_state=True)
    _, zb = MODEL.apply(polyline([0, 10, 12]), return_state=True)
    np.testing.assert_allclose(za, zb, rtol=0, atol=1e-12)


def test_congruency_of_minor_loops() -> None:
    # The same minor loop between 4 and 7 entered from two different histories:
    # after the first full traversal the two output loops differ by a constant.
    loop = polyline([4, 7, 4, 7, 4], 30)
    ya = MODEL.apply(np.concatenate([polyline([0, 11, 4]), loop]))[-loop.size :]
    yb = MODEL.apply(np.concatenate([polyline([0, -3, 4]), loop]))[-loop.size :]
    diff = (ya - yb)[30:]  # from the first reversal at 7 on
    np.testing.assert_allclose(diff, diff[0], rtol=0, atol=1e-12)
    assert abs(diff[0]) > 0.1  # the histories really leave different states


@pytest.mark.parametrize("n_per_segment", [1, 3, 17])
def test_rate_independence(n_per_segment: int) -> None:
    # Re-sampling the monotone segments changes nothing at the turning points.
    points = [0.0, 9.0, 1.0, 6.0, -4.0, 3.0]
    ref = MODEL.apply(polyline(points, 50))[::50]
    got = MODEL.apply(polyline(points, n_per_segment))[::n_per_segment]
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("thresholds", "weights", "match"),
    [
        ([0.0, 1.0, 1.0], [1, 1, 1], r"thresholds\[2\]"),
        ([0.0, 2.0, 1.0], [1, 1, 1], r"thresholds\[2\]"),
        ([-1.0, 1.0], [1, 1], r"thresholds\[0\] must be 0"),
        ([0.5, 1.0], [1, 1], r"thresholds\[0\] must be 0"),
        ([0.0, np.nan], [1, 1], r"thresholds\[1\]"),
        ([0.0, 1.0], [1, np.inf], r"weights\[1\]"),
        ([0.0, 1.0], [1], "shape"),
        ([], [], "at least 1"),
    ],
)
def test_bad_parameters(thresholds: list[float], weights: list[float], match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        PrandtlIshlinskii(thresholds, weights)


def test_bad_signal_names_index() -> None:
    with pytest.raises(DataError, match=r"x\[2\]"):
        MODEL.apply([0.0, 1.0, np.nan])
    with pytest.raises(DataError, match="state"):
        MODEL.apply([0.0], state=np.zeros(3))
    with pytest.raises(ParameterError, match="r must be >= 0"):
        play([0.0], -1.0)
