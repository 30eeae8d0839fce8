"""Batched estimator paths = the one-at-a-time paths, bit for bit (np.array_equal).

The in-process runner feeds the gyro samples of a control tick with ``add_gyro_block`` and the
star-frame replay runs compiled programs (:mod:`balloon_controller.kf_kernels`); the controller
node feeds ``add_gyro`` per sample. These tests assert that both give identical floats, with
anomalies (NaN, out of range, repeated and off-grid stamps, gaps) and with the gyro bias jump
that makes the star innovation monitor inflate the bias covariance (an event that replays
the compiled program applies like ``update("bias_inflate", ...)``).
"""

import copy
import dataclasses
import math

import numpy as np
import pytest
from conftest import reduced_models
from test_estimator import _simulate

from balloon_controller.estimator import Estimator, feed_canonical
from balloon_controller.kf_kernels import PREDICT
from balloon_controller.params import load_config

P = load_config().estimator
#: the yaw-frame rotation on (estimator.yaw_frame_rotation): the equivalence tests run with it
#: too, on gyro samples with a yaw rate (YAW_RATE, rad/s)
PY = dataclasses.replace(P, yaw_frame_rotation=True)
YAW_RATE = 6e-3
AXES = ("pitch", "roll")


def _with_yaw(z, t):
    """A gyro row with a payload yaw rate of a few mrad/s (a windy flight: 3.5-8e-3 rad/s)."""
    z = np.array(z, float)
    z[2] = YAW_RATE * math.cos(0.3 * t)
    return z


def _state(est):
    out = {
        "x": {ax: est.f[ax].x for ax in AXES},
        "P": {ax: est.f[ax].P for ax in AXES},
        "t": est.t,
        "hist": [(s.t, s.u, list(s.meas), s.x, s.P) for s in est.hist],
        "nis": list(est.nis),
        "faults": dict(est.faults),
        "fault_log": list(est.fault_log),
        "last": dict(est.last),
        "n_rejected": dict(est.n_rejected),
        "n_replays": est.n_replays,
    }
    return out


def _assert_same(a, b):
    for ax in AXES:
        assert np.array_equal(a["x"][ax], b["x"][ax])
        assert np.array_equal(a["P"][ax], b["P"][ax])
    assert a["t"] == b["t"]
    assert len(a["hist"]) == len(b["hist"])
    for sa, sb in zip(a["hist"], b["hist"], strict=True):
        assert sa[0] == sb[0] and sa[1] == sb[1] and sa[2] == sb[2]
        for ax in AXES:
            assert np.array_equal(sa[3][ax], sb[3][ax])
            assert np.array_equal(sa[4][ax], sb[4][ax])
    for key in ("nis", "faults", "fault_log", "last", "n_rejected", "n_replays"):
        assert a[key] == b[key], key


def _events(damper, bias_jump, yaw=False):
    est = Estimator(reduced_models(damper), P)
    events, _ = _simulate(est, 30.0, np.random.default_rng(11))
    out = []
    for ev in events:
        t_av, kind, t_st, z = ev
        if kind == "gyro":
            z = _with_yaw(z, t_st) if yaw else np.array(z, float)
            if bias_jump and t_st >= 12.0:
                z[1] += 2e-3  # pitch gyro bias jump: star NIS alarm, bias covariance reset
            k = round(t_st / est.dt)
            if k == 300:
                z[0] = np.nan  # rejected (NaN)
            elif k == 420:
                z[2] = 10.0  # rejected (out of range)
            elif 600 <= k < 604:
                continue  # a gap: the filter predicts through it
            elif k == 777:
                t_st += 0.003  # off-grid stamp (stamp offset)
            elif k == 900:
                out.append((t_av, kind, t_st, z.copy()))  # repeated stamp: rejected
        out.append((t_av, kind, t_st, z))
    return out


