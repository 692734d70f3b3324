"""Control layer: discrete-time controllers and observers.

Knows nothing of the simulator: a controller sees sampled measurements and the
reference, one tick at a time (:mod:`piezodob.control.base`).
"""

from piezodob.control.base import KIND_PYTHON, Controller
from piezodob.control.basic import InverseFeedforward, LinearFeedback, OpenLoop

__all__ = ["KIND_PYTHON", "Controller", "InverseFeedforward", "LinearFeedback", "OpenLoop"]
