"""Helpers for the thin rclpy node shells: the Jazzy main() pattern, a lean executor and stamp
conversions."""

from __future__ import annotations

import collections
import gc
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.type_support import check_for_type_support
from rclpy.utilities import timeout_sec_to_nsec

from balloon_common.ledger import CountedPublisher, write_ledger

__all__ = [
    "EXIT_FOREIGN",
    "RESTART_GRACE",
    "ForeignPublisher",
    "IdleGc",
    "LeanExecutor",
    "PublisherGuard",
    "drop_sim_clock",
    "enter_realtime",
    "intra_process_enabled",
    "refuse_unknown_parameters",
    "resolve_parameter_args",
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

    ``intra_process=True`` (nodes composed in one process, ``chain_node``): what rclcpp's
    ``use_intra_process_comms`` does for C++ components. A subscription of one of this
    executor's nodes whose topic is published only by this executor's nodes (same type) gets
    each message from the publisher's ``publish`` call directly, as CDR bytes (deserialised by
    rclpy for a subscription that is not ``raw``), in publication order, in the same or the next
    ``spin_once``; it leaves the DDS wait set, so no ``rmw_wait`` wake-up, no take and no
    deserialisation of a DDS sample happen for it. Everything still goes out over DDS to readers
    in other processes (the recorder, the arbiter, ``ros2 topic echo``), and the subscription
    stays matched (graph queries and start-up barriers see it); what reached its DDS reader
    before the publishers were hooked (the routing is done at the first spin after the entities
    changed) is delivered first. If a publisher outside the process appears on such a topic
    (checked when the route is made and with the QoS events, every ``event_period``), the topic
    goes back to DDS delivery for good; what its reader holds at that moment is dropped (the
    local samples in it were delivered already; an outside sample that arrived before the check
    is lost, as for any late-matched reader). Fast DDS delivers to a reader of the same
    participant inside ``publish``, so the reader never receives a local sample after the drain.
    The message info given to a callback that takes one has ``source_timestamp`` =
    ``received_timestamp`` = the system time of delivery.

    ``batch_publications=True`` (the composed chain in lock-step): every publication of this
    executor's nodes is held and sent over DDS in one burst, in the order the publications were
    made, when the spin's work is done: after the intra-process deliveries, before any wait
    (also at the start of a ``spin_once``, for what was published between spins), and on
    :meth:`flush`. Readers in other processes get the same messages in the same order, a tick's
    worth at once, instead of one at a time spread over the tick. That is what it is for: on
    this machine a publication to a reader in another process costs the publishing thread
    ~15-20 us in a burst and ~130 us when it has to wake the reader (measured with one remote
    reader, docs/architecture.md "Speed"). The wall time at which a message leaves is then
    the end of the chain's work, not the instant it was made: not for real-time runs.

    ``dds_poll_period`` [s wall] (0: every spin; the composed chain in lock-step: 5 ms): a spin
    that did intra-process work skips the DDS wait set (``rmw_wait`` with a zero timeout costs
    ~120 us here, p50) when DDS was looked at less than this long ago; DDS entities (readers of
    other processes' topics, timers, parameter services, QoS events) are then polled at least
    every ``dds_poll_period`` while local work keeps coming, and waited on as usual when it
    does not.
    """

    event_period = 0.25  # [s wall]

    def __init__(
        self,
        *,
        context: Any = None,
        intra_process: bool = False,
        batch_publications: bool = False,
        dds_poll_period: float = 0.0,
    ) -> None:
        super().__init__(context=context)
        self.intra_process = intra_process
        self.batch_publications = batch_publications
        self.dds_poll_period = dds_poll_period
        self._last_poll = -math.inf
        #: (subscription entry, CDR bytes) awaiting intra-process delivery, in publication order
        self._local: collections.deque[tuple[tuple, bytes]] = collections.deque()
        self._hooked: list[Any] = []  # publishers whose publish() also delivers locally
        self._served: list[tuple[Any, str, int]] = []  # (subscription, topic, local publishers)
        self._to_dds: set[str] = set()  # topics with a publisher outside the process
        self.local_deliveries = 0  # messages delivered intra-process (a figure for benchmarks)
        #: (publisher handle, CDR bytes) held for the next burst (``batch_publications``)
        self._outbox: collections.deque[tuple[Any, bytes]] = collections.deque()
        self.batched = 0  # publications sent in bursts
        self.bursts = 0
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
        if self._hooking:  # a new publisher may feed a subscription here, or must be batched
            key += tuple(id(p) for node in nodes for p in node.publishers)
        if key == self._key and self._ws is not None:
            return
        n_events = sum(w.get_num_entities().num_events for w in events)
        if any(w.get_num_entities().num_subscriptions for w in events):
            raise RuntimeError("LeanExecutor: waitables other than QoS events are not supported")
        if self._hooking:
            subs = self._route(nodes, subs)
        self._ws = _rclpy.WaitSet(
            len(subs),
            len(guards) + 2,
            len(timers),
            len(clients),
            len(services),
            n_events,
            self._context.handle,
        )
        self._subs = [_entry(s) for s in subs]
        self._timers, self._services, self._clients = timers, services, clients
        self._guards, self._events = guards, events
        self._key = key

    # -- intra-process delivery and batched publications ---------------------------------
    @property
    def _hooking(self) -> bool:
        return self.intra_process or self.batch_publications

    def _route(self, nodes: list[Node], subs: list[Any]) -> list[Any]:
        """Hook the publishers of topics read in this process (every publisher, with
        ``batch_publications``); the subscriptions left for the DDS wait set."""
        for pub in self._hooked:
            pub.__dict__.pop("publish", None)  # back to Publisher.publish
        before = {id(sub) for sub, _, _ in self._served}
        self._hooked, self._served = [], []
        pubs: dict[str, list[Any]] = collections.defaultdict(list)
        for node in nodes:
            for pub in node.publishers:
                pubs[pub.topic_name].append(pub)
        readers: dict[str, list[tuple]] = collections.defaultdict(list)
        dds = []
        for sub in subs:
            topic = sub.topic_name
            local = pubs.get(topic, []) if self.intra_process else []
            if (
                not local
                or topic in self._to_dds
                or any(p.msg_type is not sub.msg_type for p in local)
            ):
                dds.append(sub)
                continue
            with sub.handle:
                if sub.handle.get_publisher_count() > len(local):  # a publisher elsewhere
                    self._to_dds.add(topic)
                    dds.append(sub)
                    continue
                entry = _entry(sub)
                if id(sub) not in before:
                    # what reached its reader before the publishers were hooked (published
                    # since the entities changed): delivered now, ahead of what comes next
                    while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                        self._local.append((entry, taken[0]))
            readers[topic].append(entry)
            self._served.append((sub, topic, len(local)))
        for topic, plist in pubs.items():
            entries = readers.get(topic)
            if entries is None and not self.batch_publications:
                continue
            for pub in plist:
                pub.publish = self._local_publish(pub, tuple(entries or ()))
                self._hooked.append(pub)
        return dds

    def _local_publish(self, pub: Any, entries: tuple) -> Callable[[Any], None]:
        """``pub.publish`` that also queues the message for this process's readers (and,
        with ``batch_publications``, holds it for the next burst instead of sending it now)."""
        handle, msg_type, local = pub.handle, pub.msg_type, self._local
        batch, outbox = self.batch_publications, self._outbox
        check_for_type_support(msg_type)
        serialize = _rclpy.rclpy_serialize

        counted = isinstance(pub, CountedPublisher)  # this path bypasses its publish()

        def publish(msg: Any) -> None:
            if counted:
                pub.sent += 1
            if isinstance(msg, bytes):
                data = msg
            elif isinstance(msg, msg_type):
                data = serialize(msg, msg_type)
            else:
                raise TypeError(f"Expected {msg_type}, got {type(msg)}")
            if batch:
                outbox.append((handle, data))
            else:
                with handle:
                    handle.publish_raw(data)
            for entry in entries:
                local.append((entry, data))

        return publish

    def _check_served(self) -> None:
        """A topic served intra-process that gained a publisher elsewhere goes back to DDS."""
        for sub, topic, n_local in self._served:
            if topic in self._to_dds:
                continue
            with sub.handle:
                if sub.handle.get_publisher_count() <= n_local:
                    continue
                while sub.handle.take_message(sub.msg_type, True) is not None:
                    pass  # local samples, delivered already
            self._to_dds.add(topic)
            for pub in self._hooked:  # at once: the next publish goes out over DDS only
                if pub.topic_name == topic:
                    pub.__dict__.pop("publish", None)
            self._dirty = True
            self._key = None  # route again even though the entities are the same

    def _deliver(self) -> None:
        """Every queued intra-process message, and those its callbacks publish, in order."""
        local = self._local
        deserialize = _rclpy.rclpy_deserialize
        while local:
            (_ptr, _handle, msg_type, raw, callback, message_only), data = local.popleft()
            self.local_deliveries += 1
            msg = data if raw else deserialize(data, msg_type)
            if message_only:
                callback(msg)
            else:
                now = time.time_ns()
                callback(msg, {"source_timestamp": now, "received_timestamp": now})

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait up to ``timeout_sec`` (None: forever) and run everything that became ready
        (with ``intra_process``: first what this process published, without waiting; with
        ``batch_publications``: the held publications are sent before waiting and at the end)."""
        if self._is_shutdown:
            return
        if self._dirty or self._ws is None:
            self._dirty = False  # first: a wake() during the rebuild marks it again
            self._rebuild(self.get_nodes())
        if self._local or self._outbox:
            self._pump()
            timeout_sec = 0.0  # then only look at DDS: new local messages are run below
            if time.monotonic() - self._last_poll < self.dds_poll_period:
                return  # DDS was looked at a moment ago: the local work was this spin's
        self._last_poll = time.monotonic()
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
                if self._served:
                    self._check_served()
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
                if self._dirty:  # a callback replaced entities (a re-subscription): this
                    break  # entry may be destroyed; what is ready is taken after the rebuild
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
        if self._local or self._outbox:
            self._pump()

    def _pump(self) -> None:
        """Deliver what is queued in the process, then send what is held, until both are empty."""
        while self._local or self._outbox:
            self._deliver()
            self.flush()

    def delivery_report(self) -> str | None:
        """One line on the intra-process delivery so far (None without ``intra_process``):
        messages delivered in the process and on which topics, topics gone back to DDS, bursts."""
        if not self.intra_process:
            return None
        served = sorted({topic for _, topic, _ in self._served} - self._to_dds)
        back = sorted(self._to_dds)
        return (
            f"intra-process: {self.local_deliveries} messages delivered in the process on "
            f"{', '.join(served) or 'no topic'}"
            + (f"; back to DDS: {', '.join(back)}" if back else "")
            + (
                f"; {self.batched} publications sent in {self.bursts} bursts"
                if self.batch_publications
                else ""
            )
        )

    def flush(self) -> None:
        """Send the publications held for the burst, in the order they were made."""
        outbox = self._outbox
        if not outbox:
            return
        self.bursts += 1
        self.batched += len(outbox)
        while outbox:
            handle, data = outbox.popleft()
            with handle:
                handle.publish_raw(data)


