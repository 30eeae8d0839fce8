"""In-process runner: determinism per seed, outputs written, perfect mode marked, CLI."""

import argparse
import json

import numpy as np
import pytest

from balloon_tools.runner import derive_seeds, load_scenario, register, run

KEYS = (
    "drop_conditions_first_held_s",
    "fraction_held_after_first",
    "max_abs_delta_m",
    "max_abs_delta_dot_m_s",
    "release_time_s",
    "release_true_tilt_deg",
    "release_true_tilt_rate_deg_s",
    "perfect_measurement",
    "gains_id",
    "seeds",
)


def _arrays(d):
    z = np.load(d / "timeseries.npz")
    return {k: z[k] for k in z.files}


def test_same_seed_identical_other_seed_differs(tmp_path):
    m1 = run("nominal", duration=6.0, seed=3, out=tmp_path / "a")
    m2 = run("nominal", duration=6.0, seed=3, out=tmp_path / "b")
    m3 = run("nominal", duration=6.0, seed=4, out=tmp_path / "c")
    a, b, c = _arrays(tmp_path / "a"), _arrays(tmp_path / "b"), _arrays(tmp_path / "c")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not np.array_equal(a["tilt_est"], c["tilt_est"])
    assert m1["seeds"] == derive_seeds(3) and m3["seeds"] != m1["seeds"]
    for k in KEYS:
        assert k in m1
    assert m1["max_abs_delta_m"] == m2["max_abs_delta_m"]
    saved = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert saved["gains_id"] == m1["gains_id"] and saved["perfect_measurement"] is False
    assert a["t"][1] - a["t"][0] == pytest.approx(0.05)
    assert len(a["t"]) == 121


def test_perfect_mode_is_marked_and_limits_hold(tmp_path):
    m = run("nominal", duration=6.0, seed=0, perfect_sensors=True, out=tmp_path)
    assert m["perfect_measurement"] is True
    assert bool(np.load(tmp_path / "timeseries.npz")["perfect_measurement"]) is True
    assert m["max_abs_delta_m"] <= 0.2 and m["max_abs_delta_dot_m_s"] <= 0.1


def test_scenarios_load_and_unknown_refused(tmp_path):
    assert load_scenario("nominal").damper is True
    assert load_scenario("paper-literal").plant["wind_scale"] == 1.0
    with pytest.raises(ValueError, match="not found"):
        load_scenario("no-such-scenario")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nwindd: 3\n")
    with pytest.raises(ValueError, match="unknown scenario keys"):
        load_scenario(str(bad))


def test_cli_registers_simulate(tmp_path, capsys):
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())
    args = ap.parse_args(
        [
            "simulate",
            "--duration",
            "2",
            "--seed",
            "1",
            "--out",
            str(tmp_path),
            "--json",
            "--no-damper",
        ]
    )
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["damper"] is False and (tmp_path / "metrics.json").exists()


def test_star_outage_and_nan_gyro_enter_and_leave_safe_mode(tmp_path):
    scn = tmp_path / "fault.yaml"
    scn.write_text(
        "name: fault\ndamper: true\n"
        "plant: {wind_scale: 0.1, wind_period: 600.0, vwind_scale: 0.25, gw_scale: 0.25}\n"
        "initial: {theta_P_deg: 0.05}\n"
        "sensors:\n  star_tracker.outage_windows_s: [4.0, 10.0]\n"
        "  imu.faults: 'kind=nan channel=gyro t_start=14 t_end=14.5'\n"
    )
    m = run(str(scn), duration=20.0, seed=1, out=tmp_path / "o")
    modes = [(round(t, 2), mode, why) for t, mode, why in m["controller_transitions"]]
    assert [x[1] for x in modes] == [1, 2, 1, 2, 1]
    # last valid exposure 3.75 s + 8 periods of 0.25 s = 5.75 s -> the tick at 5.8 s
    assert "star stale" in modes[1][2] and modes[1][0] == pytest.approx(5.8)
    assert "resumed" in modes[2][2] and "NaN" in modes[3][2]
    d = np.load(tmp_path / "o" / "timeseries.npz")
    safe = d["mode"] == 2
    assert np.all(d["arb_state"][safe] == 3)  # inhibited while in safe mode
    rel = m["release_time_s"]
    assert rel is None or not np.any(safe & (np.abs(d["t"] - rel) < 1e-9))


# --- truth: section (model error: the plant flies it, the flight software does not know it) ----
NOMINAL_PLANT = {"wind_scale": 0.1, "wind_period": 600.0, "vwind_scale": 0.25, "gw_scale": 0.25}


def _truth_scenario(tmp_path, truth):
    import yaml

    f = tmp_path / "truth.yaml"
    f.write_text(
        yaml.safe_dump(
            {
                "name": "truth",
                "damper": True,
                "plant": NOMINAL_PLANT,
                "truth": truth,
                "initial": {"theta_P_deg": 3.0, "theta_T_deg": 0.1},
            }
        )
    )
    return str(f)


