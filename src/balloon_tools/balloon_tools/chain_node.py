"""chain_node: the lock-step control chain (plant, sensors, controller) composed in one process.

ROS 2 composition for rclpy: the three node shells of ``plant_node``, ``sensors_node`` and
``controller_node``, each with its own name, parameter file and node-local arguments, in one
process, served by one :class:`~balloon_common.node_util.LeanExecutor` in the plant's run loop.
Topics, messages, QoS, parameters and the lock-step barrier are those of the separate
processes; only the transport changes: a topic that only this process publishes reaches its
readers here from the ``publish`` call (LeanExecutor's intra-process delivery), and, in
lock-step, a tick's publications go out over DDS to the other processes in one burst when the
tick's work is done (``batch_publications``: a sample that wakes a reader in another process
costs ~130 us here, one in a burst ~15-20 us; docs/architecture.md "Speed").
``BALLOON_INTRA_PROCESS=0`` switches both off. The recorder and the arbiter stay in their own
processes (off the chain, on the other core).

Usage (what ``scripts/sil.sh --composed`` runs)::

    chain_node --plant-params P.yaml --sensors-params S.yaml --controller-params C.yaml \
        [--ros-args ...]

Each ``--X-params`` file is given to that node only (node-local ``--params-file``), so the
``/**:`` files of ``balloon sil-config`` are used unchanged; global ``--ros-args`` apply to all
three. Exit codes as ``plant_node``: 0 done, 2 refused at start (invalid parameter, names it),
3 lock-step stall.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

__all__ = ["main"]

#: node name -> (module, class) of the shells composed, in construction order (the plant
#: first: its parameters are refused before the controller designs its gains; its run loop
#: waits for the others' endpoints before the first step)
CHAIN = {
    "plant": ("balloon_plant.node", "PlantNode"),
    "sensors": ("balloon_sensors.nodes", "SensorSuiteNode"),
    "controller": ("balloon_controller.controller_node", "ControllerNode"),
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="chain_node",
        description="plant, sensors and controller nodes composed in one process (lock-step or "
        "real time, as the plant's parameters say)",
    )
    for name in CHAIN:
        p.add_argument(
            f"--{name}-params",
            required=True,
            metavar="FILE",
            help=f"ROS 2 parameter file of the {name} node",
        )
    return p


def _options(extra: list[str]) -> dict[str, str]:
    """The parameter file of each node from the non-ROS arguments (exit 2 on an error)."""
    parser = _parser()
    ns = parser.parse_args(extra)
    files = {name: getattr(ns, f"{name}_params") for name in CHAIN}
    for name, f in files.items():
        if not Path(f).is_file():
            parser.error(f"--{name}-params: no such file '{f}'")
    return files


def _build(files: dict[str, str]) -> list[Any]:
    """The three nodes, each with its own name and node-local parameter file."""
    import importlib

    nodes: list[Any] = []
    try:
        for name, (module, cls) in CHAIN.items():
            factory = getattr(importlib.import_module(module), cls)
            local = ["--ros-args", "--params-file", files[name], "-r", f"__node:={name}"]
            try:
                nodes.append(factory(cli_args=local))
            except Exception as exc:  # rcl: an unparsable node-local parameter file
                if not type(exc).__name__.startswith("RCL"):
                    raise
                raise ValueError(f"{name}: {str(exc).splitlines()[0]}") from None
    except BaseException:
        for node in reversed(nodes):  # the ones built before the refusal
            node.destroy_node()
        raise
    return nodes


def main(args: list[str] | None = None) -> int:
    """Console script ``chain_node`` (init, refusals, profiling and clean-up: ``run_node``)."""
    from balloon_common.node_util import run_node
    from balloon_plant.node import run_with

    return run_node(_build, args, spin=lambda nodes: run_with(*nodes), options=_options)


if __name__ == "__main__":
    sys.exit(main())