def _entry(sub: Any) -> tuple:
    """What the executor needs of a subscription to take and call it."""
    return (
        sub.handle.pointer,
        sub.handle,
        sub.msg_type,
        sub.raw,
        sub.callback,
        sub._callback_type is Subscription.CallbackType.MessageOnly,
    )


def intra_process_enabled() -> bool:
    """Intra-process delivery (and, in lock-step, the bursts and the DDS poll period that build
    on it) for composed nodes, unless ``BALLOON_INTRA_PROCESS=0``: a development and comparison
    switch, every message through DDS at the instant it is published, as before 2026-12-13."""
    return os.environ.get("BALLOON_INTRA_PROCESS", "1") != "0"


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


EXIT_FOREIGN = 3  # a node's exit code when its control path has a foreign publisher


class ForeignPublisher(RuntimeError):
    """A topic of the control path has more publishers than the graph has: another flight or
    a tool in this ROS domain. The node stops (:func:`run_node`: one line, exit code 3)."""


RESTART_GRACE = 25.0  # [s wall] a restarted predecessor's endpoints leave the graph by then


class PublisherGuard:
    """Checks that each subscribed topic of the control path has no more publishers than the
    graph gives it; else raises :class:`ForeignPublisher` naming every publisher.

    Checked every ``period`` wall seconds (a steady timer of ``node``: a graph query per
    topic, no work per message). A topic may be over its limit for ``grace`` wall seconds
    (real-time nodes, which resume after a restart: a node killed and restarted leaves its
    predecessor's endpoints in the DDS graph until their lease expires, 20 s with Fast DDS's
    defaults; :data:`RESTART_GRACE`); lock-step nodes, which never resume, take 0.
    :meth:`check` with ``strict`` topics, before an irreversible act (the plant's release),
    refuses at once. Two flights in one ROS domain
    have publishers of the same names: the message lists their node names and endpoint GUIDs,
    and the domain."""

    def __init__(
        self, node: Node, limits: dict[str, int], *, grace: float = 0.0, period: float = 0.5
    ) -> None:
        from rclpy.clock import Clock, ClockType

        self.node, self.limits, self.grace = node, dict(limits), grace
        self._over_since: dict[str, float] = {}  # topic -> monotonic time it went over
        node.create_timer(period, self.check, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def check(self, strict: tuple[str, ...] = ()) -> None:
        node, now = self.node, time.monotonic()
        for topic, most in self.limits.items():
            over = node.count_publishers(topic) > most  # cheap; the details only when over
            pubs = node.get_publishers_info_by_topic(topic) if over else []
            if len(pubs) <= most:
                self._over_since.pop(topic, None)
                continue
            since = self._over_since.setdefault(topic, now)
            if topic not in strict and now - since < self.grace:
                continue
            names = ", ".join(
                f"{p.node_namespace.rstrip('/')}/{p.node_name} [{bytes(p.endpoint_gid).hex()}]"
                for p in pubs
            )
            raise ForeignPublisher(
                f"{topic} has {len(pubs)} publishers where the graph has {most}: {names} "
                f"(for {now - since:.1f} s); another flight or tool is in ROS domain "
                f"{node.context.get_domain_id()}: stopping (no release)"
            )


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


_TRUE = frozenset("y Y yes Yes YES true True TRUE on On ON".split())
_FALSE = frozenset("n N no No NO false False FALSE off Off OFF".split())
_SPECIAL = {".nan": math.nan, ".NaN": math.nan, ".NAN": math.nan, ".inf": math.inf,
            ".Inf": math.inf, ".INF": math.inf, "-.inf": -math.inf, "-.Inf": -math.inf,
            "-.INF": -math.inf}  # fmt: skip


def _c_number(text: str) -> int | float | None:
    """What rcl's YAML reader makes of a plain scalar that is not a bool: C ``strtol`` (base 0:
    ``0x10`` and ``010`` are integers), else ``strtod``, each on the whole text without range
    error; None for a string."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    raw = text.encode()
    end = ctypes.c_char_p()
    for fn, restype in ((libc.strtoll, ctypes.c_longlong), (libc.strtod, ctypes.c_double)):
        fn.restype = restype
        args = (raw, ctypes.byref(end)) + ((0,) if fn is libc.strtoll else ())
        ctypes.set_errno(0)
        value = fn(*args)
        if ctypes.get_errno() == 0 and raw and end.value == b"":
            return value if restype is ctypes.c_double else int(value)
    return None


def _rcl_scalar(event: Any) -> Any:
    """One YAML scalar typed as rcl types it (quoted or ``!!str``: a string)."""
    text = event.value
    if event.style in ("'", '"') or event.tag == "tag:yaml.org,2002:str":
        return text
    if text in _TRUE or text in _FALSE:
        return text in _TRUE
    if text in _SPECIAL:
        return _SPECIAL[text]
    number = _c_number(text)
    return text if number is None else number


def _rcl_node(events: Any, first: Any) -> Any:
    """The value that starts with event ``first``: scalar, list or dict (of rcl-typed scalars)."""
    import yaml

    if isinstance(first, yaml.ScalarEvent):
        return _rcl_scalar(first)
    if isinstance(first, yaml.SequenceStartEvent):
        out = []
        while not isinstance(ev := next(events), yaml.SequenceEndEvent):
            out.append(_rcl_node(events, ev))
        return out
    if isinstance(first, yaml.MappingStartEvent):
        items: dict[str, Any] = {}
        while not isinstance(ev := next(events), yaml.MappingEndEvent):
            items[str(ev.value)] = _rcl_node(events, next(events))
        return items
    raise ValueError(f"unsupported YAML construct {type(first).__name__}")


def _rcl_yaml(text: str) -> Any:
    """A YAML document read with rcl's typing of scalars (not PyYAML's: ``1e-6`` is a number,
    ``010`` is 8); None for an empty document."""
    import yaml

    events = iter(yaml.parse(text, Loader=yaml.SafeLoader))
    value = None
    for ev in events:
        if isinstance(ev, yaml.DocumentStartEvent):
            nxt = next(events)
            value = None if isinstance(nxt, yaml.DocumentEndEvent) else _rcl_node(events, nxt)
            break
    return value


def _rcl_render(value: Any) -> str:
    """A value as YAML that rcl reads back with the same type and value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return ".nan" if value != value else ".inf" if value == math.inf else (
            "-.inf" if value == -math.inf else repr(value))  # fmt: skip
    if isinstance(value, list):
        return "[" + ", ".join(_rcl_render(v) for v in value) + "]"
    import json

    return json.dumps(str(value))  # a double-quoted YAML string


