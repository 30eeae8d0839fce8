"""The replay's start-up checks (ROS-free): when the first played tick counts as complete."""

from pathlib import Path

from balloon_tools.replay import (
    DROP_STATUS,
    EST,
    OUTPUT_READERS,
    OUTPUT_TOPICS,
    STATUS,
    Flight,
    first_tick_missing,
)

T0 = 0
DT = 50_000_000


def _flight(status_stamps):
    outputs = {DROP_STATUS: [(s, b"") for s in status_stamps]}
    return Flight(Path("bag"), {}, [], outputs, {}, 10_000_000, False)


def test_first_tick_needs_the_arbiters_status_of_that_tick():
    f = _flight([T0, T0 + DT])
    assert "no /drop/status for the first tick (t = 0.000 s)" in first_tick_missing(
        f, T0, {DROP_STATUS: []}
    )
    assert first_tick_missing(f, T0, {DROP_STATUS: [(T0, b"")]}) is None


def test_a_later_first_status_means_the_arbiter_missed_tick_0():
    f = _flight([T0, T0 + DT, T0 + 2 * DT])
    why = first_tick_missing(f, T0, {DROP_STATUS: [(T0 + 2 * DT, b""), (T0 + 3 * DT, b"")]})
    assert why is not None and "first /drop/status is for t = 0.100 s" in why


def test_nothing_to_await_when_the_original_arbiter_was_silent_at_tick_0():
    assert first_tick_missing(_flight([T0 + DT]), T0, {DROP_STATUS: []}) is None
    assert first_tick_missing(_flight([]), T0, {DROP_STATUS: []}) is None


def test_the_arbiters_inputs_need_three_readers_before_playback():
    assert set(OUTPUT_READERS) == set(OUTPUT_TOPICS)
    assert OUTPUT_READERS[EST] == OUTPUT_READERS[STATUS] == 3  # player, recorder, arbiter
    assert all(OUTPUT_READERS[t] == 2 for t in OUTPUT_TOPICS if t not in (EST, STATUS))
