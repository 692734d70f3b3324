"""piezodob._c._play (pzd_play.h) against the defining formulas, bit for bit.

The references (tests/_c/_refs.py) are the formulas in plain Python floats, in the
order of operations pzd_play.h documents: the play operator ``z = max(v - r, min(v + r,
z))``, the dead-zone superpositions, the chain ``c_out + S_post[sum w_i F_ri[S_pre[x -
c_in]]]`` (packed or not) and Kuhnen's state map.  Bit for bit means the float64 bit
patterns (``view(np.uint64)``): NaN payloads and the sign of a zero included.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from piezodob._c import _play as C  # noqa: N812
from piezodob._c import include_dir
from piezodob.hysteresis.play import pack_chain, play

from . import _refs

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wdouble-promotion", "-Wconversion",
          "-Wfloat-equal", "-Wshadow", "-Werror"]
SPECIAL = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.0, 0.5, -0.5, 1e-300])


def bits(a: np.ndarray | float) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64)).view(np.uint64)


def same(a: np.ndarray | float, b: np.ndarray | float) -> bool:
    return bool(np.array_equal(bits(a), bits(b)))


def signal(rng: np.random.Generator, n: int, special: bool = False) -> np.ndarray:
    """A random walk with ties (values on a grid, so max/min meet equal arguments) and,
    with ``special``, a sprinkle of zeros of both signs, infinities and NaNs."""
    x = np.round(np.cumsum(rng.normal(size=n)) * 4) / 4
    x[rng.random(n) < 0.05] = 0.0
    if special and n:
        k = rng.integers(0, n, size=max(1, n // 20))
        x[k] = rng.choice(SPECIAL, size=k.size)
    return x


def dead_zones(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    d = np.round(rng.normal(size=n) * 4) / 4  # positive, negative and zero thresholds
    d[rng.random(n) < 0.2] = 0.0
    return d, rng.normal(size=n)


def chain(rng: np.random.Generator) -> tuple:
    n_pre, n_play, n_post = (int(rng.integers(0, 5)), int(rng.integers(0, 9)),
                             int(rng.integers(0, 5)))
    pre_d, pre_g = dead_zones(rng, n_pre)
    post_d, post_g = dead_zones(rng, n_post)
    r = np.sort(np.abs(np.round(rng.normal(size=n_play) * 4) / 4))
    w = rng.normal(size=n_play)
    return (float(rng.normal()), pre_d, pre_g, r, w, post_d, post_g, float(rng.normal()))


@pytest.mark.parametrize("seed", range(6))
def test_play_kernel(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 400))
    v = signal(rng, n, special=seed % 2 == 1)
    for r in (0.0, -0.0, 0.75, float(abs(rng.normal()))):
        z0 = float(rng.choice(SPECIAL)) if seed > 3 else float(rng.normal())
        o_c, o_n = np.full(n, 7.0), np.full(n, 7.0)
        assert same(C.play_kernel(v, r, z0, o_c), _refs.play(v, r, z0, o_n))
        assert same(o_c, o_n)


def test_play_uses_the_c_kernel() -> None:
    v = signal(np.random.default_rng(1), 300)
    out = np.empty_like(v)
    _refs.play(v, 0.5, 0.25, out)
    assert same(play(v, 0.5, 0.25), out)


@pytest.mark.parametrize("seed", range(4))
def test_deadzone_eval(seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    for n in (0, 1, 3, 8):
        d, g = dead_zones(rng, n)
        for x in [*signal(rng, 20), *SPECIAL]:
            assert same(C.deadzone_eval(float(x), d, g), _refs.deadzone(float(x), d, g))


@pytest.mark.parametrize("seed", range(8))
def test_chain_step_and_apply(seed: int) -> None:
    rng = np.random.default_rng(20 + seed)
    arrays = chain(rng)
    n_play = arrays[3].size
    x = signal(rng, int(rng.integers(0, 300)), special=seed >= 6)
    z0 = rng.normal(size=n_play)
    z_c, z_n = z0.copy(), z0.copy()
    o_c, o_n = np.empty_like(x), np.empty_like(x)
    C.chain_apply(x, z_c, *arrays, o_c)
    for k, xk in enumerate(x):
        o_n[k] = _refs.chain_step(float(xk), z_n, *arrays)
    assert same(o_c, o_n) and same(z_c, z_n)
    z_c, z_n = z0.copy(), z0.copy()
    for xk in x[:50]:
        assert same(C.chain_step(float(xk), z_c, *arrays),
                    _refs.chain_step(float(xk), z_n, *arrays))
        assert same(z_c, z_n)
    # the packed form of the same chain
    q = pack_chain(arrays)
    z_c, z_n = z0.copy(), z0.copy()
    o_p = np.empty_like(x)
    C.packed_chain_apply(x, z_c, q, o_p)
    assert same(o_p, o_c)
    z_c = z0.copy()
    for xk in x[:50]:
        assert same(C.packed_chain_step(float(xk), z_c, q),
                    _refs.packed_step_at(float(xk), z_n, 0, q, 0))
        assert same(z_c, z_n)


def test_packed_chain_step_at_offsets() -> None:
    rng = np.random.default_rng(40)
    arrays = chain(rng)
    q0 = pack_chain(arrays)
    n_play = arrays[3].size
    q = np.concatenate([rng.normal(size=3), q0, rng.normal(size=2)])
    z0 = np.concatenate([rng.normal(size=2), rng.normal(size=n_play), rng.normal(size=4)])
    z_c, z_n = z0.copy(), z0.copy()
    for xk in signal(rng, 60, special=True):
        y_c = C.packed_chain_step_at(float(xk), z_c, 2, q, 3)
        y_n = _refs.packed_step_at(float(xk), z_n, 2, q, 3)
        assert same(y_c, y_n) and same(z_c, z_n)
    assert same(z_c[:2], z0[:2]) and same(z_c[2 + n_play:], z0[2 + n_play:])


@pytest.mark.parametrize("seed", range(4))
def test_operator_outputs(seed: int) -> None:
    rng = np.random.default_rng(50 + seed)
    v = signal(rng, int(rng.integers(0, 500)), special=seed == 3)
    r = np.sort(np.abs(rng.normal(size=int(rng.integers(0, 12)))))
    z0 = rng.normal(size=r.size)
    keep = z0.copy()
    F_c = C.operator_outputs(v, r, z0)
    assert F_c.shape == (v.size, r.size) and F_c.dtype == np.float64
    F_r = np.empty((v.size, r.size))
    for i in range(r.size):  # every column its own play from its own state
        _refs.play(v, float(r[i]), float(z0[i]), F_r[:, i])
    assert same(F_c, F_r)
    assert same(z0, keep)  # not modified


def test_operator_outputs_blocks_and_specials() -> None:
    # every remainder of the four-row, two-operator blocks; NaN, inf and signed zeros in
    # the input, the thresholds and the states
    rng = np.random.default_rng(55)
    for n in (1, 2, 3, 4, 5, 7, 8, 9):
        for m in (1, 2, 3, 5, 6):
            v = rng.choice(SPECIAL, size=n)
            r = rng.choice(SPECIAL, size=m)
            z0 = rng.choice(SPECIAL, size=m)
            F_r = np.empty((n, m))
            for i in range(m):
                _refs.play(v, float(r[i]), float(z0[i]), F_r[:, i])
            assert same(C.operator_outputs(v, r, z0), F_r)


@pytest.mark.parametrize("seed", range(4))
def test_state_map(seed: int) -> None:
    rng = np.random.default_rng(60 + seed)
    n = int(rng.integers(0, 12))
    w, z = rng.normal(size=n), rng.normal(size=n)
    if seed == 3 and n:
        z[0], w[-1] = np.nan, np.inf
    shift = float(rng.normal())
    o_c, o_n = np.full(n, 3.0), np.full(n, 3.0)
    C.state_map(w, z, shift, o_c)
    _refs.state_map_at(w, 0, n, z, 0, shift, o_n, 0)
    assert same(o_c, o_n)
    # on offsets, in one vector as the compensators do (state and scratch)
    s = np.concatenate([rng.normal(size=2), z, np.zeros(n + 1)])
    p = np.concatenate([rng.normal(size=3), w])
    s_c, s_n = s.copy(), s.copy()
    C.state_map_at(p, 3, n, s_c, 2, shift, s_c, 2 + n)
    _refs.state_map_at(p, 3, n, s_n, 2, shift, s_n, 2 + n)
    assert same(s_c, s_n)
    assert same(s_c[2 + n:2 + 2 * n], o_c)


def test_argument_errors() -> None:
    v, o = np.zeros(4), np.zeros(4)
    with pytest.raises(TypeError, match="v must be"):
        C.play_kernel([0.0, 1.0], 0.1, 0.0, o)
    with pytest.raises(TypeError, match="float64"):
        C.play_kernel(np.zeros(4, dtype=np.float32), 0.1, 0.0, o)
    with pytest.raises(TypeError, match="C-contiguous"):
        C.play_kernel(np.zeros(8)[::2], 0.1, 0.0, o)
    with pytest.raises(TypeError, match="writable"):
        ro = np.zeros(4)
        ro.setflags(write=False)
        C.play_kernel(v, 0.1, 0.0, ro)
    with pytest.raises(ValueError, match="same length"):
        C.play_kernel(v, 0.1, 0.0, np.zeros(3))
    with pytest.raises(ValueError, match="dimension"):
        C.play_kernel(np.zeros((2, 2)), 0.1, 0.0, o)
    with pytest.raises(TypeError, match="r must be a real"):
        C.play_kernel(v, "a", 0.0, o)
    with pytest.raises(TypeError, match="takes 4 positional"):
        C.play_kernel(v, 0.1, 0.0)
    with pytest.raises(ValueError, match="same length"):
        C.deadzone_eval(0.0, np.zeros(2), np.zeros(3))
    e = np.zeros(0)
    with pytest.raises(ValueError, match="z and r"):
        C.chain_step(0.0, np.zeros(2), 0.0, e, e, np.zeros(3), np.zeros(3), e, e, 0.0)
    with pytest.raises(ValueError, match="r and w"):
        C.chain_apply(v, np.zeros(3), 0.0, e, e, np.zeros(3), np.zeros(2), e, e, 0.0, o)
    with pytest.raises(ValueError, match="pre_d and pre_g"):
        C.chain_step(0.0, e, 0.0, np.zeros(1), e, e, e, e, e, 0.0)
    with pytest.raises(ValueError, match="x and out"):
        C.chain_apply(v, e, 0.0, e, e, e, e, e, e, 0.0, np.zeros(5))
    with pytest.raises(ValueError, match="r and z0"):
        C.operator_outputs(v, np.zeros(2), np.zeros(3))
    # packed chains: the head, the counts and the play states inside their vectors
    q = pack_chain((0.0, e, e, np.array([0.0, 0.5]), np.array([1.0, 0.5]), e, e, 0.0))
    with pytest.raises(ValueError, match="past the end"):
        C.packed_chain_step(0.0, np.zeros(2), q[:-1])
    with pytest.raises(ValueError, match="head"):
        C.packed_chain_step(0.0, np.zeros(2), q[:4])
    with pytest.raises(ValueError, match="play states"):
        C.packed_chain_step(0.0, np.zeros(1), q)
    with pytest.raises(ValueError, match="play states"):
        C.packed_chain_step_at(0.0, np.zeros(3), 2, q, 0)
    with pytest.raises(ValueError, match="head"):
        C.packed_chain_step_at(0.0, np.zeros(2), 0, q, q.size)
    with pytest.raises(ValueError, match="zo must be >= 0"):
        C.packed_chain_step_at(0.0, np.zeros(2), -1, q, 0)
    with pytest.raises(TypeError, match="qo must be an integer"):
        C.packed_chain_step_at(0.0, np.zeros(2), 0, q, 0.0)
    for bad in (-1.0, np.nan, np.inf, 1e12):
        qb = q.copy()
        qb[3] = bad
        with pytest.raises(ValueError, match="n_play"):
            C.packed_chain_step(0.0, np.zeros(2), qb)
    with pytest.raises(ValueError, match="past the end"):
        C.packed_chain_apply(v, np.zeros(2), q[:-2], o)
    with pytest.raises(ValueError, match="z: 3 values"):
        C.state_map(np.zeros(3), np.zeros(2), 0.0, np.zeros(3))
    with pytest.raises(ValueError, match="out: 3 values"):
        C.state_map(np.zeros(3), np.zeros(3), 0.0, np.zeros(2))
    with pytest.raises(ValueError, match="w: 2 values at offset 2"):
        C.state_map_at(np.zeros(3), 2, 2, np.zeros(5), 0, 0.0, np.zeros(5), 0)
    with pytest.raises(ValueError, match="out: 2 values at offset 4"):
        C.state_map_at(np.zeros(3), 0, 2, np.zeros(5), 0, 0.0, np.zeros(5), 4)
    with pytest.raises(ValueError, match="n must be >= 0"):
        C.state_map_at(np.zeros(3), 0, -1, np.zeros(5), 0, 0.0, np.zeros(5), 0)


def _compilers() -> list[str]:
    return list(dict.fromkeys(c for c in (shutil.which("gcc"), shutil.which("clang")) if c))


@pytest.mark.skipif(not _compilers(), reason="no gcc or clang on PATH")
@pytest.mark.parametrize("real", ["double", "float"])
def test_header_is_strict_clean(tmp_path: Path, real: str) -> None:
    # export-c ships pzd_play.h in the controllers' C, compiled with these flags
    src = tmp_path / "use_play.c"
    src.write_text(
        '#include "pzd_play.h"\n'
        "PZD_REAL use(PZD_REAL x, PZD_REAL *z, const PZD_REAL *q, PZD_REAL *out);\n"
        "PZD_REAL use(PZD_REAL x, PZD_REAL *z, const PZD_REAL *q, PZD_REAL *out)\n"
        "{\n"
        "    pzd_chain c = pzd_chain_unpack(q);\n"
        "    pzd_state_map(q, 3, z, PZD_K(0.5), out);\n"
        "    pzd_chain_apply(&c, q, 3, z, out);\n"
        "    pzd_operator_outputs(q, 2, q, 2, z, out);\n"
        "    return pzd_chain_step(x, z, q) + pzd_deadzone(x, q, 1, 2)\n"
        "        + pzd_play(q, 2, x, x, out) + (PZD_REAL)pzd_packed_length(q);\n"
        "}\n",
        encoding="utf-8")
    for cc in _compilers():
        r = subprocess.run([cc, *STRICT, "-O2", f"-DPZD_REAL={real}", f"-I{include_dir()}",
                            "-c", str(src), "-o", str(tmp_path / "use_play.o")],
                           capture_output=True, text=True, check=False)
        assert r.returncode == 0, f"{cc}: {r.stderr}"
