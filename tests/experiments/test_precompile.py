"""Compiling closed loops ahead in a second process (:mod:`piezodob.experiments.precompile`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from piezodob.control.basic import KIND_INVERSE_FEEDFORWARD
from piezodob.control.pid import KIND_PID_FF
from piezodob.experiments import precompile
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.report.reproduce import PRECOMPILE_AHEAD, _controllers_used

# run in a process of its own on the cache of NUMBA_CACHE_DIR: whether the loop of each
# kind is cached there, and, with "start", the result of precompile.start and wait
PROBE = """
import json, sys
from piezodob.experiments import precompile
kinds = [int(k) for k in sys.argv[2:]]
out = {}
if sys.argv[1] == "start":
    pre = precompile.start({kinds[0]: "ff"})
    out["started"] = pre is not None
    out["ok"] = pre.wait() if pre is not None else None
    pre is not None and pre.stop()
out["cached"] = [precompile.loops_cached([k]) for k in kinds]
print(json.dumps(out))
"""


def _probe(cache: Path, *args: object) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    env.pop("NUMBA_BOUNDSCHECK", None)
    env.pop(precompile.DISABLE_ENV, None)
    res = subprocess.run([sys.executable, "-c", PROBE, *map(str, args)], env=env,
                         capture_output=True, text=True, timeout=600, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_start_compiles_its_loops_into_the_shared_cache(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    ff, pid = KIND_INVERSE_FEEDFORWARD, KIND_PID_FF
    assert _probe(cache, "check", ff, pid) == {"cached": [False, False]}
    # the child start() launches (its real command) writes the ff loop, only that one
    assert _probe(cache, "start", ff, pid) == {"started": True, "ok": True,
                                               "cached": [True, False]}
    # and a second start finds it cached: no child
    assert _probe(cache, "start", ff) == {"started": False, "ok": None, "cached": [True]}


def test_nothing_is_started_when_disabled_single_core_or_cached(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(precompile, "loops_cached", lambda kinds: False)
    monkeypatch.setattr(precompile, "_cache_is_shared", lambda kinds: True)
    for value in ("1", "true", "YES", "on"):
        monkeypatch.setenv(precompile.DISABLE_ENV, value)
        assert precompile.start({KIND_PID_FF: "pid-ff"}) is None
    monkeypatch.delenv(precompile.DISABLE_ENV)
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert precompile.start({KIND_PID_FF: "pid-ff"}) is None
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(precompile, "_cache_is_shared", lambda kinds: False)
    assert precompile.start({KIND_PID_FF: "pid-ff"}) is None  # a per-process cache
    monkeypatch.setattr(precompile, "_cache_is_shared", lambda kinds: True)
    monkeypatch.setattr(precompile, "loops_cached", lambda kinds: True)
    assert precompile.start({KIND_PID_FF: "pid-ff"}) is None


def test_a_child_that_fails_hangs_or_cannot_start_is_reported(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(precompile.DISABLE_ENV, raising=False)
    monkeypatch.setattr(precompile, "loops_cached", lambda kinds: False)
    monkeypatch.setattr(precompile, "_cache_is_shared", lambda kinds: True)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    bad = precompile.start({KIND_PID_FF: "no-such-controller"})  # the child fails
    assert bad is not None and bad.wait() is False
    assert bad.error.startswith("exit 1") and "no-such-controller" in bad.error
    bad.stop()
    real_popen = subprocess.Popen

    def sleeper(args: list[str], **kw: object) -> subprocess.Popen[bytes]:
        return real_popen([sys.executable, "-c", "import time; time.sleep(60)"], **kw)  # type: ignore[call-overload,no-any-return]

    monkeypatch.setattr(subprocess, "Popen", sleeper)
    slow = precompile.start({KIND_PID_FF: "pid-ff"})
    assert slow is not None and slow.wait(timeout=0.5) is False  # stopped, not waited for
    assert slow._proc.poll() is not None and "stopped" in slow.error

    def broken(args: list[str], **kw: object) -> subprocess.Popen[bytes]:
        raise OSError("no interpreter")

    monkeypatch.setattr(subprocess, "Popen", broken)
    assert precompile.start({KIND_PID_FF: "pid-ff"}) is None


def test_reproduce_splits_the_loops_by_kind() -> None:
    model = probe_model()
    for kind, name in PRECOMPILE_AHEAD.items():
        assert build_controller(name, model).kind == kind
    used = _controllers_used()
    assert set(PRECOMPILE_AHEAD.values()) <= set(used)
    here = precompile.one_per_kind(used, skip=PRECOMPILE_AHEAD)
    kinds = [build_controller(n, model).kind for n in here]
    # the parent compiles one controller of every other kind, none of the child's
    assert len(kinds) == len(set(kinds)) and not set(kinds) & set(PRECOMPILE_AHEAD)
    all_kinds = {build_controller(n, model).kind for n in used}
    assert set(kinds) | set(PRECOMPILE_AHEAD) == all_kinds
