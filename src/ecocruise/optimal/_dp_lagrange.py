"""The DP's Lagrange method: a 1-D DP over speed with stage cost ``fuel + lambda * ds/V``.

A batched bracketing search on the multiplier ``lambda`` [kg/s] meets the terminal average-speed target;
the jump of ``T(lambda)`` left at the root is filled by splicing the paths of neighbouring multipliers
(``method="lagrange"`` of :func:`~ecocruise.optimal.solve_dp`, described in :mod:`ecocruise.optimal`). It is separate
from the exact method (:mod:`ecocruise.optimal`): the two share the transitions
(:mod:`ecocruise.optimal`) and the result assembly of :mod:`ecocruise.optimal`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..model import DriveMode, VehicleParams, stage_fuel_kg, torque_for_step_nm
from ._dp_transitions import _grid_modes, _Transitions
from ._dp_types import _BIG, _EPS_NM, DPBounds, DPGrid, DPInfeasibleError, _BandInfeasible, _BandMissed

#: Lagrange paths (nearest the root multiplier) spliced pairwise at the end of the search.
_N_SPLICE_PATHS = 10
#: Absolute width [kg/s] below which a multiplier bracket is closed (T(lambda) may jump right at 0).
_LAMBDA_ATOL = 1e-9
#: Most sweeps of the multiplier search.
_MAX_SWEEPS = 40


@dataclass(frozen=True, eq=False)
class _LagrangePoint:
    """One evaluated multiplier: |lambda| [kg/s], speeds (P+1), stage fuel and coast moves (P; -1: a grid
    move, else the index of the coast move in ``_Transitions.coast_modes``), trip time [s] and, with a soft
    band, the penalty of each stage's arrival point (P) [kg] (None: hard band), and whether the driveline is
    open at each point (P+1; None: never)."""

    lam: float
    v: np.ndarray
    fuel: np.ndarray
    move: np.ndarray
    time_s: float
    pen: np.ndarray | None = None
    opened: np.ndarray | None = None

    @property
    def score(self) -> np.ndarray:
        """Per-stage objective [kg]: fuel, plus the soft-band penalty."""
        return self.fuel if self.pen is None else self.fuel + self.pen


def _sweep(tr: _Transitions, lams: np.ndarray, n_states: int) -> tuple:
    """The backward sweep's buffers and per-stage constants for ``n_states`` driveline states of ``lams``.

    Returns ``(pad, jp, win, time_cost, values, policy, tot, flat, rows, d_lo, n_c, c_ok, c_any, c_jl)``: the
    padded successor values ``jp`` ``(S*L, n_v + 2 pad)`` and their band windows ``win``, the price of time per
    multiplier and node, the value and policy arrays with the terminal values in place, one stage's total cost
    ``tot`` ``(L, n_v, n_band)`` and its flat view, and the constants hoisted out of the stage loop (it runs P
    times per sweep): the band offsets and the coast moves' availability and lower landing nodes.
    """
    n_l, nv, nb, p = lams.size, tr.n_v, tr.n_band, tr.n_stages
    pad = nv + nb
    jp = np.full((n_states * n_l, nv + 2 * pad), np.inf)
    win = sliding_window_view(jp, nb, axis=1)
    time_cost = lams[:, None] * tr.dt_s[None, :]
    values = np.empty((p + 1, n_states * n_l, nv))
    policy = np.empty((p, n_states * n_l, nv), dtype=np.int16 if nb < 32000 else np.int32)
    values[p] = tr.pen_final if tr.soft else np.where(tr.final_ok, 0.0, _BIG)
    jp[:, pad:pad + nv] = values[p]
    tot = np.empty((n_l, nv, nb))
    flat = tot.reshape(n_l * nv, nb)
    rows = np.arange(n_l * nv)
    n_c = tr.n_coast
    c_ok = tr.coast_j[:n_c] >= 0
    return (pad, jp, win, time_cost, values, policy, tot, flat, rows, tr.d_lo.tolist(), n_c, c_ok,
            c_ok.any(axis=2).tolist(), np.where(c_ok, tr.coast_j[:n_c], 0))


def _lagrange_values(tr: _Transitions, lams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Backward DP for a batch of multipliers.

    Returns the values ``(P+1, S*L, n_v)`` [kg] of fuel + lambda * time and the policy of the grid states
    ``(P, S*L, n_v)`` (band column of the next node, or ``n_band + m`` for coast move ``m``; the price of time
    of a stage depends on its start speed only, so it is added once for every move). ``S`` is the number of
    driveline states: 1 without neutral, else 2, row ``s*L + l`` holding state ``s`` (0 engaged, 1 open) of
    multiplier ``l`` (so rows ``0..L-1`` are always the engaged state the road starts in). Infeasible nodes hold
    values >= ``_BIG / 2`` (finite, so that interpolating a coasting successor never forms ``0 * inf``).

    Notes
    -----
    With the open state the successors of a move do not depend on the state it starts from, only on the move:
    an in-gear move leads to the engaged values, a neutral one (coast or grid) to the open values. So one pass
    forms ``A`` (the best in-gear move) and ``B`` (the best neutral move) per node, and
    ``J_engaged = min(A, B)``, ``J_open = min(A + R(V), B)``.
    """
    if not tr.has_open:
        return _lagrange_values_engaged(tr, lams)
    n_l, nv, nb, p = lams.size, tr.n_v, tr.n_band, tr.n_stages
    # Rows 0..L-1: the engaged successor values, L..2L-1: the open ones.
    pad, jp, win, time_cost, values, policy, tot, flat, rows, d_lo, n_c, c_ok, c_any, c_jl = _sweep(tr, lams, 2)
    tot_b = np.empty((n_l, nv, nb))
    flat_b = tot_b.reshape(n_l * nv, nb)
    neu_any = tr.grid_neutral.any(axis=(1, 2)).tolist()
    r_node = tr.reengage_kg[None, :]
    for k in range(p - 1, -1, -1):
        s0 = pad + d_lo[k]
        np.add(tr.cost[k][None, :, :], win[:n_l, s0:s0 + nv, :], out=tot)
        if neu_any[k]:
            gn = tr.grid_neutral[k]
            np.add(tr.cost[k][None, :, :], win[n_l:, s0:s0 + nv, :], out=tot_b)
            tot[:, gn] = np.inf
            tot_b[:, ~gn] = np.inf
            bb = flat_b.argmin(axis=1)
            jb = flat_b[rows, bb].reshape(n_l, nv)
            bb = bb.reshape(n_l, nv)
        else:
            jb = np.full((n_l, nv), np.inf)
            bb = np.zeros((n_l, nv), dtype=np.int64)
        ba = flat.argmin(axis=1)
        ja = flat[rows, ba].reshape(n_l, nv)
        ba = ba.reshape(n_l, nv)
        for m in range(n_c):
            if not c_any[m][k]:
                continue
            opens = tr.coast_opens(m)
            jl = c_jl[m, k]
            jn = values[k + 1][n_l:] if opens else values[k + 1][:n_l]
            j0 = jn[:, jl]
            cv = j0 + tr.coast_w[m, k][None, :] * (jn[:, jl + 1] - j0)
            if not tr.coast_free[m]:
                cv += tr.coast_fuel[m][None, :]
            if opens:
                use = c_ok[m, k][None, :] & (cv < jb)
                jb = np.where(use, cv, jb)
                bb = np.where(use, nb + m, bb)
            else:
                use = c_ok[m, k][None, :] & (cv < ja)
                ja = np.where(use, cv, ja)
                ba = np.where(use, nb + m, ba)
        ja_open = ja + r_node
        eng_a = ja <= jb
        open_a = ja_open <= jb
        jk = np.concatenate([np.where(eng_a, ja, jb), np.where(open_a, ja_open, jb)])
        policy[k] = np.concatenate([np.where(eng_a, ba, bb), np.where(open_a, ba, bb)])
        jk += np.concatenate([time_cost, time_cost])
        if tr.soft:
            jk += tr.pen  # the penalty of point k, paid on leaving it (the same for every move)
        np.minimum(jk, _BIG, out=jk)
        values[k] = jk
        jp[:, pad:pad + nv] = jk
    return values, policy


