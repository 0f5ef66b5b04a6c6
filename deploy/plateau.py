#!/usr/bin/env python3
"""Where one run's evaluation curve plateaus, and the grid budget that follows from it.

The paper grid's HandReach budget comes from one HER seed (issue 24: "choose the budget from one
HER seed first, where it plateaus"). The rule, fixed before the pilot's data could inform it:

- level: the mean of the run's last T complete evaluations (default 10: 400,000 env steps at
  40,000 per epoch), the plateau's height;
- plateau: the first env steps at which the mean of W consecutive evaluations (default 5) comes
  within TOL (default 0.1) of that level;
- budget: the plateau's env steps times MARGIN (default 1.5), rounded up to a multiple of ROUND
  (default 200,000), at most the run's own length. The margin leaves a cell as much slower than
  HER as FetchPush's slowest ranked cell was (first 0.9 at 800,000 env steps against HER's median
  560,000, 1.43x) time to reach the plateau within the budget.

The budget is the run's whole length, and the script says why, when the curve may still be
rising (the last T evaluations average more than RISE, default 0.15, above the T before them),
when the run has fewer than 2T evaluations (too short to tell), or when it never rose (level
below 0.05). Each evaluation is a share of 10 episodes (standard deviation up to 0.16), so the
level is a mean and the tolerance and RISE are about 1.5 and 2.3 standard errors: a first
version (level = the highest 5-evaluation mean, TOL 0.05; committed earlier the same day) gave
budgets from 1,000,000 to the 2,000,000 cap on simulated noisy curves that plateau at 0.7 at
600,000 (a review's simulation), this one 800,000-1,200,000 (5-95 %, 2,000 curves); the change
was made when the pilot had 3 evaluations (0, 0, 0.1), nothing to tune on.

    deploy/plateau.py [--window W] [--tail T] [--tol TOL] [--rise R] [--margin M] [--round R] RUN_DIR

Prints a few lines and, last, `budget=<env steps>` (the line deploy/paper-grid.sh reads).
Exits 2 naming the file on a missing or malformed metrics.csv.
"""
import argparse
import csv
import math
import sys


def curve(run_dir):
    path = f"{run_dir}/metrics.csv"
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        fail(f"{path}: {e}")
    points = []
    for i, r in enumerate(rows, start=2):
        if r.get("eval_complete", "true") != "true" or not r.get("eval_success"):
            continue
        try:
            steps, success = int(r["env_steps"]), float(r["eval_success"])
        except (KeyError, TypeError, ValueError):
            fail(f"{path}: line {i}: expected env_steps and eval_success numbers")
        if not (0.0 <= success <= 1.0) or steps <= 0:
            fail(f"{path}: line {i}: eval_success {success} or env_steps {steps} out of range")
        if points and steps <= points[-1][0]:
            fail(f"{path}: line {i}: env_steps {steps} do not increase")
        points.append((steps, success))
    if not points:
        fail(f"{path}: no complete evaluation")
    return points


def fail(msg):
    print(f"plateau: {msg}", file=sys.stderr)
    sys.exit(2)


def mean(xs):
    return sum(xs) / len(xs)


def plateau(points, window, tail, tol, rise, margin, rounding):
    """(level, plateau env steps, budget, why the budget is the run's length or None)."""
    last = points[-1][0]
    t = min(tail, len(points))
    level = mean([s for _, s in points[-t:]])
    w = min(window, len(points))
    smooth = [(points[i][0], mean([s for _, s in points[i - w + 1 : i + 1]])) for i in range(w - 1, len(points))]
    at = next(steps for steps, s in smooth if s >= level - tol - 1e-12)
    if len(points) < 2 * tail:
        return level, at, last, f"fewer than {2 * tail} evaluations: too short to tell"
    if level < 0.05:
        return level, at, last, "the curve never rose"
    if level - mean([s for _, s in points[-2 * tail : -tail]]) > rise:
        return level, at, last, f"the last {tail} evaluations average more than {rise} above the {tail} before: it may still be rising"
    return level, at, min(last, math.ceil(at * margin / rounding) * rounding), None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--window", type=int, default=5, help="evaluations per smoothing window")
    ap.add_argument("--tail", type=int, default=10, help="last evaluations whose mean is the level")
    ap.add_argument("--tol", type=float, default=0.1, help="how close to the level counts as reached")
    ap.add_argument("--rise", type=float, default=0.15, help="a tail this much above the one before: still rising")
    ap.add_argument("--margin", type=float, default=1.5, help="budget = plateau env steps x this")
    ap.add_argument("--round", type=int, default=200_000, help="budget rounded up to a multiple of this")
    ap.add_argument("run", metavar="RUN_DIR")
    a = ap.parse_args()
    ok = a.window >= 1 and a.tail >= 1 and 0 <= a.tol < 1 and 0 <= a.rise < 1 and 1 <= a.margin <= 100 and a.round >= 1
    if not ok:
        fail("--window and --tail must be >= 1, --tol and --rise in [0, 1), --margin in [1, 100], --round >= 1")
    points = curve(a.run)
    level, at, budget, whole = plateau(points, a.window, a.tail, a.tol, a.rise, a.margin, a.round)
    print(f"plateau: {a.run}: {len(points)} evaluations to {points[-1][0]} env steps")
    print(f"plateau: level {level:.3f} (the mean of the last {min(a.tail, len(points))} evaluations)")
    print(f"plateau: a {min(a.window, len(points))}-evaluation mean within {a.tol} of it from {at} env steps")
    if whole:
        print(f"plateau: {whole}; budget = the run's length")
    else:
        print(f"plateau: x {a.margin}, rounded up to {a.round}, at most the run's length")
    print(f"budget={budget}")


if __name__ == "__main__":
    main()
