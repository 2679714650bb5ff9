"""Hardening loop (``rolldesign harden``, a stage after the design and verify; pure): design, verify,
add every input that breaks the limit to the design set as a ``recorded`` maneuver, bisect again;
until verify finds no input above ``limits.ltr_limit`` at any grid point and speed, or the rounds
run out. With threshold co-design, a point that no gain up to ``design.bisection.gain_max`` holds
against the corpus lowers ``controller.activation_threshold_mps2`` by a step (the largest
threshold on that grid at which the minimal gains hold: the least braking in ordinary driving).

The result is a spec value whose design set holds the corpus, and the corpus itself; the CLI writes
them (the hardened YAML and its corpus folder). ``synth`` of the hardened spec then needs no
optimizer: its worst cases are files.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rolldesign.design.compose import Design, design, seed_base
from rolldesign.errors import DesignError
from rolldesign.analysis import adversary
from rolldesign.spec.schema import (Recorded, Spec, VerifiedCase, VerifiedPoint, Verification, corpus_sha256,
                                    recorded_csv_text)

CONTROLLED = ("proportional", "robust", "sliding")


@dataclass(frozen=True)
class HardenRound:
    """What one round found: the threshold and gains it designed with, and what verify broke."""

    round: int
    threshold: float  # the law's threshold (law_threshold)
    gains: tuple[float, ...]  # physical, per grid point
    broken: tuple[str, ...]  # "h=0.85 ... v=34.4 proportional" per breaking case
    worst_peak: float  # verify's largest controlled peak |LTR_d|
    added: tuple[str, ...]  # maneuvers added to the design set after this round
    lowered_threshold: bool  # the threshold was lowered before this round's design


@dataclass(frozen=True)
class TradeoffRow:
    """One grid height at one threshold harden designed with (section 4 of issue 12): what the
    threshold costs in gain and in braking, and whether it held."""

    threshold: float  # law_threshold's value
    cg_height_m: float
    gain: float  # physical, N per m/s^2, of the last design at this threshold; NaN: infeasible there
    verify_peak: float  # that design's verify, peak |LTR_d| of the point's controlled cases (NaN: not verified)
    drive_braking_s: float  # time braking in the ordinary drive (analysis.compare.OrdinaryDrive), adaptive gain
    elk_impulse_ns: float  # brake impulse on the elk test at the spec's max speed, adaptive gain
    # "shipped" (the hardened spec's threshold), "verify broke it" (the last design at this threshold:
    # its verify peak), or "no gain up to gain_max holds the corpus" (it grew beyond every gain there)
    status: str


@dataclass(frozen=True)
class HardenResult:
    spec: Spec  # the hardened spec (recorded maneuvers hold their samples)
    corpus: dict[str, str]  # maneuver name -> CSV text (recorded_csv_text)
    rounds: tuple[HardenRound, ...]
    converged: bool
    design: Design  # of ``spec``
    verify: object  # verify.VerifyResult of ``design``
    verification: Verification  # the record of ``verify`` (``spec`` does not hold it: it is written beside)
    tradeoff: tuple[TradeoffRow, ...]  # per threshold tried (highest first), per CG height


def _case_name(round_: int, case) -> str:
    speed = re.sub(r"[^0-9a-z]", "_", f"{case.speed_mps:g}")
    return f"hardened_r{round_}_p{case.point.index}_v{speed}_{case.controller}"


def worst_input_deg(case, steering_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """A verify case's worst input as steering-wheel degrees at its nodes ``(t_s, deg)``, starting
    from 0 at t = 0 (verify's inputs start from straight driving)."""
    t = np.asarray(case.t_s, dtype=np.float64)
    deg = np.degrees(np.asarray(case.delta_rad, dtype=np.float64)) * steering_ratio
    deg[0] = 0.0  # (it is 0 up to rounding: the OCP starts at delta = 0)
    return t, deg


def law_threshold(spec: Spec) -> tuple[float, str, str]:
    """The activation law's threshold, its unit and its key: |a_y| (m/s^2) for the papers' law,
    the LTR on-level for ``roll_ltr`` (the level co-design lowers)."""
    act = spec.controller.activation
    if act.law == "roll_ltr":
        return float(act.on_level), "", "controller.activation.on_level"
    return float(spec.controller.activation_threshold_mps2), " m/s^2", "controller.activation_threshold_mps2"


def _with_threshold(controller, value: float):
    act = controller.activation
    if act.law == "roll_ltr":
        # (the off level follows the on level down, keeping the hysteresis closed)
        return controller.model_copy(update={"activation": act.model_copy(update={
            "on_level": float(value), "off_level": min(float(act.off_level), float(value))})})
    return controller.model_copy(update={"activation_threshold_mps2": float(value)})


def _with(spec: Spec, *, maneuvers: dict, threshold: float, margin: float | None = None, emit: bool = True) -> Spec:
    """``spec`` with ``maneuvers`` added to its design set and the law's threshold set; ``emit``:
    an infeasible point is returned (flagged) instead of raised, so that the loop can react."""
    d = spec.design
    names = tuple(d.maneuvers) + tuple(n for n in maneuvers if n not in d.maneuvers and n not in spec.maneuvers)
    return spec.model_copy(update={

        "maneuvers": {**spec.maneuvers, **maneuvers},
        "design": d.model_copy(update={"maneuvers": names, "on_infeasible": "emit" if emit else d.on_infeasible,
                                       "ltr_margin": d.ltr_margin if margin is None else float(margin)}),
        "controller": _with_threshold(spec.controller, threshold),
    })


def verification_record(d: Design, v) -> Verification:
    """The record of verify result ``v`` of design ``d``: per grid point, every controlled case's
    peak and the search that found it (starts, evaluations, the case seed)."""
    seed = int(d.spec.verify.search.seed)
    base = seed_base(d)
    points = []
    for p in d.points:
        cases = tuple(VerifiedCase(
            controller=c.controller, speed_mps=float(c.speed_mps), peak_ltr=float(c.peak_ltr), found_by=c.found_by,
            starts=tuple(k for k, _ in c.spread.peaks),
            evaluations=0 if c.search is None else int(c.search.evaluations),
            seed=adversary.case_seed(base, p.index, c.speed_mps, c.controller, seed))
            for c in v.cases if c.point.index == p.index and c.controller in CONTROLLED)
        if not cases:
            raise DesignError("harden", f"verify ran no controlled case at {p.label}: add proportional to verify.controllers")
        points.append(VerifiedPoint(grid_index=p.index, cases=cases))
    return Verification(design_fingerprint=base, spec_sha256=d.spec_sha256,
                        corpus_sha256=corpus_sha256(d.spec),
                        ltr_limit=float(d.spec.limits.ltr_limit), points=tuple(points))


def tradeoff_rows(tried: dict[float, tuple[Design, object] | None], infeasible_at: set[float],
                  shipped: float) -> tuple[TradeoffRow, ...]:
    """The trade-off table of the thresholds ``tried`` (threshold -> its last design and verify
    result, None where none was verified): per CG height, gain, verify peak and braking cost;
    ``infeasible_at``: thresholds where the corpus grew beyond every gain up to gain_max."""
    from rolldesign.analysis.compare import braking_cost, point_at_height

    rows: list[TradeoffRow] = []
    for thr in sorted(tried, reverse=True):
        got = tried[thr]
        if got is None:
            continue
        d, v = got
        heights = sorted({p.params.h for p in d.points})
        cost = braking_cost(d, heights)
        for h in heights:
            # (at each height the point braking_cost simulates: the softest, least damped one)
            p = point_at_height(d, h)
            e = d.gains.entries[p.index]
            peaks = [c.peak_ltr for c in v.cases if c.point.index == p.index and c.controller in CONTROLLED]
            rows.append(TradeoffRow(
                threshold=thr, cg_height_m=h, gain=float(e.gain) if e.feasible else math.nan,
                verify_peak=max(peaks) if peaks else math.nan,
                drive_braking_s=cost.drive_cost(h, "proportional").braking_time_s,
                elk_impulse_ns=cost.maneuver_cost(h, "elk", "proportional").brake_impulse_ns,
                status=_status(thr, shipped, infeasible_at)))
    for thr in sorted(tried, reverse=True):
        if tried[thr] is None:
            rows.append(TradeoffRow(threshold=thr, cg_height_m=math.nan, gain=math.nan, verify_peak=math.nan,
                                    drive_braking_s=math.nan, elk_impulse_ns=math.nan,
                                    status=_status(thr, shipped, infeasible_at)))
    return tuple(rows)


def _status(thr: float, shipped: float, infeasible_at: set[float]) -> str:
    if thr == shipped:
        return "shipped"
    if thr in infeasible_at:
        return "no gain up to gain_max holds the corpus"
    return "verify broke it"


def _remedy_text(spec: Spec, d: Design) -> str:
    """What to change where no gain holds the corpus: the best-ranked remedy of each infeasible
    point (`gains.GainEntry.remedies`, simulated on the point's design set) and the brake limit
    when one is set (a saturated brake is what no gain can raise)."""
    tips = []
    for e in d.gains.entries:
        if not e.feasible and e.remedies:
            best = e.remedies[0]
            tips.append(f"{e.point.label}: {best.change} reaches peak {best.peak_ltr:.4f} ({best.verdict})")
    text = "Ranked by simulation: " + "; ".join(tips) + "." if tips else ""
    umax = spec.controller.max_brake_force_n
    if umax is not None:
        text += (f" The brake saturates at controller.max_brake_force_n = {umax:g} N: raise it if the brakes and "
                 "tyres can give more, or lower limits.max_speed_mps or the steering limits the guarantee covers.")
    else:
        text += " To change: raise design.bisection.gain_max."
    return text.strip()


def _design_round(spec: Spec, *, maneuvers: dict, threshold: float, margin: float | None,
                  source_name: str) -> tuple[Design, list[str]]:
    """The design of the round in the hardened spec's own form (so that the verify of the round that
    converges is the verify of the written spec: its seeds come from that spec's hash), and its
    infeasible points (found with ``on_infeasible: emit`` when the spec's own setting raises)."""
    try:
        d = design(_with(spec, maneuvers=maneuvers, threshold=threshold, margin=margin, emit=False),
                   source_name=source_name)
    except DesignError as exc:
        if exc.stage != "gains" or spec.design.on_infeasible == "emit":
            raise
        d = design(_with(spec, maneuvers=maneuvers, threshold=threshold, margin=margin), source_name=source_name)
        infeasible = [e.point.label for e in d.gains.entries if not e.feasible]
        if not infeasible:
            raise exc
        return d, infeasible
    return d, [e.point.label for e in d.gains.entries if not e.feasible]


def harden(spec: Spec, *, source_name: str, rounds: int, corpus_dir: str, threshold_step: float | None,
           run_verify: Callable, margin: float | None = None, name: str | None = None, description: str | None = None,
           progress: Callable[[HardenRound], None] | None = None) -> HardenResult:
    """Harden ``spec`` (module docstring).

    Parameters
    ----------
    spec : Spec
        Must have a ``design`` section (the gains are what is hardened).
    rounds : int
        At most this many verify runs.
    corpus_dir : str
        Where the hardened spec's recorded maneuvers will live, relative to it (their ``file``).
    threshold_step : float or None
        Threshold co-design: lower the law's threshold (``law_threshold``) by this step (down to 0) while some
        point has no feasible gain; None keeps the spec's threshold.
    run_verify : callable
        ``run_verify(design) -> VerifyResult`` (the CLI passes verify.run_verify with progress).
    margin : float, optional
        ``design.ltr_margin`` of the hardened spec (None: the spec's): the corpus is held at
        ``ltr_limit x (1 - margin)`` while verify judges against ``ltr_limit``, so that the
        adversary's next inputs, near those of the corpus, stay below the limit.
    name, description : str, optional
        Of the hardened spec (None: the spec's). Set before the first round: they enter the spec
        hash that seeds verify, so the verify that converges is the verify of the spec written.

    Raises
    ------
    DesignError
        ("harden") a point no gain holds and the threshold may not (or can no longer) be lowered.
    """
    if spec.design is None:
        raise DesignError("harden", "the spec has no design section: there are no gains to harden")
    spec = spec.model_copy(update={"name": spec.name if name is None else name,
                                   "description": spec.description if description is None else description,
                                   "verification": None})
    limit = float(spec.limits.ltr_limit)
    ratio = float(spec.vehicle.steering_ratio)
    full_scale = float(spec.limits.max_steering_wheel_angle_deg)
    threshold, unit, key = law_threshold(spec)
    added: dict[str, Recorded] = {}
    corpus: dict[str, str] = {}
    history: list[HardenRound] = []
    tried: dict[float, tuple[Design, object] | None] = {}  # threshold -> its last (design, verify), None: never verified
    infeasible_at: set[float] = set()  # thresholds at which, in some round, no gain held the corpus
    lowered = False
    for r in range(1, rounds + 1):
        d, infeasible = _design_round(spec, maneuvers=added, threshold=threshold, margin=margin,
                                      source_name=source_name)
        while infeasible:
            tried.setdefault(threshold, None)
            infeasible_at.add(threshold)
            if threshold_step is None or threshold <= 0.0:
                raise DesignError("harden", (
                    f"round {r}: no gain up to design.bisection.gain_max = {spec.design.bisection.gain_max:g} holds "
                    f"the corpus at {', '.join(infeasible)} with the activation threshold {key} = "
                    f"{threshold:g}{unit}. To change: run harden with --threshold-step (co-design the threshold), "
                    "raise gain_max, or use an activation law that rides no threshold (controller.activation)"))
            # Rounded to the step's grid: 0.6 - 6 x 0.1 is 2.8e-17 in floating point, not 0.
            lower = max(0.0, round(threshold - threshold_step, 12))
            if spec.controller.activation.law == "roll_ltr" and lower <= 0.0:
                raise DesignError("harden", f"round {r}: no gain holds the corpus at {', '.join(infeasible)} even "
                                            f"with {key} = {threshold:g}. {_remedy_text(spec, d)}")
            threshold = lower
            lowered = True
            d, infeasible = _design_round(spec, maneuvers=added, threshold=threshold, margin=margin,
                                          source_name=source_name)
        v = run_verify(d)
        tried[threshold] = (d, v)
        broken = [c for c in v.cases if c.controller in CONTROLLED and c.breaks_limit]
        controlled = [c.peak_ltr for c in v.cases if c.controller in CONTROLLED]
        new = {}
        for c in broken:
            name = _case_name(r, c)
            t, deg = worst_input_deg(c, ratio)
            new[name] = Recorded(type="recorded", file=f"{corpus_dir}/{name}.csv", t_s=tuple(float(x) for x in t),
                                 steering_wheel_deg=tuple(float(x) for x in deg), full_scale_deg=full_scale)
            corpus[name] = recorded_csv_text(t, deg)
        rnd = HardenRound(
            round=r, threshold=threshold, gains=tuple(float(e.gain) for e in d.gains.entries),
            broken=tuple(f"{c.point.label} v={c.speed_mps:g} {c.controller}" for c in broken),
            worst_peak=max(controlled) if controlled else math.nan, added=tuple(new), lowered_threshold=lowered)
        history.append(rnd)
        lowered = False
        if progress is not None:
            progress(rnd)
        if not broken:
            return HardenResult(spec=d.spec, corpus=corpus, rounds=tuple(history), converged=True, design=d, verify=v,
                                verification=verification_record(d, v),
                                tradeoff=tradeoff_rows(tried, infeasible_at, threshold))
        added.update(new)
    worst = max(history[-1].worst_peak, limit)
    raise DesignError("harden", (
        f"after {rounds} round(s) verify still breaks the limit {limit:g}: {len(history[-1].broken)} case(s) "
        f"({'; '.join(history[-1].broken[:6])}{' ...' if len(history[-1].broken) > 6 else ''}), worst peak "
        f"|LTR_d| {worst:.4f}. To change: raise --rounds (each round adds the inputs found to the design set), "
        "co-design the threshold (--threshold-step), or use an activation law that rides no threshold"))
