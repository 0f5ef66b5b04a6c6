//! The transport benchmark (`bench_transport`) as a real process, with tiny counts: it exits 0, prints the three
//! tables with a row per task (and receiver mode / subscriber count), every figure a positive
//! number, and leaves none of its runs' files behind. Bad arguments exit 2.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Output};

const TASKS: [&str; 3] = ["fetch-reach", "fetch-push", "hand-reach"];

fn bench() -> Command {
    Command::new(erher_tests::bench_transport_bin().unwrap())
}

fn text(out: &Output) -> (String, String) {
    (String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
}

/// The rows of the section whose title line starts with `== {title}`: the lines after its column
/// header(s) that start with a task name, up to the next blank line.
fn section<'a>(stdout: &'a str, title: &str) -> Vec<Vec<&'a str>> {
    let start = stdout
        .lines()
        .position(|l| l.starts_with(&format!("== {title}")))
        .unwrap_or_else(|| panic!("no `== {title}` section in:\n{stdout}"));
    stdout
        .lines()
        .skip(start + 1)
        .take_while(|l| !l.trim().is_empty())
        .filter(|l| TASKS.iter().any(|t| l.starts_with(t)))
        .map(|l| l.split_whitespace().collect())
        .collect()
}

/// Parses `cells` as numbers, each finite and > 0.
fn positive(cells: &[&str], row: &[&str]) -> Vec<f64> {
    cells
        .iter()
        .map(|c| {
            let v: f64 = c.parse().unwrap_or_else(|_| panic!("`{c}` is not a number in row {row:?}"));
            assert!(v.is_finite() && v > 0.0, "`{c}` is not a positive figure in row {row:?}");
            v
        })
        .collect()
}

#[test]
fn tiny_benchmark_prints_every_row_with_positive_figures_and_cleans_up() {
    let out = bench()
        .args(["--episodes", "30", "--paced", "5", "--weights-rounds", "3", "--reps", "1", "--zenoh-episodes", "40"])
        .output()
        .unwrap();
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "exit {:?}\nstdout:\n{stdout}\nstderr:\n{stderr}", out.status);

    // Burst: task, f32/ep, KiB/ep, iox ep/s, uds ep/s, ratio.
    let burst = section(&stdout, "Burst throughput");
    assert_eq!(burst.iter().map(|r| r[0]).collect::<Vec<_>>(), TASKS, "{stdout}");
    for row in &burst {
        assert_eq!(row.len(), 6, "{row:?}");
        let v = positive(&row[1..], row);
        assert!((v[4] - v[2] / v[3]).abs() <= 0.01 + 0.01 * v[4], "ratio = iox / uds in {row:?}");
    }

    // Paced latency: task, receiver (2 words), iox p50/p99, uds p50/p99, ratio p50/p99.
    let paced = section(&stdout, "Paced latency");
    assert_eq!(paced.len(), 6, "{stdout}");
    for (i, row) in paced.iter().enumerate() {
        assert_eq!(row[0], TASKS[i / 2], "{row:?}");
        assert_eq!(row[1..3], ["iox", if i % 2 == 0 { "poll" } else { "wait" }], "{row:?}");
        assert_eq!(row.len(), 9, "{row:?}");
        let v = positive(&row[3..], row);
        assert!(v[0] <= v[1] && v[2] <= v[3], "p50 <= p99 in {row:?}");
    }
    assert!(stdout.contains("busy-polls"), "the output says the receiver busy-polls:\n{stdout}");

    // Weights: task, subs, n_params, MiB, iox us, uds us, ratio.
    let weights = section(&stdout, "Weights broadcast");
    assert_eq!(weights.len(), 9, "{stdout}");
    for (i, row) in weights.iter().enumerate() {
        assert_eq!(row[0], TASKS[i / 3], "{row:?}");
        assert_eq!(row[1], ["1", "2", "4"][i % 3], "{row:?}");
        assert_eq!(row.len(), 7, "{row:?}");
        positive(&row[1..], row);
    }

    // Remote actors: Zenoh in a second process (across a veth pair when root) against iceoryx2,
    // label then zenoh, iceoryx2, ratio (the delivery rows have no iceoryx2 figure).
    let start = stdout.lines().position(|l| l.starts_with("== Remote actors: Zenoh over ")).expect("zenoh section");
    let rows: Vec<&str> = stdout.lines().skip(start + 3).take_while(|l| !l.trim().is_empty()).collect();
    let labels = [
        "burst throughput",
        "paced latency p50",
        "paced latency p99",
        "weights publish cost",
        "weights publish → actor",
    ];
    for label in labels {
        let row =
            rows.iter().find(|l| l.starts_with(label)).unwrap_or_else(|| panic!("no `{label}` row in:\n{stdout}"));
        let cells: Vec<&str> = row.split_whitespace().filter(|c| c.parse::<f64>().is_ok()).collect();
        let figures: Vec<&str> =
            cells.iter().rev().take(if label.ends_with("actor") { 1 } else { 3 }).copied().collect();
        positive(&figures, &[row]);
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        assert!(stdout.contains("veth pair into network namespace erher-bench-"), "{stdout}");
        let ns = std::process::Command::new("ip").args(["netns", "list"]).output().unwrap();
        let pid = stdout.split("erher-bench-").nth(1).and_then(|r| r.split_whitespace().next()).unwrap_or("?");
        assert!(!String::from_utf8_lossy(&ns.stdout).contains(&format!("erher-bench-{pid}")), "netns removed");
    }

    // Every run id the binary used (`bench-<pid>-<k>`: with one repetition 3 burst, 6 paced and
    // 9 weights runs, then 1 Zenoh and 3 iceoryx2 runs of the remote section) is gone from /dev/shm
    // and the iceoryx2 root.
    let base = stdout
        .split_whitespace()
        .find_map(|w| w.strip_prefix("bench-").and_then(|r| r.strip_suffix("-*;")))
        .unwrap_or_else(|| panic!("no `run ids bench-<pid>-*` in:\n{stdout}"));
    for k in 0..(3 + 6 + 9 + 4) {
        let run_id = format!("bench-{base}-{k}");
        let left = erher_tests::run_files_left(&run_id);
        assert!(left.is_empty(), "files of {run_id} left behind: {left:?}");
    }
}

#[test]
fn bad_arguments_exit_2() {
    for args in [&["--episodes"][..], &["--paced", "0"], &["--bogus"]] {
        let out = bench().args(args).output().unwrap();
        let (stdout, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}\nstdout:\n{stdout}\nstderr:\n{stderr}");
        assert!(stderr.contains("error:") && stderr.contains(args[0]), "the error names the flag: {args:?}: {stderr}");
    }
}