def _lagrange_values_engaged(tr: _Transitions, lams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_lagrange_values` with the driveline always engaged (no neutral: one state)."""
    n_l, nv, nb, p = lams.size, tr.n_v, tr.n_band, tr.n_stages
    pad, jp, win, time_cost, values, policy, tot, flat, rows, d_lo, n_c, c_ok, c_any, c_jl = _sweep(tr, lams, 1)
    for k in range(p - 1, -1, -1):
        s0 = pad + d_lo[k]
        np.add(tr.cost[k][None, :, :], win[:, s0:s0 + nv, :], out=tot)
        b = flat.argmin(axis=1)
        jk = flat[rows, b].reshape(n_l, nv)
        b = b.reshape(n_l, nv)
        for m in range(n_c):
            if not c_any[m][k]:
                continue
            jl = c_jl[m, k]
            jn = values[k + 1]
            j0 = jn[:, jl]
            cv = j0 + tr.coast_w[m, k][None, :] * (jn[:, jl + 1] - j0)
            if not tr.coast_free[m]:
                cv += tr.coast_fuel[m][None, :]
            use = c_ok[m, k][None, :] & (cv < jk)
            jk = np.where(use, cv, jk)
            b = np.where(use, nb + m, b)
        policy[k] = b
        jk += time_cost
        if tr.soft:
            jk += tr.pen  # the penalty of point k, paid on leaving it (the same for every move)
        np.minimum(jk, _BIG, out=jk)
        values[k] = jk
        # The window view aliases jp, so the new stage is written only after the gather above.
        jp[:, pad:pad + nv] = jk
    return values, policy


def _lagrange_step(tr: _Transitions, k: int, v_mps: np.ndarray, j_next: np.ndarray,
                   opened: np.ndarray | None = None, j_open: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Best move over stage ``k`` from any speeds ``v_mps`` ``(K,)`` against values ``j_next`` ``(K, n_v)``.

    With the open state, ``opened`` ``(K,)`` says which states start open (an in-gear move pays ``R``) and
    ``j_open`` holds the open successor values (a neutral move leads there). Returns the next speeds [m/s],
    the stage fuel [kg] (with ``R`` where the move re-engages), the coast move taken (-1: a grid move), the
    next node (-1 after a coast) and whether the driveline is open after the stage.
    """
    ar = np.arange(v_mps.size)
    if opened is None:
        j, fuel = tr.candidates(k, v_mps)
        tot = fuel + j_next[ar[:, None], j]
        neu = np.zeros(j.shape, dtype=bool)
        r = np.zeros(v_mps.size)
    else:
        j, fuel, neu = tr.candidates(k, v_mps, with_neutral=True)
        r = np.where(opened, tr.reengage_at(v_mps), 0.0)
        fuel = np.where(neu, fuel, fuel + r[:, None])
        tot = fuel + np.where(neu, j_open[ar[:, None], j], j_next[ar[:, None], j])
    m = tot.argmin(axis=1)
    best = tot[ar, m]
    node = j[ar, m]
    v_next = tr.v[node]
    f = fuel[ar, m]
    now_open = neu[ar, m]
    move = np.full(v_mps.size, -1, dtype=np.int8)
    for c in range(tr.n_coast):
        vc, jl, a, ok, fc = tr.coast_landing(k, v_mps, c)
        opens = opened is not None and tr.coast_opens(c)
        jn = j_open if opens else j_next
        cv = jn[ar, jl] + a * (jn[ar, jl + 1] - jn[ar, jl])
        if opened is not None and not opens:
            fc = fc + r
        if not tr.coast_free[c] or (opened is not None and not opens):
            cv = cv + fc
        use = ok & (cv < best)
        if use.any():
            best = np.where(use, cv, best)
            v_next = np.where(use, vc, v_next)
            f = np.where(use, fc, f)
            node = np.where(use, -1, node)
            now_open = np.where(use, opens, now_open)
            move[use] = c
    return v_next, f, move, node, now_open


def _node_index(tr: _Transitions, v_mps: np.ndarray | float) -> np.ndarray:
    """Speed node of each speed, -1 where it lies between nodes (after a coast)."""
    x = (np.asarray(v_mps, dtype=float) - tr.v[0]) / tr.v_step
    n = np.rint(x)
    return np.where(np.abs(x - n) < 1e-9, n, -1).astype(np.int64)


def _rollout(tr: _Transitions, values: np.ndarray, policy: np.ndarray, v_start: np.ndarray, k_start: int,
             lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Forward pass of ``K`` states from stage ``k_start`` (the driveline engaged); lane ``q`` uses multiplier
    ``lanes[q]``.

    Grid states follow the stored policy; states between nodes (after a coast) re-optimize against the
    stored values. Returns speeds ``(K, P+1)``, stage fuel (with the re-engagement cost on the stage that
    re-engages) and coast moves ``(K, P)`` (-1: grid move; filled from ``k_start``) and whether the driveline
    is open at each point ``(K, P+1)`` (all False without neutral).
    """
    p, nb, nv = tr.n_stages, tr.n_band, tr.n_v
    n_k = v_start.size
    has_open = tr.has_open
    n_lam = values.shape[1] // (2 if has_open else 1)
    v = np.zeros((n_k, p + 1))
    fuel = np.zeros((n_k, p))
    move = np.full((n_k, p), -1, dtype=np.int8)
    opened = np.zeros((n_k, p + 1), dtype=bool)
    v[:, k_start] = v_start
    node = _node_index(tr, v_start)
    st = np.zeros(n_k, dtype=bool)
    c_opens = np.array([tr.coast_opens(c) for c in range(tr.n_coast)] or [False])
    # Speeds padded so that the (discarded) grid move of a lane between nodes never indexes off the grid.
    pad = nv + nb
    v_pad = np.concatenate([np.full(pad, tr.v[0]), tr.v, np.full(pad, tr.v[-1])])
    for k in range(k_start, p):
        nd = np.maximum(node, 0)
        row = lanes + n_lam * st if has_open else lanes
        b = policy[k][row, nd]
        nxt = nd + (int(tr.d_lo[k]) + b)
        vk = v_pad[nxt + pad]
        is_c = b >= nb
        if is_c.any():
            c = np.where(is_c, b - nb, 0)
            vk = np.where(is_c, tr.coast_v[c, k, nd], vk)
            fk = np.where(is_c, tr.coast_fuel[c, nd], tr.cost[k][nd, np.minimum(b, nb - 1)])
            nxt = np.where(is_c, -1, nxt)
            ck = np.where(is_c, c, -1).astype(np.int8)
        else:
            c = np.zeros(n_k, dtype=np.int64)
            fk = tr.cost[k][nd, b]
            ck = np.full(n_k, -1, dtype=np.int8)
        if has_open:
            now_open = np.where(is_c, c_opens[c], tr.grid_neutral[k][nd, np.minimum(b, nb - 1)])
            fk = np.where(st & ~now_open, fk + tr.reengage_kg[nd], fk)
        off = np.flatnonzero(node < 0)
        if off.size:
            if has_open:
                vo, fo, co, no, so = _lagrange_step(tr, k, v[off, k], values[k + 1][lanes[off]], st[off],
                                                    values[k + 1][lanes[off] + n_lam])
                now_open[off] = so
            else:
                vo, fo, co, no, _ = _lagrange_step(tr, k, v[off, k], values[k + 1][lanes[off]])
            vk[off], fk[off], ck[off], nxt[off] = vo, fo, co, no
        v[:, k + 1], fuel[:, k], move[:, k] = vk, fk, ck
        if has_open:
            st = now_open
            opened[:, k + 1] = st
        node = nxt
    return v, fuel, move, opened


def _steady_lambda(params: VehicleParams, v_mps: float) -> float:
    """Multiplier [kg/s] that makes steady cruise at ``v_mps`` on a level road stationary.

    Notes
    -----
    With fuel per metre ``f(V) = mdot(V, T_eq(V)) / V`` the Lagrangian per metre ``f(V) + lambda/V`` is
    stationary at ``lambda = V^2 f'(V)``; it seeds the multiplier search.
    """
    h = 1e-3 * v_mps
    v = np.array([v_mps - h, v_mps + h])
    f = stage_fuel_kg(v, torque_for_step_nm(v, v, 0.0, params, 1.0), params, 1.0)
    return float(v_mps**2 * (f[1] - f[0]) / (2 * h))


def _path_splices(tr: _Transitions, paths: list[_LagrangePoint], meets
                  ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Least-fuel path meeting the target among the evaluated paths and their single switches.

    Returns (speeds, coast moves, objective [kg]: fuel plus a soft band's penalty), or None if none meets it.

    Notes
    -----
    ``T(lambda)`` jumps where a whole stretch (a long flat, say) switches speed node at once; neighbouring
    multipliers then bracket the target with paths that are both (nearly) optimal for the Lagrangian at
    the root. Following path ``A`` up to node ``k`` and path ``B`` from node ``k + 1`` on, joined by the
    one stage ``A[k] -> B[k+1]`` (kept only if its torque is within bounds), gives trip times that fill
    the jump in steps of about one stage's time difference. Every ordered pair and every ``k`` is scored
    at once from prefix and suffix sums.
    """
    ds = tr.ds_m
    best_f, best = np.inf, None
    scores = [q.score for q in paths]
    for q, sc in zip(paths, scores, strict=True):
        if meets(q.time_s) and sc.sum() < best_f:
            best_f, best = float(sc.sum()), (q.v, q.move)
    pre = [(np.concatenate([[0.0], np.cumsum(ds / q.v[:-1])]), np.concatenate([[0.0], np.cumsum(sc)]))
           for q, sc in zip(paths, scores, strict=True)]
    suf = [(np.concatenate([np.cumsum((ds / q.v[:-1])[::-1])[::-1], [0.0]]),
            np.concatenate([np.cumsum(sc[::-1])[::-1], [0.0]])) for q, sc in zip(paths, scores, strict=True)]
    for ia, qa in enumerate(paths):
        for ib, qb in enumerate(paths):
            if ia == ib:
                continue
            t = pre[ia][0][1:] + suf[ib][0][1:]
            ok = meets(t)
            if not ok.any():
                continue
            torque = torque_for_step_nm(qa.v[:-1], qb.v[1:], tr.grade, tr.params, ds)
            ok &= (torque >= tr.torque_min_nm - _EPS_NM) & (torque <= tr.torque_max_at(qa.v[:-1]) + _EPS_NM)
            junction = tr.stage_fuel(qa.v[:-1], torque, tr.grade)
            if tr.has_open:
                # The driveline: the junction re-engages where A is open and it is in gear; B's stage k + 1
                # then starts in the junction's state instead of B's own (its stored fuel has R where B's was
                # open): the difference is charged on the junction.
                j_open = _grid_modes(qa.v[:-1], torque, tr.params) == DriveMode.NEUTRAL
                junction = junction + np.where(qa.opened[:-1] & ~j_open, tr.reengage_at(qa.v[:-1]), 0.0)
                nxt_gear = np.zeros(qa.v.size - 1, dtype=bool)
                nxt_gear[:-1] = ~qb.opened[2:]  # B's stage k + 1 ends in gear
                r_b = np.zeros(qa.v.size - 1)
                r_b[:-1] = tr.reengage_at(qb.v[1:-1])
                junction = junction + nxt_gear * (j_open.astype(float) - qb.opened[1:]) * r_b
            if qb.pen is not None:
                junction = junction + qb.pen  # the junction arrives at B's point k + 1
            f = pre[ia][1][:-1] + junction + suf[ib][1][1:]
            f = np.where(ok, f, np.inf)
            k = int(np.argmin(f))
            if f[k] < best_f:
                best_f = float(f[k])
                v = np.concatenate([qa.v[:k + 1], qb.v[k + 1:]])
                move = np.concatenate([qa.move[:k], np.array([-1], dtype=np.int8), qb.move[k + 1:]])
                best = (v, move)
    if best is None:
        return None
    return best[0], best[1], best_f


def _solve_lagrange(tr: _Transitions, bounds: DPBounds, grid: DPGrid, distance_m: float
                    ) -> tuple[np.ndarray, np.ndarray, float, int, float]:
    """Multiplier search. Returns speeds (P+1) [m/s], coast moves (P; -1: grid move), lambda [kg/s], DP passes
    and the dual value [kg].

    Notes
    -----
    The trip time ``T(lambda)`` is non-increasing. Each sweep evaluates ``lambda_batch`` multipliers in
    one vectorized backward pass: first 0 and a geometric ladder around the steady-cruise multiplier, then
    (after expanding if needed) points clustered around the secant root inside the bracket ``[lo, hi]``
    (``lo`` misses the target, ``hi`` meets it) until ``hi - lo <= lambda_rtol * hi`` or ``T(hi)`` is
    within 1e-6 of the target time. The jump of ``T`` left inside the
    bracket (whole flat stretches switch speed node at once) is filled by :func:`_path_splices`.
    Weak duality bounds what is left: a path with ``T <= T_target`` burns at least
    ``F(hi) - lambda_hi * (T_target - T(hi))`` when ``hi`` minimizes the Lagrangian exactly (grid
    transitions only); with coasting the interpolated successor values make it an estimate. With a soft band
    ``F`` includes the speed penalty, and the multipliers stop at ``soft_lambda_max_kg_per_s``: if the target
    is still missed there, the path of that multiplier is returned (it minimizes fuel, penalty and
    ``lambda_max * max(0, T - T_target)``), with a nan dual value.
    """
    t_max = distance_m / bounds.v_avg_target_mps
    t_min = distance_m / bounds.v_avg_max_mps
    n_l = grid.lambda_batch
    passes = 0
    evaluated: list[_LagrangePoint] = []

    def sweep(lams: np.ndarray) -> list[_LagrangePoint]:
        nonlocal passes
        passes += 1
        values, policy = _lagrange_values(tr, lams)
        if values[0, 0, tr.i0] >= _BIG / 2:
            raise (DPInfeasibleError if tr.soft else _BandInfeasible)(
                "no feasible speed profile: the torque and speed bounds cannot be met over the whole road")
        n_l = lams.size
        v, fuel, move, opened = _rollout(tr, values, policy, np.full(n_l, tr.v[tr.i0]), 0, np.arange(n_l))
        times = tr.ds_m * np.sum(1.0 / v[:, :-1], axis=1)
        pen = tr.arrival_penalty(v) if tr.soft else [None] * n_l
        new = [_LagrangePoint(abs(float(lam)), v[n], fuel[n], move[n], float(times[n]), pen[n],
                              opened[n] if tr.has_open else None)
               for n, lam in enumerate(lams)]
        evaluated.extend(new)
        return new

    # A soft band makes the terminal target soft too: the multiplier stops at a price of time.
    lam_cap = grid.soft_lambda_max_kg_per_s if tr.soft else grid.lambda_max_kg_per_s
    lam0 = max(abs(_steady_lambda(tr.params, bounds.v_avg_target_mps)), 1e-6)
    ladder = np.concatenate([[0.0], lam0 * np.geomspace(1.0 / 3.0, 3.0, n_l - 1)])
    if tr.soft:
        ladder = np.unique(np.minimum(ladder, lam_cap))
    pts = sweep(ladder)
    t0 = pts[0].time_s
    if t_min - 1e-9 <= t0 <= t_max + 1e-9:
        return pts[0].v, pts[0].move, 0.0, passes, float(pts[0].score.sum())
    # Too slow: search lambda > 0; too fast: lambda < 0 (a reward on time).
    sign = 1.0 if t0 > t_max else -1.0
    if sign < 0:
        pts = sweep(-ladder)

    def meets(t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t)
        return t <= t_max + 1e-9 if sign > 0 else t >= t_min - 1e-9

    def bracket(points: list[_LagrangePoint], fail: _LagrangePoint) -> tuple[_LagrangePoint, _LagrangePoint | None]:
        ok = [bool(meets(q.time_s)) for q in points]
        if not any(ok):
            return points[-1], None
        first = ok.index(True)
        return (points[first - 1] if first > 0 else fail), points[first]

    fail, meet = bracket(pts, pts[0])
    while meet is None:
        if tr.soft and fail.lam >= lam_cap * (1.0 - 1e-12):
            return fail.v, fail.move, sign * fail.lam, passes, float("nan")
        if fail.lam >= lam_cap:
            side = "target" if sign > 0 else "maximum"
            v_best = distance_m / fail.time_s
            raise DPInfeasibleError(
                f"terminal average speed {side} cannot be met: with lambda = {sign * fail.lam:.3g} kg/s the "
                f"average speed is {v_best:.3f} m/s, needed "
                + (f">= {bounds.v_avg_target_mps}" if sign > 0 else f"<= {bounds.v_avg_max_mps}")
                + " m/s (widen the speed or torque bounds)")
        lams = fail.lam * np.geomspace(4.0, 4.0**n_l, n_l)
        if tr.soft:
            lams = np.unique(np.minimum(lams, lam_cap))
        fail, meet = bracket(sweep(sign * lams), fail)
    t_goal = t_max if sign > 0 else t_min
    while (meet.lam - fail.lam > grid.lambda_rtol * meet.lam + _LAMBDA_ATOL
           and abs(meet.time_s - t_goal) > 1e-6 * t_goal and passes < _MAX_SWEEPS):
        # Cluster the next multipliers around the secant root of T(lambda) inside the bracket.
        width = meet.lam - fail.lam
        span = abs(fail.time_s - meet.time_s)
        frac = abs(fail.time_s - t_goal) / span if span > 0 else 0.5
        lams = fail.lam + width * (frac + 0.125 * np.linspace(-1.0, 1.0, n_l))
        lams = np.unique(np.clip(lams, fail.lam + 1e-3 * width, meet.lam - 1e-3 * width))
        new_fail, new_meet = bracket(sweep(sign * lams), fail)
        fail, meet = new_fail, (new_meet if new_meet is not None else meet)
    meet_time = meet.time_s
    slack = t_max - meet_time if sign > 0 else meet_time - t_min
    dual = float(meet.score.sum()) - meet.lam * max(slack, 0.0)
    # The paths of the multipliers nearest the root, spliced pairwise (fill the jump of T at the root).
    near = sorted(evaluated, key=lambda q: abs(q.lam - 0.5 * (fail.lam + meet.lam)))[:_N_SPLICE_PATHS]
    def in_band(t: np.ndarray | float) -> np.ndarray:
        # Both terminal average-speed bounds (8g): a splice must not overshoot the other side.
        t = np.asarray(t)
        return (t <= t_max + 1e-9) & (t >= t_min - 1e-9)

    found = _path_splices(tr, near, in_band)
    if found is None:
        raise _BandMissed(f"no Lagrange path (or splice) has its terminal average speed in "
                          f"[{bounds.v_avg_target_mps}, {bounds.v_avg_max_mps}] m/s")
    v, move, _ = found
    return v, move, sign * meet.lam, passes, dual