def test_truth_flies_dispersed_plant_while_fsw_designs_on_nominal(tmp_path, monkeypatch):
    import balloon_controller.controller as ctl_mod
    import balloon_controller.estimator as est_mod
    import balloon_plant.sim as sim
    from balloon_controller.lqr import reduce_model
    from balloon_plant.model import linear_model
    from balloon_plant.params import PlantParams

    seen: dict[str, list] = {"plant": [], "controller": [], "estimator": []}

    class SpyPlant(sim.Plant):
        def __init__(self, params, *a, **k):
            seen["plant"].append(params)
            super().__init__(params, *a, **k)

    class SpyController(ctl_mod.Controller):
        def __init__(self, gains, p, plant_params=None, damper=None):
            seen["controller"].append((gains, plant_params))
            super().__init__(gains, p, plant_params=plant_params, damper=damper)

    class SpyEstimator(est_mod.Estimator):
        def __init__(self, models, *a, **k):
            seen["estimator"].append(models)
            super().__init__(models, *a, **k)

    monkeypatch.setattr(sim, "Plant", SpyPlant)
    monkeypatch.setattr(ctl_mod, "Controller", SpyController)
    monkeypatch.setattr(est_mod, "Estimator", SpyEstimator)

    scn = _truth_scenario(tmp_path, {"m_G": 880.0})
    assert load_scenario(scn).truth == {"m_G": 880.0}
    m = run(scn, duration=4.0, seed=2, out=tmp_path / "t")
    m0 = run("nominal", duration=4.0, seed=2)
    # the plant flew the dispersed gondola mass, neutral buoyancy re-derived for it
    true_p = seen["plant"][0]
    assert (true_p.m_G, true_p.m_air, true_p.m_a) == (880.0, 3480.0, 1740.0)
    # ... while the flight software designed and checked its gains on the nominal 800 kg
    gains, fsw_p = seen["controller"][0]
    assert (fsw_p.m_G, fsw_p.m_air, fsw_p.m_a) == (800.0, 3400.0, 1700.0)
    assert gains.params_values["m_G"] == 800.0
    assert m["gains_id"] == m0["gains_id"]  # exactly the nominal design
    nominal = PlantParams().replace(**NOMINAL_PLANT)
    lm = linear_model(nominal, True)
    A, B, E = lm.state_space(nominal.K_delta)
    for ax, model in seen["estimator"][0].items():
        np.testing.assert_array_equal(model.A, reduce_model(A, B, E, lm.coords, ax).A)
    assert m["truth_overrides"] == {"m_G": 880.0, "m_air": 3480.0, "m_a": 1740.0}
    assert m["model_error"] == {
        "m_G": [800.0, 880.0],
        "m_air": [3400.0, 3480.0],
        "m_a": [1700.0, 1740.0],
    }
    assert json.loads((tmp_path / "t" / "metrics.json").read_text())["model_error"]["m_G"] == [
        800.0,
        880.0,
    ]
    # the heavier true gondola changes the flight (same seed, same gains)
    assert m["max_abs_delta_m"] != m0["max_abs_delta_m"]
    assert m0["model_error"] == {} and m0["truth_overrides"] == {}


def test_truth_section_is_validated(tmp_path):
    for truth, msg in [
        ({"m_Q": 1.0}, "unknown plant parameter"),
        ({"L": -5.0}, "out of range"),
        ({"dt_plant": 0.02}, "schedule"),
        ({"m_G": 900.0, "m_air": 10.0}, "m_air"),
    ]:
        with pytest.raises(ValueError, match=msg):
            load_scenario(_truth_scenario(tmp_path, truth))


def test_sil_config_writes_truth_to_the_plant_only(tmp_path):
    import yaml

    from balloon_tools.runner import sil_parameters
    from balloon_tools.sil_config import resolve, write_node_params

    scn = _truth_scenario(tmp_path, {"m_G": 880.0, "K_delta": 0.9})
    r = resolve(scn, 3, duration=5.0)
    assert r.plant["m_G"] == 880.0 and r.fsw_model["m_G"] == 800.0
    out = write_node_params(r, tmp_path / "params", tmp_path / "bag")

    def params(name):
        return yaml.safe_load((out / name).read_text())["/**"]["ros__parameters"]

    plant, physics, ctl = (
        params("plant.yaml"),
        params("plant_physics.yaml"),
        params("controller.yaml"),
    )
    assert (plant["m_G"], plant["m_air"], plant["m_a"], plant["K_delta"]) == (
        880.0,
        3480.0,
        1740.0,
        0.9,
    )
    assert (physics["m_G"], physics["m_air"], physics["m_a"], physics["K_delta"]) == (
        800.0,
        3400.0,
        1700.0,
        1.0,
    )
    assert physics["wind_scale"] == plant["wind_scale"] == 0.1  # plant: goes to both
    assert ctl["plant_params_file"] == str((out / "plant_physics.yaml").resolve())
    assert params("arbiter.yaml")["plant_params_file"] == ctl["plant_params_file"]
    summary = json.loads((out / "run.json").read_text())
    assert summary["truth_overrides"]["m_G"] == 880.0
    # without truth: the two files hold the same physics
    r0 = resolve("nominal", 3)
    assert r0.plant == r0.fsw_model and r0.truth == {}
    sp = sil_parameters(scn, 3)
    assert sp["plant_node"]["m_G"] == 880.0 and "m_G" not in sp["plant_physics"]


