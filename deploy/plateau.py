#!/usr/bin/env python3
"""Where one run's evaluation curve plateaus, and the grid budget that follows from it.

The paper grid's HandReach budget comes from one HER seed (issue 24: "choose the budget from one
HER seed first, where it plateaus"). The rule, fixed before the pilot finished:

- smooth: the mean of each window of W consecutive complete evaluations (default 5: 200,000 env
  steps at 40,000 per epoch), placed at the window's last evaluation;
- level: the highest smoothed value over the run;
- plateau: the first env steps at which the smoothed curve comes within TOL (default 0.05) of
  that level;
- budget: the plateau's env steps times MARGIN (default 1.5), rounded up to a multiple of ROUND
  (default 200,000), at most the run's own length. The margin leaves a cell as much slower than
  HER as FetchPush's slowest ranked cell was (first 0.9 at 800,000 env steps against HER's median
  560,000, 1.43x) time to reach the plateau within the budget.

If the level is first reached in the run's last window, the curve may still be rising: the
budget is then the run's length, and the script says so.

    deploy/plateau.py [--window W] [--tol TOL] [--margin M] [--round R] RUN_DIR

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
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        fail(f"{path}: {e}")
    points = []
    for i, r in enumerate(rows, start=2):
        if r.get("eval_complete", "true") != "true" or not r.get("eval_success"):
            continue
        try:
            steps, success = int(r["env_steps"]), float(r["eval_success"])
        except (KeyError, ValueError):
            fail(f"{path}: line {i}: expected env_steps and eval_success numbers")
        if not (0.0 <= success <= 1.0) or steps <= 0:
            fail(f"{path}: line {i}: eval_success {success} or env_steps {steps} out of range")
        points.append((steps, success))
    if not points:
        fail(f"{path}: no complete evaluation")
    return points


def fail(msg):
    print(f"plateau: {msg}", file=sys.stderr)
    sys.exit(2)


def plateau(points, window, tol, margin, rounding):
    """(level, plateau env steps, budget, still rising) for a run's (env steps, success) points."""
    w = min(window, len(points))
    smooth = [
        (points[i][0], sum(s for _, s in points[i - w + 1 : i + 1]) / w) for i in range(w - 1, len(points))
    ]
    level = max(s for _, s in smooth)
    at = next(steps for steps, s in smooth if s >= level - tol - 1e-12)
    last = points[-1][0]
    rising = next(i for i, (_, s) in enumerate(smooth) if s == level) == len(smooth) - 1
    budget = last if rising else min(last, math.ceil(at * margin / rounding) * rounding)
    return level, at, budget, rising


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--window", type=int, default=5, help="evaluations per smoothing window")
    ap.add_argument("--tol", type=float, default=0.05, help="how close to the level counts as reached")
    ap.add_argument("--margin", type=float, default=1.5, help="budget = plateau env steps x this")
    ap.add_argument("--round", type=int, default=200_000, help="budget rounded up to a multiple of this")
    ap.add_argument("run", metavar="RUN_DIR")
    a = ap.parse_args()
    if a.window < 1 or not (0 <= a.tol < 1) or not (a.margin >= 1) or a.round < 1:
        fail("--window must be >= 1, --tol in [0, 1), --margin >= 1, --round >= 1")
    points = curve(a.run)
    level, at, budget, rising = plateau(points, a.window, a.tol, a.margin, a.round)
    print(f"plateau: {a.run}: {len(points)} evaluations to {points[-1][0]} env steps")
    print(f"plateau: level {level:.3f} (highest mean of {min(a.window, len(points))} evaluations in a row)")
    if rising:
        print("plateau: the level is reached only in the last window: the curve may still be rising; budget = the run's length")
    else:
        print(f"plateau: within {a.tol} of it from {at} env steps; x {a.margin}, rounded up to {a.round}")
    print(f"budget={budget}")


if __name__ == "__main__":
    main()
