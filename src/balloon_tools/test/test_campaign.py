"""Monte Carlo campaign and envelope machinery (balloon_tools.campaign).

Tiny N and short durations: the point is the machinery (seeds, draws, executors, reruns, report
numbers), not the statistics. Runs through the subcommands registered by ``campaign.register``
(the same functions ``balloon campaign`` / ``balloon envelope`` call).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from balloon_tools import campaign as cp

SHORT = 8.0  # [s] sim seconds of the executor/rerun runs (no drop yet: machinery only)


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="balloon")
    cp.register(parser.add_subparsers(required=True))
    args = parser.parse_args(list(argv))
    return int(args.func(args) or 0)


def _calm_files(tmp_path: Path) -> tuple[Path, Path]:
    """A calm scenario (small initial tilt) and a dispersion file over phases and small ICs."""
    scn = tmp_path / "calm.yaml"
    scn.write_text(
        yaml.safe_dump(
            {
                "name": "calm",
                "damper": True,
                "perfect_sensors": False,
                "random_phases": False,
                "plant": {"wind_scale": 0.0, "vwind_scale": 0.0, "gw_scale": 0.0},
                "initial": {"theta_P_deg": 0.0},
                "sensors": {},
                "flight_software": {},
            }
        )
    )
    disp = tmp_path / "disp.yaml"
    disp.write_text(
        yaml.safe_dump(
            {
                "campaign": {
                    "plant": {
                        "wind_phase": {"dist": "uniform", "lo": 0.0, "hi": 6.28},
                        "m_C": {"dist": "uniform", "rel": 0.1},
                    },
                    "truth": {"m_G": {"dist": "uniform", "rel": 0.1}},
                    "initial": {"theta_P_deg": {"dist": "uniform", "lo": -0.05, "hi": 0.05}},
                },
                "envelope": {
                    "plant": {
                        "wind_phase": {"dist": "uniform", "lo": 0.0, "hi": 6.28},
                        "gw_phase": {"dist": "uniform", "lo": 0.0, "hi": 6.28},
                    },
                    "initial": {"theta_P_deg": {"dist": "uniform", "lo": -0.05, "hi": 0.05}},
                },
            }
        )
    )
    return scn, disp


# --- dispersions -------------------------------------------------------------------------------
def test_default_dispersions_within_declared_bounds_and_independent_streams():
    disp = cp.load_dispersions()
    assert len(disp) > 20
    keys = {d.key for d in disp}
    for k in (
        "plant.wind_front_amp",
        "plant.gw_period",
        "truth.m_C",
        "truth.K_delta",
        "initial.theta_P_deg",
        "sensors.star_tracker.noise_cross_boresight_arcsec",
    ):
        assert k in keys
    by = {d.key: d for d in disp}
    # physical tolerances are model errors (truth), the weather is not (plant)
    assert {d.name for d in disp if d.section == "plant"} <= {
        n for n in (d.name for d in disp) if n.startswith(("wind_", "vwind_", "gw_"))
    }
    assert {"m_B", "m_G", "I_t_C", "L", "d", "c_D"} <= {
        d.name for d in disp if d.section == "truth"
    }
    m_c = by["truth.m_C"]  # +-10 % around the paper's 1000 kg
    assert (m_c.lo, m_c.hi) == pytest.approx((900.0, 1100.0))
    for i in range(200):
        for key, v in cp.draw(disp, 5, i).items():
            assert by[key].lo <= v <= by[key].hi, (key, v)
    # the same draw twice; a different run index draws differently
    assert cp.draw(disp, 5, 3) == cp.draw(disp, 5, 3)
    assert cp.draw(disp, 5, 3) != cp.draw(disp, 5, 4)
    # one stream per key: removing dispersions does not change the others' values
    assert cp.draw(disp[:3], 5, 3) == {
        k: v for k, v in cp.draw(disp, 5, 3).items() if k in {d.key for d in disp[:3]}
    }


def test_normal_dispersion_is_truncated_and_bad_entries_are_refused(tmp_path):
    f = tmp_path / "d.yaml"
    f.write_text("initial: {theta_P_deg: {dist: normal, mean: 1.0, sigma: 2.0, clip: 1}}\n")
    (d,) = cp.load_dispersions(f)
    assert (d.lo, d.hi) == (-1.0, 3.0)
    x = np.array([d.sample(np.random.default_rng(i)) for i in range(500)])
    assert x.min() >= -1.0 and x.max() <= 3.0 and x.std() > 0.5
    for bad, msg in [
        ("plant: {m_Q: {dist: uniform, rel: 0.1}}", "unknown plant parameter"),
        ("plant: {m_C: {dist: gauss}}", "unknown dist"),
        ("plant: {m_C: {dist: uniform, rel: 0.1, foo: 1}}", "unknown key"),
        ("plant: {m_C: {dist: uniform, lo: 2, hi: 1}}", "lo = 2.0 > hi"),
        ("sensors: {imu.nothing: {dist: uniform, rel: 0.1}}", "sensors.imu.nothing"),
        ("weather: {}", "unknown section"),
    ]:
        f.write_text(bad + "\n")
        with pytest.raises(ValueError, match=msg):
            cp.load_dispersions(f)


def test_dispersed_masses_keep_neutral_buoyancy():
    from balloon_plant.params import PlantParams

    disp = [d for d in cp.load_dispersions() if d.section in ("plant", "truth")]
    spec = cp.make_specs(1, seed=2, duration=1.0, dispersions=disp)[0]
    p, t = spec["plant"], spec["truth"]
    assert not {"m_B", "m_G", "m_C", "m_air", "m_a"} & set(p)  # the FSW keeps the nominal masses
    assert t["m_air"] == pytest.approx(t["m_B"] + t["m_G"] + t["m_C"])
    assert t["m_a"] == pytest.approx(t["m_air"] / 2)
    assert p["random_phases"] == 0  # phases were drawn explicitly
    PlantParams().replace(**p)  # validated by the plant's own rules
    PlantParams().replace(**p, **t)
    # the same tolerances under plant: (a controller re-designed on the true plant) stay neutral
    known = [cp.Dispersion(**{**dataclasses.asdict(d), "section": "plant"}) for d in disp]
    p2 = cp.make_specs(1, seed=2, duration=1.0, dispersions=known)[0]["plant"]
    assert p2["m_air"] == pytest.approx(p2["m_B"] + p2["m_G"] + p2["m_C"])
    PlantParams().replace(**p2)


def test_truth_dispersion_is_flown_but_not_known_to_the_flight_software():
    from balloon_tools.runner import run

    disp = [d for d in cp.load_dispersions() if d.key in ("truth.m_G", "truth.K_delta")]
    spec = cp.make_specs(1, seed=3, duration=2.0, dispersions=disp)[0]
    assert set(spec["draws"]) == {"truth.m_G", "truth.K_delta"} and not spec["plant"]
    rec = cp.execute(spec)
    assert rec["outcome"] != "error", rec.get("error")
    nominal = run("nominal", duration=2.0, seed=spec["seed"])
    assert rec["metrics"]["gains_id"] == nominal["gains_id"]  # designed on the nominal plant
    assert rec["metrics"]["max_abs_delta_m"] != nominal["max_abs_delta_m"]  # flew another one
    # the run's scenario carries the truth section (what --rerun --sil writes)
    doc = cp.sil_scenario(spec)
    assert doc["truth"]["m_G"] == spec["draws"]["truth.m_G"] and "m_G" not in doc["plant"]


# --- executors -------------------------------------------------------------------------------
def test_serial_pool_and_dask_localcluster_give_identical_results():
    distributed = pytest.importorskip("distributed")
    specs = cp.make_specs(3, seed=11, duration=SHORT, dispersions=cp.load_dispersions())
    serial = cp.run_specs(specs, workers=1)
    pool = cp.run_specs(specs, workers=2)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:  # by address, as `balloon campaign --dask tcp://...` does
        dask = cp.run_specs(specs, dask=cluster.scheduler_address)
    me = os.getpid()
    assert all(r["worker_pid"] != me for r in pool + dask)  # really ran elsewhere
    for a, b, c in zip(serial, pool, dask, strict=True):
        assert a["k"] == b["k"] == c["k"]
        assert (
            cp.deterministic(a["metrics"])
            == cp.deterministic(b["metrics"])
            == cp.deterministic(c["metrics"])
        )
        assert a["draws"] == b["draws"] == c["draws"]
    # and the runs differ from each other (the seeds and draws are really used)
    assert serial[0]["metrics"]["max_abs_delta_m"] != serial[1]["metrics"]["max_abs_delta_m"]


# --- report numbers --------------------------------------------------------------------------
def _rec(k, outcome, t=None, tilt=None):
    return {
        "k": k,
        "seed": k,
        "outcome": outcome,
        "success": outcome == "success",
        "time_to_drop_s": t,
        "draws": {"plant.x": float(k), "plant.y": float(-k % 3)},
        "wall_s": 1.0,
        "metrics": {
            "max_abs_delta_m": 0.01 * k,
            "max_abs_delta_dot_m_s": 0.001 * k,
            "fraction_at_stop": 0.0,
            "fraction_rate_limited": 0.0,
            "release_true_tilt_deg": tilt,
            "release_true_tilt_rate_deg_s": tilt,
            "tilt_true_rms_last60s_deg": 0.1,
        },
    }


def test_summary_counts_and_worst_cases():
    recs = [
        _rec(0, "success", 100.0, 0.1),
        _rec(1, "success", 200.0, 0.2),
        _rec(2, "no_release"),
        _rec(3, "bad_release", 50.0, 0.7),
        _rec(4, "success", 300.0, 0.1),
    ]
    s = cp.summarize(recs, {"time_limit_s": 600.0, "duration_s": 600.0}, wall=10.0)
    assert s["counts"] == {"success": 3, "bad_release": 1, "late": 0, "no_release": 1, "error": 0}
    assert s["success_rate"] == pytest.approx(0.6)
    assert s["time_to_drop_s"]["p50"] == pytest.approx(200.0)
    assert s["time_to_drop_s"]["median_censored"] == pytest.approx(300.0)  # 2 of 5 = never
    assert [w["k"] for w in s["worst"][:2]] == [3, 2]  # bad release, then no release
    # x = k: success anticorrelated with k in this set? just well-defined numbers
    assert {d["dispersion"] for d in s["influence"]} == {"plant.x", "plant.y"}
    assert s["safe_mode"] == {"runs_with_safe_entry": 0, "safe_entries": 0, "first_reasons": []}
    recs[2]["metrics"].update(safe_entries=3, first_safe_reason="safe mode: encoder stale: x")
    recs[4]["metrics"].update(
        safe_entries=1, first_safe_reason="safe mode: imu stale (0.30 s): gyro lost"
    )
    s = cp.summarize(recs, {"time_limit_s": 600.0, "duration_s": 600.0}, wall=10.0)
    assert s["safe_mode"] == {
        "runs_with_safe_entry": 2,
        "safe_entries": 4,
        "first_reasons": ["encoder stale", "imu stale"],
    }
    assert (
        cp.outcome({"release_time_s": 700.0, "release_true_meets_requirement": True}, 600.0)
        == "late"
    )


def test_campaign_report_rerun_and_sil_command(tmp_path):
    scn, disp = _calm_files(tmp_path)
    out = tmp_path / "camp"
    assert (
        _cli(
            "campaign",
            "--runs",
            "3",
            "--workers",
            "1",
            "--duration",
            "30",
            "--time-limit",
            "30",
            "--scenario",
            str(scn),
            "--dispersions",
            str(disp),
            "--seed",
            "4",
            "--out",
            str(out),
            "--quiet",
        )
        == 0
    )
    for f in ("campaign.json", "runs.jsonl", "report.json", "report.html", "histograms.png"):
        assert (out / f).is_file(), f
    runs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    rep = json.loads((out / "report.json").read_text())["summary"]
    assert [r["k"] for r in runs] == [0, 1, 2]
    n_ok = sum(r["outcome"] == "success" for r in runs)
    assert rep["counts"]["success"] == n_ok
    assert rep["success_rate"] == pytest.approx(n_ok / 3)
    assert n_ok >= 1, "a calm scenario starting at rest within 0.05 deg must drop within 30 s"
    for r in runs:  # seed and drawn values saved, within the declared bounds
        assert isinstance(r["seed"], int)
        assert -0.05 <= r["draws"]["initial.theta_P_deg"] <= 0.05
        assert r["initial"]["theta_P_deg"] == r["draws"]["initial.theta_P_deg"]
        assert 900.0 <= r["plant"]["m_C"] <= 1100.0
        assert 720.0 <= r["truth"]["m_G"] <= 880.0
        assert r["truth"]["m_G"] == r["draws"]["truth.m_G"]
        assert r["truth"]["m_air"] == pytest.approx(1600.0 + r["truth"]["m_G"] + r["plant"]["m_C"])
        ok = r["metrics"]["release_true_meets_requirement"] and r["time_to_drop_s"] <= 30.0
        assert (r["outcome"] == "success") == bool(ok)
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and f">{n_ok}<" in html

    assert _cli("campaign", "--rerun", "2", "--out", str(out)) == 0
    again = json.loads((out / "rerun-2" / "metrics.json").read_text())
    assert cp.deterministic(again) == cp.deterministic(runs[2]["metrics"]) | {
        k: again[k] for k in again if k not in runs[2]["metrics"]
    }
    # tamper with the record of run 1: the rerun must notice
    runs[1]["metrics"]["max_abs_delta_m"] += 1e-9
    (out / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in runs))
    assert _cli("campaign", "--rerun", "1", "--out", str(out)) == 1
    assert _cli("campaign", "--rerun", "9", "--out", str(out)) == 1

    res = cp.rerun(out, 0, sil=True, execute_sil=False)
    cmd = res["command"]
    assert cmd[0].endswith("scripts/sil.sh")
    assert cmd[cmd.index("--seed") + 1] == str(runs[0]["seed"])
    assert cmd[cmd.index("--duration") + 1] == "30"
    # the campaign's runs ended at their release (default): so does the SIL rerun
    assert runs[0]["stop_on_release"] is True and "--stop-on-release" in cmd
    assert res["warnings"] == []  # the scenario file loads back to exactly run 0's scenario
    doc = yaml.safe_load(Path(res["scenario_file"]).read_text())
    assert doc["initial"]["theta_P_deg"] == runs[0]["draws"]["initial.theta_P_deg"]
    assert doc["plant"]["m_C"] == runs[0]["plant"]["m_C"]
    assert doc["truth"]["m_G"] == runs[0]["truth"]["m_G"] and "m_G" not in doc["plant"]


# --- envelope --------------------------------------------------------------------------------
def test_envelope_grid_shape_and_calm_not_worse_than_paper_levels(tmp_path):
    scn, disp = _calm_files(tmp_path)
    out = tmp_path / "env"
    res = cp.envelope(
        out,
        grid=cp.parse_grid(["wind=0,1", "gw=0,1"]),
        runs_per_point=2,
        time_limit=30.0,
        dampers=[True],
        scenario=str(scn),
        dispersions=disp,
        seed=3,
        workers=2,
    )
    table = res["table"]
    assert len(table) == 4 and {(r["wind"], r["gw"]) for r in table} == {
        (0.0, 0.0),
        (0.0, 1.0),
        (1.0, 0.0),
        (1.0, 1.0),
    }
    assert all(r["runs"] == 2 for r in table)
    for f in (
        "envelope.json",
        "envelope.html",
        "envelope_heatmap.png",
        "envelope_curves.png",
        "runs.jsonl",
    ):
        assert (out / f).is_file(), f
    p = {(r["wind"], r["gw"]): r["p_success"] for r in table}
    # physics: with no disturbance the closed loop starts within 0.05 deg of rest, so it drops
    # quickly; the paper's full levels (60 kt wind rotating in 2 min, 1 m/s gravity wave) only
    # add forcing, so they cannot make a drop more likely
    assert p[(0.0, 0.0)] == 1.0
    assert p[(0.0, 0.0)] >= p[(1.0, 1.0)]
    runs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    # common random numbers: replicate r has the same seed and draws at every grid point
    for r in runs:
        same = [q for q in runs if q["replicate"] == r["replicate"]]
        assert {q["seed"] for q in same} == {r["seed"]}
        assert all(q["draws"] == r["draws"] for q in same)
        assert r["plant"]["wind_scale"] == r["levels"]["wind"]
    # the table is recomputed from the saved runs
    assert cp.envelope_table(
        runs, [dict(wind=w, gw=g) for w in (0.0, 1.0) for g in (0.0, 1.0)], [True]
    ) == json.loads(json.dumps(table))
    # reproducible from the saved seeds: rerun one grid run
    k = next(r["k"] for r in runs if r["levels"] == {"wind": 1.0, "gw": 1.0})
    assert cp.rerun(out, k)["identical"]


def test_grid_parsing():
    assert cp.parse_grid(["wind=0,0.5", "period=1:5:3"]) == {
        "wind": [0.0, 0.5],
        "period": [1.0, 3.0, 5.0],
    }
    assert cp.parse_grid(None) == cp.DEFAULT_GRID
    for bad in ("rain=1", "wind=-1", "wind", "period=0"):
        with pytest.raises(ValueError):
            cp.parse_grid([bad])
    assert math.isclose(cp.ENVELOPE_AXES["period"][1], 120.0)


def test_a_crashing_run_is_recorded_not_fatal():
    specs = cp.make_specs(2, seed=1, duration=0.5, dispersions=[])
    specs[0]["plant"] = {"L": -5.0}  # refused by the plant's validation
    recs = cp.run_specs(specs, workers=1)
    assert recs[0]["outcome"] == "error" and "L" in recs[0]["error"]
    assert recs[1]["outcome"] == "no_release"  # the batch went on
    s = cp.summarize(recs, {"time_limit_s": 0.5, "duration_s": 0.5})
    assert s["counts"]["error"] == 1 and s["success_rate"] == 0.0
    assert s["worst"][0]["k"] == 0


def test_a_campaign_whose_runs_cannot_start_is_refused_before_it_starts(tmp_path, capsys):
    """A bad parameter in the base scenario made every run crash, and the envelope printed
    P = 0.00 'never' with exit 0 (weather in which nothing drops). Now: refused up front,
    naming the parameter; crashed runs of a batch that did start are reported with exit 1."""
    scn, disp = _calm_files(tmp_path)
    doc = yaml.safe_load(scn.read_text())
    doc["flight_software"] = {"estimator.nis_star_threshold": "1.0e9"}  # YAML 1.1: a string
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    for sub in ("campaign", "envelope"):
        out = tmp_path / sub
        argv = [sub, "--scenario", str(bad), "--dispersions", str(disp), "--out", str(out)]
        argv += ["--runs", "2"] if sub == "campaign" else ["--grid", "wind=0", "--damper"]
        argv += ["--duration", "1", "--quiet"] + (
            ["--time-limit", "1"] if sub == "envelope" else []
        )
        assert _cli(*argv) == 1
        err = capsys.readouterr().err
        assert "run 0 cannot start" in err and "estimator.nis_star_threshold" in err, err
        assert not (out / "runs.jsonl").exists()
    recs = [
        {"k": 0, "outcome": "error", "error": "ValueError: L", "time_to_drop_s": None},
        {"k": 1, "outcome": "success", "time_to_drop_s": 100.0},
    ]
    assert cp.crashed(recs) == (
        "1 of 2 runs CRASHED (outcome 'error', counted as not dropping); first, run 0: "
        "ValueError: L"
    )
    assert cp.crashed(recs[1:]) is None
    table = cp.envelope_table(
        [
            {**r, "point": 0, "damper": True, "success": r["outcome"] == "success", "metrics": {}}
            for r in recs
        ],
        [{"wind": 0.0}],
        [True],
    )
    assert table[0]["errors"] == 1 and table[0]["successes"] == 1
