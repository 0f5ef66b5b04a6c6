#!/usr/bin/env python3
"""The paper's second claim, measured: near convergence ranked HER has "a smaller variance in the
learning curve" and "the variance between runs of different random seeds is smaller" (Sec. V,
Fig. 4). Per cell of a grid's results folder, over the evaluations of each run's last quarter
of its budget (env steps > 0.75 x budget):

    deploy/late-phase.py RESULTS_DIR [--baseline HER]

- late mean: each run's mean eval success there, then the mean over the cell's seeds;
- between seeds: the standard deviation over seeds of those run means (the paper's spread of
  runs of different seeds; n - 1 in the denominator);
- within runs: each run's standard deviation of its evaluations there (the population form, n in
  the denominator: those evaluations are all there is), averaged over seeds (how much a curve
  still jumps once it has converged).
Against the baseline cell: the ratio of the between-seed standard deviations and a two-sided
permutation p of the difference in late means (every split of the pooled run means; up to
200,000, else random splits with a fixed seed). Descriptive figures: a ratio of standard
deviations of 3-5 seeds is itself very uncertain. RESULTS_DIR holds <label>-s<seed>/ folders
with metrics.csv and config.toml (deploy/results/paper-grid/<task>/). Standard library only;
exits 2 naming the file on bad input.
"""
import argparse
import csv
import itertools
import math
import random
import re
import statistics
import sys
import tomllib
from pathlib import Path


def die(msg):
    print(f"late-phase: {msg}", file=sys.stderr)
    sys.exit(2)


def load(run):
    """(budget, [(env_steps, success)] of complete evaluations) of one run folder."""
    cfg_path, csv_path = run / "config.toml", run / "metrics.csv"
    try:
        budget = tomllib.loads(cfg_path.read_text()).get("budget", {}).get("env_steps")
        rows = list(csv.DictReader(csv_path.open(newline="")))
    except tomllib.TOMLDecodeError as e:
        die(f"{cfg_path}: {e}")
    except OSError as e:
        die(f"{e.filename or run}: {e.strerror}")
    points = []
    for i, r in enumerate(rows, start=2):
        if r.get("eval_complete") != "true" or r.get("eval_success", "") == "":
            continue
        try:
            points.append((int(r["env_steps"]), float(r["eval_success"])))
        except (KeyError, ValueError):
            die(f"{csv_path}: line {i}: expected env_steps and eval_success numbers")
    if not isinstance(budget, int) or budget <= 0:
        budget = max((s for s, _ in points), default=0)
    if budget <= 0:
        die(f"{run}: no [budget] env_steps in config.toml and no complete evaluation")
    return budget, points


def perm_p(a, b, limit=200_000):
    """Two-sided permutation p of |mean(a) - mean(b)| over splits of the pooled values."""
    pooled, n = a + b, len(a)
    obs = abs(statistics.fmean(a) - statistics.fmean(b))
    total = math.comb(len(pooled), n)
    exact = total <= limit
    if exact:
        splits = (list(c) for c in itertools.combinations(range(len(pooled)), n))
    else:
        rng = random.Random(0)
        total = limit
        splits = (rng.sample(range(len(pooled)), n) for _ in range(limit))
    hits = 0
    for idx in splits:
        chosen = set(idx)
        x = [pooled[i] for i in idx]
        y = [pooled[i] for i in range(len(pooled)) if i not in chosen]
        hits += abs(statistics.fmean(x) - statistics.fmean(y)) >= obs - 1e-12
    # Random splits: the observed split counts as one of them, so p is never 0.
    return hits / total if exact else (hits + 1) / (total + 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results")
    ap.add_argument("--baseline", default="HER")
    args = ap.parse_args()
    root = Path(args.results)
    if not root.is_dir():
        die(f"{root}: not a folder")
    cells = {}
    for d in sorted(root.iterdir()):
        m = re.fullmatch(r"(.+)-s(\d+)", d.name)
        if m and d.is_dir() and (d / "metrics.csv").exists():
            cells.setdefault(m.group(1), []).append((int(m.group(2)), d))
    if not cells:
        die(f"{root}: no <label>-s<seed>/ run folders with a metrics.csv")
    stats = {}
    for label, runs in cells.items():
        means, withins, seeds = [], [], []
        for seed, d in sorted(runs):
            budget, points = load(d)
            late = [s for steps, s in points if steps > 0.75 * budget]
            if not late:
                die(f"{d}/metrics.csv: no complete evaluation in the last quarter of its {budget} env steps")
            means.append(statistics.fmean(late))
            withins.append(statistics.pstdev(late))
            seeds.append(seed)
        between = statistics.stdev(means) if len(means) > 1 else math.nan
        stats[label] = (seeds, means, between, statistics.fmean(withins))
    # summary.csv's order (the grid's) when there is one, else the folders' (alphabetical).
    listed = []
    try:
        listed = [r["group"] for r in csv.DictReader((root / "summary.csv").open(newline=""))]
    except (OSError, KeyError):
        pass
    rank = {g: i for i, g in enumerate(listed)}
    order = sorted(stats, key=lambda k: (k != args.baseline, rank.get(k, len(rank)), k))
    base = stats.get(args.baseline)
    print("| cell | seeds | late mean | between seeds (sd) | within runs (sd) | sd ratio vs "
          f"{args.baseline} | permutation p (late mean) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for label in order:
        seeds, means, between, within = stats[label]
        if base is None or label == args.baseline:
            ratio, p = ("(baseline)" if label == args.baseline else "", "")
        else:
            ratio = f"{between / base[2]:.2f}" if base[2] > 0 and not math.isnan(between) else "–"
            p = f"{perm_p(means, base[1]):.3f}"
        b = "–" if math.isnan(between) else f"{between:.3f}"
        print(f"| {label} | {', '.join(map(str, seeds))} | {statistics.fmean(means):.3f} | {b} | {within:.3f} "
              f"| {ratio} | {p} |")


if __name__ == "__main__":
    main()
