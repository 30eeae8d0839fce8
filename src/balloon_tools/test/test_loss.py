"""Loss accounting (balloon_tools.loss): what the senders' ledger says against the bag."""

import json
import subprocess
import sys

import pytest

from balloon_tools.bag import make_typestore, write_messages
from balloon_tools.loss import account, bag_counts, lines, read_ledger


def _clock_bag(path, n):
    Clock = make_typestore().types["rosgraph_msgs/msg/Clock"]
    Time = make_typestore().types["builtin_interfaces/msg/Time"]
    msgs = [
        ("/clock", "rosgraph_msgs/msg/Clock", k * 50_000_000, Clock(clock=Time(sec=0, nanosec=k)))
        for k in range(n)
    ]
    write_messages(path, msgs)


def _ledger(folder, **sent_by_process):
    folder.mkdir()
    for process, sent in sent_by_process.items():
        (folder / f"{process}.json").write_text(json.dumps({"process": process, "sent": sent}))


def test_account_counts_lost_and_extra_messages_per_recorded_topic():
    acc = account(
        {"/sensors/imu": 1501, "/clock": 301, "/arbiter/progress": 300},
        {"/sensors/imu": 1123, "/clock": 303},
    )
    assert acc["topics"]["/sensors/imu"] == {
        "sent": 1501,
        "recorded": 1123,
        "lost": 378,
        "extra": 0,
    }
    assert acc["topics"]["/clock"]["extra"] == 2
    assert "/arbiter/progress" not in acc["topics"]  # flow control: not recorded by design
    assert (acc["lost"], acc["extra"], acc["complete"]) == (378, 2, False)
    text = lines(acc)
    assert "/sensors/imu: 378 of 1501 messages sent are not in the bag" in text
    assert any(line.startswith("/clock: the bag holds 2 more") for line in text)
    assert account({"/clock": 5}, {"/clock": 5})["complete"]


def test_read_ledger_sums_the_processes(tmp_path):
    _ledger(tmp_path / "ledger", plant={"/clock": 3, "/plant/state": 11}, chain={"/clock": 2})
    assert read_ledger(tmp_path / "ledger") == {"/clock": 5, "/plant/state": 11}


def _loss(*args):
    return subprocess.run(
        [sys.executable, "-m", "balloon_tools.cli", "loss", *map(str, args)],
        capture_output=True,
        text=True,
    )


@pytest.mark.parametrize("sent, rc", [(7, 0), (9, 1), (6, 1)])
def test_balloon_loss_exit_code_names_the_topic_and_count(tmp_path, sent, rc):
    _clock_bag(tmp_path / "bag", 7)
    _ledger(tmp_path / "ledger", plant={"/clock": sent})
    assert bag_counts(tmp_path / "bag") == {"/clock": 7}
    proc = _loss(tmp_path)
    assert proc.returncode == rc, proc.stdout + proc.stderr
    if sent > 7:
        assert f"/clock: {sent - 7} of {sent} messages sent are not in the bag" in proc.stderr
    elif sent < 7:
        assert "/clock: the bag holds 1 more messages than the run sent" in proc.stderr
    assert f"{sent} messages sent, {max(sent - 7, 0)} lost" in proc.stdout


def test_balloon_loss_refuses_a_run_without_ledger_or_closed_bag(tmp_path):
    proc = _loss(tmp_path)
    assert proc.returncode == 2 and "no closed bag" in proc.stderr
    _clock_bag(tmp_path / "bag", 2)
    proc = _loss(tmp_path)
    assert proc.returncode == 2 and "no ledger at" in proc.stderr


def test_a_process_without_ledger_is_a_failure_naming_it(tmp_path):
    _clock_bag(tmp_path / "bag", 3)
    _ledger(tmp_path / "ledger", plant={"/clock": 3})
    assert _loss(tmp_path, "--expect", "plant").returncode == 0
    proc = _loss(tmp_path, "--expect", "plant,imu")
    assert proc.returncode == 1
    assert "no ledger from process 'imu' (it did not exit normally)" in proc.stderr
