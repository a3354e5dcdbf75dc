"""The paper's claims (section 7), each decided from the measured numbers by explicit criteria.

Every criterion works on the comparison of :mod:`ecocruise.evaluation`: kinetic-energy-corrected fuel, savings
against the PI line at equal average speed, gaps to the plant frontier. :func:`evaluate_claims` takes the
experiments at the roads' own (paper) set points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from ._config import PAPER_STEP_MS, ClaimCriteria

if TYPE_CHECKING:
    from ._experiments import RoadExperiment

__all__ = ["Claim", "evaluate_claims", "QUICK_DECIDES", "FULL_RUN_COMMAND"]


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims next to what the run measured.

    Attributes
    ----------
    key : short identifier
    paper : the claim in the paper's words
    criterion : what "held" means here, with its thresholds
    measured : the measured figures, in words
    value : the headline figure the criterion tests (units in ``criterion``)
    held : whether the criterion is met (None when it could not be evaluated, or when the run cannot decide it)
    decided_by : which part of the criterion decided the verdict, with the case and figure (for a claim of
        several parts or cases: the first part that failed, or the closest one when all hold)
    not_decided : why this run cannot decide the claim, with the run that can (empty when it can); ``held`` is
        then None, and ``measured`` and ``value`` still give what this run measured
    """

    key: str
    paper: str
    criterion: str
    measured: str
    value: float
    held: bool | None
    decided_by: str = ""
    not_decided: str = ""

    @property
    def verdict(self) -> str:
        """``held``, ``NOT held``, ``not decided by a quick run`` (see :attr:`not_decided`) or ``n/a``."""
        if self.not_decided:
            return "not decided by a quick run"
        return "n/a" if self.held is None else ("held" if self.held else "NOT held")




def _fmt_roads(values: dict[str, float], fmt: str = "{:+.2f}") -> str:
    return ", ".join(f"{k} {fmt.format(v)}" for k, v in values.items())


