"""Compiling the closed loops ahead in a second process (:mod:`piezodob.experiments.precompile`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from piezodob.experiments import precompile
from piezodob.report.reproduce import PRECOMPILE_AHEAD, _controllers_used

PROBE = """
import json, sys
from piezodob.experiments.precompile import loops_cached
print(json.dumps({n: loops_cached([n]) for n in sys.argv[1:]}))
"""


def _env(cache: Path) -> dict[str, str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    env.pop("NUMBA_BOUNDSCHECK", None)
    env.pop(precompile.DISABLE_ENV, None)
    return env


def test_the_child_writes_its_loops_to_the_cache(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    probe = [sys.executable, "-c", PROBE, "ff", "pid-ff"]
    before = json.loads(subprocess.run(probe, env=_env(cache), capture_output=True,
                                       text=True, check=True, timeout=300).stdout)
    assert before == {"ff": False, "pid-ff": False}
    subprocess.run([sys.executable, "-m", "piezodob.experiments.precompile", "ff"],
                   env=_env(cache), check=True, timeout=600)
    after = json.loads(subprocess.run(probe, env=_env(cache), capture_output=True,
                                      text=True, check=True, timeout=300).stdout)
    assert after == {"ff": True, "pid-ff": False}  # its loop, and only its


def test_nothing_is_started_when_disabled_or_cached(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(precompile.DISABLE_ENV, "1")
    assert precompile.start(["ff"]) is None
    monkeypatch.delenv(precompile.DISABLE_ENV)
    monkeypatch.setattr(precompile, "loops_cached", lambda names: True)
    assert precompile.start(["ff"]) is None


def test_a_child_that_fails_or_hangs_changes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(precompile.DISABLE_ENV, raising=False)
    monkeypatch.setattr(precompile, "loops_cached", lambda names: False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    bad = precompile.start(["no-such-controller"])  # the child exits with an error
    assert bad is not None and bad.wait() is False
    real_popen = subprocess.Popen

    def sleeper(args: list[str], **kw: object) -> subprocess.Popen[bytes]:
        return real_popen([sys.executable, "-c", "import time; time.sleep(60)"], **kw)  # type: ignore[call-overload,no-any-return]

    monkeypatch.setattr(subprocess, "Popen", sleeper)
    slow = precompile.start(["ff"])
    assert slow is not None and slow.wait(timeout=0.5) is False  # stopped, not waited for
    assert slow._proc.poll() is not None


def test_reproduce_precompiles_controllers_it_runs() -> None:
    names = _controllers_used()
    assert set(PRECOMPILE_AHEAD) <= set(names)
    assert len(names) == len(set(names))
