"""resolve_parameter_args: a parameter given in a file and by ``-p`` is the last one given,
whatever the types (rcl alone keeps the file's bool over a later integer ``-p``)."""

import os

import pytest

rclpy = pytest.importorskip("rclpy")

from balloon_common.node_util import resolve_parameter_args  # noqa: E402

FILE = """/**:
  ros__parameters:
    arbiter:
      armed: true
      tilt_max_deg: 0.5
    q: 1e-6
    octal: 010
    word: yes
    text: "010"
    rates: [1.0, 2.5]
"""


def _overrides(argv: list[str]) -> dict[str, tuple[str, object]]:
    """(type, value) of every override rclpy gives a node built with ``argv``."""
    ctx = rclpy.Context()
    rclpy.init(args=argv, context=ctx, domain_id=150 + os.getpid() % 60)
    try:
        node = rclpy.create_node("probe", context=ctx)
        try:
            over = node._parameter_overrides  # what the nodes' declarations read
            return {k: (v.type_.name, v.value) for k, v in over.items()}
        finally:
            node.destroy_node()
    finally:
        ctx.try_shutdown()


@pytest.fixture
def params(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(FILE)
    return str(f)


def test_a_later_p_of_another_type_wins_over_the_file(params):
    raw = ["node", "--ros-args", "--params-file", params, "-p", "arbiter.armed:=0"]
    assert _overrides(raw)["arbiter.armed"] == ("BOOL", True)  # rcl by itself: -p dropped
    argv, merged = resolve_parameter_args(raw)
    assert merged is not None and merged.is_file()
    got = _overrides(argv)
    merged.unlink()
    assert got["arbiter.armed"] == ("INTEGER", 0)  # the typed check now sees it and refuses it
    # every other value keeps the type and value rcl gives it from the file itself
    alone = _overrides(["node", "--ros-args", "--params-file", params])
    assert {k: v for k, v in got.items() if k != "arbiter.armed"} == {
        k: v for k, v in alone.items() if k != "arbiter.armed"
    }
    assert alone["q"] == ("DOUBLE", 1e-6) and alone["octal"] == ("INTEGER", 8)
    assert alone["text"] == ("STRING", "010") and alone["word"] == ("BOOL", True)


def test_the_last_given_wins_in_argument_order(params):
    argv, merged = resolve_parameter_args(
        ["node", "--ros-args", "-p", "arbiter.tilt_max_deg:=1", "--params-file", params]
    )
    got = _overrides(argv)
    merged.unlink()
    assert got["arbiter.tilt_max_deg"] == ("DOUBLE", 0.5)  # the file came last
    argv, merged = resolve_parameter_args(
        ["node", "--ros-args", "--params-file", params, "-p", "arbiter.tilt_max_deg:=abc"]
    )
    got = _overrides(argv)
    merged.unlink()
    assert got["arbiter.tilt_max_deg"] == ("STRING", "abc")


def test_nothing_repeated_leaves_the_arguments_alone(params):
    raw = ["node", "--ros-args", "--params-file", params, "-p", "other:=1", "-r", "__node:=x"]
    assert resolve_parameter_args(raw) == (raw, None)
    bad = ["node", "--ros-args", "--params-file", "/nonexistent.yaml", "-p", "q:=1"]
    assert resolve_parameter_args(bad) == (bad, None)  # rcl names the missing file