def test_stop_on_release_is_the_full_run_cut_at_the_release(tmp_path):
    """A run stopped at the release equals the full run up to it (every series, bit for bit),
    with the same release verdict; it reports sim_end_s = the release stamp."""
    full = run("nominal-paper-law", duration=195.0, seed=1, out=tmp_path / "f")
    cut = run("nominal-paper-law", duration=195.0, seed=1, out=tmp_path / "c", stop_on_release=True)
    assert full["release_time_s"] == 187.75  # the documented nominal release (paper's law)
    # nominal-paper-law flies the paper's literal law, named bare in the scenario
    w = cut["weights"]
    assert w["q_angle"]["tether"] == 1.0 and w["q_scale"] == 1.0
    assert "allowance" not in cut["release_reason"]
    assert full["stop_on_release"] is False and full["sim_end_s"] == pytest.approx(195.0)
    assert cut["stop_on_release"] is True and cut["sim_end_s"] == full["release_time_s"]
    for key in (
        "release_time_s",
        "release_true_tilt_deg",
        "release_true_tilt_rate_deg_s",
        "release_true_meets_requirement",
        "drop_conditions_first_held_s",
        "arbiter_first_window_s",
    ):
        assert cut[key] == full[key], key
    a, b = _arrays(tmp_path / "f"), _arrays(tmp_path / "c")
    n = len(b["t"])
    assert n == round(full["release_time_s"] / 0.05) + 1 < len(a["t"])
    for k in a:
        if a[k].ndim:
            np.testing.assert_array_equal(a[k][:n], b[k], err_msg=k)


def test_scenario_flight_software_accepts_nested_or_dotted_names(tmp_path):
    nested = tmp_path / "nested.yaml"
    nested.write_text("flight_software:\n  estimator:\n    nis_window: 6\n  arbiter.dwell_s: 3.0\n")
    scn = load_scenario(str(nested))
    assert scn.flight_software == {"estimator.nis_window": 6, "arbiter.dwell_s": 3.0}
    bad = tmp_path / "bad.yaml"
    bad.write_text("flight_software:\n  estimator:\n    nis_windw: 6\n")
    with pytest.raises(ValueError, match=r"estimator\.nis_windw"):
        run(str(bad), duration=0.1, seed=1, out=tmp_path / "o")


def test_safe_mode_entries_are_counted_in_the_metrics(tmp_path):
    from balloon_tools.runner import scenario_dir

    m = run(str(scenario_dir() / "faults" / "imu-dropout.yaml"), duration=12.0, seed=1)
    assert m["safe_entries"] == 1
    assert m["first_safe_s"] == pytest.approx(4.10)
    assert "imu stale" in m["first_safe_reason"]
    calm = run("nominal", duration=12.0, seed=1)
    assert calm["safe_entries"] == 0 and calm["first_safe_s"] is None


def test_default_law_is_lean_fast_without_a_rate_allowance():
    """The packaged default law (docs/control.md §2): the lean fast weights (no tether weight,
    Q x10) and no rate allowance (the estimator's sigma is calibrated: docs/faults.md, "Sigma
    calibration"); nominal releases at 91.7 s with the true state inside the requirement and
    within the estimate's 3-sigma. (``nominal-paper-law``, the paper's literal law and its
    187.75 s release: test_stop_on_release_is_the_full_run_cut_at_the_release.)"""
    m = run("nominal", duration=120.0, seed=1, stop_on_release=True)
    w = m["weights"]
    assert w["q_angle"]["tether"] == 0.0 and w["q_rate"]["tether"] == 0.0 and w["q_scale"] == 10.0
    assert "allowance" not in m["release_reason"]
    assert m["release_time_s"] == pytest.approx(91.7, abs=1e-9)
    assert m["release_true_meets_requirement"]
    assert m["sigma_cal_samples"] > 0
    assert m["sigma_cal_tilt_over_k"] == 0 and m["sigma_cal_rate_over_k"] == 0


def test_the_truth_is_judged_against_the_requirement_not_the_arbiters_settings():
    """An arbiter configured looser than the requirement (2 deg, 1 deg/s, no margin) may
    release early, but the run must still judge that release's TRUE state against 0.5 deg /
    0.1 deg/s: a campaign would otherwise count a release out of requirement as a success."""
    loose = {
        "arbiter.tilt_max_deg": 2.0,
        "arbiter.tilt_rate_max_deg_s": 1.0,
        "arbiter.k_sigma": 0.0,
        "arbiter.dwell_s": 0.05,
    }
    m = run("nominal", duration=20.0, seed=1, fsw_overrides=loose)
    assert m["release_time_s"] is not None, m["release_reason"]
    tilt, rate = m["release_true_tilt_deg"], m["release_true_tilt_rate_deg_s"]
    assert m["release_true_meets_requirement"] == (tilt < 0.5 and rate < 0.1), (tilt, rate)
    assert tilt >= 0.5 or rate >= 0.1, "the loose arbiter must release out of requirement here"
