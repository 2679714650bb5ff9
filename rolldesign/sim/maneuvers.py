"""Steering-wheel profiles of the design set (stage before the simulator): each maneuver of the
spec is a deterministic function of time, scaled by an amplitude at the steering wheel.

The parameter classes live in ``rolldesign.spec.schema`` (``StepSteer`` ... ``JTurn``); their sources
(ISO 7401, ISO 3888-2, NHTSA's fishhook, FMVSS 126, the MMST paper's Fig. 4) are cited there and
in docs/maneuvers.md, which also plots every profile. Every profile is 0 before
``start_time_s``, steers left (> 0) first and is continuous except the ideal step
(``ramp_time_s = 0``). Profiles whose ramps are given as a steering *rate* (fishhook, J-turn)
are not linear in the amplitude: a larger amplitude takes longer to reach. A ``recorded``
maneuver (samples read by the loader) is linear between its samples and may steer either way
first; the amplitude scales it relative to ``full_scale_deg`` (the steering limit), so the design
set's fraction f plays it at f times the recorded angles.

The road-wheel angle the models use is the steering-wheel angle divided by
``vehicle.steering_ratio``; that conversion belongs to the caller (``rolldesign.sim.kernel``).
"""

from __future__ import annotations

import math

import numpy as np

from rolldesign.spec.schema import DoubleLaneChange, Elk, Fishhook, JTurn, Recorded, Sine, SineWithDwell, StepSteer

__all__ = ["steering_wheel_deg", "maneuver_end_time"]


def steering_wheel_deg(maneuver, t: np.ndarray, amplitude_deg: float) -> np.ndarray:
    """Steering-wheel angle of ``maneuver`` at the times ``t``.

    Parameters
    ----------
    maneuver : spec.StepSteer | Sine | Elk | DoubleLaneChange | Fishhook | SineWithDwell | JTurn | Recorded
    t : (n,) ndarray, s
        Any times (need not be sorted); before ``start_time_s`` the angle is 0.
    amplitude_deg : float
        Peak steering-wheel angle A >= 0, deg. For ``Recorded``: the record plays at
        A / ``full_scale_deg`` times its angles (A = fraction x the steering limit = fraction x
        ``full_scale_deg``, so fraction 1.0 gives the angles as recorded).

    Returns
    -------
    (n,) ndarray, deg
        Positive steers left.
    """
    t = np.asarray(t, dtype=float)
    a = float(amplitude_deg)
    if not (a >= 0 and math.isfinite(a)):
        raise ValueError(f"amplitude must be finite and >= 0, got {amplitude_deg}")
    if isinstance(maneuver, Recorded):
        times, angles = maneuver.knots
        # Linear between samples; np.interp holds the first value (0, checked at load time)
        # before the first sample and the last value after the last. For fraction 1.0 the scale
        # is exactly 1.0 (A == full_scale_deg), so the angles are as recorded, bit for bit.
        return (a / maneuver.full_scale_deg) * np.interp(t, times, angles)
    tau = t - maneuver.start_time_s  # time since the maneuver started
    if isinstance(maneuver, StepSteer):
        if maneuver.ramp_time_s == 0.0:
            return np.where(tau >= 0.0, a, 0.0)
        return a * np.clip(tau / maneuver.ramp_time_s, 0.0, 1.0)
    if isinstance(maneuver, Sine):
        end = maneuver.periods / maneuver.frequency_hz
        inside = (tau >= 0.0) & (tau <= end)
        return np.where(inside, a * np.sin(2.0 * math.pi * maneuver.frequency_hz * tau), 0.0)
    if isinstance(maneuver, Elk):
        return _cosine_segments(tau, *_elk_knots(maneuver, a))
    if isinstance(maneuver, DoubleLaneChange):
        period = 1.0 / maneuver.frequency_hz
        first = (tau >= 0.0) & (tau <= period)
        tau2 = tau - period - maneuver.gap_time_s
        second = (tau2 >= 0.0) & (tau2 <= period)
        w = 2.0 * math.pi * maneuver.frequency_hz
        return np.where(first, a * np.sin(w * tau), 0.0) - np.where(second, a * np.sin(w * tau2), 0.0)
    if isinstance(maneuver, Fishhook):
        return np.interp(tau, *_fishhook_knots(maneuver, a), left=0.0, right=0.0)
    if isinstance(maneuver, SineWithDwell):
        return _sine_with_dwell(maneuver, tau, a)
    if isinstance(maneuver, JTurn):
        ramp = a / maneuver.rate_degps
        if ramp == 0.0:
            return np.zeros_like(tau)
        return a * np.clip(tau / ramp, 0.0, 1.0)
    raise TypeError(f"unknown maneuver type {type(maneuver).__name__}")


