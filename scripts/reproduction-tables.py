#!/usr/bin/env python3
"""Rewrites the tables of docs/reproduction.md that are condensed from the sweeps
(docs/sweeps/*/runs.csv, written by scripts/sweeps.sh; mean ± sample standard deviation over
each cell's seeds, from the runs' full-precision values): the swarm budget × Md grids, the
sampling period and the estimator × optimiser table; and the circle's and Table 2's tables, from
`cdcr table --plant lab --seeds 10` (and with `--set controller.horizon.reading=paper`), run
here with the release build (`cargo build --release --bin cdcr` first). Each table follows its bold heading (or,
for the period and estimator tables, its section's command); only the table's rows are
rewritten, the text around them is left for a person to read against the new numbers.

    python3 scripts/reproduction-tables.py          # rewrite docs/reproduction.md
    python3 scripts/reproduction-tables.py --check  # exit 1 if it would change anything
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "reproduction.md"
SWEEPS = ROOT / "docs" / "sweeps"


def summary(name):
    """A sweep's cells from its runs (runs.csv), as dicts: the axes' values as text, and per
    metric the list of its values over the cell's seeds (empty where a run has none)."""
    import csv

    with open(SWEEPS / name / "runs.csv", newline="") as f:
        runs = list(csv.DictReader(f))
    metrics = ["mean_error_cm", "response_time_band_s", "final_error_cm"]
    cells = {}
    for r in runs:
        key = r["cell"]
        if key not in cells:
            cells[key] = {k: v for k, v in r.items() if k not in metrics}
            cells[key]["controller"] = r.get("metric.controller") or r["controller"]
            for m in metrics:
                cells[key][m] = []
        for m in metrics:
            if r.get(m):
                cells[key][m].append(float(r[m]))
    return list(cells.values())


def mean_std(values):
    import statistics

    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def pm(values):
    mean, std = mean_std(values)
    return f"{mean:.2f} ± {std:.2f}"


def mean2(values):
    return f"{mean_std(values)[0]:.2f}"


BUDGETS = ["3x3", "5x5", "10x10", "20x20", "50x50"]


def budget_table(rows):
    out = ["| Md (moves) | swarm | 3×3 | 5×5 | 10×10 | 20×20 | 50×50 (Table 1) | exact MPC |",
           "|---|---|---|---|---|---|---|---|"]
    for md in ["1", "2", "5"]:
        exact = next(r for r in rows if r["controller"] == "mpc" and r["md"] == md)
        for swarm in ["qpso-mpc", "pso-mpc"]:
            cells = [pm(next(r for r in rows if r["controller"] == swarm and r["md"] == md
                             and r["budget"] == b)["mean_error_cm"]) for b in BUDGETS]
            out.append(f"| {md} | {swarm} | " + " | ".join(cells) + f" | {pm(exact['mean_error_cm'])} |")
    return out


def period_table():
    rows = summary("period")
    steps = {"0.01": 628, "0.02": 314, "0.05": 125, "0.1": 62}
    out = ["| T, s | steps | QPSO-MPC | PSO-MPC | MPC | response (2 cm), s |",
           "|---|---|---|---|---|---|"]
    for period, n in steps.items():
        by = {r["controller"]: r for r in rows if r["period"] == period}
        out.append(f"| {period} | {n} | {mean2(by['qpso-mpc']['mean_error_cm'])} | "
                   f"{mean2(by['pso-mpc']['mean_error_cm'])} | {mean2(by['mpc']['mean_error_cm'])} | "
                   f"{mean2(by['qpso-mpc']['response_time_band_s'])} |")
    return out


def estimator_table():
    rows = summary("estimator")
    out = ["| plant (estimator) | controller | circle | cardioid | polyline | spiral |",
           "|---|---|---|---|---|---|"]
    for plant, label in [("lab", "`lab` (fusion)"), ("lab-ekf", "`lab-ekf` (the paper's EKF)")]:
        for controller in ["qpso-mpc", "pso-mpc", "mpc", "qpso-nmpc"]:
            cells = [pm(next(r for r in rows if r["plant"] == plant and r["controller"] == controller
                             and r["task"] == task)["mean_error_cm"])
                     for task in ["circle", "cardioid", "polyline", "spiral"]]
            out.append(f"| {label} | {controller} | " + " | ".join(cells) + " |")
    return out


def cdcr_table(*extra):
    """The Table 2 rows `cdcr table` prints (the first table of its output)."""
    import subprocess

    import os

    cdcr = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release" / "cdcr"
    if not cdcr.is_absolute():
        cdcr = ROOT / cdcr
    out = subprocess.run([str(cdcr), "table", "--plant", "lab", "--seeds", "10", *extra],
                         check=True, capture_output=True, text=True).stdout.splitlines()
    start = next(i for i, l in enumerate(out) if l.startswith("| controller | circle"))
    end = start
    while end < len(out) and out[end].startswith("|"):
        end += 1
    return out[start:end]


def circle_table(table2):
    """The circle's columns of Table 2, its responses without their (zero) spread."""
    out = ["| controller | mean error, cm | response (5 %), s | response (2 cm), s |",
           "|---|---|---|---|"]
    for row in table2[2:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        five = cells[2].split(" ±")[0]
        band = re.sub(r" ± [0-9.]+", "", cells[3])
        out.append(f"| {cells[0]} | {cells[1]} | {five} | {band} |")
    return out


def tables():
    moves = cdcr_table()
    yield "## The circle, simulation 2", circle_table(moves)
    yield "Our reading of `Md`", moves
    yield "The paper's literal reading", cdcr_table("--set", "controller.horizon.reading=paper")
    ideal = summary("md-ideal")
    lab = summary("md-lab")
    yield "**Circle, `ideal`**", budget_table(ideal)
    for task in ["cardioid", "polyline", "spiral"]:
        yield f"**{task.capitalize()}, `lab`**", budget_table([r for r in lab if r["task"] == task])
    yield "period=0.01,0.02,0.05,0.1 --axis seeds=10`:", period_table()
    yield "controller=qpso-mpc,pso-mpc,mpc,qpso-nmpc --axis seeds=10`:", estimator_table()


def rewrite(text):
    lines = text.splitlines()
    for anchor, table in tables():
        at = next(i for i, l in enumerate(lines) if l.startswith(anchor))
        start = next(i for i in range(at + 1, len(lines)) if lines[i].startswith("|"))
        end = start
        while end < len(lines) and lines[end].startswith("|"):
            end += 1
        lines[start:end] = table
    return "\n".join(lines) + "\n"


def main():
    text = DOC.read_text()
    new = rewrite(text)
    if "--check" in sys.argv:
        sys.exit(0 if new == text else 1)
    DOC.write_text(new)
    print(f"reproduction-tables: {DOC.relative_to(ROOT)} {'rewritten' if new != text else 'unchanged'}")


if __name__ == "__main__":
    main()
