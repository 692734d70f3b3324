"""The numba version of the control-affine loop (:mod:`piezodob.sim.affine`), kept
only as the reference of the C engine's tests (``tests/_c/test_affine.py``) until
numba leaves: no simulation runs it.  The C that replaces it is
``include/pzd_affine.h`` (:mod:`piezodob._c._affine`):

=====================  ===============================================
numba (here)           C
=====================  ===============================================
``_affine_rhs``        ``pzd_affine_rhs``
``_period``            ``pzd_affine_period``
``tick_sense``         ``pzd_affine_tick_sense`` (``_affine.tick_sense``)
``tick_apply``         ``pzd_affine_tick_apply`` (``_affine.tick_apply``)
``affine_loops[kind]`` ``pzd_affine_loop`` (``_affine.loop``)
=====================  ===============================================

Deleting numba deletes this module (and :mod:`piezodob.plants._examples_numba`).
"""

from __future__ import annotations

import math

import numba

from piezodob._jit import entry, own_index, part, part_of
from piezodob.control.compiled import COMPILED_KINDS, controller_step
from piezodob.plants._examples_numba import _two_link_fb_numba, _xy_stage_fb_numba
from piezodob.plants.general import AFFINE_KIND_TWO_LINK, AFFINE_KIND_XY_STAGE
from piezodob.sim import affine as _affine
from piezodob.sim.components import quantize

__all__ = ["affine_loops", "tick_apply", "tick_sense"]

# (the layout is read through its module: a module-level name here would make the
# layout generator name this module as its home)
(_TS, _NSUB, _DELAY, _ORACLE, _PLANT) = _affine.LOOP_PARAMS.indices(
    "Ts", "n_sub", "delay", "oracle_on", "plant_kind")


# The plant kernels as parts of the RK4 period (their cached entry points serve Python;
# a cached kernel could only be linked as machine code, not inlined, and the loop ran
# about 4x slower that way: piezodob._jit).
_two_link_fb = part_of(_two_link_fb_numba)
_xy_stage_fb = part_of(_xy_stage_fb_numba)


@part(error_model="numpy")
def _affine_rhs(kind, p, X, Xd, u, d, f, b, out):
    """``out = [X', f + b u + d]`` for the order-2 state ``[X, X']``; ``f``, ``b``
    scratch; ``X``, ``Xd`` views of the state made once by the caller."""
    if kind == AFFINE_KIND_TWO_LINK:
        _two_link_fb(X, Xd, p, f, b)
    elif kind == AFFINE_KIND_XY_STAGE:
        _xy_stage_fb(X, Xd, p, f, b)
    m = X.shape[0]
    for i in range(m):
        out[i] = Xd[i]
        acc = 0.0
        for j in range(m):
            acc += b[i, j] * u[j]
        out[m + i] = f[i] + acc + d[i]


