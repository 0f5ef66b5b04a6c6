//! The researcher-facing tools of `erher-learner`: `plot`, `summarize` and `calibrate` on small
//! hand-written run folders (values checked against hand-computed medians, areas and tests),
//! their error handling, and the reproduction grid `deploy/experiment.sh` on short FetchReach
//! grids (serial and distributed): its labels, flags, `--results` copy and resumability.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const HEADER: &str = "epoch,wall_secs,env_steps,episodes,updates,train_success,eval_success,eval_final_distance,\
eval_episodes,rank_proposed,rank_kept,threshold,critic_loss,actor_loss,mean_q,episodes_per_sec,updates_per_sec,\
policy_lag,buffer_transitions";

/// Writes a synthetic run folder: `metrics.csv` with one row per `(env_steps, eval_success)`
/// and a `summary.json` for the given threshold (`None` = plain HER).
fn write_run(dir: &Path, seed: u64, threshold: Option<f64>, points: &[(u64, f64)]) {
    std::fs::create_dir_all(dir).unwrap();
    let mut csv = format!("{HEADER}\n");
    for (i, (steps, s)) in points.iter().enumerate() {
        let thr = threshold.map(|t| t.to_string()).unwrap_or_default();
        csv.push_str(&format!(
            "{i},{}.000,{steps},{},{},0.1,{s},0.05,10,800,600,{thr},0.5,-1.0,-2.0,10.000,200.000,0,{steps}\n",
            i + 1,
            steps / 50,
            steps / 50 * 20
        ));
    }
    std::fs::write(dir.join("metrics.csv"), csv).unwrap();
    let last = points.last().unwrap();
    let summary = serde_json::json!({
        "task": "fetch-reach",
        "rule": if threshold.is_some() { "Paper" } else { "None" },
        "threshold": threshold,
        "seed": seed,
        "env_steps": last.0,
        "episodes": last.0 / 50,
        "updates": last.0 / 50 * 20,
        "wall_secs": 10.0,
        "final_eval_success": last.1,
        "best_eval_success": last.1,
        "steps_to_0_5": null,
        "steps_to_0_9": null,
        "stop_reason": "env-steps budget",
    });
    std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&summary).unwrap()).unwrap();
}

fn learner(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(erher_tests::learner_bin().unwrap()).args(args).output().unwrap()
}

fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
    s.as_ref()
}

/// Checks the PNG signature and the IHDR size.
fn check_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    assert_eq!((w, h), (1200, 640));
    assert!(bytes.len() > 5_000 && bytes.len() < 3_000_000, "{} bytes", bytes.len());
}

/// The cells of the rows of the markdown table under the heading `## {heading}` (header and
/// alignment rows left out).
fn md_table(md: &str, heading: &str) -> Vec<Vec<String>> {
    let start = md.find(&format!("## {heading}\n")).unwrap_or_else(|| panic!("no `## {heading}` in\n{md}"));
    md[start..]
        .lines()
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .skip(2)
        .map(|l| l.trim_matches('|').split(" | ").map(|c| c.trim().to_string()).collect())
        .collect()
}

/// One value of a `summary.csv`: the column `name` of the row whose group is `group`.
fn csv_value(csv: &str, group: &str, name: &str) -> String {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|c| *c == name).unwrap_or_else(|| panic!("no column {name}: {header:?}"));
    let row = lines.find(|l| l.split(',').next() == Some(group)).unwrap_or_else(|| panic!("no group {group}"));
    row.split(',').nth(col).unwrap().to_string()
}

/// Rows of an aggregated-curve CSV as (group, env_steps, mean, n_runs).
fn curve_rows(path: &Path) -> Vec<(String, u64, f64, usize)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("group,env_steps,mean,std,min,max,n_runs,median,q1,q3"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].to_string(), f[1].parse().unwrap(), f[2].parse().unwrap(), f[6].parse().unwrap())
        })
        .collect()
}

