"""chain_node: the lock-step control chain (plant, sensors, controller) composed in one process.

ROS 2 composition for rclpy: the three node shells of ``plant_node``, ``sensors_node`` and
``controller_node``, each with its own name, parameter file and node-local arguments, in one
process, served by one :class:`~balloon_common.node_util.LeanExecutor` in the plant's run loop.
Topics, messages, QoS, parameters and the lock-step barrier are those of the separate
processes; only the transport changes: Fast DDS delivers between endpoints of the same
participant intra-process (no shared-memory segment, no wake-up of another process). The
recorder and the arbiter stay in their own processes (off the chain, on the other core).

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
import gc
import sys
from pathlib import Path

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


def main(args: list[str] | None = None) -> int:
    """Console script ``chain_node``."""
    import importlib

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    from balloon_common.node_util import LeanExecutor, _dump_profile, _profiler

    argv = list(sys.argv if args is None else args)
    ns = _parser().parse_args(remove_ros_args(argv)[1:])
    files = {name: getattr(ns, f"{name}_params") for name in CHAIN}
    for name, f in files.items():
        if not Path(f).is_file():
            print(f"chain_node: error: --{name}-params: no such file '{f}'", file=sys.stderr)
            return 2
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # rcl: unparsable global --ros-args
        if not type(exc).__name__.startswith("RCL"):
            raise
        print(f"chain_node: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    nodes = []
    code = 0
    profiler = _profiler()
    try:
        for name, (module, cls) in CHAIN.items():
            factory = getattr(importlib.import_module(module), cls)
            local = ["--ros-args", "--params-file", files[name], "-r", f"__node:={name}"]
            try:
                nodes.append(factory(cli_args=local))
            except Exception as exc:
                if not type(exc).__name__.startswith("RCL"):
                    raise
                raise ValueError(f"{name}: {str(exc).splitlines()[0]}") from None
        gc.freeze()
        executor = LeanExecutor()
        for node in nodes:
            executor.add_node(node)
        from balloon_plant.node import _run

        if profiler is not None:
            profiler.enable()
        code = _run(nodes[0], executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, TimeoutError) as exc:
        print(f"chain_node: error: {exc}", file=sys.stderr)
        code = 2
    finally:
        if profiler is not None:
            profiler.disable()
            _dump_profile(profiler, "chain")
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
