"""The one model check every hysteresis-compensating controller runs
(:func:`piezodob.control.base.check_pi_model`)."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.control import ADRCFeedforward, InverseFeedforward, PIDFeedforward, PiezoSMC
from piezodob.control.base import MAX_OFFSET_TO_SPAN, check_pi_model
from piezodob.control.piezo_smc import PiezoSMC1
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis import PrandtlIshlinskii

# a typical identified model: about 1 um/V, 60 V of thresholds (SI output)
R = np.linspace(0.0, 60.0, 6)
W = np.array([0.6, 0.1, 0.08, 0.06, 0.04, 0.02]) * 1e-6
BUILDERS = [InverseFeedforward, lambda m: PIDFeedforward(m, kp=1.0, ki=1.0), ADRCFeedforward,
            lambda m: PiezoSMC(m, mode="mdob-smc"), lambda m: PiezoSMC1(m, mode="mdob-smc1")]


@pytest.mark.parametrize("build", BUILDERS)
def test_every_controller_refuses_an_offset_that_swamps_float64(build) -> None:
    build(PrandtlIshlinskii(R, W, offset=2e-6))  # a realistic offset is accepted
    with pytest.raises(ParameterError, match=r"model offset 1e\+300 is more than"):
        build(PrandtlIshlinskii(R, W, offset=1e300))


@pytest.mark.parametrize("build", BUILDERS)
def test_every_controller_refuses_a_non_pi_model_with_the_same_type(build) -> None:
    with pytest.raises(PiezodobTypeError, match="PI hysteresis model"):
        build("model")


def test_the_limit_is_relative_to_the_span_over_the_amplifier_range() -> None:
    model = PrandtlIshlinskii(R, W)
    span = float(np.ptp(model.apply(np.concatenate([np.linspace(-20, 120, 65),
                                                    np.linspace(120, -20, 65)]))))
    ok = PrandtlIshlinskii(R, W, offset=0.5 * MAX_OFFSET_TO_SPAN * span)
    assert check_pi_model(ok) is ok
    with pytest.raises(ParameterError, match=r"\[-20, 120\] V"):
        check_pi_model(PrandtlIshlinskii(R, W, offset=2.0 * MAX_OFFSET_TO_SPAN * span))


def test_an_overflowing_output_is_refused() -> None:
    with pytest.raises(ParameterError, match=r"not representable in float64|not finite"):
        check_pi_model(PrandtlIshlinskii(R, np.full(R.size, 1e307)))
