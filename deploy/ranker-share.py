#!/usr/bin/env python3
"""The paper rule's keep share on FetchPush and FetchPickAndPlace while the object is untouched,
predicted and measured.

While the policy does not touch the object, every future achieved goal of an episode is the
object's start, so every relabel g' of the episode has the same distance d(g', g) = |obj0 - g|:
the paper's rule (keep g' iff d < X) keeps all of an episode's relabels or none of them, and its
keep share is P(|obj0 - g| < X) over the task's reset distribution (tasks.md 4.4-4.5: the object
at the gripper's start + U(-0.15, 0.15)^2, redrawn while within 0.1 of it, on the table; the goal
at the gripper's start + U(-0.15, 0.15)^2 at the object's height, and for PickAndPlace with
probability 0.5 raised by U(0, 0.45)). This prints that probability (Monte Carlo, standard
library only) beside the share metrics.csv measured (rank_kept / rank_proposed) in the first
epochs of each run folder given; --predict X,... prints the predictions alone (before any run).

    deploy/ranker-share.py [--task fetch-push|fetch-pick-and-place] [--samples N] [--epochs E] RUN_DIR...
    deploy/ranker-share.py [--task ...] --predict 0.2,0.3
"""
import argparse
import csv
import math
import random
import re
import sys
import tomllib


TASKS = ("fetch-push", "fetch-pick-and-place")


def predicted(thresholds, n, in_the_air=False, seed=0):
    rng = random.Random(seed)
    hits = [0] * len(thresholds)
    for _ in range(n):
        while True:
            ox, oy = rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15)
            if math.hypot(ox, oy) >= 0.1:
                break
        gx, gy = rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15)
        gz = rng.uniform(0, 0.45) if in_the_air and rng.random() < 0.5 else 0.0
        d = math.sqrt((ox - gx) ** 2 + (oy - gy) ** 2 + gz**2)
        for i, t in enumerate(thresholds):
            hits[i] += d < t
    return [h / n for h in hits]


def measured(run_dir, epochs):
    try:
        with open(f"{run_dir}/metrics.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        sys.exit(f"ranker-share: {run_dir}/metrics.csv: {e}")
    shares = []
    for r in rows[:epochs]:
        try:
            p, k = int(r["rank_proposed"]), int(r["rank_kept"])
        except (KeyError, ValueError):
            sys.exit(f"ranker-share: {run_dir}/metrics.csv: no rank_proposed/rank_kept numbers")
        if p:
            shares.append(k / p)
    return shares


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=400_000)
    ap.add_argument("--epochs", type=int, default=5, help="first epochs of each run to show")
    ap.add_argument("--task", default="fetch-push", choices=TASKS)
    ap.add_argument("--predict", metavar="X,...", help="thresholds to predict for, without runs")
    ap.add_argument("runs", nargs="*", metavar="RUN_DIR", help="folders named ER_paper_<X>-s<seed>")
    a = ap.parse_args()
    air = a.task == "fetch-pick-and-place"
    if a.predict is not None:
        try:
            xs = [float(x) for x in a.predict.split(",")]
        except ValueError:
            sys.exit(f"ranker-share: --predict {a.predict}: expected thresholds like 0.2,0.3")
        print("| task | X | predicted keep share P(d(obj0, g) < X) |")
        print("|---|---:|---:|")
        for x, v in zip(xs, predicted(xs, a.samples, air)):
            print(f"| {a.task} | {x:g} | {v:.3f} |")
        return
    if not a.runs:
        sys.exit("ranker-share: give RUN_DIR... or --predict X,...")
    runs = []
    for r in a.runs:
        m = re.search(r"ER_paper_([0-9.]+)-s\d+/?$", r)
        if not m:
            sys.exit(f"ranker-share: {r}: expected a run folder named ER_paper_<X>-s<seed>")
        task = None
        try:
            with open(f"{r}/config.toml", "rb") as f:
                task = tomllib.load(f).get("task")
        except OSError:
            pass  # a folder without its config: --task says which task it is
        except tomllib.TOMLDecodeError as e:
            sys.exit(f"ranker-share: {r}/config.toml: {e}")
        if task is not None and task != a.task:
            sys.exit(f"ranker-share: {r}/config.toml: task {task}, but --task {a.task}")
        runs.append((r, float(m.group(1))))
    thresholds = sorted({t for _, t in runs})
    p = dict(zip(thresholds, predicted(thresholds, a.samples, air)))
    print(f"| run | X | predicted keep share P(d(obj0, g) < X) | measured, epochs 0-{a.epochs - 1} |")
    print("|---|---:|---:|---|")
    for r, t in runs:
        s = measured(r, a.epochs)
        print(f"| {r.rstrip('/').split('/')[-1]} | {t} | {p[t]:.3f} | {' '.join(f'{x:.3f}' for x in s)} |")


if __name__ == "__main__":
    main()