def resolve_parameter_args(argv: list[str]) -> tuple[list[str], Path | None]:
    """``argv`` with every parameter given more than once (in two files, or in a file and a
    ``-p``) resolved in argument order, the last one winning whatever its type.

    rcl keeps one value slot per type for a parameter, and rclpy reads the bool slot before the
    integer, double and string ones: ``--params-file F -p arbiter.armed:=0`` (F: ``armed:
    true``) came out as ``true``, the ``-p`` dropped without a word, and the typed checks
    never saw it. When a name is repeated, the files and ``-p`` rules are merged here into one
    parameter file (typed as rcl types them) that replaces them, so the node's one validation
    sees the value that was given last, from a file or the command line alike. Returns the
    new arguments and that file (the caller deletes it once rcl has read it), or ``argv``
    itself and None when nothing is repeated or the arguments cannot be read here (rcl then
    reports them as usual)."""
    import tempfile

    from balloon_common.paramfile import flatten, nest

    seen: set[tuple[str, str]] = set()
    merged: dict[str, dict[str, Any]] = {}
    kept: list[str] = []
    repeated = False
    ros = False
    i = 0
    try:
        while i < len(argv):
            arg = argv[i]
            if arg == "--ros-args":
                ros = True
            elif arg == "--":
                ros = False
            elif ros and arg in ("-p", "--param", "--params-file") and i + 1 < len(argv):
                value = argv[i + 1]
                i += 2
                if arg == "--params-file":
                    doc = _rcl_yaml(Path(value).read_text(encoding="utf-8")) or {}
                    pairs = [
                        (str(node), name, v)
                        for node, body in doc.items()
                        for name, v in flatten(body["ros__parameters"] or {}).items()
                    ]
                else:
                    rule, sep, text = value.partition(":=")
                    if not sep:
                        raise ValueError(value)
                    node, _, name = rule.rpartition(":")
                    pairs = [(node or "/**", name, _rcl_yaml(f"x: {text}")["x"])]
                for node, name, v in pairs:
                    repeated |= (node, name) in seen
                    seen.add((node, name))
                    merged.setdefault(node, {})[name] = v
                continue
            kept.append(arg)
            i += 1
    except Exception:  # unreadable: left to rcl, which names the problem
        return argv, None
    if not repeated:
        return argv, None
    lines = []

    def emit(d: dict[str, Any], indent: str) -> None:
        for key, v in d.items():
            if isinstance(v, dict):
                lines.append(f"{indent}{_rcl_render(key)}:")
                emit(v, indent + "  ")
            else:
                lines.append(f"{indent}{_rcl_render(key)}: {_rcl_render(v)}")

    emit({node: {"ros__parameters": nest(p)} for node, p in merged.items()}, "")
    fd, name = tempfile.mkstemp(prefix="balloon-params-", suffix=".yaml")
    with os.fdopen(fd, "w") as f:
        f.write("\n".join(lines) + "\n")
    if "--ros-args" not in kept:
        kept.append("--ros-args")
    at = kept.index("--ros-args") + 1
    return [*kept[:at], "--params-file", name, *kept[at:]], Path(name)


