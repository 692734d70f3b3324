"""Real stages: the PI controller workflow over GCS, and a GCS-speaking simulated
controller.

:mod:`~piezodob.hw.gcs`
    the GCS 2 text: error codes, reply formats, the ``DRR?`` array;
:mod:`~piezodob.hw.client`, :mod:`~piezodob.hw.pipython_link`
    the link to a controller: PIPython when installed, else a built-in client;
:mod:`~piezodob.hw.axis`
    an axis in GCS commands, and the safe session around a run;
:mod:`~piezodob.hw.tables`
    the voltage tables and the ``--reference`` language;
:mod:`~piezodob.hw.workflows`
    ``hw identify``, ``hw feedforward``, ``hw monitor``;
:mod:`~piezodob.hw.learn`
    ``hw learn``: learning a periodic motion across wave-generator cycles;
:mod:`~piezodob.hw.stage`, :mod:`~piezodob.hw.server`
    ``piezodob sim-controller``: the simulated bench at the servo rate, in real time,
    behind a GCS server on loopback.
"""

from __future__ import annotations

from piezodob.hw.axis import Axis, driven
from piezodob.hw.client import Link, SocketLink, connect
from piezodob.hw.learn import learn
from piezodob.hw.server import ServerFault, SimController
from piezodob.hw.stage import SimulatedStage
from piezodob.hw.workflows import feedforward, identify, monitor

__all__ = ["Axis", "Link", "ServerFault", "SimController", "SimulatedStage", "SocketLink",
           "connect", "driven", "feedforward", "identify", "learn", "monitor"]
