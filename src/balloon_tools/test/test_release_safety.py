"""Issue 20: a release decision that an inconsistent filter cannot fool (docs/faults.md,
"Release on a consistent estimate").

* The run that released outside the requirement: run 7 (seed 26059445) of
  ``balloon campaign --runs 20 --scenario paper-literal --no-damper --duration 600 --seed 4242``,
  flown with that campaign's dispersion draw (``make_specs`` builds the spec that campaign saved
  and ``--rerun 7`` flies).
* The root cause on that run: a filter that follows its model for the payload rate
  (``estimator.payload_accel_sigma`` 0) is off by the model error times the lean, many sigma,
  and the gyro innovation monitor says so.
* The claimed sigma is calibrated on a small dispersed campaign in strong weather.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from balloon_tools import campaign as cp
from balloon_tools.runner import run

K_SIGMA = 3.0  # arbiter.k_sigma default [-]
#: the issue's campaign
ISSUE = {"seed": 4242, "scenario": "paper-literal", "damper": False, "duration": 600.0}
ISSUE_RUN, ISSUE_SEED = 7, 26059445


def _issue_spec(duration: float | None = None) -> dict:
    base = cp._base_scenario(ISSUE["scenario"], ISSUE["damper"])
    disp = cp.load_dispersions(None, "campaign", base)
    spec = cp.make_specs(
        1,
        seed=ISSUE["seed"],
        scenario=ISSUE["scenario"],
        duration=duration or ISSUE["duration"],
        dispersions=disp,
        damper=ISSUE["damper"],
        start=ISSUE_RUN,
    )[0]
    assert spec["seed"] == ISSUE_SEED  # the run of the issue, not another one
    return spec


def test_the_issue_run_does_not_release_outside_the_requirement(tmp_path):
    """Run 7 of the issue's campaign, its own draws (model error +-10 %, paper weather, no
    damper), as the campaign flies it (stopped at the release): no release with the TRUE state
    outside the requirement, the release (if any) made on a valid estimate in CONTROL, and the
    claimed sigma covering the true error on the ticks the arbiter may act on."""
    spec = _issue_spec()
    rec = cp.execute(spec, out=str(tmp_path))
    m = rec["metrics"]
    assert rec["outcome"] != "bad_release", m["release_reason"]
    if m["release_time_s"] is not None:
        assert m["release_true_meets_requirement"]
        assert m["release_true_tilt_deg"] < 0.5 and m["release_true_tilt_rate_deg_s"] < 0.1
        d = np.load(tmp_path / "timeseries.npz")
        i = int(np.argmin(np.abs(d["t"] - m["release_time_s"])))
        assert d["est_valid"][i] == 1 and d["mode"][i] == 1
        # the truth at the release is inside the estimate's k-sigma band
        assert abs(d["rate_est"][i] - d["rate_true"][i]) < K_SIGMA * d["rate_sigma"][i]
        assert abs(d["tilt_est"][i] - d["tilt_true"][i]) < K_SIGMA * d["tilt_sigma"][i]
    n = m["sigma_cal_samples"]
    assert n > 1000
    assert m["sigma_cal_rate_over_k"] <= 0.003 * n and m["sigma_cal_tilt_over_k"] <= 0.003 * n


def test_root_cause_a_model_following_rate_is_caught_by_the_gyro_monitor(tmp_path):
    """The same run with the payload rate following the model (payload_accel_sigma 0, the
    filter of the bad release): the gyro innovation monitor finds that rate inconsistent with
    the gyro and marks the estimate invalid on most ticks, so the arbiter is inhibited on it;
    with the model error removed (truth = the flight software's model, same weather and lean)
    the same filter's rate error is several times smaller: the error is the model error under
    the lean into the apparent gravity, not the weather.
    """
    spec = _issue_spec(duration=60.0)
    spec["stop_on_release"] = False
    spec["flight_software"] = {"estimator.payload_accel_sigma": 0.0}
    scn = cp.spec_scenario(spec)
    caught = []

    from balloon_controller import estimator as est_mod

    init = est_mod.Estimator.__init__

    def keep(self, *a, **kw):
        init(self, *a, **kw)
        caught.append(self)

    est_mod.Estimator.__init__ = keep
    try:
        run(scn, duration=60.0, seed=spec["seed"], damper=False, out=str(tmp_path / "me"))
        no_me = dataclasses.replace(scn, truth={})
        run(no_me, duration=60.0, seed=spec["seed"], damper=False, out=str(tmp_path / "nome"))
    finally:
        est_mod.Estimator.__init__ = init
    d = np.load(tmp_path / "me" / "timeseries.npz")
    late = d["t"] > 5.0
    gyro_alarms = [w for _t, what, w in caught[0].fault_log if "gyro innovation" in w]
    assert gyro_alarms
    assert np.mean(d["est_valid"][late] == 0) > 0.5
    assert not np.any((d["arb_state"] == 2) & (d["est_valid"] == 0))
    d0 = np.load(tmp_path / "nome" / "timeseries.npz")
    e_me = np.sqrt(np.mean((d["rate_est"] - d["rate_true"])[late] ** 2))
    e0 = np.sqrt(np.mean((d0["rate_est"] - d0["rate_true"])[d0["t"] > 5.0] ** 2))
    assert e0 < e_me / 2


def test_sigma_is_calibrated_on_a_small_dispersed_campaign(tmp_path):
    """Six dispersed runs in the paper's weather without the damper, the model error doubled
    (the hardest configuration of the safety campaign for the filter: the largest lean and
    model error): |error| > 3 sigma in at most 0.3 % of the ticks the arbiter may act on, for
    the tilt and the tilt rate, summed over the runs (the requirement of issue 20: a sigma that
    covers the error with margin, as a Gaussian error exactly at its sigma would exceed 3 sigma
    in 0.27 %; the filter of the bad release exceeded it in ~95 % of its ticks); no bad
    release."""
    s = cp.run_campaign(
        6,
        tmp_path,
        seed=11,
        scenario="paper-literal",
        duration=120.0,
        damper=False,
        model_error_scale=2.0,
        workers=0,
    )
    recs = [json.loads(line) for line in (tmp_path / "runs.jsonl").read_text().splitlines()]
    assert s["counts"]["bad_release"] == 0
    n = sum(r["metrics"]["sigma_cal_samples"] for r in recs)
    assert n > 5000
    for q in ("tilt", "rate"):
        over = sum(r["metrics"][f"sigma_cal_{q}_over_k"] for r in recs)
        assert over <= 0.003 * n, (q, over, n)


def test_weather_and_model_error_scales_of_a_campaign(tmp_path):
    """--weather-scale multiplies the base scenario's weather levels, --model-error-scale the
    spread of the truth dispersions about their nominal (the same draw stream: run k at scale
    2 is twice as far off as run k at scale 1); both are saved and rerun reproduces the run."""
    base = cp._base_scenario("paper-literal")
    disp = cp.load_dispersions(None, "campaign", base)
    d2 = cp.scale_model_error(disp, 2.0)
    v1 = cp.draw(disp, 3, 0)
    v2 = cp.draw(d2, 3, 0)
    for d in disp:
        if d.section == "truth":
            assert v2[d.key] - d.nominal == pytest.approx(2.0 * (v1[d.key] - d.nominal))
        else:
            assert v2[d.key] == v1[d.key]
    assert cp.weather_overrides(base, 1.0) == {}
    w = cp.weather_overrides(base, 1.5)
    assert w == {
        "wind_scale": 1.5 * base.plant["wind_scale"],
        "vwind_scale": 1.5 * base.plant["vwind_scale"],
        "gw_scale": 1.5 * base.plant["gw_scale"],
    }
    with pytest.raises(ValueError, match="weather scale"):
        cp.weather_overrides(base, -1.0)
    with pytest.raises(ValueError, match="model error scale"):
        cp.scale_model_error(disp, math.nan)
    out = tmp_path / "c"
    argv = ["campaign", "--runs", "1", "--workers", "1", "--scenario", "paper-literal"]
    argv += ["--weather-scale", "1.5", "--model-error-scale", "2", "--duration", "2"]
    argv += ["--seed", "3", "--quiet", "--out", str(out)]
    import argparse

    parser = argparse.ArgumentParser(prog="balloon")
    cp.register(parser.add_subparsers(required=True))
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    cfg = json.loads((out / "campaign.json").read_text())
    assert cfg["weather_scale"] == 1.5 and cfg["model_error_scale"] == 2.0
    rec = json.loads((out / "runs.jsonl").read_text().splitlines()[0])
    assert rec["plant"]["wind_scale"] == 1.5 * base.plant["wind_scale"]
    assert rec["truth"]["d"] == pytest.approx(v2["truth.d"])
    res = cp.rerun(out, 0)
    assert res["identical"] and res["draws_reproduced"]
