"""``balloon design-lqr``: design, verify and write the LQR gains file."""

from __future__ import annotations

import argparse
import json
import math
import sys

__all__ = ["format_report", "register", "run_design", "run_margins"]


def _design_inputs(p, damper_help: str) -> None:
    """The options that say which design: plant parameters, LQR weights, damper fitted."""
    p.add_argument("--params", metavar="FILE", help="plant parameter YAML (default: packaged)")
    p.add_argument("--weights", metavar="FILE", help="LQR weights YAML (default: packaged)")
    p.add_argument(
        "--damper", action=argparse.BooleanOptionalAction, default=True, help=damper_help
    )


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "design-lqr",
        help="design and verify the LQR gains, write the gains file",
        description="Reduced model (docs/control.md), controllability/observability, verified "
        "Riccati solve, closed-loop modes of the reduced and of the full model.",
    )
    _design_inputs(p, "design for the plant with the damper fitted (default: yes)")
    p.add_argument("--out", metavar="GAINS_YAML", required=True, help="gains file to write")
    p.add_argument("--json", action="store_true", help="print the design report as JSON")
    p.set_defaults(func=run_design)

    m = subparsers.add_parser(
        "margins",
        help="gain, phase and delay margins of the sampled LQR loop at the actuator input",
        description="Margins of u = -G x at the control rate (ZOH) on the linear model of each "
        "axis, broken at the actuator input (balloon_controller.margins; docs/control.md, "
        "'Stability margins'). Exact eigenvalue tests, cross-checked by the frequency response.",
    )
    _design_inputs(m, "plant with the damper fitted (default: yes)")
    m.add_argument(
        "--rate-hz", type=float, default=20.0, help="control rate [Hz] (default: 20, the flown one)"
    )
    m.add_argument("--json", action="store_true", help="print the margins as JSON")
    m.set_defaults(func=run_margins)


def run_design(args) -> int:
    from balloon_plant.model import linear_model
    from balloon_plant.params import load_plant_params

    from .lqr import LqrError, design_lqr, dlqr_check, lean_response, load_weights, save_gains

    try:
        params = load_plant_params(args.params)
        weights = load_weights(args.weights)
        gains = design_lqr(params, weights, damper=args.damper)
    except (ValueError, LqrError, OSError) as exc:
        print(f"design-lqr: {exc}", file=sys.stderr)
        return 1
    rep = gains.report
    # the same gains evaluated on the full model with the other damper fitting too
    from .lqr import closed_loop_full, modal_table, reduce_model

    rep["full_closed_loop_by_damper"] = {}
    for damper in (False, True):
        lm = linear_model(params, damper)
        A, B, E = lm.state_space(params.K_delta)
        names = list(lm.coords) + [c + "_dot" for c in lm.coords]
        axes = gains.axes
        if damper != gains.damper:  # re-embed: same gains on the matching coordinates
            axes = _reembed(gains, A, B, E, lm.coords)
        rep["full_closed_loop_by_damper"][str(damper)] = (
            modal_table(closed_loop_full(A, B, axes), names) if axes else "not applicable"
        )
    dt = 1.0 / 20.0
    rep["zoh_20hz_max_abs_z"] = {}
    lm = linear_model(params, gains.damper)
    A, B, E = lm.state_space(params.K_delta)
    rep["lean_response"] = {}
    for ax, g in gains.axes.items():
        rm = reduce_model(A, B, E, lm.coords, ax)
        rep["zoh_20hz_max_abs_z"][ax] = float(max(abs(dlqr_check(rm.A, rm.B, g.G, dt))))
        rep["lean_response"][ax] = lean_response(rm, g.G)
    save_gains(gains, args.out)
    if args.json:
        print(
            json.dumps(
                {
                    "gains_id": gains.gains_id,
                    "damper": gains.damper,
                    "weights": gains.weights,
                    "report": rep,
                },
                indent=1,
                default=str,
            )
        )
    else:
        print(format_report(gains, rep))
        print(f"wrote {args.out} (gains_id {gains.gains_id})")
    return 0


def _reembed(gains, A, B, E, coords):
    """Gains of one damper fitting on the other model: same weights on the same named states
    (damper-ball states absent -> zero gain)."""
    from .lqr import AxisGains, reduce_model

    out = {}
    for ax, g in gains.axes.items():
        rm = reduce_model(A, B, E, coords, ax)
        G = []
        for name in rm.state_names:
            G.append(g.G.ravel()[g.state_names.index(name)] if name in g.state_names else 0.0)
        out[ax] = AxisGains(
            axis=ax,
            state_names=rm.state_names,
            idx=tuple(int(i) for i in rm.idx),
            G=__import__("numpy").array([G]),
            eig_cl=g.eig_cl,
            residual=g.residual,
        )
    return out