@part(error_model="numpy", _nrt=False)
def _period(kind, p, dist_k, n_sub, dt, s, v, st, f, b, k):
    """``n_sub`` classical RK4 steps of ``s`` with the input ``v`` held; ``dist_k``
    ``(n_sub, 3, m)`` the disturbance at the stage times; ``st``, ``f``, ``b``, ``k``
    (4 rows) scratch.  Compiled without reference counting (``_nrt=False``): its array
    arguments and views would otherwise be reference counted on every sub-step."""
    n = s.shape[0]
    m = n // 2
    hh = 0.5 * dt
    h6 = dt / 6.0
    s_X = s[:m]
    s_Xd = s[m:]
    st_X = st[:m]
    st_Xd = st[m:]
    k1 = k[0]
    k2 = k[1]
    k3 = k[2]
    k4 = k[3]
    for j in range(n_sub):
        _affine_rhs(kind, p, s_X, s_Xd, v, dist_k[j, 0], f, b, k1)
        for i in range(n):
            st[i] = s[i] + hh * k1[i]
        _affine_rhs(kind, p, st_X, st_Xd, v, dist_k[j, 1], f, b, k2)
        for i in range(n):
            st[i] = s[i] + hh * k2[i]
        _affine_rhs(kind, p, st_X, st_Xd, v, dist_k[j, 1], f, b, k3)
        for i in range(n):
            st[i] = s[i] + dt * k3[i]
        _affine_rhs(kind, p, st_X, st_Xd, v, dist_k[j, 2], f, b, k4)
        for i in range(n):
            s[i] = s[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@part(error_model="numpy", _nrt=False)
def tick_sense(k, lp, sensor_p, noise, dist, s, y, oracle):
    """``t_k``: ``False`` if the state is not finite; else sample every coordinate
    (noise, then ADC) into ``y`` and set the oracle ``[state, d(t_k)]``.  The
    arguments are the fields of the bundles of the same names."""
    n = s.shape[0]
    m = y.shape[0]
    for i in range(n):
        if not math.isfinite(s[i]):
            return False
    for i in range(m):
        y[i] = quantize(s[i] + noise[k, i], sensor_p)
    if lp[_ORACLE] > 0.0:
        d_k = dist[min(k, dist.shape[0] - 1), 0, 0]
        for i in range(n):
            oracle[i] = s[i]
        for i in range(m):
            oracle[n + i] = d_k[i]
    return True


@part(error_model="numpy", _nrt=False)
def tick_apply(k, lp, pp, dac_p, dist, s, y, u, v_app, v_pending, o_x, o_xd, o_y, o_u,
               o_v, o_f, f, b, kbuf, st):
    """After the controller: ``False`` if the command is not finite; else DAC and
    delay, recording, and the period's RK4 steps of the built-in plant.  Arguments as
    in :func:`tick_sense` (``o_*`` the ``rec_*`` fields, ``f``, ``b``, ``kbuf``, ``st``
    the scratch)."""
    m = y.shape[0]
    delay = lp[_DELAY] > 0.0
    for i in range(m):
        if not math.isfinite(u[i]):
            return False
    for i in range(m):
        v_cmd = quantize(u[i], dac_p)
        if delay:
            v_app[i] = v_pending[i]
            v_pending[i] = v_cmd
        else:
            v_app[i] = v_cmd
    kd = min(k, dist.shape[0] - 1)  # a single row: the same disturbance every period
    d_k = dist[kd, 0, 0]
    for i in range(m):
        o_x[k, i] = s[i]
        o_xd[k, i] = s[m + i]
        o_y[k, i] = y[i]
        o_u[k, i] = u[i]
        o_v[k, i] = v_app[i]
        o_f[k, i] = d_k[i]
    n_sub = int(lp[_NSUB])
    dt = lp[_TS] / n_sub
    if int(lp[_PLANT]) == AFFINE_KIND_TWO_LINK:
        _period(AFFINE_KIND_TWO_LINK, pp, dist[kd], n_sub, dt, s, v_app, st, f, b, kbuf)
    else:
        _period(AFFINE_KIND_XY_STAGE, pp, dist[kd], n_sub, dt, s, v_app, st, f, b, kbuf)
    return True


def _make_loop(kind: int):
    def loop(n_ticks, bench, sc, r, cp, cs):
        lp, pp, sensor_p, dac_p = bench
        noise, dist, ref = sc
        (s, y, u, oracle, v_app, v_pending, o_x, o_xd, o_y, o_u, o_v, o_f, o_sig, f, b,
         kbuf, st) = r
        for k in range(n_ticks):
            if not tick_sense(k, lp, sensor_p, noise, dist, s, y, oracle):
                return k
            controller_step(kind, cp, cs, k, y, ref[k], oracle, u, o_sig[k])
            if not tick_apply(k, lp, pp, dac_p, dist, s, y, u, v_app, v_pending, o_x, o_xd,
                              o_y, o_u, o_v, o_f, f, b, kbuf, st):
                return k
        return n_ticks

    return numba.njit(cache=True, nogil=True, error_model="numpy")(own_index(loop, f"kind{kind}"))


#: The numba loop of each built-in controller kind (compiled on first use, cached): the
#: reference of the C engine's tests; :func:`piezodob.sim.affine.affine_loop` runs the C
#: loop.
affine_loops = {kind: _make_loop(kind) for kind in sorted(COMPILED_KINDS)}

# cached entry points of the numba tick functions: the reference of the C engine's
# tests (tests/_c/test_affine.py); the Python drivers call the C tick functions
# (piezodob._c._affine, include/pzd_affine.h), bit-identical to these
_tick_sense_py = entry(tick_sense)
_tick_apply_py = entry(tick_apply)
_quantize_py = entry(quantize)
