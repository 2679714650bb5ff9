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

from rolldesign.design.compose import Design, design
from rolldesign.errors import DesignError
from rolldesign.spec.schema import Recorded, Spec, recorded_csv_text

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
class HardenResult:
    spec: Spec  # the hardened spec (recorded maneuvers hold their samples)
    corpus: dict[str, str]  # maneuver name -> CSV text (recorded_csv_text)
    rounds: tuple[HardenRound, ...]
    converged: bool
    design: Design  # of ``spec``
    verify: object  # verify.VerifyResult of ``design``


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


def harden(spec: Spec, *, source_name: str, rounds: int, corpus_dir: str, threshold_step: float | None,
           run_verify: Callable, margin: float | None = None,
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

    Raises
    ------
    DesignError
        ("harden") a point no gain holds and the threshold may not (or can no longer) be lowered.
    """
    if spec.design is None:
        raise DesignError("harden", "the spec has no design section: there are no gains to harden")
    limit = float(spec.limits.ltr_limit)
    ratio = float(spec.vehicle.steering_ratio)
    full_scale = float(spec.limits.max_steering_wheel_angle_deg)
    threshold, unit, key = law_threshold(spec)
    added: dict[str, Recorded] = {}
    corpus: dict[str, str] = {}
    history: list[HardenRound] = []
    lowered = False
    for r in range(1, rounds + 1):
        work = _with(spec, maneuvers=added, threshold=threshold, margin=margin)
        d = design(work, source_name=source_name)
        infeasible = [e.point.label for e in d.gains.entries if not e.feasible]
        while infeasible:
            if threshold_step is None or threshold <= 0.0:
                raise DesignError("harden", (
                    f"round {r}: no gain up to design.bisection.gain_max = {spec.design.bisection.gain_max:g} holds "
                    f"the corpus at {', '.join(infeasible)} with the activation threshold {key} = "
                    f"{threshold:g}{unit}. To change: run harden with --threshold-step (co-design the threshold), "
                    "raise gain_max, or use an activation law that rides no threshold (controller.activation)"))
            lower = max(0.0, threshold - threshold_step)
            if spec.controller.activation.law == "roll_ltr" and lower <= 0.0:
                raise DesignError("harden", f"round {r}: no gain holds the corpus at {', '.join(infeasible)} even "
                                            f"with {key} = {threshold:g}; raise design.bisection.gain_max")
            threshold = lower
            lowered = True
            work = _with(spec, maneuvers=added, threshold=threshold, margin=margin)
            d = design(work, source_name=source_name)
            infeasible = [e.point.label for e in d.gains.entries if not e.feasible]
        v = run_verify(d)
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
            final = _with(spec, maneuvers=added, threshold=threshold, margin=margin, emit=False)
            return HardenResult(spec=final, corpus=corpus, rounds=tuple(history), converged=True, design=d, verify=v)
        added.update(new)
    worst = max(history[-1].worst_peak, limit)
    raise DesignError("harden", (
        f"after {rounds} round(s) verify still breaks the limit {limit:g}: {len(history[-1].broken)} case(s) "
        f"({'; '.join(history[-1].broken[:6])}{' ...' if len(history[-1].broken) > 6 else ''}), worst peak "
        f"|LTR_d| {worst:.4f}. To change: raise --rounds (each round adds the inputs found to the design set), "
        "co-design the threshold (--threshold-step), or use an activation law that rides no threshold"))
