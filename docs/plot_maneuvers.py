"""Draw the figures of docs/maneuvers.md: every steering profile with its default parameters, and
the |LTR_d| each one produces on the paper's car (MMST Table 2, h = 0.85 m, 34.4 m/s) without
control and with the gain the paper's spec gives for that height.

    python docs/plot_maneuvers.py      # writes docs/img/maneuvers*.png
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from rolldesign.design.gains import tune_gains  # noqa: E402
from rolldesign.spec.grid import grid_points  # noqa: E402
from rolldesign.sim.maneuvers import maneuver_end_time, steering_wheel_deg  # noqa: E402
from rolldesign.model.vehicle import VehicleParams  # noqa: E402
from rolldesign.sim.kernel import Batch, LoopSettings, plant_table, steering_inputs, trace_reference  # noqa: E402
from rolldesign.spec.schema import Spec  # noqa: E402

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
AMPLITUDE_DEG = 90.0
PROFILES = {  # name: spec.maneuvers entry (defaults of rolldesign.spec.schema unless stated)
    "step_steer (0.3 s ramp, from t = 0)": {"type": "step_steer", "start_time_s": 0.0, "ramp_time_s": 0.3},
    "sine (0.5 Hz, 1 period)": {"type": "sine"},
    "elk (reconstructed Fig. 4)": {"type": "elk"},
    "double_lane_change (0.5 Hz, 1 s gap)": {"type": "double_lane_change"},
    "fishhook (720 deg/s, 250 ms dwell, 3 s hold)": {"type": "fishhook"},
    "sine_with_dwell (0.7 Hz, 500 ms dwell)": {"type": "sine_with_dwell"},
    "j_turn (1000 deg/s)": {"type": "j_turn"},
}


def spec_with_all() -> Spec:
    d = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    d["maneuvers"] = {f"m{i}": m for i, m in enumerate(PROFILES.values())}
    d["design"]["maneuvers"] = ["m0"]  # the paper's reading: the step steer
    return Spec.model_validate_json(json.dumps(d))


def main() -> None:
    spec = spec_with_all()
    man = list(spec.maneuvers.values())
    (DOCS / "img").mkdir(exist_ok=True)
    t = np.linspace(0.0, 8.0, 8001)

    fig, axes = plt.subplots(len(man), 1, figsize=(8, 11), sharex=True)
    for ax, title, m in zip(axes, PROFILES, man):
        ax.plot(t, steering_wheel_deg(m, t, AMPLITUDE_DEG), lw=1.5)
        ax.axvline(maneuver_end_time(m, AMPLITUDE_DEG), color="0.6", ls=":", lw=1)
        ax.set_title(title, fontsize=9, loc="left")
        ax.set_ylim(-110, 110)
        ax.set_yticks([-90, 0, 90])
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]  (dotted: maneuver_end_time, the input is constant afterwards)")
    fig.supylabel(f"steering-wheel angle [deg], amplitude {AMPLITUDE_DEG:g} deg")
    fig.tight_layout()
    fig.savefig(DOCS / "img" / "maneuvers.png", dpi=90)
    plt.close(fig)

    # |LTR_d| of each profile at h = 0.85 m, 34.4 m/s: uncontrolled and with the paper spec's gain.
    veh = VehicleParams.from_spec(spec.vehicle)
    pts = grid_points(spec)
    sched = tune_gains(spec, veh, pts)
    worst = pts[-1]
    k_gain = sched.entries[-1].gain
    inputs = steering_inputs([(m, AMPLITUDE_DEG) for m in man], steering_ratio=veh.steering_ratio,
                             time_step_s=spec.design.time_step_s, duration_s=8.0)
    n = len(man)
    plants = plant_table(veh, [worst.params])
    batch = Batch(plant=np.zeros(2 * n, int), steering=np.tile(np.arange(n), 2), speed_mps=np.full(2 * n, 34.4),
                  gain=np.concatenate([np.zeros(n), np.full(n, k_gain)]))
    tr = trace_reference(plants, inputs, batch, settings=LoopSettings.from_spec(spec))
    fig, axes = plt.subplots(n, 1, figsize=(8, 11), sharex=True)
    for i, (ax, title) in enumerate(zip(axes, PROFILES)):
        ax.plot(tr.t_s, np.abs(tr.ltr[i]), color="0.5", lw=1, label="K = 0")
        ax.plot(tr.t_s, np.abs(tr.ltr[n + i]), lw=1.5, label=f"K = {k_gain:.0f} N/(m/s²)")
        ax.axhline(1.0, color="C3", lw=0.8, ls="--")
        ax.set_title(title, fontsize=9, loc="left")
        ax.set_ylim(0, 3.0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.supylabel(f"|LTR_d|, {worst.label}, entry at 34.4 m/s, threshold 4 m/s², braking speed law")
    fig.tight_layout()
    fig.savefig(DOCS / "img" / "maneuvers_ltr.png", dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
