"""arbiter_node: drop-epoch arbiter as an rclpy node (not in the control loop).

Pairs ``/estimator/state`` and ``/controller/status`` of the same tick t_k, evaluates the
:class:`~balloon_controller.arbiter.Arbiter` and publishes ``/drop/status`` (every tick,
``arbiter.status_rate_hz``) and, once, ``/drop/release`` (RELIABLE + TRANSIENT_LOCAL); after
every tick judged, ``/arbiter/progress`` (balloon_msgs/Progress, whatever the status rate): a
lock-stepped plant paces itself with it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from balloon_common import topics
from balloon_common.ledger import CountingNode
from balloon_common.node_util import RESTART_GRACE, PublisherGuard, run_node, sec_to_stamp
from balloon_common.qos import DECISION_QOS, FOLLOWER_QOS, OUTPUT_QOS
from balloon_msgs.msg import ControllerStatus, DropStatus, EstimatorState, Progress, ReleaseCommand

from .arbiter import Arbiter, WindowPredictor
from .estimator import Estimate
from .node_common import declare_fsw_parameters, design_or_load_gains, stamp_ns_to_t

__all__ = ["ArbiterNode", "estimate_from_msg", "main"]


def estimate_from_msg(
    m: EstimatorState, t: float, models, status: ControllerStatus | None = None
) -> Estimate:
    """Rebuild the Estimate the controller node had at t from /estimator/state; the sensor
    ages (which the arbiter's star freshness check reads) come from /controller/status of the
    same tick (float64 fields: the same values as in process)."""
    ages = {}
    if status is not None:
        ages = {
            "star": float(status.star_tracker_age),
            "imu": float(status.imu_age),
            "encoder": float(status.encoder_age),
        }
    names = list(m.names)
    x = np.array(m.x, float)
    n = len(names)
    P = np.array(m.covariance, float).reshape(n, n) if n else np.zeros((0, 0))
    xs, Ps, ns = {}, {}, {}
    for ax, rm in models.items():
        idx = [names.index(s) for s in rm.state_names if s in names]
        if len(idx) == len(rm.state_names):
            xs[ax] = x[idx]
            Ps[ax] = P[np.ix_(idx, idx)]
            ns[ax] = rm.state_names
    return Estimate(
        t=t,
        names=ns,
        x=xs,
        P=Ps,
        bias={},
        tilt=m.capsule_tilt,
        tilt_sigma=m.capsule_tilt_sigma,
        tilt_rate=m.capsule_tilt_rate,
        tilt_rate_sigma=m.capsule_tilt_rate_sigma,
        valid=bool(m.valid),
        reason=m.reason,
        perfect_measurement=bool(m.perfect_measurement),
        ages=ages,
    )


class ArbiterNode(CountingNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("arbiter_node", **kwargs)
        cfg, own = declare_fsw_parameters(
            self, ("damper", "plant_params_file", "dt_plant", "lockstep", "sensor_nodes")
        )
        _, gains, self.models, _ = design_or_load_gains(cfg, own)
        Acl = {ax: rm.A - rm.B @ gains.axes[ax].G for ax, rm in self.models.items()}
        ia = {ax: rm.index(rm.coords[2]) for ax, rm in self.models.items()}
        ir = {ax: rm.index(rm.coords[2] + "_dot") for ax, rm in self.models.items()}
        self.arb = Arbiter(
            cfg.arbiter,
            WindowPredictor(Acl, ia, ir, cfg.controller.dt, cfg.arbiter.prediction_horizon_s),
        )
        self.dt = float(own["dt_plant"])
        self.dt_ns = round(self.dt * 1e9)
        self.ests: dict[int, EstimatorState] = {}
        self.first_k: int | None = None
        self.stats: dict[int, ControllerStatus] = {}
        self.seq = 0
        self.pub_status = self.create_publisher(DropStatus, topics.DROP_STATUS, OUTPUT_QOS)
        self.pub_release = self.create_publisher(ReleaseCommand, topics.DROP_RELEASE, DECISION_QOS)
        self.pub_progress = self.create_publisher(Progress, topics.ARBITER_PROGRESS, FOLLOWER_QOS)
        self._progress = Progress()
        self.received = self.judged = 0
        # TRANSIENT_LOCAL readers: matched late, the arbiter still gets the first ticks
        self.create_subscription(EstimatorState, topics.ESTIMATOR_STATE, self._on_est, OUTPUT_QOS)
        self.create_subscription(
            ControllerStatus, topics.CONTROLLER_STATUS, self._on_status, OUTPUT_QOS
        )
        self.guard = PublisherGuard(
            self,
            {topics.ESTIMATOR_STATE: 1, topics.CONTROLLER_STATUS: 1},
            grace=0.0 if own["lockstep"] else RESTART_GRACE,
        )
        self.get_logger().info(
            f"READY: arbiter_node: gains {gains.gains_id}, dwell "
            f"{cfg.arbiter.dwell_s} s, k_sigma {cfg.arbiter.k_sigma}"
        )

    def _k(self, stamp) -> int:
        return round((stamp.sec * 1_000_000_000 + stamp.nanosec) / self.dt_ns)

    def _on_est(self, m: EstimatorState) -> None:
        self.received += 1
        self.ests[self._k(m.header.stamp)] = m
        self._try()

    def _on_status(self, m: ControllerStatus) -> None:
        self.received += 1
        self.stats[self._k(m.header.stamp)] = m
        self._try()

    def _try(self) -> None:
        for k in sorted(set(self.ests) & set(self.stats)):
            e, s = self.ests.pop(k), self.stats.pop(k)
            self._drop_unpaired(k)
            t = stamp_ns_to_t(e.header.stamp, self.dt_ns, self.dt)
            est = estimate_from_msg(e, t, self.models, s)
            st, rel = self.arb.update(t, est, s.mode, s.reason)
            if self.arb.status_due(t):
                self._publish_status(st)
            if rel is not None:
                self.guard.check()  # judged on another flight's estimates: no release
                r = ReleaseCommand()
                r.header.stamp = sec_to_stamp(rel.t)
                r.seq = 0
                r.tilt, r.tilt_rate = rel.tilt, rel.tilt_rate
                r.tilt_sigma, r.tilt_rate_sigma = rel.tilt_sigma, rel.tilt_rate_sigma
                r.reason = rel.reason
                self.pub_release.publish(r)
                self.get_logger().info(f"RELEASE at {rel.t:.2f} s: {rel.reason}")
            self.judged += 1
            self._publish_progress(e.header.stamp)

    def _publish_progress(self, stamp) -> None:
        """/arbiter/progress: every tick up to ``stamp`` judged (and its release sent)."""
        p = self._progress
        p.header.stamp = stamp
        p.seq = self.judged - 1
        p.received, p.done = self.received, 2 * self.judged
        p.backlog = len(self.ests) + len(self.stats)
        self.pub_progress.publish(p)

    def _drop_unpaired(self, k: int) -> None:
        """Forget inputs older than the tick just paired: each topic arrives in order
        (RELIABLE), so their partner is never coming. Say so: those ticks were not judged."""
        for name, d in (("/estimator/state", self.ests), ("/controller/status", self.stats)):
            old = [j for j in d if j < k]
            for j in old:
                del d[j]
            if old:
                other = "/controller/status" if name == "/estimator/state" else "/estimator/state"
                self.get_logger().warning(
                    f"{len(old)} tick(s) of {name} at t = {old[0] * self.dt:.3f}.."
                    f"{old[-1] * self.dt:.3f} s came without {other}: not judged"
                )
        if self.first_k is None:
            self.first_k = k
            if k != 0:
                self.get_logger().warning(
                    f"first input pair at t = {k * self.dt:.3f} s, not t = 0: the arbiter "
                    "joined late (or its readers matched late) and never saw the earlier ticks"
                )

    def _publish_status(self, st) -> None:
        m = DropStatus()
        m.header.stamp = sec_to_stamp(st.t)
        m.seq = self.seq
        self.seq += 1
        for f in (
            "tilt",
            "tilt_limit",
            "tilt_margin",
            "tilt_rate",
            "tilt_rate_limit",
            "tilt_rate_margin",
            "k_sigma",
            "time_in_window",
            "dwell_required",
            "next_window_eta",
        ):
            setattr(m, f, float(getattr(st, f)))
        m.tilt_ok, m.tilt_rate_ok, m.inputs_ok = st.tilt_ok, st.tilt_rate_ok, st.inputs_ok
        m.state = int(st.state)
        m.armed, m.released = bool(st.armed), bool(st.released)
        m.reason = st.reason
        self.pub_status.publish(m)


def main(args: list[str] | None = None) -> int:
    """Console script ``arbiter_node``."""
    return run_node(ArbiterNode, args)
