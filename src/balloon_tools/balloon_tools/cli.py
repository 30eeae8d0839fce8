"""The `balloon` command line: one entry point, one subcommand per job.

Each package contributes its subcommands through a ``register(subparsers)`` function; heavy
imports (sympy, numba, matplotlib, rclpy) happen inside the subcommand, so ``balloon --help``
stays fast. Unknown subcommands or arguments are usage errors (exit code 2).
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["build_parser", "main"]

# Modules that provide ``register(subparsers)``, in the order their subcommands are listed.
_REGISTRARS = (
    "balloon_plant.cli",  # modes, spectrum, derive
    "balloon_controller.cli",  # design-lqr
    "balloon_tools.runner",  # simulate
    "balloon_tools.sil_config",  # sil-config
    "balloon_tools.analysis",  # analyze
    "balloon_tools.replay",  # replay
    "balloon_tools.loss",  # loss
    "balloon_tools.campaign",  # campaign, envelope
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="balloon",
        description=(
            "Balloon gondola pointing stabilization: plant model, LQR design, simulation, "
            "bag analysis and replay, Monte Carlo campaigns."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _REGISTRARS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:  # a real import error inside an existing module
                raise
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    import signal

    from balloon_common.supervise import die_with_supervisor

    die_with_supervisor(signal.SIGTERM)  # under scripts/sil.sh: no orphan analysis
    parser = build_parser()
    args = parser.parse_args(argv)
    result = args.func(args)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
