"""The DP's exact method: a 2-D DP over speed and the schedule lag ``tau = t - S/Vs``.

The per-step and terminal average-speed bounds become lag bounds, enforced exactly through the feasible
lag intervals of every stage and speed node, with checkpointing when the value functions do not fit the
memory budget (``method="exact"`` of :func:`~ecocruise.optimal.solve_dp`, described in :mod:`ecocruise.optimal`). It
is separate from the Lagrange method (:mod:`ecocruise.optimal`), whose 1-D value recursion it uses only to
tell a speed band without any path from lag bounds that cannot be met; the two share the transitions
(:mod:`ecocruise.optimal`) and the result assembly of :mod:`ecocruise.optimal`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ._dp_lagrange import _lagrange_values
from ._dp_transitions import _band_view, _Transitions
from ._dp_types import _BIG, _EPS_S, DPBounds, DPGrid, DPInfeasibleError, _BandInfeasible


@dataclass(frozen=True, eq=False)
class _LagSets:
    """Feasible lag intervals per stage and speed node, and the lag grid of each stage.

    Row ``(k, i)`` may take lags in ``[lo[k, i], hi[k, i]]`` (``feas[k, i]`` False: none; then ``lo = 0``,
    ``hi = -1`` so that every query fails). Lag node ``m`` sits at ``tau = m*h`` for every stage and row;
    the row keeps the nodes ``m_l .. m_r`` inside its interval and two ghost slots ``m_l - 1`` and
    ``m_r + 1`` whose values continue the linear interpolant to the exact interval ends (see
    :func:`_assemble`). Stage ``k`` stores the slots ``m0[k] .. m0[k] + n[k] - 1``.
    """

    lo: np.ndarray
    hi: np.ndarray
    feas: np.ndarray
    m_l: np.ndarray
    m_r: np.ndarray
    m0: np.ndarray
    n: np.ndarray
    h: float
    v_sched_mps: float
    delta: np.ndarray


def _lag_sets(tr: _Transitions, bounds: DPBounds, grid: DPGrid) -> _LagSets:
    """Feasible-lag intervals by a backward recursion of the reachable-set bounds (grid transitions)."""
    p, nv, ds, h = tr.n_stages, tr.n_v, tr.ds_m, grid.tau_step_s
    vs = bounds.v_avg_target_mps
    delta = tr.dt_s - ds / vs
    s = np.arange(p + 1) * ds
    # Per-step average-speed bounds (8d) as lag bounds; tau_0 = 0 (t = S = 0).
    g_lo = s * (1.0 / bounds.v_avg_max_mps - 1.0 / vs)
    g_hi = s * (1.0 / bounds.v_avg_min_mps - 1.0 / vs)
    g_hi[-1] = min(g_hi[-1], 0.0)  # terminal target (8g)
    if bounds.arrival_min_s is not None:
        # The earliest arrival behind a known lead: t(k) >= T_min(k), a lower lag bound tau >= T_min - S/Vs.
        arr = np.asarray(bounds.arrival_min_s, dtype=float)
        if arr.size != p + 1:
            raise ValueError(f"arrival_min_s has {arr.size} times for the road's {p + 1} grid points")
        g_lo = np.maximum(g_lo, arr - s / vs)
    # Forward-reachable lags: tau_1 = delta(Vi), then at most one extreme delta per stage.
    k = np.arange(p + 1)
    r_lo = np.where(k == 0, 0.0, delta[tr.i0] + (k - 1) * delta.min())
    r_hi = np.where(k == 0, 0.0, delta[tr.i0] + (k - 1) * delta.max())
    g_lo = np.maximum.reduce([g_lo, r_lo, np.full(p + 1, -grid.lag_window_s)])
    g_hi = np.minimum.reduce([g_hi, r_hi, np.full(p + 1, grid.lag_window_s)])
    lo = np.empty((p + 1, nv))
    hi = np.empty((p + 1, nv))
    lo[p], hi[p] = g_lo[p], np.where(tr.final_ok, g_hi[p], -np.inf)
    for kk in range(p - 1, -1, -1):
        fin = np.isfinite(tr.cost[kk])
        ok1 = lo[kk + 1] <= hi[kk + 1] + _EPS_S
        hv, pad = _band_view(np.where(ok1, hi[kk + 1], -np.inf), tr.n_band, -np.inf)
        lv, _ = _band_view(np.where(ok1, lo[kk + 1], np.inf), tr.n_band, np.inf)
        s0 = pad + int(tr.d_lo[kk])
        nxt_hi = np.where(fin, hv[s0:s0 + nv], -np.inf).max(axis=1)
        nxt_lo = np.where(fin, lv[s0:s0 + nv], np.inf).min(axis=1)
        hi[kk] = np.minimum(g_hi[kk], nxt_hi - delta)
        lo[kk] = np.maximum(g_lo[kk], nxt_lo - delta)
    feas = hi - lo >= -_EPS_S
    hi = np.where(feas, np.maximum(hi, lo), -1.0)
    lo = np.where(feas, lo, 0.0)
    m_l = np.where(feas, np.ceil(lo / h - 1e-9), 0).astype(np.int64)
    m_r = np.where(feas, np.floor(hi / h + 1e-9), 0).astype(np.int64)
    m0 = np.where(feas, m_l - 1, np.iinfo(np.int64).max).min(axis=1)
    m1 = np.where(feas, m_r + 1, np.iinfo(np.int64).min).max(axis=1)
    none = ~feas.any(axis=1)
    m0 = np.where(none, 0, m0)
    m1 = np.where(none, 1, m1)
    return _LagSets(lo=lo, hi=hi, feas=feas, m_l=m_l, m_r=m_r, m0=m0, n=m1 - m0 + 1, h=h, v_sched_mps=vs,
                    delta=delta)


def _assemble(ls: _LagSets, k: int, nodes: np.ndarray, v_lo: np.ndarray, v_hi: np.ndarray) -> np.ndarray:
    """Stored value array of stage ``k`` from the values at its lag nodes and at the interval ends.

    Slots outside a row's ``m_l - 1 .. m_r + 1`` hold the infeasible marker. The ghost slot below
    ``m_l`` gets the value that makes linear interpolation between it and node ``m_l`` pass through
    ``(lo, v_lo)`` (likewise above ``m_r``), so uniform interpolation on the global grid is exact at the
    feasibility boundary and never mixes in values from outside it.
    """
    h, m0 = ls.h, int(ls.m0[k])
    feas, lo, hi, m_l, m_r = ls.feas[k], ls.lo[k], ls.hi[k], ls.m_l[k], ls.m_r[k]
    cols = m0 + np.arange(nodes.shape[1])[None, :]
    out = np.where(feas[:, None] & (cols >= m_l[:, None]) & (cols <= m_r[:, None]), nodes, _BIG)
    rows = np.arange(out.shape[0])

    def ghost(v_node: np.ndarray, v_end: np.ndarray, gap: np.ndarray) -> np.ndarray:
        bad = (v_node >= _BIG / 2) | (v_end >= _BIG / 2)
        far = gap > 1e-6 * h
        g = np.where(far, v_node + (v_end - v_node) * h / np.where(far, gap, 1.0), v_node)
        return np.where(bad, _BIG, g)

    inner = feas & (m_l <= m_r)
    r = rows[inner]
    if r.size:
        cl, cr = m_l[r] - m0, m_r[r] - m0
        out[r, cl - 1] = ghost(out[r, cl], v_lo[r], m_l[r] * h - lo[r])
        out[r, cr + 1] = ghost(out[r, cr], v_hi[r], hi[r] - m_r[r] * h)
    # An interval inside one cell: both slots of the cell carry the line through its two ends.
    r = rows[feas & (m_l > m_r)]
    if r.size:
        width = hi[r] - lo[r]
        far = width > 1e-6 * h
        slope = np.where(far, (v_hi[r] - v_lo[r]) / np.where(far, width, 1.0), 0.0)
        bad = (v_lo[r] >= _BIG / 2) | (v_hi[r] >= _BIG / 2)
        out[r, m_r[r] - m0] = np.where(bad, _BIG, v_lo[r] + slope * (m_r[r] * h - lo[r]))
        out[r, m_l[r] - m0] = np.where(bad, _BIG, v_lo[r] + slope * (m_l[r] * h - lo[r]))
    return out


def _terminal_values(tr: _Transitions, ls: _LagSets, p: int) -> np.ndarray:
    nv, n = ls.feas.shape[1], int(ls.n[p])
    if tr.soft:
        pen = tr.pen_final
        return _assemble(ls, p, np.repeat(pen[:, None], n, axis=1), pen, pen)
    zero = np.zeros(nv)
    return _assemble(ls, p, np.zeros((nv, n)), zero, zero)


def _terminal_state_values(tr: _Transitions, ls: _LagSets, p: int) -> np.ndarray:
    """:func:`_terminal_values`, stacked ``(2, ...)`` over the driveline states where there is an open one."""
    j = _terminal_values(tr, ls, p)
    return np.stack([j, j]) if tr.has_open else j


def _stage_moves(tr: _Transitions, ls: _LagSets, k: int, jf: np.ndarray, s: np.ndarray, idx: np.ndarray,
                 w: np.ndarray, lo1: np.ndarray, hi1: np.ndarray, n1: int, feas0: np.ndarray,
                 neutral: bool | None) -> np.ndarray:
    """Best move value per row and query lag of stage ``k`` against the flat successor values ``jf``.

    ``neutral``: None for every move, True for the neutral moves only, False for the in-gear ones.
    """
    out = np.full(s.shape, np.inf)
    cost = tr.cost[k]
    fin = np.isfinite(cost) & feas0[:, None]
    if neutral is not None:
        fin &= tr.grid_neutral[k] if neutral else ~tr.grid_neutral[k]
    d0 = int(tr.d_lo[k])
    for b in range(tr.n_band):
        rows = np.flatnonzero(fin[:, b])
        if rows.size == 0:
            continue
        if rows[-1] - rows[0] + 1 == rows.size:
            rows = slice(int(rows[0]), int(rows[-1]) + 1)  # the usual contiguous case: views, not copies
            nxt = np.arange(rows.start + d0 + b, rows.stop + d0 + b)
        else:
            nxt = rows + (d0 + b)
        sr = s[rows]
        bad = sr < lo1[nxt][:, None]
        bad |= sr > hi1[nxt][:, None]
        flat = idx[rows] + (nxt * n1)[:, None]
        a0 = jf.take(flat)
        flat += 1
        val = jf.take(flat)
        val -= a0
        val *= w[rows]
        val += a0
        val += cost[rows, b][:, None]
        val[bad] = np.inf
        if isinstance(rows, slice):
            np.minimum(out[rows], val, out=out[rows])
        else:
            out[rows] = np.minimum(out[rows], val)
    for c in range(tr.n_coast):
        if neutral is not None and tr.coast_opens(c) != neutral:
            continue
        rows = np.flatnonzero((tr.coast_j[c, k] >= 0) & feas0)
        if rows.size == 0:
            continue
        jl = tr.coast_j[c, k, rows]
        a = tr.coast_w[c, k, rows][:, None]
        sr = s[rows]
        bad = (sr < lo1[jl][:, None]) | (sr > hi1[jl][:, None])
        bad |= ((sr < lo1[jl + 1][:, None]) | (sr > hi1[jl + 1][:, None])) & (a > 1e-12)
        flat = idx[rows] + (jl * n1)[:, None]
        wr = w[rows]
        v_lo = jf.take(flat)
        v_lo += wr * (jf.take(flat + 1) - v_lo)
        flat += n1
        v_up = jf.take(flat)
        v_up += wr * (jf.take(flat + 1) - v_up)
        val = v_lo + a * (v_up - v_lo)
        if not tr.coast_free[c]:
            val += tr.coast_fuel[c, rows][:, None]
        val[bad] = np.inf
        out[rows] = np.minimum(out[rows], val)
    return out


def _exact_stage(tr: _Transitions, ls: _LagSets, k: int, j_next: np.ndarray) -> np.ndarray:
    """Stored value array of stage ``k`` ``(n_v, n[k])`` from that of stage ``k + 1`` (Bellman step).

    ``J_k(i, tau) = min_j cost_k(i, j) + J_{k+1}(j, tau + delta_i)`` at the lag nodes and interval ends
    of every row, over the grid successors ``j`` and the coast moves (successor value bilinear in speed and
    lag, plus the move's fuel).
    ``J_{k+1}`` is interpolated linearly on the global lag grid; a lag outside the interval of ``j``
    makes ``j`` infeasible.

    With the open driveline state the arrays are stacked ``(2, ...)`` (engaged, open): in-gear moves lead to
    the engaged values, neutral moves (coast or grid) to the open ones, and from the open state an in-gear
    move pays ``R(V)``: ``J_engaged = min(A, B)``, ``J_open = min(A + R, B)`` with ``A`` the best in-gear and
    ``B`` the best neutral move.
    """
    h = ls.h
    n0, n1 = int(ls.n[k]), int(ls.n[k + 1])
    m0_0, m0_1 = int(ls.m0[k]), int(ls.m0[k + 1])
    feas0 = ls.feas[k]
    lo1, hi1 = ls.lo[k + 1] - _EPS_S, ls.hi[k + 1] + _EPS_S
    # Query lags after this stage: [lo, nodes m0..m0+n0-1, hi] of each row plus its lag increment.
    s = np.empty((tr.n_v, n0 + 2))
    s[:, 0] = ls.lo[k]
    s[:, 1:-1] = (m0_0 + np.arange(n0)) * h
    s[:, -1] = ls.hi[k]
    s += ls.delta[:, None]
    # One global grid for every successor: the weights depend on the query only, not on the successor.
    x = s / h - m0_1
    np.clip(x, 0.0, n1 - 1, out=x)
    idx = np.minimum(x.astype(np.intp), n1 - 2)
    w = x - idx
    if not tr.has_open:
        out = _stage_moves(tr, ls, k, j_next.ravel(), s, idx, w, lo1, hi1, n1, feas0, None)
        return _finish_stage(tr, ls, k, out)
    a_val = _stage_moves(tr, ls, k, j_next[0].ravel(), s, idx, w, lo1, hi1, n1, feas0, False)
    b_val = _stage_moves(tr, ls, k, j_next[1].ravel(), s, idx, w, lo1, hi1, n1, feas0, True)
    out_open = np.minimum(a_val + tr.reengage_kg[:, None], b_val)
    return np.stack([_finish_stage(tr, ls, k, np.minimum(a_val, b_val)), _finish_stage(tr, ls, k, out_open)])


def _finish_stage(tr: _Transitions, ls: _LagSets, k: int, out: np.ndarray) -> np.ndarray:
    """Stored value array of stage ``k`` from the best move values: the soft penalty, the cap and the ghosts."""
    if tr.soft:
        out += tr.pen[:, None]  # the penalty of point k, paid on leaving it (the same for every move)
    np.minimum(out, _BIG, out=out)
    return _assemble(ls, k, out[:, 1:-1], out[:, 0], out[:, -1])


def _interp_rows(j_next: np.ndarray, ls: _LagSets, k1: int, rows: np.ndarray, s: float
                 ) -> tuple[np.ndarray, np.ndarray, int]:
    """Values of rows ``rows`` of stage ``k1`` at lag ``s`` [s], whether ``s`` is in their interval, and
    the lower slot used."""
    n1 = int(ls.n[k1])
    inside = (s >= ls.lo[k1, rows] - _EPS_S) & (s <= ls.hi[k1, rows] + _EPS_S)
    x = min(max(s / ls.h - int(ls.m0[k1]), 0.0), n1 - 1.0)
    idx = min(int(x), n1 - 2)
    w = x - idx
    a0 = j_next[rows, idx]
    a1 = j_next[rows, idx + 1]
    return a0 + w * (a1 - a0), inside, idx


def _exact_step(tr: _Transitions, ls: _LagSets, k: int, v_mps: float, tau_s: float, j_next: np.ndarray,
                opened: bool = False) -> tuple[float, float, int, bool, bool]:
    """Best move over stage ``k`` from the continuous state ``(v_mps, tau_s)`` (``opened``: the driveline
    open; ``j_next`` is then stacked over the states, see :func:`_exact_stage`).

    Returns the next speed [m/s], the next lag [s], the coast move taken (-1: a grid move), whether a
    fallback was needed and whether the driveline is open after the stage.
    """
    s = tau_s + tr.ds_m / v_mps - tr.ds_m / ls.v_sched_mps
    has_open = tr.has_open
    if has_open:
        j, fuel, neu = tr.candidates(k, np.array([v_mps]), with_neutral=True)
        j, fuel, neu = j[0], fuel[0], neu[0]
        r = float(tr.reengage_at(np.array([v_mps]))[0]) if opened else 0.0
        val_e, inside, _ = _interp_rows(j_next[0], ls, k + 1, j, s)
        val_o, _, _ = _interp_rows(j_next[1], ls, k + 1, j, s)
        val = np.where(neu, val_o, val_e + r)
    else:
        j, fuel = tr.candidates(k, np.array([v_mps]))
        j, fuel = j[0], fuel[0]
        neu = np.zeros(j.shape, dtype=bool)
        r = 0.0
        val, inside, _ = _interp_rows(j_next, ls, k + 1, j, s)
    tot = np.where(inside & np.isfinite(fuel), fuel + val, np.inf)
    m = int(np.argmin(tot))
    best = tot[m]
    coast_best = None
    for c in range(tr.n_coast):
        vc, jl, a, ok, fc = tr.coast_landing(k, np.array([v_mps]), c)
        if ok[0]:
            rows = np.array([jl[0], jl[0] + 1])
            opens = has_open and tr.coast_opens(c)
            jn = j_next if not has_open else j_next[1 if opens else 0]
            cv, cin, _ = _interp_rows(jn, ls, k + 1, rows, s)
            c_ok = cin[0] and (cin[1] or a[0] <= 1e-12)
            c_val = cv[0] + a[0] * (cv[1] - cv[0])
            if not tr.coast_free[c]:
                c_val = c_val + fc[0]
            if has_open and not opens and opened:
                c_val = c_val + r
            if c_ok and c_val < best:
                best = c_val
                lo = max(ls.lo[k + 1, rows[0]], ls.lo[k + 1, rows[1]]) if a[0] > 1e-12 else ls.lo[k + 1, rows[0]]
                hi = min(ls.hi[k + 1, rows[0]], ls.hi[k + 1, rows[1]]) if a[0] > 1e-12 else ls.hi[k + 1, rows[0]]
                coast_best = (float(vc[0]), float(np.clip(s, lo, hi)), c, False, bool(opens))
    if coast_best is not None:
        return coast_best
    fallback = not best < _BIG / 2
    if fallback:
        ok = inside & np.isfinite(fuel)
        if not ok.any():
            raise DPInfeasibleError(f"exact DP forward pass left the feasible set at stage {k}")
        m = int(np.argmax(ok))
    jm = int(j[m])
    return float(tr.v[jm]), float(np.clip(s, ls.lo[k + 1, jm], ls.hi[k + 1, jm])), -1, fallback, bool(neu[m])


def _solve_exact(tr: _Transitions, bounds: DPBounds, grid: DPGrid
                 ) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """2-D DP over speed and lag. Returns speeds (P+1) [m/s], coast moves (P; -1: grid move), the implied
    multiplier [kg/s] and run figures."""
    ls = _lag_sets(tr, bounds, grid)
    p, nv = tr.n_stages, tr.n_v
    i0 = tr.i0
    if not (ls.feas[0, i0] and ls.lo[0, i0] - _EPS_S <= 0.0 <= ls.hi[0, i0] + _EPS_S):
        if not tr.soft and _lagrange_values(tr, np.zeros(1))[0][0, 0, i0] >= _BIG / 2:
            # Not the lag bounds: no path keeps the speed band at all.
            raise _BandInfeasible("no feasible speed profile: the torque and speed bounds cannot be met over "
                                  "the whole road")
        raise DPInfeasibleError(
            "no feasible speed profile: from Vi the terminal average-speed target and the per-step "
            "average-speed bounds cannot all be met with the speed and torque bounds "
            f"(lag window +-{grid.lag_window_s} s)")
    stage_bytes = nv * ls.n * 8 * (2 if tr.has_open else 1)
    checkpoint = float(stage_bytes.sum()) / 2**20 > grid.memory_budget_mb
    seg = max(1, int(math.ceil(math.sqrt(p)))) if checkpoint else 1
    if checkpoint:
        need_mb = float(stage_bytes.max()) * (p // seg + seg + 2) / 2**20
        if need_mb > grid.memory_budget_mb:
            warnings.warn(f"exact DP needs about {need_mb:.0f} MB even with checkpoints (budget "
                          f"{grid.memory_budget_mb:.0f} MB); coarsen tau_step_s or lag_window_s", stacklevel=3)
    stored: dict[int, np.ndarray] = {}
    j_terminal = _terminal_state_values(tr, ls, p)
    jn = j_terminal
    for k in range(p - 1, -1, -1):
        jn = _exact_stage(tr, ls, k, jn)
        if not checkpoint or k % seg == 0:
            stored[k] = jn
    passes = 1
    # The road starts with the driveline engaged.
    v0, _, _ = _interp_rows(stored[0][0] if tr.has_open else stored[0], ls, 0, np.array([i0]), 0.0)
    if not v0[0] < _BIG / 2:
        raise DPInfeasibleError("no feasible speed profile for the exact DP (the value at Vi is infeasible)")

    def value(k: int) -> np.ndarray:
        return j_terminal if k == p else stored[k]

    v = np.empty(p + 1)
    v[0] = tr.v[i0]
    move = np.full(p, -1, dtype=np.int8)
    tau = 0.0
    opened = False
    fallbacks = 0
    slopes = []
    seg_start = 0
    while seg_start < p:
        seg_end = min(seg_start + seg, p)
        if checkpoint:
            # Recompute the values of stages seg_start+1 .. seg_end-1 from the checkpoint at seg_end.
            jseg = value(seg_end)
            for k in range(seg_end - 1, seg_start, -1):
                jseg = _exact_stage(tr, ls, k, jseg)
                stored[k] = jseg
            if seg_end - seg_start > 1:
                passes = 2
        for k in range(seg_start, seg_end):
            jn = value(k + 1)
            v[k + 1], tau, move[k], fb, opened = _exact_step(tr, ls, k, float(v[k]), tau, jn, opened)
            if tr.has_open:
                jn = jn[1 if opened else 0]  # the slope below: the values of the state reached
            fallbacks += int(fb)
            if k + 1 < p:
                # Slope dJ/dtau of the nearest speed row at the new state: the implied multiplier.
                i = int(np.clip(round((v[k + 1] - tr.v[0]) / tr.v_step), 0, nv - 1))
                x = min(max(tau / ls.h - int(ls.m0[k + 1]), 0.0), ls.n[k + 1] - 1.0)
                idx = min(int(x), int(ls.n[k + 1]) - 2)
                a0, a1 = jn[i, idx], jn[i, idx + 1]
                if a0 < _BIG / 2 and a1 < _BIG / 2:
                    slopes.append((a1 - a0) / ls.h)
        if checkpoint:
            for k in range(seg_start + 1, seg_end):
                stored.pop(k, None)
        seg_start = seg_end
    lam = float(np.median(slopes)) if slopes else float("nan")
    info = {"n_tau_nodes_max": int(ls.n.max()), "passes": passes, "fallbacks": fallbacks,
            "storage": "checkpoint" if checkpoint else "all"}
    return v, move, lam, info
