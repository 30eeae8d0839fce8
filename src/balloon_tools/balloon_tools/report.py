"""Figures (matplotlib Agg, PNG) and the self-contained HTML report of a bag analysis.

Used by ``balloon_tools.analysis.analyze``; matplotlib is imported here only, lazily.
Figures: payload-pitch spectrum (paper Figs 3/4), controlled pitch over time (Fig 5), actuator
phase plot delta_1 vs delta_1_dot (Fig 6), drop-window timeline, estimator error with 3-sigma.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["make_figures", "write_html"]

_TITLES = {
    "pitch_spectrum": "Payload pitch spectrum (paper Figs 3/4)",
    "pitch_time": "Controlled payload pitch (paper Fig 5)",
    "actuator_phase": "Actuator phase plot delta_1 vs delta_1_dot (paper Fig 6)",
    "drop_window": "Drop-window timeline",
    "estimator_error": "Estimator error with 3-sigma bounds",
}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 10, "axes.grid": True, "grid.alpha": 0.3})
    return plt


def _stamp(series: Any) -> np.ndarray:
    return np.asarray(series["header.stamp"] if "header.stamp" in series else series.t, float)


def _release(ax: Any, metrics: dict[str, Any]) -> None:
    t = metrics.get("drop", {}).get("drop_epoch")
    if t is not None:
        ax.axvline(t, color="k", ls="--", lw=1, label="release")


def make_figures(
    data: Any, metrics: dict[str, Any], series: dict[str, Any], out: Path
) -> dict[str, str]:
    """Write the PNG figures the bag allows into ``out``; returns {name: file name}."""
    from balloon_tools.analysis import (
        ACTUATOR_STATE,
        DROP_STATUS,
        PLANT_STATE,
        TILT_LIMIT_DEG,
        TILT_RATE_LIMIT_DEG_S,
        pitch_spectrum,
    )

    plt = _plt()
    files: dict[str, str] = {}

    def save(fig: Any, name: str) -> None:
        fig.suptitle(_TITLES[name])
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=110)
        plt.close(fig)
        files[name] = f"{name}.png"

    if PLANT_STATE in data and len(data[PLANT_STATE]) >= 16:
        ps = data[PLANT_STATE]
        t = _stamp(ps)
        f, amp = pitch_spectrum(t, ps["theta_p"])
        fig, ax = plt.subplots(figsize=(8, 4.5))
        ax.loglog(f[1:], np.degrees(amp[1:]), lw=1)
        peak = metrics.get("spectrum", {}).get("peak_frequency_hz")
        if peak:
            ax.axvline(peak, color="r", ls=":", label=f"peak {peak:.4g} Hz ({1 / peak:.3g} s)")
            ax.legend()
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("pitch amplitude theta_P [deg]")
        save(fig, "pitch_spectrum")

        fig, axs = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        axs[0].plot(t, np.degrees(ps["theta_p"]), lw=0.8, label="theta_P (pitch)")
        axs[0].plot(t, np.degrees(ps["phi_p"]), lw=0.8, label="phi_P (roll)")
        axs[0].set_ylabel("payload angle [deg]")
        _release(axs[0], metrics)
        axs[0].legend(loc="upper right")
        axs[1].plot(t, np.degrees(ps["capsule_tilt"]), lw=0.8, label="capsule tilt (truth)")
        axs[1].axhline(TILT_LIMIT_DEG, color="r", ls=":", label="0.5 deg limit")
        _release(axs[1], metrics)
        axs[1].set_ylabel("tilt [deg]")
        axs[1].set_xlabel("sim time [s]")
        axs[1].legend(loc="upper right")
        save(fig, "pitch_time")

    if ACTUATOR_STATE in data and len(data[ACTUATOR_STATE]) >= 2:
        a = data[ACTUATOR_STATE]
        d = np.atleast_2d(a["delta"])[:, 0]
        v = np.atleast_2d(a["delta_dot"])[:, 0]
        fig, ax = plt.subplots(figsize=(6.5, 5.5))
        ax.plot(d, v, lw=0.6)
        ax.plot(d[0], v[0], "go", ms=8, label="start")
        ax.plot(d[-1], v[-1], "rs", ms=8, label="end")
        ax.set_xlabel("delta_1 [m]")
        ax.set_ylabel("delta_1_dot [m/s]")
        ax.legend()
        save(fig, "actuator_phase")

    have_ps = PLANT_STATE in data
    have_ds = DROP_STATUS in data
    if have_ps or have_ds:
        fig, axs = plt.subplots(
            4, 1, figsize=(9, 8.5), sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.3, 1.5]}
        )
        if have_ps:
            ps = data[PLANT_STATE]
            t = _stamp(ps)
            tilt = np.degrees(ps["capsule_tilt"])
            rate = np.degrees(ps["capsule_tilt_rate"])
            axs[0].plot(t, tilt, lw=0.8, label="truth")
            axs[1].plot(t, rate, lw=0.8, label="truth")
            ok = (tilt < TILT_LIMIT_DEG) & (rate < TILT_RATE_LIMIT_DEG_S)
            axs[2].fill_between(t, 1.0, 1.0 + 0.8 * ok, step="post", alpha=0.5, color="C0")
        if have_ds:
            ds = data[DROP_STATUS]
            t = _stamp(ds)
            axs[0].plot(t, np.degrees(ds["tilt"]), lw=0.8, label="arbiter estimate")
            axs[1].plot(t, np.degrees(ds["tilt_rate"]), lw=0.8, label="arbiter estimate")
            ok = ds["tilt_ok"] & ds["tilt_rate_ok"] & ds["inputs_ok"]
            axs[2].fill_between(t, 0.0, 0.8 * ok, step="post", alpha=0.5, color="C1")
            axs[3].step(t, np.asarray(ds["state"]), where="post", color="C2")
        axs[0].axhline(TILT_LIMIT_DEG, color="r", ls=":", label="limit")
        axs[1].axhline(TILT_RATE_LIMIT_DEG_S, color="r", ls=":", label="limit")
        axs[0].set_ylabel("tilt [deg]")
        axs[1].set_ylabel("tilt rate [deg/s]")
        axs[2].set_yticks([0.4, 1.4], ["arbiter: ok", "truth: held"])
        axs[2].set_ylim(-0.1, 1.9)
        axs[3].set_yticks([0, 1, 2, 3], ["waiting", "in window", "released", "inhibited"])
        axs[3].set_ylim(-0.5, 3.5)
        axs[3].set_ylabel("arbiter state")
        axs[3].set_xlabel("sim time [s]")
        for ax in axs:
            _release(ax, metrics)
        for ax in axs[:2]:
            ax.legend(loc="upper right", fontsize=8)
            ax.set_yscale("log")
            ax.set_ylim(bottom=1e-3)
        save(fig, "drop_window")

    if series:
        first = [k for k in ("capsule_tilt", "capsule_tilt_rate") if k in series]
        names = (first + [k for k in series if k not in first])[:10]
        fig, axs = plt.subplots(
            len(names), 1, figsize=(9, 1.8 * len(names) + 1), sharex=True, squeeze=False
        )
        for ax, name in zip(axs[:, 0], names, strict=False):
            t, err, sig = series[name]
            unit = "m" if name.startswith(("delta", "xi", "x_i", "y_i", "z_i")) else "rad"
            if name.endswith("_dot") or name.endswith("_rate"):
                unit += "/s"
            ax.plot(t, err, lw=0.7, label="error")
            ax.fill_between(t, -3 * sig, 3 * sig, color="C1", alpha=0.25, label="+-3 sigma")
            ax.set_ylabel(f"{name}\n[{unit}]", fontsize=8)
        axs[0, 0].legend(loc="upper right", fontsize=8)
        axs[-1, 0].set_xlabel("sim time [s]")
        save(fig, "estimator_error")
    return files


def _flat(prefix: str, value: Any, rows: list[tuple[str, str]]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flat(f"{prefix}.{k}" if prefix else str(k), v, rows)
    elif isinstance(value, float):
        rows.append((prefix, f"{value:.6g}"))
    elif isinstance(value, list) and value and all(isinstance(v, str) for v in value):
        rows.append((prefix, "; ".join(value)))
    else:
        rows.append((prefix, json.dumps(value, default=str)))


def write_html(metrics: dict[str, Any], path: Path) -> None:
    """Single self-contained HTML file: summary, problems, figures (base64), metrics table."""
    out = path.parent
    drop = metrics.get("drop", {})
    if drop.get("released"):
        verdict = "MET" if drop.get("requirement_met") else "NOT MET"
        summary = (
            f"Release at t = {drop.get('drop_epoch')} s; true tilt {drop.get('true_tilt_deg')} "
            f"deg, true rate {drop.get('true_tilt_rate_deg_s')} deg/s: requirement "
            f"<b>{verdict}</b>."
        )
    else:
        summary = "No release in this bag."
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>Balloon flight analysis</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
        "table{border-collapse:collapse;font-size:12px}td{border:1px solid #ccc;padding:2px 6px}"
        "img{max-width:100%}.warn{color:#a40}</style></head><body>",
        "<h1>Balloon flight analysis</h1>",
        f"<p>Bag: <code>{html.escape(str(metrics.get('bag', {}).get('path')))}</code></p>",
        f"<p>{summary}</p>",
        f"<p>Messages lost: {metrics.get('loss', {}).get('total_lost')}</p>",
    ]
    if metrics.get("problems"):
        parts.append("<h2>Missing / problems</h2><ul>")
        parts += [f"<li class='warn'>{html.escape(p)}</li>" for p in metrics["problems"]]
        parts.append("</ul>")
    parts.append("<h2>Figures</h2>")
    for name, fname in metrics.get("figures", {}).items():
        png = (out / fname).read_bytes()
        b64 = base64.b64encode(png).decode()
        parts.append(f"<h3>{html.escape(_TITLES.get(name, name))}</h3>")
        parts.append(f"<img alt='{name}' src='data:image/png;base64,{b64}'>")
    parts.append("<h2>Metrics</h2><table>")
    rows: list[tuple[str, str]] = []
    for key, value in metrics.items():
        if key not in ("problems", "figures"):
            _flat(key, value, rows)
    parts += [f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in rows]
    parts.append("</table></body></html>")
    from balloon_common.atomic import write_text_atomic

    write_text_atomic(path, "\n".join(parts))