def _feed(est, events, block):
    pending_t, pending_w = [], []

    def flush():
        if pending_t:
            if block:
                est.add_gyro_block(
                    list(pending_t), np.array(pending_w), np.full(3, P.gyro_noise**2)
                )
            else:
                for t, w in zip(pending_t, pending_w, strict=True):
                    est.add_gyro(t, w, var=np.full(3, P.gyro_noise**2))
            pending_t.clear()
            pending_w.clear()

    for _t_av, kind, t_st, z in events:
        if kind == "gyro":
            pending_t.append(t_st)
            pending_w.append(z)
            continue
        flush()
        if kind == "encoder":
            est.add_encoder(t_st, z)
        elif kind == "actuator":
            est.add_actuator(t_st, *z)
        elif kind == "star":
            est.add_star(t_st, angles=(float(z[0]), float(z[1])))
        elif kind == "command":
            est.set_command(t_st, z)
    flush()


@pytest.mark.parametrize("damper", [False, True], ids=["no_damper", "damper"])
@pytest.mark.parametrize("bias_jump", [False, True], ids=["clean", "bias_jump"])
@pytest.mark.parametrize("yaw", [False, True], ids=["", "yaw_rotation"])
def test_gyro_block_equals_per_sample(damper, bias_jump, yaw):
    events = _events(damper, bias_jump, yaw)
    res = []
    for block in (False, True):
        est = Estimator(reduced_models(damper), PY if yaw else P)
        est.record_nis = True
        _feed(est, events, block)
        res.append(_state(est))
        if bias_jump:  # the star monitor fired (and inflated the bias covariance)
            assert P.nis_bias_reset_sigma > 0
            assert any("star tracker innovation" in r for _, _, r in est.fault_log)
        assert est.n_rejected["imu"] >= 3
        assert est.n_replays > 50
    _assert_same(*res)


def test_gyro_block_falls_back_for_stamps_behind_the_filter_clock():
    models = reduced_models(True)
    a, b = Estimator(models, P), Estimator(models, P)
    w = np.array([[1e-4, -2e-4, 0.0], [2e-4, 1e-4, 0.0], [0.0, 3e-4, 0.0]])
    for est, block in ((a, False), (b, True)):
        if block:
            est.add_gyro_block([0.01, 0.02, 0.03], w)
            est.add_gyro_block([0.025, 0.05], w[:2])  # first one goes to the replay path
        else:
            for t, wi in zip([0.01, 0.02, 0.03, 0.025, 0.05], [*w, *w[:2]], strict=True):
                est.add_gyro(t, wi)
    _assert_same(_state(a), _state(b))


def test_program_equals_predict_update_calls():
    models = reduced_models(True)
    est = Estimator(models, P)
    fa = est.f["pitch"]
    rng = np.random.default_rng(5)
    kinds = [*fa.KINDS, "bias_inflate"]
    ops = []
    for _ in range(200):
        if rng.random() < 0.4:
            ops.append(("predict", float(rng.normal(0, 0.05)), 0.0))
        else:
            kind = kinds[rng.integers(len(kinds))]
            ops.append((kind, float(rng.normal(0, 1e-3)), float(10 ** rng.uniform(-10, -4))))
    ref = copy.deepcopy(fa)
    snaps, nis_ref = [], []
    for kind, z, r in ops:
        if kind == "predict":
            ref.predict(z)
            nis_ref.append(0.0)
        else:
            nis_ref.append(ref.update(kind, z, r))
        snaps.append((ref.x, ref.P))
    code = np.array([PREDICT if k == "predict" else fa.code[k] for k, _, _ in ops], np.int64)
    Xs, Ps, nis = fa.run(
        code,
        np.array([z for _, z, _ in ops]),
        np.array([r for _, _, r in ops]),
        np.ones(len(ops), np.bool_),
    )
    assert np.array_equal(fa.x, ref.x) and np.array_equal(fa.P, ref.P)
    assert np.array_equal(nis, np.array(nis_ref))
    for i, (x, Pm) in enumerate(snaps):
        assert np.array_equal(Xs[i], x) and np.array_equal(Ps[i], Pm)


def _joseph_numpy(x, P, idx, val, z, r):
    """The scalar Joseph update as numpy array expressions (the form kf_update had before it
    was written as loops)."""
    n = x.shape[0]
    Ph = np.zeros(n)
    for j in range(idx.shape[0]):
        Ph += val[j] * P[:, idx[j]]
    s = r
    hx = 0.0
    for j in range(idx.shape[0]):
        s += val[j] * Ph[idx[j]]
        hx += val[j] * x[idx[j]]
    nu = z - hx
    k = Ph / s
    xn = x + k * nu
    A = P - np.outer(k, Ph)
    Ah = np.zeros(n)
    for j in range(idx.shape[0]):
        Ah += val[j] * A[:, idx[j]]
    Pn = A - np.outer(Ah, k) + r * np.outer(k, k)
    return xn, 0.5 * (Pn + Pn.T), nu * nu / s


