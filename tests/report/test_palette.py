"""The fixed palette: every built-in controller has its own colour, stable everywhere."""

from __future__ import annotations

import re

from piezodob.experiments.registry import CONTROLLERS
from piezodob.report.palette import BUILT_IN, EXTRA, color_of


def test_every_built_in_controller_has_its_own_colour() -> None:
    assert set(CONTROLLERS) <= set(BUILT_IN)
    assert len(set(BUILT_IN.values())) == len(BUILT_IN)
    assert not set(EXTRA) & set(BUILT_IN.values())
    for c in list(BUILT_IN.values()) + list(EXTRA):
        assert re.fullmatch(r"#[0-9a-f]{6}", c)


def test_other_names_get_a_stable_extra_colour() -> None:
    assert color_of("my-controller") in EXTRA
    assert color_of("my-controller") == color_of("my-controller")
    assert color_of("mdob-smc1") == BUILT_IN["mdob-smc1"]
