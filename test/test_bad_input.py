"""Bad input to the nodes (docs/faults.md, "Classes"): one line naming the problem, exit code 2,
whether a parameter comes from a file or from ``-p`` beside that file."""

from __future__ import annotations

import subprocess

import pytest
from test_faults_sil import EXE, SIL

CONFIG = ["balloon", "sil-config", "--scenario", "nominal", "--seed", "3", "--duration", "5"]


@pytest.fixture(scope="module")
def params(tmp_path_factory):
    """The parameter files of a SIL run, as scripts/sil.sh gives them to the nodes."""
    out = tmp_path_factory.mktemp("run") / "params"
    subprocess.run([*CONFIG, "--out", str(out)], check=True, capture_output=True, timeout=120)
    return out


def _node(node: str, env: dict, *ros: str) -> subprocess.CompletedProcess:
    # a node that accepts its parameters waits for its graph: the timeout fails the test
    return subprocess.run(
        [str(EXE[node]), "--ros-args", *ros], env=env, capture_output=True, text=True, timeout=90
    )


@pytest.mark.parametrize(
    ("node", "rule", "needle"),
    [
        ("arbiter", "arbiter.armed:=0", "arbiter.armed = 0: must be true or false"),
        ("plant", "m_C:=abc", "m_C = 'abc' must be a number in [1.0, 1000000.0]"),
        ("controller", "controller.accel_max:=abc", "controller.accel_max = 'abc': must be a"),
        ("sensors", "imu.rate_hz:=abc", "imu.rate_hz: 'abc' is not of type float"),
        ("recorder", "depth:=abc", "parameter 'depth' to 'abc'"),
    ],
)
def test_a_wrong_typed_p_beside_the_params_file_is_refused(params, ros_env, node, rule, needle):
    """The ``-p`` given after ``--params-file`` is the value checked: refused as without the
    file (rcl by itself kept the file's value of another type: the arbiter stayed armed)."""
    alone = _node(node, ros_env, "-p", rule)
    assert alone.returncode == 2 and needle in alone.stderr, alone.stderr
    r = _node(node, ros_env, "--params-file", str(params / f"{node}.yaml"), "-p", rule)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize(
    ("node", "rule", "needle"),
    [
        ("plant", "damper:=maybe", "parameter 'damper' to 'maybe'"),
        ("recorder", "no_such_parameter:=1", "unknown parameter(s) ['no_such_parameter']"),
    ],
)
def test_bad_node_parameters_get_one_line_and_code_2(params, ros_env, node, rule, needle):
    r = _node(node, ros_env, "--params-file", str(params / f"{node}.yaml"), "-p", rule)
    assert r.returncode == 2 and needle in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) <= 2, r.stderr  # the ROS log line and ours


SCENARIOS = {
    "syntax": ("plant: {wind_scale: [0.1\n", "not valid YAML at line 2"),
    "empty": ("", "the file is empty"),
    "bare": ("just a string\n", "expected a mapping of scenario keys"),
    "plant-key": ("plant: {no_such: 1}\n", "unknown plant parameter 'no_such'"),
    "sensors-key": ("sensors: {imu.no_such: 1}\n", "unknown imu field(s) ['no_such']"),
    "theta-400": ("initial: {theta_P_deg: 400}\n", "initial.theta_P_deg = 400 out of range"),
    "nan": ("initial: {theta_P_deg: .nan}\n", "initial.theta_P_deg = nan: must be a finite"),
}


def _one_line_2(r: subprocess.CompletedProcess, needle: str) -> None:
    assert r.returncode == 2 and needle in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.parametrize("case", sorted(SCENARIOS))
def test_bad_scenarios_and_arguments_get_one_line_and_code_2(tmp_path, case):
    """``simulate`` and ``sil-config`` (what sil.sh runs) refuse a bad scenario the same way:
    one line naming file, key and value, exit 2, nothing written."""
    text, needle = SCENARIOS[case]
    f = tmp_path / "s.yaml"
    f.write_text(text)
    out = tmp_path / "out"
    sim = ["balloon", "simulate", "--duration", "1", "--seed", "1", "--out", str(out)]
    _one_line_2(run([*sim, "--scenario", str(f)]), needle)
    assert not out.exists()
    cfg = ["balloon", "sil-config", "--seed", "1", "--out", str(out), "--scenario", str(f)]
    _one_line_2(run(cfg), needle)
    assert not (out / "nodes.txt").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--duration", "0", "--seed", "1"], "--duration must be a positive number"),
        (["--duration", "1", "--seed", "-1"], "--seed must be a non-negative integer"),
    ],
)
def test_bad_simulate_arguments_get_one_line_and_code_2(tmp_path, args, needle):
    out = tmp_path / "out"
    _one_line_2(run(["balloon", "simulate", *args, "--out", str(out)]), needle)
    assert not out.exists()
    r = run([str(SIL), "--duration", "0", "--out", str(out)])
    _one_line_2(r, "--duration must be a positive number")


def test_an_unwritable_out_is_refused_before_the_run(tmp_path):
    for cmd in (
        ["balloon", "simulate", "--duration", "1", "--seed", "1"],
        [str(SIL), "--duration", "1"],
    ):
        _one_line_2(run([*cmd, "--out", "/proc/balloon-test/out"]), "cannot write there")


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, **kw)


def test_sil_refuses_a_bad_scenario_in_one_line(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(SCENARIOS["theta-400"][0])
    r = run([str(SIL), "--scenario", str(f), "--duration", "1", "--out", str(tmp_path / "o")])
    _one_line_2(r, "invalid configuration: balloon sil-config: error: scenario")
    assert "initial.theta_P_deg = 400 out of range" in r.stderr
    assert not (tmp_path / "o" / "bag").exists()
