"""Loss accounting of a bag (ROS-free): what each publisher sent against what the bag holds.

One function, :func:`account`, for every bag we write: the SIL run's (``scripts/sil.sh``, and so
``balloon campaign --rerun --sil``) and the replay's (``balloon replay``). The senders' counts
come from the ledger the nodes leave at exit (:mod:`balloon_common.ledger`,
``RUN/ledger/<process>.json``) and, for the replay, from the player's own publishers; the
recorded counts from the bag's metadata. Only recorded topics are accounted
(:data:`balloon_common.topics.ALL_TOPICS`).

``balloon loss RUN_OR_BAG [--ledger DIR] [--expect P1,P2,...]`` prints one line per topic with
a loss (and per expected process without a ledger) and exits 1, 0 when every message sent is
in the bag (docs/analysis.md, "Loss accounting").
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["account", "bag_counts", "lines", "missing_ledgers", "read_ledger", "register"]

EXIT_OK, EXIT_LOSS, EXIT_BAD_INPUT = 0, 1, 2


def read_ledger(directory: str | Path) -> dict[str, int]:
    """Messages sent per topic, summed over every process's ``<process>.json`` in the folder."""
    out: dict[str, int] = {}
    for path in sorted(Path(directory).glob("*.json")):
        for topic, n in json.loads(path.read_text())["sent"].items():
            out[topic] = out.get(topic, 0) + int(n)
    return out


def missing_ledgers(directory: str | Path, expected: list[str]) -> list[str]:
    """One line per expected process that left no ledger (it did not exit normally: what it
    sent is unknown, so the bag cannot be accounted)."""
    have = {p.stem for p in Path(directory).glob("*.json")}
    return [
        f"no ledger from process '{name}' (it did not exit normally): what it sent is unknown"
        for name in expected
        if name not in have
    ]


def bag_counts(bag: str | Path) -> dict[str, int]:
    """Messages per topic in a closed bag (its metadata; no message is read)."""
    from rosbags.rosbag2 import Reader

    with Reader(Path(bag)) as reader:
        return {topic: int(info.msgcount) for topic, info in reader.topics.items()}


def account(sent: Mapping[str, int], recorded: Mapping[str, int]) -> dict[str, Any]:
    """Per recorded topic: ``sent``, ``recorded``, ``lost`` (sent, not in the bag) and
    ``extra`` (in the bag, sent by no process of the run: another flight on the same domain).
    ``complete`` is true when nothing was lost and nothing is extra."""
    from balloon_common.topics import ALL_TOPICS

    per: dict[str, dict[str, int]] = {}
    for topic in sorted((set(sent) | set(recorded)) & set(ALL_TOPICS)):
        s, r = int(sent.get(topic, 0)), int(recorded.get(topic, 0))
        per[topic] = {"sent": s, "recorded": r, "lost": max(s - r, 0), "extra": max(r - s, 0)}
    lost = sum(v["lost"] for v in per.values())
    extra = sum(v["extra"] for v in per.values())
    return {"topics": per, "lost": lost, "extra": extra, "complete": lost == 0 and extra == 0}


def lines(accounting: Mapping[str, Any]) -> list[str]:
    """One line per topic whose bag does not hold exactly what was sent."""
    out = []
    for topic, v in accounting["topics"].items():
        if v["lost"]:
            out.append(f"{topic}: {v['lost']} of {v['sent']} messages sent are not in the bag")
        if v["extra"]:
            out.append(
                f"{topic}: the bag holds {v['extra']} more messages than the run sent "
                f"({v['recorded']} against {v['sent']}): another publisher on the domain"
            )
    return out


def _cmd_loss(args: argparse.Namespace) -> int:
    where = Path(args.run)
    bag = where / "bag" if (where / "bag" / "metadata.yaml").is_file() else where
    ledger = Path(args.ledger) if args.ledger else bag.parent / "ledger"
    if not (bag / "metadata.yaml").is_file():
        print(f"balloon loss: error: no closed bag at {bag} (no metadata.yaml)", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not ledger.is_dir() or not any(ledger.glob("*.json")):
        print(f"balloon loss: error: no ledger at {ledger} (give --ledger DIR)", file=sys.stderr)
        return EXIT_BAD_INPUT
    acc = account(read_ledger(ledger), bag_counts(bag))
    missing = missing_ledgers(ledger, [n for n in (args.expect or "").split(",") if n])
    acc["missing_ledgers"] = missing
    if args.json:
        print(json.dumps(acc, indent=2))
    problems = missing + lines(acc)
    for line in problems:
        print(f"balloon loss: {line}", file=sys.stderr)
    if not args.json:
        sent = sum(v["sent"] for v in acc["topics"].values())
        print(
            f"balloon loss: {bag}: {len(acc['topics'])} topics, {sent} messages sent, "
            f"{acc['lost']} lost, {acc['extra']} extra"
        )
    return EXIT_OK if acc["complete"] and not missing else EXIT_LOSS


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "loss",
        help="what each publisher of a run sent against what its bag holds",
        description="Loss accounting of a SIL or replay bag: per topic, the messages the "
        "run's processes sent (their ledger) against those in the bag. Exit 0 when the bag "
        "holds exactly what was sent, 1 on any loss or extra message, 2 on bad input.",
    )
    p.add_argument("run", help="run directory (holding bag/ and ledger/) or bag directory")
    p.add_argument("--ledger", help="the senders' ledger directory (default: beside the bag)")
    p.add_argument(
        "--expect",
        metavar="P1,P2,...",
        help="processes that must have left a ledger (a missing one is a failure: exit 1)",
    )
    p.add_argument("--json", action="store_true", help="print the accounting as JSON")
    p.set_defaults(func=_cmd_loss)
