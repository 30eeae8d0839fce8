"""Bad input to the nodes (docs/faults.md, "Classes"): one line naming the problem, exit code 2,
whether a parameter comes from a file or from ``-p`` beside that file."""

from __future__ import annotations

import subprocess

import pytest
from test_faults_sil import EXE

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