def _claim_dp_vs_pi(roads: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    lo, hi = c.dp_vs_pi_pct
    paper = "Comparing PI to DP, the best solution on the Pareto line, fuel economy improves by 4 % on average."
    criterion = (f"held if the mean over the roads of the DP optimum's equal-speed saving against PI, the DP "
                 f"replayed open loop on the plant and compared with the PI line at its own average speed "
                 f"(kinetic-energy-corrected fuel), lies within {lo:g}..{hi:g} %")
    replay: dict[str, float] = {}
    bound: dict[str, float] = {}
    for ex in roads:
        s_dp = ex.run("DP").saving_vs_pi_equal_speed_pct
        if math.isfinite(s_dp):
            replay[ex.key] = s_dp
        g = ex.run("PI").gap.gap_pct
        if math.isfinite(g):
            # fuel_PI = F(v_PI)*(1 + g/100): the plant frontier at PI's own speed saves 100*g/(100 + g) %.
            bound[ex.key] = 100.0 * g / (100.0 + g)
    if not replay:
        return Claim("dp_vs_pi", paper, criterion, "DP replay or the PI line did not finish on any road", math.nan,
                     None)
    mean = float(np.mean(list(replay.values())))
    measured = (f"DP replay, equal-speed saving vs PI: {_fmt_roads(replay)} %, mean {mean:+.2f} %. The plant "
                f"frontier at PI's own average speed saves {_fmt_roads(bound)} %"
                + (f", mean {np.mean(list(bound.values())):+.2f} %" if bound else ""))
    return Claim("dp_vs_pi", paper, criterion, measured, mean, bool(lo <= mean <= hi),
                 f"the mean DP saving {mean:+.2f} % against the range {lo:g}..{hi:g} %")


def _claim_atmpc_close(roads: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = ("AT-MPC produces a result close to DP on all road profiles, and close to PT-MPC (the network "
             "reproduces the inverse-optimization gammas).")
    criterion = (f"held if on every road |gap_AT - gap_PT| <= {c.close_to_ptmpc_pp:g} percentage points and "
                 f"|gap_AT| <= {c.close_to_frontier_pct:g} %, gaps to the plant frontier (the DP optima replayed on "
                 f"the plant, kinetic-energy-corrected fuel) at each run's own average speed")
    at: dict[str, float] = {}
    pt: dict[str, float] = {}
    for ex in roads:
        at[ex.key] = ex.run("AT-MPC").gap.gap_pct
        pt[ex.key] = ex.run("PT-MPC").gap.gap_pct
    if not all(math.isfinite(v) for v in (*at.values(), *pt.values())):
        return Claim("atmpc_close", paper, criterion, "AT-MPC or PT-MPC did not finish on every road", math.nan,
                     False)
    diff = {k: abs(at[k] - pt[k]) for k in at}
    worst = max(diff.values())
    far_pt = [k for k in at if diff[k] > c.close_to_ptmpc_pp]
    far_fr = [k for k in at if abs(at[k]) > c.close_to_frontier_pct]
    held = not far_pt and not far_fr
    measured = (f"gap to the plant frontier, AT-MPC: {_fmt_roads(at)} %; PT-MPC: {_fmt_roads(pt)} %; "
                f"|AT - PT| largest {worst:.2f} pp"
                + (f"; not held on {', '.join(far_pt)} because |AT - PT| > {c.close_to_ptmpc_pp:g} pp"
                   if far_pt else "")
                + (f"; not held on {', '.join(far_fr)} because |gap_AT| > {c.close_to_frontier_pct:g} %"
                   if far_fr else ""))
    worst_fr = max(at, key=lambda k: abs(at[k]))
    decided = (f"|gap_AT| {abs(at[far_fr[0]]):.2f} % > {c.close_to_frontier_pct:g} % on {far_fr[0]}" if far_fr else
               f"|AT - PT| {diff[far_pt[0]]:.2f} pp > {c.close_to_ptmpc_pp:g} pp on {far_pt[0]}" if far_pt else
               f"both parts hold; closest: |gap_AT| {abs(at[worst_fr]):.2f} % on {worst_fr} "
               f"(limit {c.close_to_frontier_pct:g} %), |AT - PT| {worst:.2f} pp (limit {c.close_to_ptmpc_pp:g} pp)")
    return Claim("atmpc_close", paper, criterion, measured, worst, bool(held), decided)


def _claim_no_single_gamma(roads: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = "A fixed value of gamma does not produce desirable results for all road profiles and set points."
    criterion = (f"held if no fixed gamma is within {c.gamma_regret_pp:g} pp of the best fixed gamma's gap on "
                 f"every road: gap(gamma) per road is interpolated linearly in log(gamma) between the swept "
                 f"values and tested at every swept gamma inside all roads' sweep ranges; if those ranges do not "
                 f"overlap, held if the best gamma differs between roads")
    curves = []
    for ex in roads:
        pts = [(math.log(r.gamma), r.gap.gap_pct) for r in ex.lmpc_runs if math.isfinite(r.gap.gap_pct)]
        if len(pts) >= 2:
            x, y = np.array(pts).T
            curves.append((ex.key, x, y, float(y.min()), float(math.exp(x[int(np.argmin(y))]))))
    if len(curves) < 2:
        return Claim("no_single_gamma", paper, criterion, "needs two roads with a finished gamma sweep", math.nan,
                     None)
    best = {name: g for name, _, _, _, g in curves}
    lo = max(x[0] for _, x, _, _, _ in curves)
    hi = min(x[-1] for _, x, _, _, _ in curves)
    if lo > hi:
        differ = len({round(math.log10(g), 6) for g in best.values()}) > 1
        measured = (f"best fixed gamma per road: {_fmt_roads(best, '{:.3g}')}; the sweep ranges do not overlap "
                    f"(no gamma was tried on every road)")
        return Claim("no_single_gamma", paper, criterion, measured, math.nan, bool(differ))
    cand = np.unique(np.concatenate([[lo, hi]] + [x[(x >= lo) & (x <= hi)] for _, x, _, _, _ in curves]))
    regret = np.max([np.interp(cand, x, y) - b for _, x, y, b, _ in curves], axis=0)
    i = int(np.argmin(regret))
    value = float(regret[i])
    edge = [ex.key for ex in roads if ex.best_at_sweep_edge]
    measured = (f"best fixed gamma per road: {_fmt_roads(best, '{:.3g}')}; the most universal gamma, "
                f"{math.exp(cand[i]):.3g}, is {value:.2f} pp above the best on its worst road"
                + (f" (on {', '.join(edge)} the best gamma is at the edge of the sweep)" if edge else ""))
    return Claim("no_single_gamma", paper, criterion, measured, value, bool(value > c.gamma_regret_pp),
                 f"the most universal gamma's regret {value:.2f} pp against {c.gamma_regret_pp:g} pp")


def _step_medians(label: str, runs: dict[str, object], limit_ms: float) -> tuple[float, str, str]:
    """The slowest median step of ``runs`` (case key -> finished run of ``label``) [ms], the measured text
    (step and QP-solve medians per case) and the ``decided_by`` text against ``limit_ms``."""
    step = {k: r.metrics.step_ms_median for k, r in runs.items()}  # type: ignore[attr-defined]
    solve = {k: r.metrics.solve_ms_median for k, r in runs.items()}  # type: ignore[attr-defined]
    return _slowest_step(label, step, solve, limit_ms)


def _slowest_step(label: str, step: dict[str, float], solve: dict[str, float], limit_ms: float,
                  where: str = "") -> tuple[float, str, str]:
    """:func:`_step_medians` from the medians per case key [ms]; ``where`` qualifies them (" alone")."""
    worst_key = max(step, key=step.get)
    measured = (f"{label} step median{where} {_fmt_roads(step, '{:.3f}')} ms (QP solve alone "
                f"{_fmt_roads(solve, '{:.3f}')} ms)")
    return step[worst_key], measured, f"the slowest median step{where} {step[worst_key]:.3f} ms ({worst_key}) " \
        f"against {limit_ms:g} ms"


def _claim_step_time(roads: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = f"The median run time of each MPC step was {PAPER_STEP_MS / 1000:g} s (IPOPT, MATLAB)."
    criterion = (f"held if AT-MPC's median controller step (network + QP) is below {c.step_ms_max:g} ms on every "
                 f"road, i.e. at least {PAPER_STEP_MS / c.step_ms_max:g} times faster than the paper's")
    runs = {ex.key: ex.run("AT-MPC") for ex in roads if ex.run("AT-MPC").metrics is not None}
    if len(runs) < len(roads) or not runs:
        return Claim("step_time", paper, criterion, "AT-MPC did not finish on every road", math.nan, False)
    worst, measured, decided = _step_medians("AT-MPC", runs, c.step_ms_max)
    measured += f"; {PAPER_STEP_MS / worst:.0f}x below the paper's 80 ms"
    return Claim("step_time", paper, criterion, measured, worst, bool(worst < c.step_ms_max), decided)


# -- the eco formulation's goals (ecocruise's, not the paper's), on every road and set point ----------------------

#: Labels of the eco runs that hold the speed with the feedback (the controllers a user would embed).
_ECO_HOLDING = ("Eco-MPC", "PT-Eco-MPC", "AT-Eco-MPC")
_ECO_PAPER = "Not in the paper: ecocruise's eco formulation."


def _eco_runs(cases: tuple[RoadExperiment, ...]) -> list[tuple[RoadExperiment, object]]:
    return [(ex, r) for ex in cases for r in ex.runs if r.label in _ECO_HOLDING and r.metrics is not None]


def _pi_at_vref(ex: RoadExperiment) -> object | None:
    """The PI run at the set point itself (the one labelled "PI"), or None."""
    return next((r for r in (*ex.pi_runs, *ex.runs) if r.label == "PI" and r.metrics is not None), None)


def _claim_eco_holds_speed(cases: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = _ECO_PAPER + " A cruise control holds the set speed on average."
    criterion = (f"held if every eco run with the average-speed feedback ({', '.join(_ECO_HOLDING)}) averages within "
                 f"{c.speed_tolerance_mps:g} m/s of Vref, on every road and set point that the vehicle can hold: "
                 f"where the PI at Vref itself averages more than {c.speed_tolerance_mps:g} m/s below it (a climb "
                 f"beyond the engine's power), the set point is not reachable and the case is reported, not judged")
    # A set point the powertrain cannot hold on the road (a 40 t truck on the I-70 climb) is no cruise control's
    # defect: PI at full power is the measure of what the road allows.
    unreachable = {}
    for ex in cases:
        pi = _pi_at_vref(ex)
        if pi is not None and pi.metrics.avg_speed_mps < ex.v_ref_mps - c.speed_tolerance_mps:
            unreachable[ex.key] = pi.metrics.avg_speed_mps
    runs = [(ex, r) for ex, r in _eco_runs(cases) if ex.key not in unreachable]
    if not runs:
        return Claim("eco_holds_speed", paper, criterion, "no eco run finished on a reachable set point", math.nan,
                     None)
    dev = {f"{ex.key} {r.label}": r.metrics.avg_speed_mps - ex.v_ref_mps for ex, r in runs}
    worst_key = max(dev, key=lambda k: abs(dev[k]))
    worst = abs(dev[worst_key])
    off = [k for k, d in dev.items() if abs(d) > c.speed_tolerance_mps]
    measured = (f"largest |avg - Vref| {worst:.3f} m/s ({worst_key}) over {len(dev)} runs"
                + (f"; off by more than {c.speed_tolerance_mps:g} m/s: {', '.join(off)}" if off else "")
                + (f"; set point not reachable (PI at Vref averages): "
                   f"{', '.join(f'{k} {v:.2f} m/s' for k, v in unreachable.items())}" if unreachable else ""))
    return Claim("eco_holds_speed", paper, criterion, measured, worst, not off,
                 f"the largest deviation {worst:.3f} m/s ({worst_key}) against {c.speed_tolerance_mps:g} m/s")


#: The eco controller the eco goals are decided on: the auto-tuned one (the paper's AT-MPC in eco form).
_AT_ECO = "AT-Eco-MPC"


def _claim_eco_vs_pi(cases: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = _ECO_PAPER + " At the set speed the AT-Eco-MPC burns less fuel than a PI cruise control."
    goals = ", ".join(f"{road} {goal:g} %" for road, goal in c.at_eco_saving_goals_pct)
    criterion = (f"held if the {_AT_ECO}'s equal-speed saving against the PI line (kinetic-energy-corrected fuel, "
                 f"on the plant) is positive on every road and set point, and at the roads' own set points at "
                 f"least {goals}; the value is its smallest saving [%]")
    eco_runs = _eco_runs(cases)
    at = {ex.key: r.saving_vs_pi_equal_speed_pct for ex, r in eco_runs
          if r.label == _AT_ECO and math.isfinite(r.saving_vs_pi_equal_speed_pct)}
    others = {f"{ex.key} {r.label}": r.saving_vs_pi_equal_speed_pct for ex, r in eco_runs
              if r.label != _AT_ECO and ex.primary}
    if not at:
        return Claim("eco_vs_pi", paper, criterion, f"no {_AT_ECO} run with a PI line finished", math.nan, None)
    low = min(at, key=at.get)
    primary = {ex.key: at[ex.key] for ex in cases if ex.primary and ex.key in at}
    goal_of = dict(c.at_eco_saving_goals_pct)
    short = [k for k in primary if k.split("@")[0] in goal_of and primary[k] < goal_of[k.split("@")[0]]]
    negative = [k for k, v in at.items() if v <= 0.0]
    measured = (f"{_AT_ECO} equal-speed saving: {_fmt_roads(at)} %; smallest {at[low]:+.2f} % ({low})"
                + (f"; not held: {', '.join(negative)} at or below 0" if negative else "")
                + (f"; not held: {', '.join(short)} below its goal" if short else "")
                + (f". The other eco runs at the roads' own set points: {_fmt_roads(others)} %" if others else ""))
    decided = (f"{negative[0]} at or below 0 ({at[negative[0]]:+.2f} %)" if negative else
               f"{short[0]} below its goal ({primary[short[0]]:+.2f} % < {goal_of[short[0].split('@')[0]]:g} %)"
               if short else f"all positive (smallest {at[low]:+.2f} %, {low}) and every goal reached")
    return Claim("eco_vs_pi", paper, criterion, measured, at[low], not negative and not short, decided)


def _claim_eco_captures_dp(cases: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = _ECO_PAPER + " The AT-Eco-MPC captures most of what the global optimum (DP) saves."
    criterion = (f"held if, on every road at its own set point, the {_AT_ECO}'s equal-speed saving against PI is "
                 f"at least {100 * c.dp_share_min:g} % of the DP replay's (both on the plant); the value is its "
                 f"smallest share")
    share: dict[str, float] = {}
    for ex in cases:
        if not ex.primary:
            continue
        dp = ex.run("DP").saving_vs_pi_equal_speed_pct if any(r.label == "DP" for r in ex.runs) else math.nan
        for r in ex.runs:
            if r.label in _ECO_HOLDING and math.isfinite(r.saving_vs_pi_equal_speed_pct) and math.isfinite(dp) \
                    and dp > 0:
                share[f"{ex.key} {r.label}"] = r.saving_vs_pi_equal_speed_pct / dp
    at = {k: v for k, v in share.items() if k.endswith(" " + _AT_ECO)}
    if not at:
        return Claim("eco_captures_dp", paper, criterion, f"no {_AT_ECO} run and DP replay with a positive saving",
                     math.nan, None)
    low_key = min(at, key=at.get)
    low = at[low_key]
    others = {k: v for k, v in share.items() if k not in at}
    measured = (f"share of the DP replay's equal-speed saving, {_AT_ECO}: "
                + ", ".join(f"{k.split(' ')[0]} {100 * v:.0f} %" for k, v in at.items())
                + (f" (not held: {low_key.split(' ')[0]} below {100 * c.dp_share_min:g} %)" if low < c.dp_share_min
                   else "")
                + ("; the other eco runs: " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in others.items())
                   if others else ""))
    return Claim("eco_captures_dp", paper, criterion, measured, low, bool(low >= c.dp_share_min),
                 f"the smallest share {100 * low:.0f} % ({low_key.split(' ')[0]}) against {100 * c.dp_share_min:g} %")


def _claim_eco_step_time(cases: tuple[RoadExperiment, ...], c: ClaimCriteria, alone: dict) -> Claim:
    paper = _ECO_PAPER + " The auto-tuned eco MPC is fast enough to embed."
    runs = {ex.key: r for ex, r in _eco_runs(cases) if r.label == _AT_ECO}
    # Timed alone decides only when every case was (otherwise the grid's runs, as without timings).
    timed = {k: alone[k] for k in runs if k in alone} if runs and all(k in alone for k in runs) else {}
    repeats = max((len(t.repeat_step_ms_medians) for t in timed.values()), default=1)
    where = ("measured in the grid's runs" if not timed else
             "timed alone after the grid: each case's run repeated in one process" if repeats <= 1 else
             f"timed alone after the grid: each case's run repeated {repeats} times in one process, round robin, "
             f"the fastest standing")
    criterion = (f"held if the {_AT_ECO}'s median controller step (features + network + QP, {where}) is at most "
                 f"{c.at_eco_step_ms_max:g} ms on every road and set point")
    if not runs:
        return Claim("eco_step_time", paper, criterion, f"no {_AT_ECO} run finished", math.nan, None)
    if not timed:
        worst, measured, decided = _step_medians(_AT_ECO, runs, c.at_eco_step_ms_max)
    else:
        worst, measured, decided = _slowest_step(_AT_ECO, {k: t.step_ms_median for k, t in timed.items()},
                                                 {k: t.solve_ms_median for k, t in timed.items()},
                                                 c.at_eco_step_ms_max, where=" alone")
        grid = [t.grid_step_ms_median for t in timed.values()]
        differ = [k for k, t in timed.items() if not t.identical]
        slowest = max(timed, key=lambda k: timed[k].step_ms_median)
        if len(timed[slowest].repeat_step_ms_medians) > 1:
            measured += (f"; the repeats of {slowest} "
                         + ", ".join(f"{v:.3f}" for v in timed[slowest].repeat_step_ms_medians) + " ms")
        measured += (f"; in the grid, beside the other workers, {min(grid):.3f}-{max(grid):.3f} ms"
                     + (f"; the rerun differed from the grid's run on {', '.join(differ)}" if differ else
                        "; every rerun repeated the grid's run bit for bit"))
    return Claim("eco_step_time", paper, criterion, measured, worst, bool(worst <= c.at_eco_step_ms_max), decided)


def _claim_no_single_lambda(cases: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = ("A fixed value of the weight does not produce desirable results for all road profiles and set points "
             "(the paper's claim, for the eco formulation's price of time).")
    criterion = (f"held if no fixed price of time of the sweep (lambda = factor * lambda0(Vref), without the "
                 f"speed feedback) averages within {c.speed_tolerance_mps:g} m/s of Vref with a positive "
                 f"equal-speed saving on every road and set point; the value is the largest number of cases any "
                 f"one factor passes")
    by_factor: dict[str, list[bool]] = {}
    for ex in cases:
        for r in ex.eco_sweep_runs:
            m = r.metrics
            ok = (m is not None and abs(m.avg_speed_mps - ex.v_ref_mps) <= c.speed_tolerance_mps
                  and math.isfinite(r.saving_vs_pi_equal_speed_pct) and r.saving_vs_pi_equal_speed_pct > 0)
            factor = r.label.split("=", 1)[-1].split("*")[0]
            by_factor.setdefault(factor, []).append(bool(ok))
    if not by_factor:
        return Claim("no_single_lambda", paper, criterion, "no fixed-lambda eco run", math.nan, None)
    n_cases = max(len(v) for v in by_factor.values())
    passes = {f: sum(v) for f, v in by_factor.items()}
    best = max(passes.values())
    measured = (f"cases held (of {n_cases}) per factor of lambda0: "
                + ", ".join(f"{f} {n}" for f, n in passes.items()))
    best_factor = max(passes, key=passes.get)
    return Claim("no_single_lambda", paper, criterion, measured, float(best), bool(best < n_cases),
                 f"the best factor {best_factor} holds {best} of {n_cases} cases")


#: The claims a quick run (12 km stretches, networks trained for a few epochs) decides: the controller step's
#: time, which neither the stretch nor the network's training changes. The others rest on whole roads (the
#: savings, the speed holding, the DP's share, the sweeps) or on a trained network (AT-MPC's gap).
QUICK_DECIDES = ("step_time", "eco_step_time")
#: The run that decides the rest.
FULL_RUN_COMMAND = "ecocruise reproduce"


def evaluate_claims(roads: tuple[RoadExperiment, ...], criteria: ClaimCriteria | None = None,
                    all_cases: tuple[RoadExperiment, ...] | None = None,
                    step_timings: dict | None = None, quick: bool = False) -> tuple[Claim, ...]:
    """The paper's four claims of section 7 on ``roads`` (their own set points; the three about its LMPC only when
    the paper's formulation ran), then, when the eco formulation ran, its goals on ``all_cases`` (every road and
    set point; default ``roads``), each decided by ``criteria``. ``step_timings``: the AT-Eco-MPC's step timed alone
    per case key (:mod:`ecocruise.evaluation`), which the eco step goal is decided by where given (else by the
    grid's runs). ``quick``: the cases are a quick run's, which decides only :data:`QUICK_DECIDES`; the other
    claims are measured and marked not decided (``held`` None, :attr:`Claim.not_decided` says why)."""
    c = criteria if criteria is not None else ClaimCriteria()
    cases = roads if all_cases is None else all_cases
    claims = [_claim_dp_vs_pi(roads, c)]
    if any(r.kind == "lmpc" or r.label == "AT-MPC" for ex in roads for r in ex.runs):
        # The paper's own formulation ran (a vehicle reproduced with the eco formulation alone has no LMPC).
        claims += [_claim_atmpc_close(roads, c), _claim_no_single_gamma(roads, c), _claim_step_time(roads, c)]
    if any(r.label in _ECO_HOLDING or r.kind == "eco_lmpc" for ex in cases for r in ex.runs):
        claims += [_claim_eco_holds_speed(cases, c), _claim_eco_vs_pi(cases, c), _claim_eco_captures_dp(cases, c),
                   _claim_no_single_lambda(cases, c), _claim_eco_step_time(cases, c, step_timings or {})]
    if quick:
        why = (f"a quick run (12 km stretches, quick networks) cannot decide it; the full run does: "
               f"{FULL_RUN_COMMAND}")
        claims = [cl if cl.key in QUICK_DECIDES else replace(cl, held=None, not_decided=why) for cl in claims]
    return tuple(claims)