#[test]
fn plot_aggregates_two_runs_into_a_png_and_a_csv() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    write_run(&a, 0, Some(0.3), &[(1000, 0.2), (2000, 0.6), (3000, 1.0)]);
    write_run(&b, 1, Some(0.3), &[(1500, 0.4), (3000, 0.8), (4000, 0.7)]);
    let out = tmp.path().join("plots").join("curve.png");
    let o = learner(&[os("plot"), os("--out"), out.as_os_str(), a.as_os_str(), b.as_os_str()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    check_png(&out);
    let rows = curve_rows(&out.with_extension("csv"));
    // Step-wise hold: at 1000 only a has started; then (0.2+0.4)/2, (0.6+0.4)/2, (1.0+0.8)/2,
    // and a, ended at 3000, holds 1.0: (1.0+0.7)/2.
    let want = [(1000, 0.2, 1), (1500, 0.3, 2), (2000, 0.5, 2), (3000, 0.9, 2), (4000, 0.85, 2)];
    assert_eq!(rows.len(), want.len(), "{rows:?}");
    for (r, w) in rows.iter().zip(want) {
        assert_eq!(r.0, "ER_HER 0.3");
        assert_eq!((r.1, r.3), (w.0, w.2), "{r:?}");
        assert!((r.2 - w.1).abs() < 1e-9, "{r:?} vs {w:?}");
    }
    // The median and quartiles of two runs at 2000 (0.6 and 0.4): 0.5, 0.45, 0.55.
    let text = std::fs::read_to_string(out.with_extension("csv")).unwrap();
    let at_2000: Vec<f64> = text.lines().nth(3).unwrap().split(',').skip(7).map(|v| v.parse().unwrap()).collect();
    assert_eq!(at_2000.len(), 3, "{text}");
    for (got, want) in at_2000.iter().zip([0.5, 0.45, 0.55]) {
        assert!((got - want).abs() < 1e-9, "{text}");
    }
    // Explicit labels name the groups; the std band also works.
    let out2 = tmp.path().join("labelled.png");
    let o = learner(&[
        os("plot"),
        os("--out"),
        out2.as_os_str(),
        os("--band"),
        os("std"),
        os("--label"),
        os(&format!("first={}", a.display())),
        os("--label"),
        os(&format!("second={}", b.display())),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    check_png(&out2);
    let groups: Vec<String> = curve_rows(&out2.with_extension("csv")).into_iter().map(|r| r.0).collect();
    assert_eq!(groups, ["first", "first", "first", "second", "second", "second"]);
}

#[test]
fn plot_errors_name_the_file_and_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("x.png");
    let missing = tmp.path().join("no-such-run");
    let o = learner(&[os("plot"), os("--out"), out.as_os_str(), missing.as_os_str()]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains(&missing.display().to_string()) && e.trim().lines().count() == 1, "{e}");

    let bad = tmp.path().join("bad");
    write_run(&bad, 0, None, &[(1000, 0.2), (2000, 0.6)]);
    let csv = bad.join("metrics.csv");
    let mut text = std::fs::read_to_string(&csv).unwrap();
    text.push_str("2,3.0,3000,60\n");
    std::fs::write(&csv, text).unwrap();
    let o = learner(&[os("plot"), os("--out"), out.as_os_str(), bad.as_os_str()]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains(&format!("{}:4:", csv.display())) && e.trim().lines().count() == 1, "{e}");

    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = learner(&[os("plot"), os("--out"), out.as_os_str(), empty.as_os_str()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("metrics.csv"));
    assert!(!out.exists());
}

#[test]
fn summarize_reports_hand_computed_steps_successes_areas_and_the_comparison() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    let dirs = [runs.join("her-s0"), runs.join("her-s1"), runs.join("er-s0"), runs.join("er-s1")];
    write_run(&dirs[0], 0, None, &[(1000, 0.1), (2000, 0.5), (3000, 0.9), (4000, 0.8)]);
    write_run(&dirs[1], 1, None, &[(1000, 0.2), (2000, 0.4), (3000, 0.6), (4000, 0.6)]);
    write_run(&dirs[2], 0, Some(0.3), &[(1000, 0.5), (2000, 0.9), (3000, 1.0), (4000, 1.0)]);
    write_run(&dirs[3], 1, Some(0.3), &[(1000, 0.3), (2000, 0.7), (3000, 0.95), (4000, 0.9)]);
    let out = tmp.path().join("summary");
    let mut args = vec![os("summarize"), os("--out"), out.as_os_str(), os("--baseline"), os("HER")];
    // ER first on the command line: grouping still puts HER first.
    args.extend([dirs[2].as_os_str(), dirs[0].as_os_str(), dirs[3].as_os_str(), dirs[1].as_os_str()]);
    let o = learner(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    // No config.toml: the budget is the last evaluation, 4000 env steps.
    // HER: finals 0.8, 0.6 → 0.7 ± 0.1; ER_HER 0.3: finals 1.0, 0.9 → 0.95 ± 0.05.
    assert_eq!(
        md_table(&md, "Runs"),
        [["HER", "2", "0, 1", "4k", "0.700 ± 0.100"], ["ER_HER 0.3", "2", "0, 1", "4k", "0.950 ± 0.050"]],
        "{md}"
    );
    // HER to 0.5: first 2000, 3000; sustained (3 epochs) s0 from 2000, s1 never (0.6, 0.6 are two
    // epochs) → the median of {2000, ∞} is not by the budget. To 0.9: s0 first at 3000, s1
    // never; sustained neither. ER to 0.5: first 1000, 2000; sustained the same. To 0.9: first
    // 2000, 3000; sustained s0 from 2000 (0.9, 1.0, 1.0), s1 not (0.95, 0.9).
    assert_eq!(
        md_table(&md, "Env steps to an eval success level"),
        [
            ["HER", "2.5k [2k–3k] (2/2)", "not by budget (1/2)", "not by budget (1/2)", "not by budget (0/2)"],
            ["ER_HER 0.3", "1.5k [1k–2k] (2/2)", "1.5k [1k–2k] (2/2)", "2.5k [2k–3k] (2/2)", "not by budget (1/2)"]
        ],
        "{md}"
    );
    assert!(md.contains("never reached a level count as \"not by the budget\""), "{md}");
    // At 1000, 2000 and 4000 env steps (25 %, 50 %, 100 % of 4000).
    assert_eq!(
        md_table(&md, "Eval success at a share of the budget"),
        [
            ["HER", "0.15 [0.10–0.20]", "0.45 [0.40–0.50]", "0.70 [0.60–0.80]"],
            ["ER_HER 0.3", "0.40 [0.30–0.50]", "0.80 [0.70–0.90]", "0.95 [0.90–1.00]"]
        ],
        "{md}"
    );
    // AUC (success held between evaluations, 0 before the first, over 4000): HER
    // (0.1 + 0.5 + 0.9)/4 = 0.375 and (0.2 + 0.4 + 0.6)/4 = 0.3; ER (0.5 + 0.9 + 1.0)/4 = 0.6 and
    // (0.3 + 0.7 + 0.95)/4 = 0.4875. Δ mean = 0.54375 − 0.3375 = 0.20625. Every bootstrap mean of
    // ER is ≥ 0.4875 and of HER ≤ 0.375, and the extremes have probability 1/16 > 2.5 %: the
    // interval is [0.1125, 0.3]. Mann–Whitney, separated 2 vs 2: p = 2/C(4, 2) = 1/3, so the
    // verdict (the interval and p < 0.05) is "not separable": two seeds cannot separate.
    let auc = md_table(&md, "Area under the eval curve");
    assert_eq!(auc[0][..4], ["HER", "0.338", "0.338 [0.300–0.375]", "(baseline)"], "{md}");
    assert_eq!(auc[1][0], "ER_HER 0.3", "{md}");
    assert_eq!(auc[1][4..], ["0.333", "not separable at n=2/2 seeds"], "{md}");
    let csv = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    let num = |g: &str, c: &str| csv_value(&csv, g, c).parse::<f64>().unwrap();
    let near = |a: f64, b: f64| (a - b).abs() < 1e-9;
    assert!(near(num("HER", "final_mean"), 0.7) && near(num("HER", "final_std"), 0.1));
    assert!(near(num("ER_HER 0.3", "final_mean"), 0.95) && near(num("ER_HER 0.3", "final_std"), 0.05));
    assert_eq!((num("HER", "steps_to_0_9_mean"), csv_value(&csv, "HER", "reached_0_9")), (3000.0, "1".into()));
    assert_eq!((num("ER_HER 0.3", "steps_to_0_9_mean"), num("ER_HER 0.3", "reached_0_9")), (2500.0, 2.0));
    assert_eq!((num("HER", "first_0_9_median"), num("HER", "first_0_9_min")), (f64::INFINITY, 3000.0));
    assert_eq!(csv_value(&csv, "HER", "first_0_9_max"), "inf");
    assert_eq!((num("ER_HER 0.3", "first_0_9_median"), num("ER_HER 0.3", "sustained_0_9_min")), (2500.0, 2000.0));
    assert!(near(num("HER", "success_at_50_median"), 0.45) && num("HER", "success_at_50_n") == 2.0);
    assert!(near(num("ER_HER 0.3", "success_at_100_min"), 0.9));
    assert!(near(num("HER", "auc_mean"), 0.3375) && near(num("ER_HER 0.3", "auc_median"), 0.54375));
    assert_eq!(
        (csv_value(&csv, "HER", "baseline"), csv_value(&csv, "ER_HER 0.3", "baseline")),
        ("".into(), "HER".into())
    );
    assert!(near(num("ER_HER 0.3", "auc_diff_mean"), 0.20625));
    assert!(near(num("ER_HER 0.3", "auc_diff_ci_low"), 0.1125) && near(num("ER_HER 0.3", "auc_diff_ci_high"), 0.3));
    assert!(near(num("ER_HER 0.3", "mann_whitney_p"), 1.0 / 3.0) && num("ER_HER 0.3", "mann_whitney_u") == 4.0);
    assert_eq!(csv_value(&csv, "ER_HER 0.3", "verdict"), "not separable at n=2/2 seeds");
    // write_run's rows propose 800 relabels and keep 600.
    assert!(near(num("HER", "kept_share_median"), 0.75));
    assert_eq!(md_table(&md, "Ranker")[1], ["ER_HER 0.3", "0.750 [0.750–0.750]"], "{md}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("| ER_HER 0.3 | 2 | 0, 1 |") && stdout.contains("not separable at n=2/2 seeds"),
        "{stdout}"
    );
    check_png(&out.join("comparison.png"));
    assert!(out.join("comparison.csv").is_file());

    // A baseline that is no group: exit 2, naming it and the groups.
    let mut args = vec![os("summarize"), os("--out"), out.as_os_str(), os("--baseline"), os("NOPE")];
    args.extend(dirs.iter().map(|d| d.as_os_str()));
    let o = learner(&args);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--baseline NOPE") && e.contains("HER, ER_HER 0.3"), "{e}");
}

#[test]
fn race_report_gives_hand_computed_times_medians_and_ratios() {
    let tmp = tempfile::tempdir().unwrap();
    let d = |n: &str| tmp.path().join(n);
    // Wall seconds are the epoch numbers + 1 (write_run); the target is 0.9.
    // fast s0: first 0.9 at epoch 1 (2000 steps, 2 s), sustained from there (0.95, 1.0, 1.0).
    write_run(&d("fast-s0"), 0, Some(0.3), &[(1000, 0.5), (2000, 0.95), (3000, 1.0), (4000, 1.0)]);
    // fast s1: first at epoch 3 (4000 steps, 4 s), not sustained. Medians: 3 s, 3000 steps.
    write_run(&d("fast-s1"), 1, Some(0.3), &[(1000, 0.2), (2000, 0.6), (3000, 0.7), (4000, 0.9)]);
    // slow s0: first at 4000 steps; slow s1 never (0.8 at best): no median.
    write_run(&d("slow-s0"), 0, None, &[(1000, 0.1), (2000, 0.5), (3000, 0.7), (4000, 0.92)]);
    write_run(&d("slow-s1"), 1, None, &[(1000, 0.1), (2000, 0.5), (3000, 0.8), (4000, 0.8)]);
    let label =
        |name: &str| format!("{name}={},{}", d(&format!("{name}-s0")).display(), d(&format!("{name}-s1")).display());
    let (fast, slow) = (label("fast"), label("slow"));
    let o =
        learner(&[os("race-report"), os("--target"), os("0.9"), os("--label"), os(&fast), os("--label"), os(&slow)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "fast (target 0.9):", "{text}");
    assert!(lines[1].starts_with("  seed   0: first 2 s, 2000 env steps; sustained 2 s, 2000 env steps;"), "{text}");
    assert!(lines[2].starts_with("  seed   1: first 4 s, 4000 env steps; sustained –;"), "{text}");
    assert_eq!(lines[3], "  median over 2 seed(s): 3 s, 3000 env steps", "{text}");
    assert_eq!(lines[4], "slow (target 0.9):", "{text}");
    assert!(lines[5].starts_with("  seed   0: first 4 s, 4000 env steps; sustained –;"), "{text}");
    assert!(
        lines[6].starts_with("  seed   1: first not reached by 4000 env steps (4 s, best eval 0.8); sustained –;"),
        "{text}"
    );
    assert_eq!(lines[7], "  median over 2 seed(s): – (a seed did not reach the target)", "{text}");
    assert_eq!(
        &lines[8..],
        [
            "env steps fast / slow, same seeds:",
            "  seed 0: 0.50",
            "  seed 1: < 1.00 (slow did not reach the target by 4000 env steps)"
        ],
        "{text}"
    );
    let o = learner(&[os("race-report"), os("--target"), os("1.5"), d("fast-s0").as_os_str()]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn calibrate_fetch_reach_gives_a_plausible_distance_range() {
    let o = learner(&[os("calibrate"), os("--task"), os("fetch-reach"), os("--episodes"), os("20"), os("--json")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let f = |p: &str| v.pointer(p).and_then(serde_json::Value::as_f64).unwrap();
    let (min, p50, max) = (f("/min"), f("/quantiles/p50"), f("/max"));
    assert_eq!(v["proposals"].as_u64(), Some(20 * 50 * 4));
    assert!(min >= 0.0 && min <= p50 && p50 <= max && max < 2.0, "{v}");
    assert!(f("/quantiles/p5") <= f("/quantiles/p95") && f("/quantiles/p99") <= max);
    assert_eq!(f("/paper_convention_range/0"), -f("/max"));
    assert_eq!(v.pointer("/paper/best").and_then(serde_json::Value::as_f64), Some(0.3));
    let kept = f("/suggested/0/kept");
    assert!((0.9..=1.0).contains(&kept), "{v}");

    let o = learner(&[os("calibrate"), os("--task"), os("fetch-reach"), os("--episodes"), os("3")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("paper convention") && text.contains("p95") && text.contains("[-0.43, 0]"), "{text}");
    let o = learner(&[os("calibrate"), os("--task"), os("fetch-reach"), os("--episodes"), os("0")]);
    assert_eq!(o.status.code(), Some(2));
}

fn experiment(args: &[&str], out: Option<&Path>) -> Output {
    let root = erher_tests::workspace_root();
    let mut cmd = Command::new("bash");
    cmd.arg(root.join("deploy/experiment.sh")).args(args);
    if let Some(o) = out {
        cmd.arg("--out").arg(o);
    }
    // Build into (and run from) the test's own target directory: the binary is already there.
    if let Some(target) = erher_tests::profile_dir().and_then(|p| p.parent().map(PathBuf::from)) {
        cmd.env("CARGO_TARGET_DIR", target);
    }
    cmd.output().unwrap()
}

#[test]
fn experiment_rejects_bad_flags_with_exit_2() {
    for (args, needle) in [
        (&["--task", "fetch-reach", "--seeds", "0", "--thresholds", "none"][..], "--seeds"),
        (&["--task", "fetch-reach", "--seeds", "2", "--thresholds", "none,-0.3"][..], "-0.3"),
        (&["--task", "fetch-reach", "--seeds", "2", "--thresholds", "0.3", "--mode", "mpi"][..], "--mode"),
        (&["--task", "fetch-foo", "--seeds", "2", "--thresholds", "0.3"][..], "fetch-foo"),
        (&["--seeds", "2", "--thresholds", "0.3", "--bogus"][..], "--bogus"),
        (&["--task", "fetch-reach", "--seeds", "2", "--cells", "paper:-0.3"][..], "paper:-0.3"),
        (&["--task", "fetch-reach", "--seeds", "2", "--cells", "HER,none"][..], "listed twice"),
        (&["--task", "fetch-reach", "--seeds", "2", "--cells", "HER", "--jobs", "0"][..], "--jobs"),
        (&["--task", "fetch-reach", "--seeds", "2", "--cells", "HER", "--status"][..], "--out"),
        (
            &["--task", "fetch-reach", "--seeds", "2", "--cells", "HER", "--slots", "/tmp/s:0"][..],
            "--slots /tmp/s:0: K must be 1..256",
        ),
        (
            &["--task", "fetch-reach", "--seeds", "2", "--cells", "HER", "--slots", "/tmp/s:two"][..],
            "--slots /tmp/s:two: K must be a whole number",
        ),
    ] {
        let o = experiment(args, None);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}

/// `--status` reads a grid's folders and runs nothing: a run finished in the runs folder or only
/// in the results (a replaced machine) is done, one with rows but a signal stop is in progress
/// from its newest checkpoint's row (by its update count), with its newest epoch's pace, one
/// without a folder is not started; the env steps left are the budget minus where each run
/// resumes, and the time they take at that pace.
#[test]
fn experiment_status_reports_each_run_and_the_env_steps_left_without_running_anything() {
    let tmp = tempfile::tempdir().unwrap();
    let (out, results) = (tmp.path().join("grid"), tmp.path().join("results"));
    let summary = |dir: &Path, stop: &str, steps: u64, fin: f64| {
        std::fs::create_dir_all(dir).unwrap();
        let s = format!(
            "{{\n  \"env_steps\": {steps},\n  \"final_eval_success\": {fin},\n  \"stop_reason\": \"{stop}\"\n}}\n"
        );
        std::fs::write(dir.join("summary.json"), s).unwrap();
    };
    summary(&out.join("HER-s0"), "env-steps-budget", 3000, 0.7);
    summary(&results.join("ER_paper_0.3-s0"), "env-steps-budget", 3000, 0.9);
    let running = out.join("HER-s1");
    summary(&running, "signal", 1500, 0.4);
    std::fs::write(
        running.join("metrics.csv"),
        "epoch,wall_secs,env_steps,episodes,updates,train_success,eval_success\n\
         0,1.0,500,10,40,0.1,0.2\n1,2.0,1000,20,80,0.2,0.4\n2,3.0,1500,30,120,0.3,\n",
    )
    .unwrap();
    std::fs::create_dir_all(running.join("checkpoint")).unwrap();
    for u in [40, 80] {
        std::fs::write(running.join("checkpoint").join(format!("ckpt-{u:012}.erher")), b"").unwrap();
    }
    let before = (listing(&out), listing(&results), listing(&running));
    let args = ["--task", "fetch-reach", "--seeds", "2", "--cells", "HER,paper:0.3", "--budget", "3000"];
    let results_arg = results.to_str().unwrap();
    let o = experiment(&[&args[..], &["--results", results_arg, "--status"]].concat(), Some(&out));
    let (so, se) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "stdout:\n{so}\nstderr:\n{se}");
    let line = |name: &str| {
        so.lines().find(|l| l.split_whitespace().next() == Some(name)).unwrap_or_else(|| panic!("no {name}: {so}"))
    };
    let words = |l: &str| l.split_whitespace().skip(1).collect::<Vec<_>>().join(" ");
    assert_eq!(
        words(line("HER-s0")),
        format!("done 3000 env steps, final eval 0.7 ({})", out.join("HER-s0").display())
    );
    assert_eq!(
        words(line("ER_paper_0.3-s0")),
        format!("done 3000 env steps, final eval 0.9 ({})", results.join("ER_paper_0.3-s0").display())
    );
    // The newest row (epoch 2, not evaluated) and the last evaluation (0.4); the newest
    // checkpoint is 80 updates, epoch 1's row.
    assert_eq!(
        words(line("HER-s1")),
        "in progress epoch 2, 1500 env steps (500 in the last epoch's 1 s), last eval 0.4; resumes from 1000 env steps"
    );
    assert_eq!(words(line("ER_paper_0.3-s1")), "not started");
    // 5,000 env steps left at HER-s1's newest pace, 500 env steps in 1 s: 10 s, shown as a minute.
    assert!(
        so.contains(
            "4 runs: 2 done, 1 in progress, 1 not started; 5000 env steps left, \
             ~1 min of one run at a time at the last epochs' 500 env steps/s per run"
        ),
        "{so}"
    );
    // Seed-major order, as the grid runs them.
    let order: Vec<&str> =
        so.lines().filter(|l| l.starts_with("  ")).filter_map(|l| l.split_whitespace().next()).collect();
    assert_eq!(order, ["HER-s0", "ER_paper_0.3-s0", "HER-s1", "ER_paper_0.3-s1"]);
    assert_eq!((listing(&out), listing(&results), listing(&running)), before, "--status wrote something");
}

/// Files directly in `dir`, sorted (folders with a trailing `/`).
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            let name = e.file_name().to_string_lossy().into_owned();
            if e.file_type().unwrap().is_dir() { format!("{name}/") } else { name }
        })
        .collect();
    v.sort();
    v
}

fn mtime(p: &Path) -> std::time::SystemTime {
    std::fs::metadata(p).unwrap().modified().unwrap()
}

#[test]
fn experiment_runs_a_short_serial_grid_and_summarizes_it() {
    erher_tests::learner_bin().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let (out, results) = (tmp.path().join("grid"), tmp.path().join("results"));
    // The older spelling of the cells; serial is the default mode.
    let mut args = vec!["--task", "fetch-reach", "--seeds", "2", "--thresholds", "none,0.3", "--budget", "3000"];
    // What is tested is the grid around the runs, not their learning: 64-unit layers (~10× fewer
    // FLOPs per update than the default 256).
    args.extend(["--set", "ddpg.hidden=64"]);
    let results_arg = results.to_str().unwrap();
    args.extend(["--results", results_arg]);
    if erher_tests::debug_build() {
        args.push("--debug");
    }
    let o = experiment(&args, Some(&out));
    let (so, se) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "stdout:\n{so}\nstderr:\n{se}");
    let names = ["HER-s0", "HER-s1", "ER_paper_0.3-s0", "ER_paper_0.3-s1"];
    for name in names {
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(name).join("summary.json")).unwrap()).unwrap();
        assert!(s["env_steps"].as_u64().unwrap() >= 3000, "{name}: {s}");
    }
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    let rows = md_table(&md, "Runs");
    assert_eq!(rows.len(), 2, "{md}");
    // The budget comes from the runs' config.toml (--budget 3000).
    assert_eq!(rows[0][..4], ["HER", "2", "0, 1", "3k"], "{md}");
    assert_eq!(rows[1][..4], ["ER_paper_0.3", "2", "0, 1", "3k"], "{md}");
    // Compared with HER (the grid passes --baseline HER).
    let auc = md_table(&md, "Area under the eval curve");
    assert_eq!(auc[0][3], "(baseline)", "{md}");
    assert!(
        auc[1][5] == "better than HER" || auc[1][5] == "worse than HER" || auc[1][5] == "not separable at n=2/2 seeds"
    );
    check_png(&out.join("comparison.png"));
    assert!(so.contains("summary.md") && so.contains("comparison.png"), "{so}");
    // The best run of each cell is rendered (or the attempt logged) without --no-render.
    assert!(out.join("HER-best.gif").exists() || out.join("HER-best.gif.log").exists(), "{:?}", listing(&out));

    // --results: exactly each run's config.toml, metrics.csv and summary.json, and the summary.
    let mut want: Vec<String> = names.iter().map(|n| format!("{n}/")).collect();
    want.extend(["comparison.csv", "comparison.png", "summary.csv", "summary.md"].map(String::from));
    want.sort();
    assert_eq!(listing(&results), want);
    for name in names {
        assert_eq!(listing(&results.join(name)), ["config.toml", "metrics.csv", "summary.json"], "{name}");
        for f in ["config.toml", "metrics.csv", "summary.json"] {
            assert_eq!(
                std::fs::read(results.join(name).join(f)).unwrap(),
                std::fs::read(out.join(name).join(f)).unwrap(),
                "{name}/{f}"
            );
        }
    }
    let rmd = std::fs::read_to_string(results.join("summary.md")).unwrap();
    assert_eq!(md_table(&rmd, "Runs").len(), 2, "{rmd}");
    check_png(&results.join("comparison.png"));

    // The same command again: every run is finished, none runs again.
    let before: Vec<_> = names
        .iter()
        .map(|n| {
            let log = out.join(format!("{n}.out"));
            (std::fs::read(&log).unwrap(), mtime(&log), mtime(&out.join(n).join("summary.json")))
        })
        .collect();
    let o = experiment(&args, Some(&out));
    let (so, se) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "stdout:\n{so}\nstderr:\n{se}");
    assert!(se.contains("4 runs, 4 already done, 0 to run"), "{se}");
    for (n, (text, log_time, summary_time)) in names.iter().zip(before) {
        let log = out.join(format!("{n}.out"));
        assert_eq!(std::fs::read(&log).unwrap(), text, "{n}.out was rewritten");
        assert_eq!(mtime(&log), log_time, "{n}.out was touched");
        assert_eq!(mtime(&out.join(n).join("summary.json")), summary_time, "{n} ran again");
    }
    assert_eq!(md_table(&std::fs::read_to_string(out.join("summary.md")).unwrap(), "Runs").len(), 2);

    // The runs folder lost (a replaced machine), --results kept in git: nothing runs again.
    let kept: Vec<_> = names.iter().map(|n| std::fs::read(results.join(n).join("metrics.csv")).unwrap()).collect();
    std::fs::remove_dir_all(&out).unwrap();
    let o = experiment(&args, Some(&out));
    let (so, se) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "stdout:\n{so}\nstderr:\n{se}");
    assert!(se.contains("4 runs, 4 already done, 0 to run"), "{se}");
    for (n, csv) in names.iter().zip(kept) {
        assert!(!out.join(n).exists() && !out.join(format!("{n}.out")).exists(), "{n} ran again");
        assert_eq!(std::fs::read(results.join(n).join("metrics.csv")).unwrap(), csv, "{n}: results rewritten");
    }
}

/// `--slots DIR:1`: two grids share one slot. Grid A (two runs, one at a time) starts first;
/// grid B (one run) starts once A's first run is under way, so B must wait, and it waits before
/// A asks for its second slot: first come, first served, B's run comes between A's two. No two
/// runs overlap (each starts, its config.toml, after the one before it ended, its summary.json).
/// Without the slots A and B would run at once; without the waiters A would take its second slot
/// the moment its first run ended.
#[test]
fn two_grids_sharing_one_slot_run_one_at_a_time_first_come_first_served() {
    let (learner, _) = erher_tests::runtime_bins().unwrap();
    let bin = learner.parent().unwrap().to_path_buf();
    let tmp = tempfile::tempdir().unwrap();
    let slots = format!("{}:1", tmp.path().join("slots").display());
    let spawn = |cells: &str, out: &Path, budget: &str| {
        let root = erher_tests::workspace_root();
        let mut cmd = Command::new("bash");
        cmd.arg(root.join("deploy/experiment.sh"))
            .args(["--task", "fetch-reach", "--seeds", "1", "--cells", cells, "--budget", budget, "--no-render"])
            .args(["--set", "ddpg.hidden=64", "--jobs", "1", "--slots", &slots])
            .arg("--bin")
            .arg(&bin)
            .arg("--out")
            .arg(out)
            .env("ERHER_SLOT_POLL_SECS", "0.5")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        cmd.spawn().unwrap()
    };
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    // A's first run long enough (3,000 env steps) for B to start and wait while it runs.
    let ga = spawn("HER,paper:0.3", &a, "3000");
    let t0 = std::time::Instant::now();
    while !a.join("HER-s0/config.toml").exists() {
        assert!(t0.elapsed() < std::time::Duration::from_secs(120), "grid A's first run never started");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let gb = spawn("HER", &b, "1000");
    let (oa, ob) = (ga.wait_with_output().unwrap(), gb.wait_with_output().unwrap());
    let (la, lb) = (String::from_utf8_lossy(&oa.stderr).into_owned(), String::from_utf8_lossy(&ob.stderr).into_owned());
    let logs = format!("A:\n{la}\nB:\n{lb}");
    assert!(oa.status.success() && ob.status.success(), "{logs}");
    assert!(lb.contains("waiting for a free slot") && lb.contains("(slots: 1, per run: 1)"), "{logs}");
    let mut spans: Vec<(std::time::SystemTime, std::time::SystemTime, String)> =
        [a.join("HER-s0"), a.join("ER_paper_0.3-s0"), b.join("HER-s0")]
            .iter()
            .map(|d| (mtime(&d.join("config.toml")), mtime(&d.join("summary.json")), d.display().to_string()))
            .collect();
    spans.sort();
    for w in spans.windows(2) {
        assert!(w[1].0 >= w[0].1, "{} started before {} ended:\n{logs}", w[1].2, w[0].2);
    }
    let order: Vec<&str> = spans.iter().map(|s| s.2.as_str()).collect();
    let want = [a.join("HER-s0"), b.join("HER-s0"), a.join("ER_paper_0.3-s0")].map(|p| p.display().to_string());
    assert_eq!(order, want, "{logs}");
    assert!(
        !tmp.path().join("slots").read_dir().unwrap().any(|e| e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with("wait-")),
        "a waiter file was left"
    );
}

/// A waiter file is a live grid only while its PID is the same process: a file left by a grid
/// that died uncleanly, its PID since taken by another process (a `sleep` here), holds another
/// start time, so a grid sharing the slot ignores it, removes it and runs. A file with the
/// `sleep`'s true stamp counts as an earlier waiter: the grid registers and waits (its own
/// `wait-<pid>` appears) until that process ends, then runs. Without the stamp (a bare `kill -0`)
/// the first grid would wait for the `sleep` too.
#[test]
fn a_waiter_file_whose_pid_was_reused_does_not_hold_a_slot() {
    use std::time::{Duration, Instant};
    let (learner, _) = erher_tests::runtime_bins().unwrap();
    let bin = learner.parent().unwrap().to_path_buf();
    let tmp = tempfile::tempdir().unwrap();
    let slot_dir = tmp.path().join("slots");
    std::fs::create_dir(&slot_dir).unwrap();
    let stamp = |pid: u32| {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
        let rest = &stat[stat.rfind(") ").unwrap() + 2..];
        let boot = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").unwrap();
        format!("{} {}\n", boot.trim(), rest.split(' ').nth(19).unwrap())
    };
    // Every process of the test (the sleep, each grid's process group) is killed if it fails.
    let guard = erher_tests::ProcessGuard::new();
    let grid = |out: &Path| {
        let root = erher_tests::workspace_root();
        let mut cmd = Command::new("bash");
        cmd.arg(root.join("deploy/experiment.sh"))
            .args(["--task", "fetch-reach", "--seeds", "1", "--cells", "HER", "--budget", "1000", "--no-render"])
            .args(["--set", "ddpg.hidden=64", "--jobs", "1"])
            .arg("--slots")
            .arg(format!("{}:1", slot_dir.display()))
            .arg("--bin")
            .arg(&bin)
            .arg("--out")
            .arg(out)
            .env("ERHER_SLOT_POLL_SECS", "0.2")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped());
        guard.spawn("grid", &mut cmd, true).unwrap()
    };
    let finish = |pid: u32, what: &str| {
        let status = guard
            .wait(pid, Duration::from_secs(150), &|| false)
            .unwrap_or_else(|| panic!("{what}: the grid never finished (waiting for a waiter that is gone?)"));
        let mut err = String::new();
        std::io::Read::read_to_string(&mut guard.take_stderr(pid).unwrap(), &mut err).unwrap();
        assert!(status.success(), "{what}:\n{err}");
        err
    };
    let other = guard.spawn("sleep", Command::new("sleep").arg("300"), false).unwrap();
    let fake = slot_dir.join(format!("wait-{other}"));

    // A stale file: the PID is alive, its start time is not the file's.
    std::fs::write(&fake, stamp(other).replace(' ', " 1")).unwrap();
    let err = finish(grid(&tmp.path().join("a")), "stale waiter");
    assert!(!err.contains("waiting for a free slot"), "{err}");
    assert!(!fake.exists(), "the stale waiter file was kept");
    assert!(tmp.path().join("a/HER-s0/summary.json").exists(), "{err}");

    // The same PID with its true stamp: an earlier waiter, alive until the sleep ends.
    std::fs::write(&fake, stamp(other)).unwrap();
    let g = grid(&tmp.path().join("b"));
    let mine = slot_dir.join(format!("wait-{g}"));
    let t0 = Instant::now();
    while !mine.exists() {
        assert!(t0.elapsed() < Duration::from_secs(60), "the grid did not register as a waiter");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(1));
    assert!(!tmp.path().join("b/HER-s0/config.toml").exists(), "a run started before the earlier waiter went");
    assert!(guard.signal(other, libc::SIGKILL), "the sleep ended early");
    assert!(guard.wait(other, Duration::from_secs(10), &|| false).is_some(), "the sleep was not reaped");
    let err = finish(g, "live waiter");
    assert!(err.contains("waiting for a free slot"), "{err}");
    assert!(tmp.path().join("b/HER-s0/summary.json").exists(), "{err}");
    assert!(!fake.exists() && !mine.exists(), "a waiter file was left");
}

/// On a terminal (a pseudo-terminal from `script`), `serial` draws the live progress line: steps
/// against the budget and the latest epoch's success rates and rates. The log file gets the
/// same tracing lines without the bar.
#[test]
fn serial_on_a_terminal_shows_a_live_progress_line() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let learner = erher_tests::learner_bin().unwrap();
    let cmd = format!("{} serial --env-steps 1000 --threads 1 --run-dir {}", learner.display(), run.display());
    let out = Command::new("script")
        .args(["-qec", &cmd, "/dev/null"])
        .env("TERM", "xterm")
        .stdin(std::process::Stdio::null())
        .output()
        .expect("run script (util-linux)");
    let term = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{term}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(term.contains("/1,000 steps, eta"), "no progress bar on the terminal:\n{term}");
    assert!(term.contains("epoch 0 · eval ") && term.contains("upd/s"), "no status line:\n{term}");
    let log = std::fs::read_to_string(run.join("learner.log")).unwrap();
    assert!(log.contains("epoch=0") && !log.contains("steps, eta"), "{log}");
}