def test_compiled_update_equals_numpy_expressions():
    from balloon_controller.kf_kernels import kf_update

    fa = Estimator(reduced_models(True), P).f["roll"]
    rng = np.random.default_rng(9)
    for _ in range(300):
        L = rng.normal(size=(fa.n, fa.n))
        Pm = L @ L.T * 10 ** rng.uniform(-8, 0)
        x = rng.normal(0, 1e-2, fa.n)
        kind = fa.KINDS[rng.integers(len(fa.KINDS))]
        idx, val = fa.hs[kind]
        z, r = float(rng.normal(0, 1e-2)), float(10 ** rng.uniform(-12, -3))
        got = kf_update(x, Pm, idx, val, z, r)
        ref = _joseph_numpy(x, Pm, idx, val, z, r)
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
        assert got[2] == ref[2]


def _star_tuple(t_st, t_av, seq, ang):
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("ZYX", [0.0, float(ang[1]), float(ang[0])]).as_quat()  # q_IP xyzw
    return (t_st, t_av, seq, q, np.diag([P.star_sigma**2] * 3).ravel(), True)


def _tick_inputs(damper, gyro_var, yaw=False):
    """The simulated events of test_estimator._simulate grouped into control ticks (what the
    runner delivers at each tick) with anomalies on the encoder, actuator and gyro inputs."""
    est = Estimator(reduced_models(damper), P)
    events, _ = _simulate(est, 30.0, np.random.default_rng(5))
    ticks, cur = [], {"gyro": [], "enc": [], "star": [], "act": None}
    for t_av, kind, t_st, z in events:
        if kind == "gyro":
            cur["gyro"].append((t_st, _with_yaw(z, t_st) if yaw else np.array(z, float)))
        elif kind == "encoder":
            cur["enc"].append((t_st, np.array(z, float), True, P.encoder_sigma**2))
        elif kind == "star":
            cur["star"].append(_star_tuple(t_st, t_av, len(ticks), z))
        elif kind == "actuator":
            cur["act"] = (np.array(z[0], float), np.array(z[1], float))
        else:
            ticks.append([t_st, cur, np.array(z, float)])
            cur = {"gyro": [], "enc": [], "star": [], "act": None}
    n_stuck = P.encoder_stuck_samples
    dt = est.dt
    for i, (t, c, _u) in enumerate(ticks):
        enc = c["enc"]
        if i % 3 == 1 and enc:
            enc[0] = (*enc[0][:3], None)  # variance not given: the default
        if i == 40:
            enc[0][1][1] = np.nan  # rejected: NaN
        elif i == 41:
            enc[0] = (enc[0][0], ticks[i - 1][1]["enc"][0][1].copy(), True, enc[0][3])
        elif i == 42:
            enc[0][1][0] = 1.0  # out of range
        elif i == 43:
            enc[0] = (*enc[0][:2], False, enc[0][3])  # flagged invalid
        elif i == 50:
            enc.insert(0, (t - dt, enc[0][1] + 1e-6, True, P.encoder_sigma**2))  # two readings
        elif i == 55:
            enc[0] = (t - dt, *enc[0][1:])  # one step late: fused by replay
        elif i == 60:
            c["act"][0][0] = np.nan
        elif i == 61:
            c["act"][1][1] = 1.5  # out of range
        elif i == 70:
            enc[0] = (t + 1.0, *enc[0][1:])  # stamped in the future
        elif i == 80:
            enc.clear()  # no reading at this tick
        elif i == 90:
            c["gyro"][2] = (c["gyro"][2][0], np.array([np.nan, 0.0, 0.0]))
        elif i == 95:
            del c["gyro"][1:3]  # a gap: the block predicts through it
        elif 100 <= i < 100 + n_stuck + 10:  # frozen reading: the stuck fault
            enc[0] = (enc[0][0], ticks[100][1]["enc"][0][1].copy(), True, enc[0][3])
        elif 200 <= i < 240:
            enc[0][1][0] += 200 * P.encoder_sigma  # roll encoder offset: the NIS alarm
    return ticks, gyro_var