def _check_realtime_start() -> None:
    """Refuse a node started real-time with its BLAS thread pools free (ValueError).

    OpenBLAS workers spin-wait for work; under SCHED_FIFO they and the thread that waits for
    them starve each other (two SIL runs started together never reached READY: scipy ``expm``
    in the plant's start-up, load 40). Real-time is entered by :func:`enter_realtime`."""
    if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR) and not _blas_pinned():
        raise ValueError(
            "started under a real-time scheduler with BLAS thread pools free: set "
            "OPENBLAS_NUM_THREADS=1 and BALLOON_RT_PRIORITY=N instead of chrt (scripts/sil.sh "
            "--rt-priority N does)"
        )


def _blas_pinned() -> bool:
    return all(os.environ.get(v) == "1" for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"))


def enter_realtime(prog: str = "node") -> int:
    """Raise every thread of this process to SCHED_FIFO at priority ``BALLOON_RT_PRIORITY``
    (1-99; unset or 0: stay on the normal scheduler); the priority, or 0.

    Called by :func:`run_node` once the node is built, so that start-up work (imports, gains
    design, the plant's ``expm``) runs on the normal scheduler. Needs the BLAS thread pools
    pinned to one thread (``OPENBLAS_NUM_THREADS=1``, ``OMP_NUM_THREADS=1``: set before the
    libraries load, i.e. in the environment): ValueError otherwise, and when not permitted.
    Threads started later (DDS) inherit the policy of the thread that starts them."""
    text = os.environ.get("BALLOON_RT_PRIORITY", "").strip()
    if text in ("", "0"):
        return 0
    if not text.isdigit() or not 1 <= int(text) <= 99:
        raise ValueError(f"BALLOON_RT_PRIORITY = {text!r}: must be an integer in [0, 99]")
    if not _blas_pinned():
        raise ValueError(
            f"BALLOON_RT_PRIORITY = {text}: needs OPENBLAS_NUM_THREADS=1 and OMP_NUM_THREADS=1 "
            "in the environment (BLAS thread pools spin-wait under SCHED_FIFO)"
        )
    param = os.sched_param(int(text))
    # said before it is done: a watcher that sees SCHED_FIFO finds the line already written
    print(f"{prog}: start-up done: SCHED_FIFO {text}", file=sys.stderr, flush=True)
    done: set[str] = set()
    while todo := set(os.listdir("/proc/self/task")) - done:  # until no thread is new
        for tid in todo:
            try:
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, param)
            except ProcessLookupError:
                pass  # the thread ended
            except PermissionError:
                raise ValueError(
                    f"BALLOON_RT_PRIORITY = {text}: SCHED_FIFO not permitted here "
                    "(needs CAP_SYS_NICE)"
                ) from None
        done |= todo
    return int(text)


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
    valid range; rclpy's InvalidParameterTypeException) or its graph never appeared
    (TimeoutError). A parameter given more than once (file and ``-p``) is resolved by
    :func:`resolve_parameter_args`: the last one given is the one validated.
    ``spin(node) -> code`` replaces ``rclpy.spin`` for nodes that run their own loop (the plant).
    Real-time (``BALLOON_RT_PRIORITY``) is entered once the node is built (:func:`enter_realtime`).

    ``options(extra) -> ns``: a program that takes arguments of its own (chain_node) parses the
    non-ROS arguments with it (an argparse parser exits with code 2 on an error) and gets
    ``factory(ns)``. ``factory`` may return a list of nodes (composition in one process):
    ``spin`` then gets the list, and every node is destroyed at the end.
    """
    from rclpy.utilities import remove_ros_args

    from balloon_common.supervise import die_with_supervisor

    die_with_supervisor()  # SIGINT when scripts/sil.sh dies, even by SIGKILL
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
        argv, merged = resolve_parameter_args(argv)
        try:
            rclpy.init(args=argv)
        finally:
            if merged is not None:
                merged.unlink()  # rcl has read it
    except Exception as exc:  # rcl: unparsable --params-file, bad remap (RCL*Error)
        if not type(exc).__name__.startswith("RCL"):
            raise
        print(f"{prog}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    built: Node | list[Node] | None = None
    code = 0
    profiler = _profiler()
    try:
        _check_realtime_start()
        built = factory() if options is None else factory(ns)
        # start-up garbage (imports, gains design) is never freed: keep it out of the GC's scans
        gc.freeze()
        enter_realtime(prog)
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
    except ForeignPublisher as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        code = EXIT_FOREIGN
    except (ValueError, TimeoutError, InvalidParameterTypeException) as exc:
        # InvalidParameterTypeException: a value of the wrong type for a parameter declared
        # with a fixed type (rclpy's one-line message names parameter, value and type)
        print(f"{prog}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        code = 2
    finally:
        nodes = [] if built is None else built if isinstance(built, list) else [built]
        if nodes:
            write_ledger(nodes, nodes[0].get_name() if len(nodes) == 1 else prog)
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
