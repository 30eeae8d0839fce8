"""Children that die with their supervisor (ROS-free: the nodes and the ``balloon`` CLI).

``scripts/sil.sh`` exports ``BALLOON_SUPERVISOR_PID=$$`` and starts every node in a session of
its own (a Ctrl-C in the terminal reaches sil.sh alone, which stops the nodes in order). A
SIGKILL of sil.sh runs none of its traps: each child asks the kernel for a signal when its
parent dies (``prctl(PR_SET_PDEATHSIG)``), so the nodes stop the way a Ctrl-C stops them (SIGINT:
the recorder drains and closes its bag) instead of flying on as orphans.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

__all__ = ["die_with_supervisor"]

_PR_SET_PDEATHSIG = 1


def die_with_supervisor(sig: int = signal.SIGINT) -> None:
    """Get ``sig`` when the parent process dies, if ``BALLOON_SUPERVISOR_PID`` is set; exit
    at once (code 1, one line) when that parent is gone already (killed during our start-up,
    before the request was made)."""
    text = os.environ.get("BALLOON_SUPERVISOR_PID", "")
    if not text.isdigit():
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        return  # not Linux: nothing more to do than a supervisor's own traps
    if os.getppid() != int(text):
        print(
            f"{os.path.basename(sys.argv[0])}: its supervisor (pid {text}) is gone: not starting",
            file=sys.stderr,
        )
        raise SystemExit(1)
