#!/usr/bin/env python3
"""Recomputes a grid's summary.csv from its runs' metrics.csv, independently of erher's code.

    deploy/check-summary.py RESULTS_DIR [--baseline HER]

RESULTS_DIR holds <label>-s<seed>/ run folders (metrics.csv, config.toml) and the summary.csv
that `erher-learner summarize` wrote (deploy/results/paper-grid/<task>/). Standard library only.
Per group it recomputes the area under the eval curve (mean, median, min, max; the success holds
its last complete evaluation until the next, is 0 before the first, integrated to the budget and
divided by it), env steps to the first and sustained (3 evaluations in a row) 0.5 and 0.9
(median, min, max; never reached = inf), and against the baseline the difference of mean areas,
the two-sided exact Mann-Whitney p of the per-run areas with mid-ranks for ties (the
permutation distribution of the rank sum; up to 200,000 splits) and a 95 % percentile bootstrap
interval: exact (the smallest difference of resampled means whose share of all the ordered
resamples reaches 2.5 % / 97.5 %, counted here over each group's multisets of its runs with
their multinomial counts) when erher enumerates it too, i.e. up to 4,000,000 pairs of distinct
resamples (7 runs against 7), so within 1e-9; else 10,000 random resamples of its own stream,
within 0.006. Prints every mismatch and exits 1 if there is one, else prints how many figures
agreed.
"""
import argparse
import csv
import itertools
import math
import os
import random
import re
import statistics
import sys

INF = math.inf


def die(msg):
    sys.exit(f"check-summary: {msg}")


def load_run(d):
    try:
        with open(os.path.join(d, "metrics.csv"), newline="") as f:
            rows = list(csv.DictReader(f))
        cfg = open(os.path.join(d, "config.toml")).read()
    except OSError as e:
        die(f"{d}: {e}")
    try:
        ev = [(int(r["env_steps"]), float(r["eval_success"])) for r in rows if r["eval_complete"].strip() == "true"]
    except (KeyError, ValueError) as e:
        die(f"{d}/metrics.csv: {e}")
    m = re.search(r"\[budget\][^\[]*?\benv_steps\s*=\s*(\d+)", cfg, re.S)
    budget = int(m.group(1)) if m else (ev[-1][0] if ev else 0)
    return ev, budget


def auc(ev, budget):
    total = 0.0
    for i, (s, v) in enumerate(ev):
        if s >= budget:
            break
        nxt = ev[i + 1][0] if i + 1 < len(ev) else budget
        total += v * (min(nxt, budget) - s)
    return total / budget if budget else 0.0


def first(ev, level):
    return next((s for s, v in ev if v >= level), INF)


def sustained(ev, level, k=3):
    for i in range(len(ev) - k + 1):
        if all(v >= level for _, v in ev[i : i + k]):
            return ev[i][0]
    return INF


def midranks(x):
    order = sorted(range(len(x)), key=lambda i: x[i])
    r = [0.0] * len(x)
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and x[order[j + 1]] == x[order[i]]:
            j += 1
        for k in range(i, j + 1):
            r[order[k]] = (i + j) / 2 + 1
        i = j + 1
    return r


def mann_whitney_p(a, b):
    """Two-sided exact p: 2 x the smaller tail of the rank sum of `b`, capped at 1; None if too big."""
    pooled = [round(v, 12) for v in a + b]
    n, nb = len(pooled), len(b)
    if math.comb(n, nb) > 200_000:
        return None
    r = midranks(pooled)
    w = sum(r[len(a) :])
    sums = [sum(r[i] for i in c) for c in itertools.combinations(range(n), nb)]
    lo = sum(1 for s in sums if s <= w + 1e-9) / len(sums)
    hi = sum(1 for s in sums if s >= w - 1e-9) / len(sums)
    return min(1.0, 2 * min(lo, hi))


def multisets(v):
    """Each distinct resample of v (a multiset of len(v) of its indices) as (mean, count among
    the len(v)**len(v) ordered resamples)."""
    n = len(v)
    out = []
    for combo in itertools.combinations_with_replacement(range(n), n):
        counts = [combo.count(i) for i in range(n)]
        weight = math.factorial(n)
        for c in counts:
            weight //= math.factorial(c)
        out.append((sum(c * x for c, x in zip(counts, v)) / n, weight))
    return out


