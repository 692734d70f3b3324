"""The numba on-disk cache never serves a package kernel compiled from old sources.

The end-to-end tests copy the installed package into a temporary directory,
add two small modules to the copy -- ``_cachetest_a`` defining ``K = 1`` and
``_cachetest_b`` with a cached kernel returning ``_cachetest_a.K`` -- and run
fresh interpreters on the copy, so numba's real on-disk cache is exercised
across processes.  Changing ``K`` in module A only (module B untouched) must
recompile B's kernel; with piezodob's locator disabled numba serves the stale
value, which shows the test can fail.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
import os
import pwd
import shutil
import stat
import subprocess
import sys
import tempfile
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest
from numba.core import caching

import piezodob
from piezodob import _numba_cache
from piezodob._numba_cache import PLAIN_CACHE_ENV, PiezodobCacheLocator

PACKAGE_DIR = Path(piezodob.__file__).resolve().parent
TIMEOUT = 120

MODULE_A = "K = {k}\n"
MODULE_B = textwrap.dedent(
    """
    import numba

    from piezodob import _cachetest_a


    @numba.njit(cache=True)
    def get_k():
        return _cachetest_a.K
    """
)
PROBE = textwrap.dedent(
    """
    import json

    import piezodob
    from piezodob import _cachetest_b

    value = _cachetest_b.get_k()
    stats = _cachetest_b.get_k.stats
    print(json.dumps({
        "value": int(value),
        "hits": sum(stats.cache_hits.values()),
        "misses": sum(stats.cache_misses.values()),
        "cache_path": stats.cache_path,
        "locator": type(_cachetest_b.get_k._cache._impl.locator).__name__,
        "package": piezodob.__file__,
    }))
    """
)
# Variables of the calling environment that would change what is being tested.
_SCRUBBED = (
    "NUMBA_CACHE_DIR",
    "NUMBA_CACHE_LOCATOR_CLASSES",
    "NUMBA_DISABLE_JIT",
    "XDG_CACHE_HOME",
    "PYTHONPATH",
    PLAIN_CACHE_ENV,
)


def _make_copy(root: Path) -> Path:
    """Copy the installed package under ``root`` and add the two test modules.

    Returns the ``piezodob`` directory of the copy.
    """
    pkg = root / "piezodob"
    shutil.copytree(
        PACKAGE_DIR, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc")
    )
    (pkg / "_cachetest_a.py").write_text(MODULE_A.format(k=1))
    (pkg / "_cachetest_b.py").write_text(MODULE_B)
    return pkg


def _env(root: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _SCRUBBED}
    env["PYTHONPATH"] = str(root)
    # Module A is rewritten with a same-size body, possibly within the same
    # second: make sure Python never reuses a stale .pyc of it.
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.update(extra)
    return env


def _run(
    root: Path, env: dict[str, str], prefix: tuple[str, ...] = ()
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*prefix, sys.executable, "-c", PROBE],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        check=False,
    )


def _probe(root: Path, env: dict[str, str], prefix: tuple[str, ...] = ()) -> dict:
    proc = _run(root, env, prefix)
    if proc.returncode != 0:
        pytest.fail(f"probe failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    # The subprocess really imported the copy, not the installed package.
    assert Path(result["package"]).resolve().parent == (root / "piezodob").resolve()
    return result


@pytest.mark.parametrize("where", ["numba_cache_dir", "in_tree"])
def test_changing_another_module_invalidates_cached_kernel(tmp_path: Path, where: str) -> None:
    root = tmp_path / "copy"
    pkg = _make_copy(root)
    if where == "numba_cache_dir":
        cache_dir = tmp_path / "numba-cache"
        env = _env(root, NUMBA_CACHE_DIR=str(cache_dir))
    else:
        cache_dir = pkg / "__pycache__"
        env = _env(root)

    first = _probe(root, env)
    assert first["locator"] == "PiezodobCacheLocator"
    assert Path(first["cache_path"]).resolve().is_relative_to(cache_dir.resolve())
    assert (first["value"], first["hits"], first["misses"]) == (1, 0, 1)

    second = _probe(root, env)  # an unchanged package is served from the cache
    assert (second["value"], second["hits"], second["misses"]) == (1, 1, 0)

    (pkg / "_cachetest_a.py").write_text(MODULE_A.format(k=2))  # module B untouched
    third = _probe(root, env)
    assert (third["value"], third["hits"], third["misses"]) == (2, 0, 1)

    fourth = _probe(root, env)  # and the recompiled kernel is cached again
    assert (fourth["value"], fourth["hits"], fourth["misses"]) == (2, 1, 0)


def test_plain_numba_cache_serves_stale_constant(tmp_path: Path) -> None:
    """Without piezodob's locator the same edit is missed: the test above can fail."""
    root = tmp_path / "copy"
    pkg = _make_copy(root)
    env = _env(root, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"), **{PLAIN_CACHE_ENV: "1"})

    first = _probe(root, env)
    assert first["locator"] != "PiezodobCacheLocator"
    assert (first["value"], first["hits"]) == (1, 0)

    (pkg / "_cachetest_a.py").write_text(MODULE_A.format(k=2))
    stale = _probe(root, env)
    assert (stale["value"], stale["hits"]) == (1, 1)  # K is 2 on disk, 1 is served


def test_locator_ignores_functions_outside_the_package(tmp_path: Path) -> None:
    def outside() -> int:
        return 1

    assert PiezodobCacheLocator.from_function(outside, inspect.getfile(outside)) is None

    mod_file = tmp_path / "elsewhere.py"
    mod_file.write_text("import numba\n\n@numba.njit(cache=True)\ndef f():\n    return 1\n")
    spec = importlib.util.spec_from_file_location("elsewhere_numba_cache_test", mod_file)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    locator = module.f._cache._impl.locator
    assert not isinstance(locator, PiezodobCacheLocator)
    assert locator.get_source_stamp() != PiezodobCacheLocator.get_source_stamp(locator)

    inside = _numba_cache.is_package_source  # any function defined in the package
    ours = PiezodobCacheLocator.from_function(inside, inspect.getfile(inside))
    assert isinstance(ours, PiezodobCacheLocator)
    assert ours.get_source_stamp()[1] == _numba_cache.package_source_hash()


def test_install_is_idempotent_and_first() -> None:
    assert _numba_cache.is_installed()  # importing piezodob installed it
    assert _numba_cache.install() is True
    assert _numba_cache.install() is True
    classes = caching.CacheImpl._locator_classes
    assert classes[0] is PiezodobCacheLocator
    assert sum(cls.__name__ == "PiezodobCacheLocator" for cls in classes) == 1


# --- read-only install, unwritable home --------------------------------------


@pytest.fixture
def shared_tmp() -> Iterator[Path]:
    """A world-traversable scratch directory (pytest's own tmp dirs are private)."""
    base = Path(tempfile.mkdtemp(prefix="piezodob-rocache-"))
    base.chmod(0o755)
    try:
        yield base
    finally:
        for dirpath, dirnames, _ in os.walk(base):
            for name in dirnames:
                os.chmod(os.path.join(dirpath, name), 0o755)
        shutil.rmtree(base, ignore_errors=True)


def _make_read_only(path: Path) -> None:
    for dirpath, dirnames, filenames in os.walk(path):
        for name in filenames:
            os.chmod(os.path.join(dirpath, name), 0o444)
        for name in dirnames:
            os.chmod(os.path.join(dirpath, name), 0o555)
    path.chmod(0o555)


_CAN_WRITE = textwrap.dedent(
    """
    import sys, tempfile
    import numba, piezodob
    try:
        tempfile.TemporaryFile(dir=sys.argv[1]).close()
    except OSError:
        sys.exit(0)
    sys.exit(3)
    """
)


def _unprivileged_prefix(ro_dir: Path, env: dict[str, str]) -> tuple[tuple[str, ...], str]:
    """A command prefix under which ``ro_dir`` is really unwritable, or skip."""
    candidates: list[tuple[str, ...]] = []
    if os.geteuid() != 0:
        candidates.append(())
    else:
        try:
            nobody = pwd.getpwnam("nobody")
        except KeyError:
            nobody = None
        if nobody is not None and shutil.which("setpriv"):
            candidates.append(
                (
                    "setpriv",
                    f"--reuid={nobody.pw_uid}",
                    f"--regid={nobody.pw_gid}",
                    "--clear-groups",
                )
            )
        if nobody is not None and shutil.which("runuser"):
            candidates.append(("runuser", "-u", "nobody", "--"))
        if shutil.which("unshare"):
            # An unmapped user namespace: root loses CAP_DAC_OVERRIDE on the host's
            # files, so the permission bits of root-owned files apply.
            candidates.append(("unshare", "--user"))
    tried = []
    for prefix in candidates:
        try:
            proc = subprocess.run(
                [*prefix, sys.executable, "-c", _CAN_WRITE, str(ro_dir)],
                env=env,
                capture_output=True,
                text=True,
                timeout=TIMEOUT,
                check=False,
            )
        except (OSError, subprocess.SubprocessError) as exc:
            tried.append(f"{' '.join(prefix) or 'as is'}: {exc}")
            continue
        if proc.returncode == 0:
            return prefix, " ".join(prefix)
        tried.append(
            f"{' '.join(prefix) or 'as is'}: rc={proc.returncode} "
            f"{proc.stderr.strip().splitlines()[-1:] or ''}"
        )
    pytest.skip(
        "cannot run the interpreter as a user for whom a read-only directory is "
        f"unwritable (tried: {tried or 'nothing available'})"
    )


def test_read_only_install_and_unwritable_home_fall_back_to_tempdir(shared_tmp: Path) -> None:
    root = shared_tmp / "copy"
    _make_copy(root)
    home = shared_tmp / "home"
    home.mkdir(mode=0o555)
    home.chmod(0o555)
    tmp = shared_tmp / "tmp"
    tmp.mkdir()
    tmp.chmod(0o1777)
    _make_read_only(root)
    env = _env(root, HOME=str(home), TMPDIR=str(tmp))
    prefix, how = _unprivileged_prefix(root / "piezodob", env)

    first = _probe(root, env, prefix)
    assert first["locator"] == "PiezodobCacheLocator", how
    assert Path(first["cache_path"]).resolve().is_relative_to(tmp.resolve()), first
    assert (first["value"], first["hits"]) == (1, 0)
    second = _probe(root, env, prefix)  # the per-user temp cache is reused
    assert (second["value"], second["hits"]) == (1, 1)
    assert second["cache_path"] == first["cache_path"]
    temp_root = Path(first["cache_path"]).parent
    assert stat.S_IMODE(temp_root.stat().st_mode) == 0o700

    # numba's own locators find nowhere to write here: the fallback is what works.
    plain = _run(root, {**env, PLAIN_CACHE_ENV: "1"}, prefix)
    assert plain.returncode != 0
    assert "no locator available" in plain.stderr
