#!/usr/bin/env python3
"""The safety-campaign and sigma-calibration tables of docs/faults.md, from
docs/results/safety-campaign.json (written by scripts/safety_campaign.py).

    python scripts/safety_tables.py           # rewrite the tables in docs/faults.md
    python scripts/safety_tables.py --check   # exit 1 if docs/faults.md is out of step

The tables sit between ``<!-- safety-campaign:begin -->`` and ``<!-- safety-campaign:end -->``
(and the same with ``sigma-calibration``); the text around them is the docs' own.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "safety-campaign.json"
DOC = ROOT / "docs" / "faults.md"


def _f(v, fmt: str, none: str = "-") -> str:
    return none if v is None else format(v, fmt)


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.1f} %" if n else "-"


def _config(r: dict) -> str:
    me = "shipped" if r["model_error_scale"] == 1.0 else f"x{r['model_error_scale']:g}"
    return f"{r['weather']} | {'on' if r['damper'] else 'off'} | {me}"


def safety_table(doc: dict) -> str:
    head = (
        "| weather | damper | model error | runs | released in spec | bad releases | "
        "release rate | median release [s] | largest true rate at release [deg/s] | "
        "runs with SAFE (entries) |\n|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    partial = set(doc.get("partial", ()))
    for r in doc["configs"]:
        part = " (still flying)" if r["name"] in partial else ""
        rows.append(
            f"| {_config(r)} | {r['runs']}{part} | {r['success']} | **{r['bad_release']}** | "
            f"{_pct(r['success'], r['runs'])} | {_f(r['release_time_median_s'], '.1f', 'none')} | "
            f"{_f(r['release_true_rate_max_deg_s'], '.4f')} | "
            f"{r['runs_with_safe']} ({r['safe_entries']}) |"
        )
    n = sum(r["runs"] for r in doc["configs"])
    ok = sum(r["success"] for r in doc["configs"])
    bad = sum(r["bad_release"] for r in doc["configs"])
    rows.append(f"| **all** | | | **{n}** | {ok} | **{bad}** | {_pct(ok, n)} | | | |")
    return head + "\n".join(rows) + "\n"


def calibration_table(doc: dict) -> str:
    head = (
        "| weather | damper | model error | samples | tilt: claimed sigma / true error RMS "
        "[deg] | tilt > 3 sigma | tilt max error/sigma | rate: claimed sigma / true error RMS "
        "[deg/s] | rate > 3 sigma | rate max error/sigma |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for r in doc["configs"]:
        c = r["sigma_calibration"]
        t, q = c["tilt"], c["rate"]
        rows.append(
            f"| {_config(r)} | {t['samples']} | {_f(t['sigma_median'], '.4f')} / "
            f"{_f(t['err_rms_median'], '.4f')} | {t['over_3_sigma']} "
            f"({_f(100 * t['fraction_over_3_sigma'] if t['samples'] else None, '.3f')} %) | "
            f"{_f(t['ratio_max'], '.2f')} | {_f(q['sigma_median'], '.4f')} / "
            f"{_f(q['err_rms_median'], '.4f')} | {q['over_3_sigma']} "
            f"({_f(100 * q['fraction_over_3_sigma'] if q['samples'] else None, '.3f')} %) | "
            f"{_f(q['ratio_max'], '.2f')} |"
        )
    return head + "\n".join(rows) + "\n"


def render(text: str, doc: dict) -> str:
    """``text`` with both tables replaced by those of ``doc``."""
    for name, table in (
        ("safety-campaign", safety_table(doc)),
        ("sigma-calibration", calibration_table(doc)),
    ):
        begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
        i, j = text.find(begin), text.find(end)
        if i < 0 or j < i:
            raise ValueError(f"{DOC}: no {begin} ... {end} block")
        text = text[: i + len(begin)] + "\n" + table + text[j:]
    return text


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only check that the docs are in step")
    args = ap.parse_args()
    doc = json.loads(RESULTS.read_text())
    old = DOC.read_text()
    new = render(old, doc)
    if args.check:
        if new != old:
            print(f"{DOC} is out of step with {RESULTS}: run scripts/safety_tables.py")
            return 1
        return 0
    DOC.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
