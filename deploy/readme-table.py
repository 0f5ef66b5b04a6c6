#!/usr/bin/env python3
"""The README's results table of one task of the paper grid, printed as Markdown from the task's
summary.csv (`erher-learner summarize --baseline HER`) and its runs' summary.json files, so that
the README quotes the committed figures instead of copying them by hand.

    deploy/readme-table.py deploy/results/paper-grid/fetch-push

One row per cell in summary.csv's order: the seeds, env steps to the first and the sustained 0.9
(median [min-max], ∞ for a run that never got there; "not by the budget (k/n)" when the median
did not), each seed's final
evaluation, the mean area under the eval curve, its difference to HER with the bootstrap 95 %
interval, the Mann-Whitney p and the verdict. Exits 2 naming the file on missing or bad input.
"""
import csv
import json
import math
import sys
from pathlib import Path


def die(msg):
    print(f"readme-table: {msg}", file=sys.stderr)
    sys.exit(2)


def steps(v):
    """An env-step count as the README writes it: 560k, 1.2M, or ∞ for a run that never got
    there (summarize's +∞: the range of a cell some of whose runs did not reach the level)."""
    x = float(v)
    if math.isinf(x):
        return "∞"
    return f"{x / 1e6:g}M" if x >= 1e6 else f"{x / 1e3:g}k"


def cell_level(row, kind, lvl, n):
    """first/sustained env steps to a level: median [min-max], or how many runs got there."""
    key = f"{kind}_{lvl}"
    reached_key = f"reached_{lvl}" if kind == "first" else f"sustained_{lvl}"
    try:
        k = int(row[reached_key] or 0)
        med, lo, hi = (row[f"{key}_{s}"] for s in ("median", "min", "max"))
    except (KeyError, ValueError) as e:
        die(f"summary.csv: group {row.get('group')}: column {e}")
    if med == "" or math.isinf(float(med)):
        return f"not by the budget ({k}/{n})"
    text = f"{steps(med)} [{steps(lo)}–{steps(hi)}]"
    return text if k == n else f"{text} ({k}/{n})"


def signed(x):
    return f"{float(x):+.3f}".replace("-", "−")


def main():
    if len(sys.argv) != 2:
        die("usage: deploy/readme-table.py RESULTS_DIR (a task's folder under deploy/results/paper-grid)")
    root = Path(sys.argv[1])
    path = root / "summary.csv"
    try:
        rows = list(csv.DictReader(path.open()))
    except OSError as e:
        die(f"{path}: {e.strerror}")
    if not rows:
        die(f"{path}: no groups")
    print("| cell | seeds | first 0.9 (env steps) | sustained 0.9 | final eval | AUC mean | Δ AUC vs HER [95 % CI] | Mann–Whitney p | verdict |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        g = r["group"]
        seeds = r["seeds"].split()
        n = len(seeds)
        finals = []
        for s in seeds:
            sj = root / f"{g}-s{s}" / "summary.json"
            try:
                finals.append(json.loads(sj.read_text())["final_eval_success"])
            except (OSError, ValueError, KeyError) as e:
                die(f"{sj}: no final_eval_success ({e})")
        final = ", ".join(f"{x:.1f}" if float(x).is_integer() else f"{x:g}" for x in finals)
        if r["baseline"]:
            diff = f"{signed(r['auc_diff_mean'])} [{signed(r['auc_diff_ci_low'])}, {signed(r['auc_diff_ci_high'])}]"
            p = f"{float(r['mann_whitney_p']):.3f}"
            verdict = r["verdict"]
        else:
            diff, p, verdict = "(baseline)", "", ""
        label = g if g == "HER" else f"`{g}`"
        print(
            f"| {label} | {', '.join(seeds)} | {cell_level(r, 'first', '0_9', n)} | {cell_level(r, 'sustained', '0_9', n)} "
            f"| {final} | {float(r['auc_mean']):.3f} | {diff} | {p} | {verdict} |"
        )


if __name__ == "__main__":
    main()