/// The distributed mode: every run goes through `deploy/launch.sh` (a learner and one actor over
/// iceoryx2) with the grid's own copy of the binaries, and the summary covers both cells.
#[test]
fn experiment_runs_a_short_distributed_grid() {
    erher_tests::runtime_bins().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("grid");
    let mut args = vec!["--task", "fetch-reach", "--seeds", "1", "--cells", "HER,paper:0.3", "--budget", "2000"];
    args.extend(["--mode", "distributed", "--actors", "1", "--jobs", "1", "--no-render", "--set", "ddpg.hidden=64"]);
    if erher_tests::debug_build() {
        args.push("--debug");
    }
    let o = experiment(&args, Some(&out));
    let (so, se) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "stdout:\n{so}\nstderr:\n{se}");
    for name in ["HER-s0", "ER_paper_0.3-s0"] {
        let run = out.join(name);
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
        assert!(s["env_steps"].as_u64().unwrap() >= 2000, "{name}: {s}");
        // Distributed: the learner's transport report and one actor's log are in the run folder.
        let t: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("transport.json")).unwrap()).unwrap();
        assert!(t["accepted"].as_u64().unwrap() >= 40 && t["rejected"] == 0, "{name}: {t}");
        assert!(run.join("actor-0.log").exists(), "{name}");
        // launch.sh ran the grid's own copy of the binaries (its --bin), not a fresh build.
        let log = std::fs::read_to_string(out.join(format!("{name}.out"))).unwrap();
        // The path as experiment.sh writes it (`cd` + `pwd`: logical, symlinks kept).
        let bin = out.join(".bin");
        assert!(log.contains(&format!("the binaries in {} (--bin", bin.display())), "{name}: {log}");
    }
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    let rows = md_table(&md, "Runs");
    assert!(rows.len() == 2 && rows[0][..3] == ["HER", "1", "0"] && rows[1][..3] == ["ER_paper_0.3", "1", "0"], "{md}");
    // One seed per cell: no interval.
    assert_eq!(md_table(&md, "Area under the eval curve")[1][5], "one seed: no interval", "{md}");
    check_png(&out.join("comparison.png"));
    // --no-render: no GIF.
    assert!(!listing(&out).iter().any(|f| f.ends_with(".gif")), "{:?}", listing(&out));
}

