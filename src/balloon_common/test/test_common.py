"""Tests of the ROS-free parts of balloon_common."""

import re
from pathlib import Path

from balloon_common import topics

MSG_DIR = Path(__file__).resolve().parents[2] / "balloon_msgs" / "msg"


def test_every_custom_topic_type_has_a_msg_file():
    for name, msgtype in topics.ALL_TOPICS.items():
        assert name.startswith("/"), name
        pkg, _, typ = msgtype.split("/")
        if pkg == "balloon_msgs":
            assert (MSG_DIR / f"{typ}.msg").is_file(), msgtype


def test_msg_files_document_every_field_with_a_unit():
    field = re.compile(r"^\s*([A-Za-z_][\w/]*(?:\[\d*\])?)\s+([a-z_][a-z0-9_]*)\s*(#.*)?$")
    for path in sorted(MSG_DIR.glob("*.msg")):
        lines = path.read_text().splitlines()
        assert lines[0].startswith("# "), f"{path.name}: first line must be a summary comment"
        body = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
        assert body[0].split()[:2] == ["std_msgs/Header", "header"], path.name
        for ln in body:
            m = field.match(ln)
            if m is None:  # a constant such as "uint8 MODE_SAFE = 2"
                assert "=" in ln, f"{path.name}: cannot parse {ln!r}"
                continue
            comment = m.group(3) or ""
            assert re.search(r"\[[^\]]+\]", comment) or m.group(2) == "header", (
                f"{path.name}: field {m.group(2)!r} has no [unit] comment"
            )


def test_flatten_and_nest_are_inverse():
    from balloon_common.paramfile import flatten, nest

    nested = {"a": {"b": 1, "c": {"d": [1.0, 2.0]}}, "e": "x"}
    flat = flatten(nested)
    assert flat == {"a.b": 1, "a.c.d": [1.0, 2.0], "e": "x"}
    assert nest(flat) == nested
    assert nest({"t": (1, 2)}) == {"t": [1, 2]}


def test_nest_refuses_a_name_that_is_both_leaf_and_group():
    import pytest

    from balloon_common.paramfile import nest

    with pytest.raises(ValueError, match=r"a\.b: 'a' is both a parameter and a group"):
        nest({"a": 1, "a.b": 2})


def test_read_param_file_merges_sections_in_file_order(tmp_path):
    from balloon_common.paramfile import read_param_file

    f = tmp_path / "p.yaml"
    f.write_text(
        "/**:\n  ros__parameters:\n    est:\n      q: 1.0\n      r: 2.0\n"
        "/controller:\n  ros__parameters:\n    est:\n      q: 3.0\n"
    )
    assert read_param_file(f) == {"est.q": 3.0, "est.r": 2.0}


def test_read_param_file_errors_name_the_file_and_the_place(tmp_path):
    import pytest

    from balloon_common.paramfile import read_param_file

    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    a: [1, 2\n")
    with pytest.raises(ValueError, match=r"sensor file .*bad\.yaml: not valid YAML at line 4"):
        read_param_file(bad, "sensor file")
    plain = tmp_path / "plain.yaml"
    plain.write_text("a: 1\nb: {c: 2}\n")
    with pytest.raises(ValueError, match=r"node entry 'a' has no 'ros__parameters' mapping"):
        read_param_file(plain)
    assert read_param_file(plain, allow_plain=True) == {"a": 1, "b.c": 2}
    with pytest.raises(ValueError, match=r"missing\.yaml: cannot be read"):
        read_param_file(tmp_path / "missing.yaml")
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match=r"expected a mapping .* got list"):
        read_param_file(listy)


def test_load_yaml_equals_safe_load_on_every_shipped_file():
    """The libyaml fast path reads every parameter, scenario and dispersion file of the
    repository to exactly what ``yaml.safe_load`` gives (values and types)."""
    from pathlib import Path

    import yaml

    from balloon_common.paramfile import load_yaml

    root = Path(__file__).resolve().parents[3]
    files = sorted(root.glob("src/*/*/config/*.yaml")) + sorted(
        root.glob("src/balloon_tools/balloon_tools/scenarios/**/*.yaml")
    )
    assert len(files) >= 10, files
    for f in files:
        text = f.read_text()
        a, b = load_yaml(text), yaml.safe_load(text)
        assert a == b, f
        assert repr(a) == repr(b), f  # same types (1.0e6 stays a string in both, 1 an int)


def test_idle_gc_moves_collection_to_the_idle_calls(monkeypatch):
    """IdleGc: automatic collection off while it runs, generation 0 / 1 / 2 on the schedule of
    its idle() calls, the collector back on after close() (when it was on before)."""
    import gc

    from balloon_common.node_util import IdleGc

    collected = []
    monkeypatch.setattr(gc, "collect", lambda gen=2: collected.append(gen) or 0)
    was = gc.isenabled()
    gc.enable()
    try:
        g = IdleGc(mid_every=3, full_every=6)
        assert not gc.isenabled()
        for _ in range(6):
            g.idle()
        assert collected == [0, 0, 1, 0, 0, 2]
        g.close()
        assert gc.isenabled()
    finally:
        gc.enable() if was else gc.disable()