def maneuver_end_time(maneuver, amplitude_deg: float) -> float:
    """Time (s, absolute) from which the steering-wheel angle of ``maneuver`` stays constant.

    The simulator may stop a scenario after this time once the state provably cannot raise the
    peak |LTR_d| any more (``rolldesign.sim.kernel``). For a hold maneuver (step steer, J-turn) the
    constant is A; for the others it is 0. A recorded maneuver is constant from the first sample
    of its trailing run of equal angles (its last sample if the last two differ).
    """
    a = float(amplitude_deg)
    if isinstance(maneuver, Recorded):
        angles = maneuver.steering_wheel_deg
        j = len(angles) - 1
        while j > 0 and angles[j - 1] == angles[-1]:
            j -= 1
        return float(maneuver.t_s[j])
    s = maneuver.start_time_s
    if isinstance(maneuver, StepSteer):
        return s + maneuver.ramp_time_s
    if isinstance(maneuver, Sine):
        return s + maneuver.periods / maneuver.frequency_hz
    if isinstance(maneuver, Elk):
        return s + float(_elk_knots(maneuver, a)[0][-1])
    if isinstance(maneuver, DoubleLaneChange):
        return s + 2.0 / maneuver.frequency_hz + maneuver.gap_time_s
    if isinstance(maneuver, Fishhook):
        return s + float(_fishhook_knots(maneuver, a)[0][-1])
    if isinstance(maneuver, SineWithDwell):
        return s + 1.0 / maneuver.frequency_hz + maneuver.dwell_time_s
    if isinstance(maneuver, JTurn):
        return s + a / maneuver.rate_degps
    raise TypeError(f"unknown maneuver type {type(maneuver).__name__}")


# --------------------------------------------------------------------------- profile pieces
def _elk_knots(m: Elk, a: float) -> tuple[np.ndarray, np.ndarray]:
    """Knot times (s since start) and angles (deg) of the elk profile: 0, +A, +A, -A, -A, 0."""
    durations = (m.rise_time_s, m.hold_time_s, m.swing_time_s, m.hold_time_s, m.return_time_s)
    times = np.concatenate(([0.0], np.cumsum(durations)))
    values = np.array([0.0, a, a, -a, -a, 0.0])
    return times, values


def _fishhook_knots(m: Fishhook, a: float) -> tuple[np.ndarray, np.ndarray]:
    """Knot times (s since start) and angles (deg) of the fishhook; linear between knots
    (a steering robot turns the wheel at a constant rate)."""
    ramp = a / m.rate_degps  # 0 -> A, and A -> 0 at the end
    swing = 2.0 * ramp  # A -> -A
    durations = (ramp, m.dwell_time_s, swing, m.hold_time_s, ramp)
    times = np.concatenate(([0.0], np.cumsum(durations)))
    values = np.array([0.0, a, a, -a, -a, 0.0])
    return times, values


def _cosine_segments(tau: np.ndarray, times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Half-cosine blend between knots: on [t_i, t_i+1],
    y = y_i + (y_i+1 - y_i) (1 - cos(pi s)) / 2, s = (tau - t_i) / (t_i+1 - t_i);
    0 before the first knot, the last value after the last. Zero-length segments are skipped."""
    out = np.zeros_like(tau)
    out[tau >= times[-1]] = values[-1]
    for i in range(len(times) - 1):
        t0, t1 = times[i], times[i + 1]
        if t1 <= t0:
            continue
        sel = (tau >= t0) & (tau < t1)
        s = (tau[sel] - t0) / (t1 - t0)
        out[sel] = values[i] + (values[i + 1] - values[i]) * 0.5 * (1.0 - np.cos(math.pi * s))
    return out


def _sine_with_dwell(m: SineWithDwell, tau: np.ndarray, a: float) -> np.ndarray:
    """FMVSS 126 S7.9: sine at f up to its second peak (3/4 period, the angle is -A there),
    hold -A for the dwell, then the remaining quarter period back to 0."""
    w = 2.0 * math.pi * m.frequency_hz
    t_peak2 = 0.75 / m.frequency_hz
    t_resume = t_peak2 + m.dwell_time_s
    t_end = t_resume + 0.25 / m.frequency_hz
    out = np.zeros_like(tau)
    first = (tau >= 0.0) & (tau < t_peak2)
    out[first] = a * np.sin(w * tau[first])
    dwell = (tau >= t_peak2) & (tau < t_resume)
    out[dwell] = -a
    last = (tau >= t_resume) & (tau <= t_end)
    # Resume the sine where it was held: phase 3/4 period at t_resume.
    out[last] = a * np.sin(w * (tau[last] - m.dwell_time_s))
    return out