def exact_bootstrap(a, b):
    """The 2.5 % and 97.5 % quantiles of mean(b*) - mean(a*) over every pair of resamples, or
    None when erher would draw at random instead (more than 4,000,000 pairs of multisets)."""
    if math.comb(2 * len(a) - 1, len(a)) * math.comb(2 * len(b) - 1, len(b)) > 4_000_000:
        return None
    atoms = sorted((mb - ma, wa * wb) for ma, wa in multisets(a) for mb, wb in multisets(b))
    total = sum(w for _, w in atoms)

    def at(q):
        cum = 0
        for d, w in atoms:
            cum += w
            if cum >= q * total:
                return d

    return at(0.025), at(0.975)


def bootstrap(a, b, resamples=10_000, seed=7):
    rng = random.Random(seed)
    d = sorted(
        statistics.mean(rng.choice(b) for _ in b) - statistics.mean(rng.choice(a) for _ in a) for _ in range(resamples)
    )
    return d[int(0.025 * resamples)], d[int(0.975 * resamples) - 1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results", metavar="RESULTS_DIR")
    ap.add_argument("--baseline", default="HER")
    a = ap.parse_args()
    groups = {}
    for name in sorted(os.listdir(a.results)):
        path = os.path.join(a.results, name)
        m = re.fullmatch(r"(.+)-s(\d+)", name)
        if os.path.isdir(path) and m:
            ev, budget = load_run(path)
            groups.setdefault(m.group(1), []).append((ev, budget))
    if not groups:
        die(f"{a.results}: no <label>-s<seed> run folders")
    try:
        with open(os.path.join(a.results, "summary.csv"), newline="") as f:
            summary = {r["group"]: r for r in csv.DictReader(f)}
    except OSError as e:
        die(f"{a.results}/summary.csv: {e}")

    checked, bad = 0, []

    def check(group, col, mine, tol=1e-6):
        nonlocal checked
        got = summary[group].get(col)
        if got is None:
            die(f"summary.csv has no column {col}")
        theirs = INF if got == "inf" else (float(got) if got != "" else None)
        same = (mine is None and theirs is None) or (
            mine is not None and theirs is not None and (mine == theirs or abs(mine - theirs) <= tol)
        )
        checked += 1
        if not same:
            bad.append(f"{group} {col}: summary.csv {got!r}, recomputed {mine!r}")

    aucs = {}
    for g, runs in groups.items():
        if g not in summary:
            bad.append(f"{g}: {len(runs)} run folders but no row in summary.csv")
            continue
        aucs[g] = [auc(ev, b) for ev, b in runs]
        for stat, f in [("mean", statistics.mean), ("median", statistics.median), ("min", min), ("max", max)]:
            check(g, f"auc_{stat}", f(aucs[g]))
        for lvl, tag in [(0.5, "0_5"), (0.9, "0_9")]:
            for kind, f in [("first", first), ("sustained", sustained)]:
                xs = [f(ev, lvl) for ev, _ in runs]
                check(g, f"{kind}_{tag}_median", statistics.median(xs))
                check(g, f"{kind}_{tag}_min", min(xs))
                check(g, f"{kind}_{tag}_max", max(xs))
    base = aucs.get(a.baseline)
    if base is not None:
        for g, xs in aucs.items():
            if g == a.baseline:
                continue
            check(g, "auc_diff_mean", statistics.mean(xs) - statistics.mean(base))
            p = mann_whitney_p(base, xs)
            if p is not None:
                check(g, "mann_whitney_p", p)
            if len(xs) > 1 and len(base) > 1:
                exact = exact_bootstrap(base, xs)
                lo, hi = exact or bootstrap(base, xs)
                tol = 1e-9 if exact else 0.006
                check(g, "auc_diff_ci_low", lo, tol=tol)
                check(g, "auc_diff_ci_high", hi, tol=tol)
    for line in bad:
        print(f"MISMATCH {line}")
    print(f"check-summary: {a.results}: {checked - len(bad)} of {checked} figures agree ({len(groups)} groups)")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