/// SIGTERM to a running grid (a closed terminal, a stopped session): it exits 130 once its runs
/// have written a final checkpoint, leaving no learner behind, and the same command again resumes
/// the unfinished run from its newest checkpoint and finishes it with one row per epoch.
#[test]
fn a_grid_stopped_by_sigterm_resumes_its_run_from_the_newest_checkpoint() {
    erher_tests::learner_bin().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("grid");
    // No `solved` stop (configs/fetch-reach.toml has one): the run must still be going when the
    // signal comes. 64-unit layers: the grid around the run is tested, not its learning.
    let config = tmp.path().join("reach.toml");
    std::fs::write(&config, "task = \"fetch-reach\"\n[train]\ncycles_per_epoch = 10\n[ddpg]\nhidden = 64\n").unwrap();
    let mut args = vec!["--config", config.to_str().unwrap(), "--seeds", "1", "--cells", "HER", "--budget", "15000"];
    args.extend(["--jobs", "1", "--lanes", "1", "--no-render", "--checkpoint-minutes", "0.01"]);
    if erher_tests::debug_build() {
        args.push("--debug");
    }
    let root = erher_tests::workspace_root();
    let mut cmd = Command::new("bash");
    cmd.arg(root.join("deploy/experiment.sh")).args(&args).arg("--out").arg(&out);
    if let Some(target) = erher_tests::profile_dir().and_then(|p| p.parent().map(PathBuf::from)) {
        cmd.env("CARGO_TARGET_DIR", target);
    }
    let child = cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let run = out.join("HER-s0");
    let t0 = std::time::Instant::now();
    while !std::fs::read_dir(run.join("checkpoint"))
        .map(|d| d.flatten().any(|e| e.file_name().to_string_lossy().ends_with(".erher")))
        .unwrap_or(false)
    {
        assert!(t0.elapsed() < std::time::Duration::from_secs(120), "no checkpoint in 120 s");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert!(erher_tests::send_signal(child.id() as i32, libc::SIGTERM));
    let o = child.wait_with_output().unwrap();
    let se = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{se}");
    assert!(se.contains("stopping (signal)") && se.contains("HER-s0: stopped; its newest checkpoint is kept"), "{se}");
    assert!(!se.contains("unbound variable"), "{se}");
    let run_s = run.to_str().unwrap();
    assert!(erher_tests::processes_with(run_s).is_empty(), "left behind: {:?}", erher_tests::processes_with(run_s));
    let stopped: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    let at_stop = stopped["env_steps"].as_u64().unwrap();
    assert!(at_stop < 15_000 && stopped["stop_reason"] == "signal", "{stopped}");

    let o = experiment(&args, Some(&out));
    let (so, se) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "stdout:\n{so}\nstderr:\n{se}");
    assert!(se.contains("HER-s0: resuming from its newest checkpoint"), "{se}");
    let done: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert!(done["env_steps"].as_u64().unwrap() >= 15_000, "{done}");
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let epochs: Vec<u64> = metrics.lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect();
    assert_eq!(epochs, (0..epochs.len() as u64).collect::<Vec<_>>(), "{metrics}");
    assert_eq!(epochs.len(), 15, "{metrics}");
}
