"""Helpers for the thin rclpy node shells: the Jazzy main() pattern, a lean executor and stamp
conversions."""

from __future__ import annotations

import gc
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.utilities import timeout_sec_to_nsec

__all__ = [
    "IdleGc",
    "LeanExecutor",
    "drop_sim_clock",
    "refuse_unknown_parameters",
    "run_node",
    "sec_nsec",
    "sec_to_stamp",
    "stamp_to_sec",
]


def _run_sync(make: Callable[[], Any] | None) -> None:
    """Run one of rclpy's ``_execute`` coroutines to completion (synchronous callbacks only)."""
    if make is None:
        return
    coro = make()
    try:
        coro.send(None)
    except StopIteration:
        return
    coro.close()
    raise RuntimeError("LeanExecutor runs synchronous callbacks only (a callback awaited)")


class LeanExecutor(Executor):
    """Single-threaded executor with a wait set kept across spins; callbacks called directly.

    rclpy's ``SingleThreadedExecutor`` rebuilds its wait set in Python on every ``spin_once``
    (an ExitStack entry, a callback-group check and a ``NumberOfEntities`` sum per entity, QoS
    event handlers included), wraps each callback in a Task, creates a Timer object for every
    ``spin_once(timeout_sec > 0)`` and executes ONE callback per wait. In the lock-stepped graph
    that machinery cost more CPU than the nodes' own work (docs/architecture.md, "Speed").

    This executor keeps the ``rcl`` wait set (rebuilt only when the nodes' entities change:
    rclpy calls :meth:`wake` on every creation or destruction, and on add/remove of a node), and
    after each wait runs every ready entity: expired timers, then every message waiting on each
    ready subscription, in arrival order per subscription (order across subscriptions is not
    defined, as with any executor), services, clients, QoS events and guard conditions. Parameter
    services, QoS event callbacks and sim-time ``/clock`` handling therefore work as usual.
    QoS events (incompatible QoS or type: rare, at discovery) and services (the nodes'
    parameter services: a user's ``ros2 param get``) join the wait set only every
    ``event_period`` wall seconds, since each costs as much as a subscription per wait (a
    composed process has ~20 services); a waiting spin then wakes at least that often to look
    at them, and a service request is answered within ``event_period``.
    Limits: synchronous callbacks only (no coroutines), callback groups are not consulted (one
    thread: nothing runs concurrently), tasks from ``create_task`` are not run.
    """

    event_period = 0.25  # [s wall]

    def __init__(self, *, context: Any = None) -> None:
        super().__init__(context=context)
        self._key: tuple | None = None
        self._ws: Any = None
        self._subs: list[tuple[int, Any, Any, bool, Any, bool]] = []
        self._timers: list[Any] = []
        self._services: list[Any] = []
        self._clients: list[Any] = []
        self._guards: list[Any] = []
        self._events: list[Any] = []
        self._next_events = 0.0
        self._dirty = True  # entities may have changed: look again before the next wait

    def wake(self) -> None:
        """rclpy calls this when a node of this executor creates or destroys an entity."""
        self._dirty = True
        super().wake()

    def add_node(self, node: Node) -> bool:
        self._dirty = True
        return super().add_node(node)

    def remove_node(self, node: Node) -> None:
        self._dirty = True
        super().remove_node(node)

    def _rebuild(self, nodes: list[Node]) -> None:
        subs, timers, services, clients, guards, events = [], [], [], [], [], []
        for node in nodes:
            subs.extend(node.subscriptions)
            timers.extend(node.timers)
            services.extend(node.services)
            clients.extend(node.clients)
            guards.extend(node.guards)
            events.extend(node.waitables)
        key = tuple(map(id, (*subs, *timers, *services, *clients, *guards, *events)))
        if key == self._key and self._ws is not None:
            return
        n_events = sum(w.get_num_entities().num_events for w in events)
        if any(w.get_num_entities().num_subscriptions for w in events):
            raise RuntimeError("LeanExecutor: waitables other than QoS events are not supported")
        self._ws = _rclpy.WaitSet(
            len(subs),
            len(guards) + 2,
            len(timers),
            len(clients),
            len(services),
            n_events,
            self._context.handle,
        )
        self._subs = [
            (
                s.handle.pointer,
                s.handle,
                s.msg_type,
                s.raw,
                s.callback,
                s._callback_type is Subscription.CallbackType.MessageOnly,
            )
            for s in subs
        ]
        self._timers, self._services, self._clients = timers, services, clients
        self._guards, self._events = guards, events
        self._key = key

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait up to ``timeout_sec`` (None: forever) and run everything that became ready."""
        if self._is_shutdown:
            return
        if self._dirty or self._ws is None:
            self._dirty = False  # first: a wake() during the rebuild marks it again
            self._rebuild(self.get_nodes())
        ws = self._ws
        ws.clear_entities()
        for entry in self._subs:
            ws.add_subscription(entry[1])
        for tmr in self._timers:
            ws.add_timer(tmr.handle)
        for cli in self._clients:
            ws.add_client(cli.handle)
        for g in self._guards:
            ws.add_guard_condition(g.handle)
        ws.add_guard_condition(self._guard.handle)
        ws.add_guard_condition(self._sigint_gc.handle)
        timeout_ns = timeout_sec_to_nsec(timeout_sec)
        events = ()
        services = ()
        if self._events or self._services:
            now = time.monotonic()
            if now >= self._next_events:
                events, services = self._events, self._services
                self._next_events = now + self.event_period
                for w in events:
                    w.add_to_wait_set(ws)
                for srv in services:
                    ws.add_service(srv.handle)
            else:
                wake_ns = int((self._next_events - now) * 1e9) + 1
                timeout_ns = wake_ns if timeout_ns < 0 else min(timeout_ns, wake_ns)
        ws.wait(timeout_ns)
        if self._is_shutdown:
            return
        if not self._context.ok():
            raise ExternalShutdownException()
        if self._timers:
            ready = ws.get_ready_entities("timer")
            for tmr in self._timers:
                if tmr.handle.pointer in ready and tmr.handle.is_timer_ready():
                    _run_sync(self._take_timer(tmr))
        ready = ws.get_ready_entities("subscription")
        if ready:
            for ptr, handle, msg_type, raw, callback, message_only in self._subs:
                if ptr not in ready:
                    continue
                while (taken := handle.take_message(msg_type, raw)) is not None:
                    if message_only:
                        callback(taken[0])
                    else:
                        callback(*taken)
        if services:
            ready = ws.get_ready_entities("service")
            for srv in services:
                if srv.handle.pointer in ready:
                    _run_sync(self._take_service(srv))
        if self._clients:
            ready = ws.get_ready_entities("client")
            for cli in self._clients:
                if cli.handle.pointer in ready:
                    _run_sync(self._take_client(cli))
        for w in events:
            if w.is_ready(ws):
                _run_sync(self._take_waitable(w))
        if self._guards:
            ready = ws.get_ready_entities("guard_condition")
            for g in self._guards:
                if g.handle.pointer in ready:
                    _run_sync(self._take_guard_condition(g))


class IdleGc:
    """Python's cyclic garbage collector moved off the control chain (real-time runs).

    Automatic collection runs whenever enough objects were allocated, i.e. in the middle of a
    sensor step or a control tick, for up to several ms. A real-time loop calls :meth:`idle`
    in its idle time (after a step's work, before waiting for the next step): the young
    generation then, the middle one every ``mid_every`` calls and a full collection every
    ``full_every`` (start-up objects are frozen by :func:`run_node`); the
    automatic collector is off meanwhile and back on after :meth:`close`.
    """

    def __init__(self, mid_every: int = 50, full_every: int = 1000) -> None:
        self.mid_every, self.full_every = mid_every, full_every
        self.n = 0
        self._was_enabled = gc.isenabled()
        gc.disable()

    def idle(self) -> None:
        self.n += 1
        gen = 2 if self.n % self.full_every == 0 else 1 if self.n % self.mid_every == 0 else 0
        gc.collect(gen)

    def close(self) -> None:
        if self._was_enabled:
            gc.enable()


def sec_nsec(t: float) -> tuple[int, int]:
    """Sim time in seconds -> (sec, nanosec) of a stamp, rounded to the nanosecond (what a
    direct CDR writer packs, balloon_common.cdr)."""
    return divmod(round(t * 1e9), 1_000_000_000)


def sec_to_stamp(t: float) -> Time:
    """Sim time in seconds -> builtin_interfaces/Time (rounded to the nanosecond)."""
    sec, nanosec = sec_nsec(t)
    return Time(sec=sec, nanosec=nanosec)


def stamp_to_sec(stamp: Time) -> float:
    """builtin_interfaces/Time -> seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def drop_sim_clock(node: Node) -> None:
    """Remove the ``/clock`` subscription rclpy makes for ``use_sim_time`` in a node that never
    reads its ROS clock (it times everything by message stamps, or by the steady clock).

    In the lock-stepped graph every such subscription costs one message delivery per control
    tick and process. The node's ROS clock then runs on system time; ``use_sim_time`` is still
    declared (the SIL parameter files set it) and setting it again at run time re-subscribes.
    """
    node._time_source.ros_time_is_active = False


def refuse_unknown_parameters(node: Node) -> None:
    """Raise ValueError for parameters given (file or command line) that the node never declared.

    rclpy silently ignores overrides of undeclared parameters; a misspelt name in a YAML file
    would then run with the default without a word. Call this after all declarations.
    """
    given = set(getattr(node, "_parameter_overrides", {}))  # rclpy keeps the overrides here
    unknown = sorted(n for n in given - set(node._parameters) if n != "use_sim_time")
    if unknown:
        raise ValueError(
            f"{node.get_name()}: unknown parameter(s) {unknown}; declared parameters: "
            f"{sorted(node._parameters)}"
        )


def run_node(
    factory: Callable[..., Node | list[Node]],
    args: list[str] | None = None,
    *,
    spin: Callable[[Any], int] | None = None,
    options: Callable[[list[str]], Any] | None = None,
) -> int:
    """Jazzy main(): init, build the node, spin until SIGINT/SIGTERM, clean up; exit code.

    Refused with one line on stderr and exit code 2, instead of what rclpy would do (ignore it
    silently, or die with a traceback): a command-line argument outside ``--ros-args ... --``,
    a parameter file or remap that rcl cannot parse, and a node that cannot start because a
    parameter is invalid (ValueError from its core's validation, naming parameter, value and
    valid range) or its graph never appeared (TimeoutError). ``spin(node) -> code`` replaces
    ``rclpy.spin`` for nodes that run their own loop (the plant).

    ``options(extra) -> ns``: a program that takes arguments of its own (chain_node) parses the
    non-ROS arguments with it (an argparse parser exits with code 2 on an error) and gets
    ``factory(ns)``. ``factory`` may return a list of nodes (composition in one process):
    ``spin`` then gets the list, and every node is destroyed at the end.
    """
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    prog = Path(argv[0]).name if argv else "node"
    try:
        extra = remove_ros_args(argv)[1:]
        if options is not None:
            ns = options(extra)
        elif extra:
            print(
                f"{prog}: error: unknown argument(s) {extra}: nodes take only ROS arguments "
                "(--ros-args -p NAME:=VALUE | --params-file FILE | -r FROM:=TO)",
                file=sys.stderr,
            )
            return 2
        rclpy.init(args=argv)
    except Exception as exc:  # rcl: unparsable --params-file, bad remap (RCL*Error)
        if not type(exc).__name__.startswith("RCL"):
            raise
        print(f"{prog}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    built: Node | list[Node] | None = None
    code = 0
    profiler = _profiler()
    try:
        built = factory() if options is None else factory(ns)
        # start-up garbage (imports, gains design) is never freed: keep it out of the GC's scans
        gc.freeze()
        if profiler is not None:
            profiler.enable()
        if spin is None:
            executor = LeanExecutor()
            for node in built if isinstance(built, list) else [built]:
                executor.add_node(node)
            executor.spin()
        else:
            code = spin(built)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, TimeoutError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        code = 2
    finally:
        nodes = [] if built is None else built if isinstance(built, list) else [built]
        if profiler is not None:
            profiler.disable()
            _dump_profile(profiler, nodes[0].get_name() if len(nodes) == 1 else prog)
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _profiler() -> Any:
    """A CPU-time cProfile when ``BALLOON_PROFILE_DIR`` is set (development aid), else None."""
    import os

    if not os.environ.get("BALLOON_PROFILE_DIR"):
        return None
    import cProfile

    return cProfile.Profile(time.process_time)


def _dump_profile(profiler: Any, name: str) -> None:
    """Write ``$BALLOON_PROFILE_DIR/<node>.prof`` (read it with ``python -m pstats``)."""
    import os

    out = Path(os.environ["BALLOON_PROFILE_DIR"])
    out.mkdir(parents=True, exist_ok=True)
    profiler.dump_stats(str(out / f"{name}.prof"))
