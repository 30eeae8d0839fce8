"""Lock-step flow control with the nodes outside the loop (the recorder, the arbiter).

A lock-stepped publisher (the plant, the replay player) can run far ahead of a reader that
nothing waits for. Our writers are RELIABLE KEEP_LAST (balloon_common.qos): once a reader is
``depth`` samples behind, the writer overwrites what that reader has not acknowledged, and the
sample is lost to it, silently. :class:`FollowerPacer` holds the publisher back instead: each
follower publishes balloon_msgs/Progress (the newest sim time it is done with), and the
publisher does not go past t_k before every follower in the graph has reached t_k less its
allowed lag (docs/architecture.md, "Lock-step protocol").
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any

from balloon_common.cdr import header_stamp_ns

__all__ = ["FollowerPacer"]

_NEVER = -(2**62)


class FollowerPacer:
    """Pace a lock-stepped publisher with its followers' Progress topics.

    ``followers``: Progress topic -> allowed lag [ns sim]; a lag of 0 means "do not pace".
    A follower with no publisher in the graph is not waited for (the graph may run without a
    recorder or an arbiter).
    """

    def __init__(self, node: Any, followers: dict[str, int]) -> None:
        from balloon_common.qos import FOLLOWER_QOS
        from balloon_msgs.msg import Progress

        self._followers: dict[str, tuple[Any, int]] = {}  # topic -> (subscription, lag ns)
        self.progress: dict[str, int] = {}  # follower topic -> newest stamp [ns sim]
        self.paced: dict[str, list[float]] = {}  # follower topic -> [waits, wall s waited]
        for topic, lag_ns in followers.items():
            if lag_ns == 0:
                continue
            self.progress[topic] = _NEVER
            self.paced[topic] = [0, 0.0]
            sub = node.create_subscription(
                Progress, topic, partial(self._on_progress, topic), FOLLOWER_QOS, raw=True
            )
            self._followers[topic] = (sub, lag_ns)

    def __bool__(self) -> bool:
        return bool(self._followers)

    def _on_progress(self, topic: str, data: bytes) -> None:
        stamp = header_stamp_ns(data)
        if stamp > self.progress[topic]:
            self.progress[topic] = stamp

    def wait(self, executor: Any, t_ns: int, timeout: float, final: bool = False) -> str | None:
        """Before going past ``t_ns``, wait until every follower in the graph has reached
        ``t_ns`` less its lag (``final``: ``t_ns`` itself, the run's last tick); None, or the
        error when one stays behind for ``timeout`` wall seconds."""
        for topic, (sub, lag_ns) in self._followers.items():
            need = t_ns if final else t_ns - lag_ns
            if need <= 0 or self.progress[topic] >= need or sub.get_publisher_count() == 0:
                continue  # far enough, or no such node in the graph
            t0 = time.monotonic()
            deadline = t0 + timeout
            while self.progress[topic] < need:
                executor.spin_once(timeout_sec=0.05)
                if sub.get_publisher_count() == 0:
                    break  # the follower left the graph
                if time.monotonic() > deadline:
                    have = self.progress[topic] / 1e9
                    return (
                        f"lock-step: {topic} has not reached t = {need / 1e9:.3f} s within "
                        f"{timeout} s (it is at "
                        f"{have if have > -1e9 else float('nan'):.3f} s): that node is stuck; "
                        "stopping"
                    )
            waited = self.paced[topic]
            waited[0] += 1
            waited[1] += time.monotonic() - t0
        return None

    def report(self) -> str | None:
        """One line: how often and how long the publisher waited for each follower."""
        if not self.paced:
            return None
        waits = ", ".join(
            f"{topic} {int(n)} times ({s:.2f} s wall)" for topic, (n, s) in self.paced.items()
        )
        return f"lock-step pacing: waited for {waits}"
