"""The senders' side of a bag's loss accounting: what each process published, per topic.

Every node publishes through :class:`CountedPublisher` (``CountingNode.create_publisher``
makes them). When ``BALLOON_LEDGER_DIR`` is set, :func:`write_ledger` leaves
``<dir>/<process>.json`` at the node's exit: ``{"process": name, "sent": {topic: count}}``.
``balloon_tools.bag.account`` sets those counts against what the bag holds, so a message that
was published and never recorded is counted, whatever the topic (docs/analysis.md, "Loss").
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.publisher import Publisher

__all__ = ["LEDGER_ENV", "CountedPublisher", "CountingNode", "sent_counts", "write_ledger"]

LEDGER_ENV = "BALLOON_LEDGER_DIR"


class CountedPublisher(Publisher):
    """A Publisher that counts the messages it sends (``sent``)."""

    sent = 0

    def publish(self, msg: Any) -> None:
        super().publish(msg)
        self.sent += 1


class CountingNode(Node):
    """A Node whose publishers count what they send (:class:`CountedPublisher`)."""

    def create_publisher(self, *args: Any, **kwargs: Any) -> Publisher:
        kwargs.setdefault("publisher_class", CountedPublisher)
        return super().create_publisher(*args, **kwargs)


def sent_counts(nodes: list[Node]) -> dict[str, int]:
    """Messages sent per topic by the counted publishers of ``nodes``."""
    out: dict[str, int] = {}
    for node in nodes:
        for pub in node.publishers:
            if isinstance(pub, CountedPublisher):
                out[pub.topic_name] = out.get(pub.topic_name, 0) + pub.sent
    return out


def write_ledger(nodes: list[Node], process: str) -> Path | None:
    """``$BALLOON_LEDGER_DIR/<process>.json`` (written, then renamed: never half a file);
    None when the variable is unset."""
    where = os.environ.get(LEDGER_ENV)
    if not where:
        return None
    path = Path(where) / f"{process}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps({"process": process, "sent": sent_counts(nodes)}, sort_keys=True))
    tmp.replace(path)
    return path