@pytest.mark.parametrize("damper", [False, True], ids=["no_damper", "damper"])
@pytest.mark.parametrize("gyro_var", ["row", None, "rows"], ids=["var_row", "var_none", "rows"])
@pytest.mark.parametrize("yaw", [False, True], ids=["", "yaw_rotation"])
def test_feed_block_equals_feed_canonical(damper, gyro_var, yaw):
    """Estimator.feed_block (the runner: one compiled program per tick; with star frames the
    gyro samples and the encoder, then the frames and the actuator the separate ways)
    = feed_canonical with one add_gyro per sample (the controller node), bit for bit: state,
    history, NIS, faults, rejects, with rejected, missing, repeated, late and future encoder
    readings, bad actuator states, a NaN gyro sample, a gyro gap, a stuck encoder and an
    encoder innovation alarm."""
    ticks, _ = _tick_inputs(damper, gyro_var, yaw)
    var = np.full(3, P.gyro_noise**2) if gyro_var == "row" else None
    models = reduced_models(damper)
    ep = PY if yaw else P
    node, block = Estimator(models, ep), Estimator(models, ep)
    node.record_nis = block.record_nis = True
    used = []
    fused = block._feed_fused

    def spy(*a):
        used.append((fused(*a), bool(a[5])))  # (taken, with star frames)
        return used[-1][0]

    block._feed_fused = spy
    for i, (t, c, u) in enumerate(ticks):
        d, v = c["act"]
        if gyro_var == "rows":  # one variance row per sample, some invalid (the default then)
            var = np.full((len(c["gyro"]), 3), P.gyro_noise**2) * (1.0 + 0.1 * (i % 4))
            if i % 7 == 3:
                var[0, 1] = 0.0
            if i % 11 == 5:
                var[-1, 0] = np.nan
        imus = [
            (ts, k, w, var if gyro_var != "rows" else var[k]) for k, (ts, w) in enumerate(c["gyro"])
        ]
        feed_canonical(node, imus, list(c["enc"]), list(c["star"]), t, d, v)
        node.set_command(t, u)
        block.feed_block(
            t,
            [g[0] for g in c["gyro"]],
            np.array([g[1] for g in c["gyro"]]),
            var,
            list(c["enc"]),
            list(c["star"]),
            d,
            v,
        )
        block.set_command(t, u)
        _assert_same(_state(node), _state(block))
    # every kind of input was seen and both ways were taken
    assert used.count((True, False)) > 300 and used.count((True, True)) > 50
    assert used.count((False, False)) + used.count((False, True)) >= 8
    reasons = [r for _, _, r in block.fault_log]
    assert any("encoder stuck" in r for r in reasons)
    assert any("encoder innovation" in r for r in reasons)
    assert block.n_rejected["encoder"] >= 4 and block.n_rejected["actuator"] >= 2
    assert block.n_rejected["imu"] == 1 and block.n_replays > 50
    if yaw:  # the rotation acted (non-zero shifts stored in the steps, replayed with them)
        shifts = [z for st in block.hist for (_, k, z, _) in st.meas if k.startswith("shift_")]
        assert len(shifts) > 100 and max(map(abs, shifts)) > 1e-9  # (hist: the last steps)


def test_replay_programs_equal_the_per_axis_programs():
    """_replay_programs (one pass, both axes: the replay of a delayed star frame) = the
    per-axis _replay_program, array for array, over histories with every kind of measurement
    and with bias-inflation events."""
    est = Estimator(reduced_models(True), P)
    _feed(est, _events(True, True), block=True)
    steps = list(est.hist)
    assert any(m[1] == "bias_inflate" for s in steps for m in s.meas) or est.n_replays > 50
    for k0 in (0, len(steps) // 2, len(steps) - 2):
        got = est._replay_programs(steps[k0:])
        ref = (*est._replay_program("pitch", steps[k0:]), *est._replay_program("roll", steps[k0:]))
        assert len(got) == len(ref) == 8
        for a, b in zip(got, ref, strict=True):
            assert a.dtype == b.dtype and np.array_equal(a, b)