def format_report(gains, rep) -> str:
    lines = [
        f"LQR design (damper={gains.damper}, K_delta={gains.K_delta}, weights {gains.weights})"
    ]
    for ax, a in rep["axes"].items():
        lines.append(f"== {ax}: states {a['states']}")
        for note in a["reduction_notes"]:
            lines.append(f"   reduction: {note}")
        lines.append(
            f"   controllability rank {a['ctrb_rank']}/{a['n']}, min modal PBH "
            f"{a['min_modal_controllability']:.2e}; observability rank {a['obsv_rank']}"
            f"/{a['n']}, min PBH {a['min_modal_observability']:.2e} (without star "
            f"tracker {a['min_modal_observability_without_star_tracker']:.2e})"
        )
        for m in a["modal_controllability"]:
            lines.append(f"     mode {m['freq_hz']:.4f} Hz: PBH controllability {m['pbh']:.2e}")
        lines.append(f"   G = {[round(v, 4) for v in a['G']]}")
        lines.append(
            f"   Riccati residual {a['riccati_residual']:.2e}; ZOH 20 Hz 1 - max|z| = "
            f"{1 - rep['zoh_20hz_max_abs_z'][ax]:.3e} (> 0: stable)"
        )
        lr = rep.get("lean_response", {}).get(ax)
        if lr:
            lines.append(
                f"   steady state under a uniform lean of the apparent gravity (accelerating "
                f"air): the payload keeps {lr['payload_tilt']:.3f} of it, stroke "
                f"{abs(lr['delta']):.3f} m/rad of the {abs(lr['delta_vertical']):.3f} m/rad that "
                "hold it vertical (docs/control.md §2, 'Weights in accelerating air')"
            )
        lines.append("   open loop -> closed loop (reduced):")
        for m in a["closed_loop"]:
            lines.append(
                f"     {m['freq_hz']:8.4f} Hz  zeta {m['damping']:8.5f}  "
                f"Re {m['eig_re']:+.3e}  {','.join(m['dominant'])}"
            )
    for damper, table in rep["full_closed_loop_by_damper"].items():
        lines.append(f"== full linear model, damper={damper}, closed loop (every mode):")
        for m in table:
            z = m["damping"]
            zs = "   rigid" if math.isnan(z) else f"{z:8.5f}"
            lines.append(
                f"     {m['freq_hz']:8.4f} Hz  zeta {zs}  Re {m['eig_re']:+.3e}  "
                f"{','.join(m['dominant'])}"
            )
    return "\n".join(lines)


def run_margins(args) -> int:
    from balloon_plant.model import linear_model
    from balloon_plant.params import load_plant_params

    from .lqr import LqrError, design_lqr, load_weights, reduce_model
    from .margins import axis_margins

    if not (0.1 <= args.rate_hz <= 10000.0):
        print(f"margins: --rate-hz {args.rate_hz}: must be in [0.1, 10000]", file=sys.stderr)
        return 2
    try:
        params = load_plant_params(args.params)
        lm = linear_model(params, args.damper)
        gains = design_lqr(
            params, load_weights(args.weights), damper=args.damper, model=lm, verbose_report=False
        )
        A, B, E = lm.state_space(params.K_delta)
        dt = 1.0 / args.rate_hz
        res = {}
        for ax, g in gains.axes.items():
            rm = reduce_model(A, B, E, lm.coords, ax)
            res[ax] = axis_margins(rm.A, rm.B, g.G, dt, ax)
    except (ValueError, LqrError, OSError) as exc:
        print(f"margins: {exc}", file=sys.stderr)
        return 1
    if args.json:
        out = {"damper": args.damper, "rate_hz": args.rate_hz, "gains_id": gains.gains_id}
        out["axes"] = {ax: m.as_dict() for ax, m in res.items()}
        print(json.dumps(out, indent=1, default=float))
        return 0
    print(
        f"Margins of the sampled LQR loop at the actuator input (damper={args.damper}, "
        f"{args.rate_hz:g} Hz ZOH, gains {gains.gains_id})"
    )
    for ax, m in res.items():
        print(f"== {ax}")
        print(
            f"   actuator gain factor k keeps the loop stable for {m.k_low:.4f} < k < "
            f"{m.k_high:.3f}  ({m.gm_low_db:+.2f} dB / {m.gm_high_db:+.2f} dB)"
        )
        print(
            f"   phase margin {m.phase_margin_deg:.2f} deg at {m.crossover_rad_s:.4f} rad/s "
            f"({m.crossover_rad_s / (2 * math.pi):.4f} Hz); crossovers: "
            + ", ".join(f"{w / (2 * math.pi):.4f} Hz: {pm:.1f} deg" for w, pm in m.crossovers)
        )
        print(
            f"   delay margin {m.delay_margin_s * 1e3:.1f} ms exact "
            f"({m.delay_margin_from_pm_s * 1e3:.1f} ms from min PM/w)"
        )
    return 0
