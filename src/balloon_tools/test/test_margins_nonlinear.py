"""The linear gain margins of the LQR loop (balloon margins) hold in the nonlinear closed loop.

The in-process runner flies the nominal scenario with a true actuator gain K_delta different from
the one the flight software designed for (scenario ``truth:``), with the real sensors, estimator,
shaping and rate limits. The innovation alarms are disabled (star and encoder thresholds 1e6,
the gyro monitor's fraction 1) so that the loop itself is observed, not the fault detection
that a gain error also trips (docs/faults.md).
Predicted (balloon margins --weights lqr_weights.yaml, damper on): stable for
0.452 < k < 20.5; below, the 0.16 Hz tether mode grows (doubling ~48 s at k = 0.2); above, a
10 Hz (Nyquist) oscillation that the 0.1 m/s rate limit bounds. The law flown is the paper's
(lqr_weights.yaml, whose margins these are); the packaged default's upper margin is 10.5.
"""

import numpy as np
import pytest
import yaml

from balloon_tools.runner import run

NOMINAL = {
    "name": "margin",
    "damper": True,
    "perfect_sensors": False,
    "random_phases": False,
    "plant": {"wind_scale": 0.1, "wind_period": 600.0, "vwind_scale": 0.25, "gw_scale": 0.25},
    "initial": {"theta_P_deg": 3.0, "theta_T_deg": 0.1},
    "sensors": {},
    "flight_software": {
        "controller.weights_file": "lqr_weights.yaml",
        "estimator.nis_encoder_threshold": 1.0e6,
        "estimator.nis_star_threshold": 1.0e6,
        "estimator.nis_gyro_max_fraction": 1.0,
    },
}


def _fly(tmp_path, k: float, duration: float):
    scen = dict(NOMINAL, name=f"margin-k{k}", truth={"K_delta": k})
    f = tmp_path / f"k{k}.yaml"
    f.write_text(yaml.safe_dump(scen))
    out = tmp_path / f"out{k}"
    run(str(f), duration=duration, seed=1, out=out)
    z = np.load(out / "timeseries.npz")
    return {name: z[name] for name in z.files}


def _amp(ts, name, a, b):
    t = ts["t"]
    m = (t >= a) & (t < b)
    x = ts[name][m]
    return float(np.max(np.abs(x - x.mean())))


@pytest.mark.slow
def test_below_the_lower_gain_margin_the_tether_mode_grows(tmp_path):
    inside = _fly(tmp_path, 0.6, 300.0)
    outside = _fly(tmp_path, 0.2, 300.0)
    grow_in = _amp(inside, "theta_T", 240, 270) / _amp(inside, "theta_T", 30, 60)
    grow_out = _amp(outside, "theta_T", 240, 270) / _amp(outside, "theta_T", 30, 60)
    assert grow_in < 1.0  # k = 0.6: the tether swing decays (measured 0.84)
    assert grow_out > 1.5  # k = 0.2: it grows (measured 2.0)


def test_above_the_upper_gain_margin_the_loop_chatters_at_nyquist(tmp_path):
    inside = _fly(tmp_path, 12.0, 40.0)
    outside = _fly(tmp_path, 30.0, 40.0)
    late = inside["t"] > 20.0

    def sign_changes_per_s(ts):
        u = ts["u_1"][late]
        return np.count_nonzero(np.diff(np.sign(u)) != 0) / 20.0

    # k = 30: the command alternates every tick (10 Hz = Nyquist of the 20 Hz loop) and the
    # actuator sits on its rate limit; k = 12: the command follows the 0.16-0.6 Hz modes
    # (measured 3.6 sign changes per second; 19.95 at k = 30) and reaches the rate limit only on
    # the largest swings (6 % of the ticks: a stronger actuator moves faster for the same u)
    assert sign_changes_per_s(outside) > 18.0
    assert np.mean(outside["rate_limited"][late]) > 0.9
    assert sign_changes_per_s(inside) < 6.0
    assert np.mean(inside["rate_limited"][late]) < 0.2
