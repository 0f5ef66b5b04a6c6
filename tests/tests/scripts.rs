//! The deploy scripts as a user meets them: two setups at once, a launch that loses its run folder
//! to another, a bad join folder for `actors.sh`, and Ctrl-C on `launch.sh` in a terminal (a pseudo-terminal from util-linux `script`, so the interrupt reaches the whole
//! foreground process group as a real Ctrl-C does).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Three `deploy/setup.sh` at once (as two launches and a test run would) all succeed, and the
/// `env.sh` they leave is whole, with no temporary file beside it (issue 25: a fixed temporary
/// name made concurrent setups fail at random).
#[test]
fn concurrent_setups_all_succeed_and_leave_one_whole_env_file() {
    let root = erher_tests::workspace_root();
    let children: Vec<_> = (0..3)
        .map(|_| {
            Command::new("bash")
                .arg(root.join("deploy/setup.sh"))
                .current_dir(&root)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        let o = c.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let deps = std::env::var_os("ERHER_DEPS").map_or_else(|| root.join(".deps"), std::path::PathBuf::from);
    let env = std::fs::read_to_string(deps.join("env.sh")).unwrap();
    for var in ["LIBTORCH=", "LD_LIBRARY_PATH=", "ERHER_ASSETS=", "ERHER_REFERENCE="] {
        assert_eq!(env.matches(var).count(), 1, "{var} once in env.sh:\n{env}");
    }
    let leftovers: Vec<_> = std::fs::read_dir(&deps)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("env.sh."))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// Ctrl-C on a terminal: launch.sh runs its whole shutdown (the learner's final checkpoint, the
/// results lines, the shared memory removed) instead of dying with the interrupted `sleep`.
#[test]
fn ctrl_c_on_a_terminal_shuts_launch_down_in_full() {
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let target = erher_tests::target_dir().expect("target dir");
    let debug = if erher_tests::debug_build() { " --debug" } else { "" };
    // `exec`: util-linux `script` runs the command under `$SHELL -c` (/bin/sh when SHELL is unset,
    // as under CI); a dash left in between also gets the SIGINT and exits 130 once launch.sh is
    // done, whatever launch.sh returned.
    let cmd = format!(
        "exec bash deploy/launch.sh{debug} --task fetch-reach --actors 1 --env-steps 1000000 --no-render --run-dir {}",
        run.display()
    );
    let mut child = Command::new("script")
        .args(["-qfec", &cmd, "/dev/null"])
        .current_dir(&root)
        .env("CARGO_TARGET_DIR", &target)
        .env("TERM", "xterm")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("util-linux script");
    let mut stdin = child.stdin.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let out = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(line.clone());
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    // Wait until the run trains (its first metrics row), then press Ctrl-C.
    let start = Instant::now();
    let mut run_id = None;
    while start.elapsed() < Duration::from_secs(300) {
        while let Ok(line) = rx.try_recv() {
            if let Some(rest) = line.split("launch: run ").nth(1)
                && let Some((id, _)) = rest.split_once(':')
            {
                run_id = Some(id.trim().to_string());
            }
        }
        if run_id.is_some() && std::fs::read_to_string(run.join("metrics.csv")).is_ok_and(|m| m.lines().count() >= 2) {
            break;
        }
        assert!(child.try_wait().unwrap().is_none(), "launch.sh ended before training");
        std::thread::sleep(Duration::from_millis(200));
    }
    let run_id = run_id.expect("launch announced its run id");
    stdin.write_all(b"\x03").unwrap();
    stdin.flush().unwrap();
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(120), "launch.sh did not stop within 120 s of Ctrl-C");
        std::thread::sleep(Duration::from_millis(100));
    };
    drop(stdin);
    let term = reader.join().unwrap();
    // The shutdown ran: the results lines are printed, the final checkpoint and summary written,
    // nothing of the run is left in shared memory, and no process of it lives on.
    // Not asserted: the trap's own line `launch: stopping (signal)`. In two full `deploy/test.sh`
    // runs of an earlier session bash printed no such line although the learner and the actor got
    // the SIGINT; that was before the `exec` above, with a shell between the pty and launch.sh,
    // the likely cause (not proven). The shutdown is what is held here.
    assert!(term.contains("launch: results in"), "the shutdown was skipped:\n{term}");
    let log = std::fs::read_to_string(run.join("learner.log")).unwrap_or_default();
    assert!(log.contains("checkpoint written"), "no final checkpoint:\n{log}");
    let summary = std::fs::read_to_string(run.join("summary.json")).unwrap();
    assert!(summary.contains("\"stop_reason\": \"signal\""), "{summary}");
    assert!(erher_tests::run_files_left(&run_id).is_empty(), "{:?}", erher_tests::run_files_left(&run_id));
    let alive = erher_tests::processes_with(&run.display().to_string());
    assert!(alive.is_empty(), "{alive:?}");
    // A stop by signal is not a failure of the run.
    assert!(status.success(), "exit {status:?}:\n{term}");
}

/// A join folder whose run id is not one (here a path that climbs out of `runs/`) is refused by
/// `actors.sh` with exit 2, naming the file and what is expected, before any folder is made from
/// it (issue 25: it made `runs/remote-<run id>/ledger` first).
#[test]
fn actors_sh_refuses_a_join_folder_with_a_bad_run_id_before_making_folders() {
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let join = tmp.path().join("join");
    std::fs::create_dir(&join).unwrap();
    for f in ["secret", "config.toml"] {
        std::fs::write(join.join(f), "x").unwrap();
    }
    let name = format!("../../{}-escaped", erher_tests::unique_run_id("bad"));
    std::fs::write(join.join("run-id"), &name).unwrap();
    let o = Command::new("bash")
        .arg(root.join("deploy/actors.sh"))
        .args(["--connect", "tcp/127.0.0.1:7447", "--join"])
        .arg(&join)
        .current_dir(&root)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("run-id") && err.contains("expected 1 to 32 ASCII letters"), "{err}");
    // `mkdir -p runs/remote-../../X/ledger` would have made `runs/remote-..` and `runs/X`.
    let escaped = root.join("runs").join(name.trim_start_matches("../../"));
    assert!(!escaped.exists(), "{}", escaped.display());
}

/// The loser of two launches on one `--run-dir`: the folder's lock and `config.toml` are another
/// learner's (the test holds the lock and writes `config.toml` the moment this launch's learner
/// exists, as a winning launch's learner would). launch.sh says its learner failed to start and
/// starts no actor there (issue 25: it started its actors in the winner's folder, logging into it).
#[test]
fn a_launch_that_loses_its_run_folder_starts_no_actor_there() {
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    std::fs::create_dir(&run).unwrap();
    let mut lock =
        std::fs::File::options().create(true).read(true).write(true).truncate(true).open(run.join(".lock")).unwrap();
    lock.try_lock().unwrap();
    writeln!(lock, "pid={}", std::process::id()).unwrap();
    let target = erher_tests::target_dir().expect("target dir");
    let mut cmd = Command::new("bash");
    cmd.arg("deploy/launch.sh");
    if erher_tests::debug_build() {
        cmd.arg("--debug");
    }
    let child = cmd
        .args(["--task", "fetch-reach", "--actors", "1", "--env-steps", "2000", "--no-render", "--run-dir"])
        .arg(&run)
        .current_dir(&root)
        .env("CARGO_TARGET_DIR", &target)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The winner's config.toml appears as soon as this launch's learner process exists.
    let needle = format!("--run-dir {}", run.display());
    let t = Instant::now();
    while !erher_tests::processes_with(&needle)
        .iter()
        .any(|(_, c)| c.contains("erher-learner") && c.contains(" train "))
    {
        assert!(t.elapsed() < Duration::from_secs(300), "launch.sh never started its learner");
        std::thread::sleep(Duration::from_millis(2));
    }
    std::fs::copy(root.join("configs/fetch-reach.toml"), run.join("config.toml")).unwrap();
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("launch: the learner failed to start") && err.contains("run folder"), "{err}");
    let logs: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("actor-"))
        .collect();
    assert!(logs.is_empty(), "actors started in the folder another learner owns: {logs:?}\n{err}");
    drop(lock);
}

/// `deploy/ranker-share.py` (the README's FetchPush mechanism table): the keep share it predicts
/// for the paper rule at 0.2 from the task's reset distribution (0.614 with 400,000 samples; the
/// exact value is ~0.61), beside the shares of the run's metrics.csv; a folder not named like a
/// paper-rule cell is refused, naming it. For PickAndPlace (half the goals raised by U(0, 0.45))
/// at 0.3 it predicts 0.729 (a midpoint-rule integration over the same distribution, written
/// apart from the script, gives 0.7290), and a run whose config.toml names another task than
/// `--task` is refused, naming the file.
#[test]
fn ranker_share_predicts_the_untouched_object_keep_share_and_reads_the_runs_counts() {
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("ER_paper_0.2-s3");
    std::fs::create_dir(&run).unwrap();
    std::fs::write(run.join("metrics.csv"), "epoch,rank_proposed,rank_kept\n0,1000,600\n1,2000,1300\n").unwrap();
    let o = Command::new("python3").arg(root.join("deploy/ranker-share.py")).arg(&run).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let row = out.lines().find(|l| l.starts_with("| ER_paper_0.2-s3 |")).unwrap_or_else(|| panic!("{out}"));
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    let predicted: f64 = cells[3].parse().unwrap();
    assert!((predicted - 0.614).abs() < 0.01, "{row}");
    assert_eq!(cells[4], "0.600 0.650", "{row}");

    let o = Command::new("python3")
        .arg(root.join("deploy/ranker-share.py"))
        .args(["--task", "fetch-pick-and-place", "--predict", "0.3"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let row = out.lines().find(|l| l.starts_with("| fetch-pick-and-place | 0.3 |")).unwrap_or_else(|| panic!("{out}"));
    let predicted: f64 = row.split('|').map(str::trim).nth(3).unwrap().parse().unwrap();
    assert!((predicted - 0.729).abs() < 0.01, "{row}");
    std::fs::write(run.join("config.toml"), "task = \"fetch-push\"\n").unwrap();
    let o = Command::new("python3")
        .arg(root.join("deploy/ranker-share.py"))
        .args(["--task", "fetch-pick-and-place"])
        .arg(&run)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("ER_paper_0.2-s3/config.toml: task fetch-push"), "{err}");

    let her = tmp.path().join("HER-s0");
    std::fs::create_dir(&her).unwrap();
    let o = Command::new("python3").arg(root.join("deploy/ranker-share.py")).arg(&her).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("HER-s0") && err.contains("ER_paper_<X>-s<seed>"), "{err}");
}

/// `deploy/plateau.py` (the HandReach grid's budget from the HER pilot): a curve that rises and
/// levels off gets its plateau (the first 5-evaluation mean within 0.1 of the last 10
/// evaluations' mean) times 1.5 rounded up to 200,000, capped at the run's length; a curve still
/// rising at its end, or too short to tell, gets the run's length; a bad metrics.csv is refused
/// naming it.
#[test]
fn plateau_picks_the_budget_from_where_the_curve_levels_off() {
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let run = |name: &str, evals: &[f64]| {
        let dir = tmp.path().join(name);
        std::fs::create_dir(&dir).unwrap();
        let mut csv = String::from("epoch,env_steps,eval_success,eval_complete\n");
        for (i, e) in evals.iter().enumerate() {
            csv += &format!("{i},{},{e},true\n", 40_000 * (i + 1));
        }
        // An incomplete evaluation is skipped.
        csv += &format!("{},{},0.0,false\n", evals.len(), 40_000 * (evals.len() + 1));
        std::fs::write(dir.join("metrics.csv"), csv).unwrap();
        let o = Command::new("python3").arg(root.join("deploy/plateau.py")).arg(&dir).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let out = String::from_utf8_lossy(&o.stdout).into_owned();
        let budget: u64 = out.lines().last().and_then(|l| l.strip_prefix("budget=")).unwrap().parse().unwrap();
        (budget, out)
    };
    // The lost pilot's 16 evaluations (deploy/results/paper-grid/cut-short.md): too short to tell.
    let lost = [0.0, 0.0, 0.1, 0.0, 0.2, 0.2, 0.5, 0.7, 0.8, 0.6, 0.7, 1.0, 0.8, 0.6, 0.6, 0.4];
    let (budget, out) = run("lost", &lost);
    assert_eq!(budget, 640_000, "{out}");
    assert!(out.contains("too short to tell"), "{out}");
    // Then 0.8 to 1,200,000: level 0.8; the window ending at 480,000 (0.76) is the first within
    // 0.1 of it: x 1.5 = 720,000, rounded up to 800,000.
    let mut flat = lost.to_vec();
    flat.extend([0.8; 14]);
    let (budget, out) = run("flat", &flat);
    assert_eq!(budget, 800_000, "{out}");
    assert!(out.contains("from 480000 env steps"), "{out}");
    // A late plateau (0.8 from 1,840,000 of 2,800,000): 2,000,000 x 1.5 is past the run's end.
    let late: Vec<f64> = (0..70).map(|i| if i < 45 { 0.0 } else { 0.8 }).collect();
    let (budget, out) = run("late", &late);
    assert_eq!(budget, 2_800_000, "{out}");
    assert!(out.contains("from 2000000 env steps") && !out.contains("rising"), "{out}");
    // Still rising at the end: the run's length.
    let rising: Vec<f64> = (0..20).map(|i| f64::from(i) / 20.0).collect();
    let (budget, out) = run("rising", &rising);
    assert_eq!(budget, 800_000, "{out}");
    assert!(out.contains("may still be rising"), "{out}");

    for (name, csv, want) in [
        ("bad", "epoch,env_steps,eval_success\n0,forty,0.5\n", "bad/metrics.csv: line 2"),
        ("back", "epoch,env_steps,eval_success\n0,80000,0.5\n1,40000,0.5\n", "back/metrics.csv: line 3"),
    ] {
        let dir = tmp.path().join(name);
        std::fs::create_dir(&dir).unwrap();
        std::fs::write(dir.join("metrics.csv"), csv).unwrap();
        let o = Command::new("python3").arg(root.join("deploy/plateau.py")).arg(&dir).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(want), "{err}");
    }
}

/// `deploy/paper-grid.sh --tasks fetch-push-distributed` (issue 24's distributed cross-check):
/// with `PUSH_BEST_CELL` it lists HER and that cell, 2 seeds each, seed-major; `--status` runs
/// nothing. (Without it the cell comes from the finished FetchPush grid, which this test does not
/// wait for.)
#[test]
fn paper_grid_lists_the_distributed_cross_check_runs_without_running_them() {
    let root = erher_tests::workspace_root();
    let o = Command::new("bash")
        .args(["deploy/paper-grid.sh", "--status", "--tasks", "fetch-push-distributed"])
        .env("PUSH_BEST_CELL", "code:0.2")
        .current_dir(&root)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("HER and code:0.2") && out.contains("4 runs:"), "{out}");
    let runs: Vec<&str> =
        out.lines().filter_map(|l| l.split_whitespace().next()).filter(|w| w.contains("-s")).collect();
    assert_eq!(runs, ["HER-s0", "ER_code_0.2-s0", "HER-s1", "ER_code_0.2-s1"], "{out}");
    let o = Command::new("bash")
        .args(["deploy/paper-grid.sh", "--tasks", "fetch-puhs"])
        .current_dir(&root)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(2) && err.contains("fetch-puhs") && err.contains("fetch-push-distributed"),
        "{err}"
    );
}

/// `deploy/race.sh` refuses a missing `--config`, a config without a task line, a bad
/// `--first-seed` or `--name`, `--commit` without `--results` and a `--bin` folder without the
/// binaries, naming the flag (exit 2).
#[test]
fn race_sh_refuses_a_bad_config_or_first_seed_naming_it() {
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let taskless = tmp.path().join("taskless.toml");
    std::fs::write(&taskless, "seed = 1\n").unwrap();
    let missing = tmp.path().join("missing.toml");
    let cases: [(&[&std::ffi::OsStr], &str); 7] = [
        (&["--config".as_ref(), missing.as_os_str()], "missing.toml: no such file"),
        (&["--config".as_ref(), taskless.as_os_str()], "no task = "),
        (&["--first-seed".as_ref(), "-1".as_ref()], "--first-seed must be a whole number"),
        (&["--name".as_ref(), "u-20".as_ref()], "--name must be letters, digits"),
        (&["--name".as_ref(), "baseline".as_ref()], "--name must be letters, digits"),
        (&["--commit".as_ref()], "--commit needs --results"),
        (&["--bin".as_ref(), tmp.path().as_os_str()], "erher-learner and erher-actor binaries"),
    ];
    for (args, want) in cases {
        let o = Command::new("bash").arg(root.join("deploy/race.sh")).args(args).current_dir(&root).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

/// `deploy/race.sh --results DIR` (a search spread over sessions): a finished run is kept in
/// DIR/NAME-s<seed>/ with DIR/race.txt over every kept run; the same command again runs only the
/// seeds not kept yet (a kept seed is not run again), and the report covers both.
#[test]
fn race_sh_keeps_finished_runs_and_runs_only_the_seeds_not_kept() {
    let (learner, _) = erher_tests::runtime_bins().unwrap();
    let bin = learner.parent().unwrap().to_path_buf();
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let results = tmp.path().join("kept");
    let race = |seeds: &str, out: &str| {
        let o = Command::new("bash")
            .arg(root.join("deploy/race.sh"))
            .args(["--task", "fetch-reach", "--seeds", seeds, "--max-env-steps", "1000", "--name", "tiny"])
            .arg("--results")
            .arg(&results)
            .arg("--out")
            .arg(tmp.path().join(out))
            .arg("--bin")
            .arg(&bin)
            .args(["--", "--set", "ddpg.hidden=64", "--threads", "1"])
            .current_dir(&root)
            .output()
            .unwrap();
        let (so, se) =
            (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned());
        assert!(o.status.success(), "stdout:\n{so}\nstderr:\n{se}");
        (so, se)
    };
    let (_, err) = race("1", "first");
    assert!(err.contains("tiny seed 0 kept in"), "{err}");
    for f in ["config.toml", "metrics.csv", "summary.json"] {
        assert!(results.join("tiny-s0").join(f).is_file(), "{f} not kept");
    }
    let report = std::fs::read_to_string(results.join("race.txt")).unwrap();
    assert!(report.contains("tiny (target 0.9)") && report.contains("median over 1 seed(s)"), "{report}");
    let first = std::fs::read(results.join("tiny-s0/metrics.csv")).unwrap();

    let (out, err) = race("2", "second");
    assert!(err.contains("tiny seed 0: kept in") && err.contains("not run again"), "{err}");
    assert!(!tmp.path().join("second/tiny-s0").exists(), "seed 0 ran again");
    assert!(tmp.path().join("second/tiny-s1").is_dir() && results.join("tiny-s1/summary.json").is_file(), "{err}");
    assert_eq!(std::fs::read(results.join("tiny-s0/metrics.csv")).unwrap(), first, "the kept run changed");
    let report = std::fs::read_to_string(results.join("race.txt")).unwrap();
    assert!(report.contains("median over 2 seed(s)") && out.contains("median over 2 seed(s)"), "{report}\n{out}");
}

/// `deploy/fast-search.sh` (issue 27): `--status` lists each candidate's learner flags and its
/// kept and missing seeds without running anything (the ranked candidate takes `--ranked`), and
/// bad input is refused naming the flag (exit 2).
#[test]
fn fast_search_status_lists_the_candidates_and_bad_input_is_refused() {
    let root = erher_tests::workspace_root();
    let run = |args: &[&str]| {
        let o = Command::new("bash")
            .arg(root.join("deploy/fast-search.sh"))
            .args(args)
            .current_dir(&root)
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stdout).into_owned(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (code, out, err) =
        run(&["--status", "--stage", "confirm", "--candidates", "her_u20,ranked", "--ranked", "paper:0.3"]);
    assert_eq!(code, Some(0), "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 2, "{out}");
    assert!(lines[0].starts_with("fast-search: her_u20 (--threshold none --set train.updates_per_cycle=20)"), "{out}");
    assert!(lines[1].starts_with("fast-search: ranked (--rule paper --threshold 0.3)"), "{out}");
    for l in &lines {
        // Each confirmation seed is either kept or not run, once.
        let seeds: Vec<&str> = l.split([' ', ';']).filter(|w| ["200", "201", "202"].contains(w)).collect();
        assert_eq!(seeds.len(), 3, "{l}");
        assert!(!l.contains("100"), "a screening seed in the confirmation: {l}");
    }
    let (code, out, _) = run(&["--status"]);
    assert_eq!(code, Some(0));
    assert_eq!(out.lines().count(), 10, "{out}");
    assert!(out.contains("ranked (--rule released-code --threshold 0.2)"), "{out}");
    assert!(
        out.contains(
            "her_u20_h128_a2 (--threshold none --set train.updates_per_cycle=20 --set ddpg.hidden=128; 2 actors)"
        ),
        "{out}"
    );
    assert!(
        !out.contains("her_u20_h128 (--threshold none --set train.updates_per_cycle=20 --set ddpg.hidden=128;"),
        "{out}"
    );
    for (args, want) in [
        (&["--stage", "confirm"][..], "--stage confirm needs --candidates"),
        (&["--stage", "sreen"][..], "--stage sreen: expected screen or confirm"),
        (&["--stage", "screen", "--candidates", "her,her_u30"][..], "unknown candidate her_u30"),
        (&["--status", "--ranked", "code:x"][..], "--ranked code:x: expected paper:X or code:X"),
        (&["--stages"][..], "unknown flag --stages"),
        (&[][..], "--stage screen or --stage confirm"),
    ] {
        let (code, _, err) = run(args);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

/// The README's grid tables are what the committed runs give, for the seeds each row names: for
/// every task block of "Reproducing Table I and Fig. 3" (FetchReach, FetchPush, ...), its runs of
/// those seeds (`deploy/results/paper-grid/<task>/<label>-s<seed>/`, linked into a fresh folder)
/// are summarized again (`erher-learner summarize --baseline HER`, what the grid runs) and
/// `deploy/readme-table.py` and `deploy/late-phase.py` on that folder must print the README's
/// rows as they are. So a table may lag a grid still running (its seeds column says which runs it
/// covers) but never misquote them. At least FetchReach's and FetchPush's tables are checked.
#[test]
fn the_readmes_grid_tables_are_what_the_committed_runs_of_their_seeds_give() {
    let root = erher_tests::workspace_root();
    let learner = erher_tests::learner_bin().unwrap();
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let section = &readme[readme.find("## Reproducing Table I and Fig. 3").unwrap()..];
    let section = &section[..section[3..].find("\n## ").map_or(section.len(), |i| i + 3)];
    // The Markdown table (header, rule and rows, indentation trimmed) that starts with `header` in `block`.
    let table = |block: &str, header: &str| -> Option<Vec<String>> {
        let mut lines = block.lines().map(str::trim).skip_while(|l| !l.starts_with(header));
        let head = lines.next()?.to_string();
        let rows = lines.take_while(|l| l.starts_with('|')).map(String::from);
        Some(std::iter::once(head).chain(rows).collect())
    };
    let mut checked = Vec::new();
    for (bullet, task) in [
        ("- **FetchReach", "fetch-reach"),
        ("- **FetchPush", "fetch-push"),
        ("- **HandReach", "hand-reach"),
        ("- **FetchPickAndPlace", "fetch-pick-and-place"),
    ] {
        let Some(at) = section.find(bullet) else { continue };
        let block = &section[at..];
        let block = &block[..block[1..].find("\n- ").map_or(block.len(), |i| i + 1)];
        let Some(main) = table(block, "| cell | seeds | first 0.9") else { continue };
        let results = root.join("deploy/results/paper-grid").join(task);
        let tmp = tempfile::tempdir().unwrap();
        let mut args = vec!["summarize".to_string(), "--out".to_string(), tmp.path().display().to_string()];
        for row in &main[2..] {
            let cols: Vec<&str> = row.split('|').map(str::trim).collect();
            let label = cols[1].trim_matches('`');
            let mut dirs = Vec::new();
            for seed in cols[2].split(", ") {
                let run = format!("{label}-s{seed}");
                assert!(results.join(&run).is_dir(), "README {task}: {run} is not in {}", results.display());
                std::os::unix::fs::symlink(results.join(&run), tmp.path().join(&run)).unwrap();
                dirs.push(tmp.path().join(&run).display().to_string());
            }
            args.extend(["--label".to_string(), format!("{label}={}", dirs.join(","))]);
        }
        args.extend(["--baseline".into(), "HER".into()]);
        let o = Command::new(&learner).args(&args).output().unwrap();
        assert!(o.status.success(), "summarize {task}: {}", String::from_utf8_lossy(&o.stderr));
        let got: Vec<String> = table_of("deploy/readme-table.py", tmp.path()).lines().map(String::from).collect();
        assert_eq!(main, got, "README {task}: the table differs from readme-table.py on the seeds it names");
        checked.push(format!("{task} results"));
        if let Some(late) = table(block, "| cell | seeds | late mean") {
            let got: Vec<String> = table_of("deploy/late-phase.py", tmp.path()).lines().map(String::from).collect();
            assert_eq!(late, got, "README {task}: the late-phase table differs from late-phase.py on those seeds");
            checked.push(format!("{task} late phase"));
        }
    }
    for want in ["fetch-reach results", "fetch-push results", "fetch-push late phase"] {
        assert!(checked.iter().any(|c| c == want), "no {want} table found in the README; checked {checked:?}");
    }
}

/// `deploy/readme-table.py`: a results folder without summary.csv is refused naming the file
/// (exit 2); a cell only some of whose runs reached 0.9 shows ∞ at the top of its range
/// (hand-made summary.csv).
#[test]
fn readme_table_refuses_a_folder_without_a_summary_and_marks_runs_that_never_got_there() {
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let o = Command::new("python3").arg(root.join("deploy/readme-table.py")).arg(tmp.path()).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("summary.csv"), "{err}");

    // A cell two of whose three runs reached 0.9: a finite median, ∞ at the top of its range.
    let cols = "group,seeds,reached_0_9,sustained_0_9,first_0_9_median,first_0_9_min,first_0_9_max,\
                sustained_0_9_median,sustained_0_9_min,sustained_0_9_max,auc_mean,baseline,auc_diff_mean,\
                auc_diff_ci_low,auc_diff_ci_high,mann_whitney_p,verdict";
    let csv = format!(
        "{cols}\nHER,0 1,2,2,500000,400000,600000,560000,560000,560000,0.4,,,,,,\n\
         X,0 1 2,2,0,600000,440000,inf,inf,inf,inf,0.3,HER,-0.1,-0.2,0.05,0.4,not separable at n=3/2 seeds\n"
    );
    std::fs::write(tmp.path().join("summary.csv"), csv).unwrap();
    for (run, fin) in [("HER-s0", 1.0), ("HER-s1", 1.0), ("X-s0", 1.0), ("X-s1", 0.9), ("X-s2", 0.5)] {
        std::fs::create_dir(tmp.path().join(run)).unwrap();
        std::fs::write(tmp.path().join(run).join("summary.json"), format!("{{\"final_eval_success\": {fin}}}"))
            .unwrap();
    }
    let out = table_of("deploy/readme-table.py", tmp.path());
    let rows: Vec<&str> = out.lines().skip(2).collect();
    assert_eq!(
        rows,
        [
            "| HER | 0, 1 | 500k [400k–600k] | 560k [560k–560k] | 1.0, 1.0 | 0.400 | (baseline) |  |  |",
            "| `X` | 0, 1, 2 | 600k [440k–∞] (2/3) | not by the budget (0/3) | 1.0, 0.9, 0.5 | 0.300 | −0.100 [−0.200, +0.050] | 0.400 | not separable at n=3/2 seeds |",
        ],
        "{out}"
    );
}

/// What a results-table tool of `deploy/` (a Python script taking a results folder) prints,
/// after checking that it succeeded.
fn table_of(script: &str, dir: &std::path::Path) -> String {
    let o = Command::new("python3").arg(erher_tests::workspace_root().join(script)).arg(dir).output().unwrap();
    assert!(o.status.success(), "{script}: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// `deploy/late-phase.py` (the paper's variance claim) on hand-made runs of budget 400 with
/// evaluations at 100..400 env steps: only the last quarter (> 300) counts, incomplete ones
/// not at all. HER's late means 1, 1, 0.5 give a between-seed sd of 0.289 (sqrt(1/12)) and a
/// within-run sd of 0.167 (0, 0, 0.5 averaged); X's 0, 0, 0 give 0 and 0; the permutation p of
/// two fully separated groups of 3 is 2 of the 20 splits. A missing column is refused naming
/// the file and line (exit 2).
#[test]
fn late_phase_gives_hand_computed_spreads_and_a_permutation_p() {
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let write = |name: &str, late: [f64; 4]| {
        let d = tmp.path().join(name);
        std::fs::create_dir(&d).unwrap();
        std::fs::write(d.join("config.toml"), "task = \"fetch-push\"\n[budget]\nenv_steps = 400\n").unwrap();
        let mut csv = String::from("epoch,env_steps,eval_success,eval_complete\n");
        // Early evaluations (ignored: not in the last quarter) and an incomplete late one.
        csv.push_str("0,100,0.3,true\n1,200,0.7,true\n2,300,0.9,true\n3,310,1.0,false\n");
        for (i, v) in late.iter().enumerate() {
            csv.push_str(&format!("{},{},{v},true\n", i + 4, 325 + 25 * i));
        }
        std::fs::write(d.join("metrics.csv"), csv).unwrap();
    };
    write("HER-s0", [1.0; 4]);
    write("HER-s1", [1.0; 4]);
    write("HER-s2", [1.0, 0.0, 1.0, 0.0]);
    for s in 0..3 {
        write(&format!("X-s{s}"), [0.0; 4]);
    }
    let out = table_of("deploy/late-phase.py", tmp.path());
    let rows: Vec<&str> = out.lines().skip(2).collect();
    assert_eq!(
        rows,
        [
            "| HER | 0, 1, 2 | 0.833 | 0.289 | 0.167 | (baseline) |  |",
            "| X | 0, 1, 2 | 0.000 | 0.000 | 0.000 | 0.00 | 0.100 |"
        ],
        "{out}"
    );

    std::fs::write(tmp.path().join("X-s2/metrics.csv"), "epoch,eval_success,eval_complete\n0,0.5,true\n").unwrap();
    let o = Command::new("python3").arg(root.join("deploy/late-phase.py")).arg(tmp.path()).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("X-s2/metrics.csv: line 2"), "{err}");
}

/// `erher_build` (deploy/cargo-features.sh, what every script builds with) asks cargo for the
/// remote transport only when told to, and from then on in every build of that target folder,
/// also when not told to; another profile's folder is not affected; a failed build writes no
/// marker. cargo is a shell function here that records its arguments.
#[test]
fn the_remote_feature_is_built_when_asked_and_then_kept_in_that_target_folder() {
    let root = erher_tests::workspace_root();
    let tmp = tempfile::tempdir().unwrap();
    let script = r#"
        set -e
        cargo() { echo "cargo $*" >> "$LOG"; [ "${FAIL:-0}" = 0 ]; }
        source deploy/cargo-features.sh
        FAIL=1 erher_build release 1 --release -p erher-learner || echo "failed" >> "$LOG"
        erher_build release 0 --release -p erher-learner
        erher_build release 1 --release -p erher-learner
        erher_build release 0 --release -p erher-learner
        erher_build debug 0 -p erher-learner
    "#;
    let log = tmp.path().join("log");
    let o = Command::new("bash")
        .args(["-c", script])
        .current_dir(&root)
        .env("CARGO_TARGET_DIR", tmp.path().join("target"))
        .env("LOG", &log)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let calls = std::fs::read_to_string(&log).unwrap();
    let f = "--features erher-learner/remote,erher-actor/remote";
    let remote = format!("cargo build --release -p erher-learner {f}");
    let plain = "cargo build --release -p erher-learner".to_string();
    let want = [remote.clone(), "failed".into(), plain, remote.clone(), remote, "cargo build -p erher-learner".into()];
    assert_eq!(calls.lines().collect::<Vec<_>>(), want, "{calls}");
    assert!(tmp.path().join("target/release/.erher-remote").exists());
    assert!(!tmp.path().join("target/debug/.erher-remote").exists());
    // The Rust side names the same features (the tests' own builds).
    assert_eq!(f, format!("--features {}", erher_tests::REMOTE_FEATURES));
}

/// Every script in `deploy/` answers `--help` with its header comment and exit 0, and sets up,
/// builds and trains nothing: it runs with a PATH that holds only bash, sed, dirname and cat, so a script that went on
/// to set up, build or train would fail on the missing cargo, apt-get or python3.
#[test]
fn every_deploy_script_answers_help_with_its_header_and_runs_nothing() {
    let root = erher_tests::workspace_root();
    let bin = tempfile::tempdir().unwrap();
    for tool in ["bash", "sed", "dirname", "cat"] {
        let o = Command::new("sh").args(["-c", &format!("command -v {tool}")]).output().unwrap();
        let path = String::from_utf8_lossy(&o.stdout).trim().to_string();
        std::os::unix::fs::symlink(&path, bin.path().join(tool)).unwrap();
    }
    let mut seen = 0;
    for entry in std::fs::read_dir(root.join("deploy")).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        // task-config.sh and cargo-features.sh are libraries the other scripts source, not commands.
        if !name.ends_with(".sh") || name == "task-config.sh" || name == "cargo-features.sh" {
            continue;
        }
        let o = Command::new(bin.path().join("bash"))
            .arg(&path)
            .arg("--help")
            .env("PATH", bin.path())
            .current_dir(&root)
            .output()
            .unwrap();
        let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        assert!(o.status.success(), "{name} --help: {}\n{err}", o.status);
        assert!(err.is_empty(), "{name} --help wrote to stderr: {err}");
        // The header (bench-transport.sh adds its benchmark's own flags after it, when built).
        let header = out.lines().take_while(|l| l.starts_with('#')).count();
        assert!(header >= 2 && out.starts_with("# "), "{name} --help: {out}");
        seen += 1;
    }
    assert!(seen >= 12, "{seen} scripts");
}

/// `deploy/feature-pins.py` (run by `deploy/test.sh`): on this tree the tests' build reuses every
/// third-party crate of the launch's; `--help` prints what it checks, an argument is refused with
/// exit 2, and a pin taken out (memchr's, in a copy of the workspace's manifests) is named with the
/// feature it has to switch on.
#[test]
fn feature_pins_hold_and_a_missing_pin_is_named() {
    let root = erher_tests::workspace_root();
    let run = |dir: &std::path::Path, args: &[&str]| {
        Command::new("python3").arg(root.join("deploy/feature-pins.py")).args(args).current_dir(dir).output().unwrap()
    };
    let o = run(&root, &[]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("reuses every third-party crate"), "{out}");
    let o = run(&root, &["--help"]);
    assert!(o.status.success() && String::from_utf8_lossy(&o.stdout).contains("--unit-graph"));
    let o = run(&root, &["--strict"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("takes no arguments (got --strict)"));

    // The same workspace without common's memchr pin: cargo resolves it from the copied lock file.
    let tmp = tempfile::tempdir().unwrap();
    let copy = tmp.path();
    for f in ["Cargo.toml", "Cargo.lock"] {
        std::fs::copy(root.join(f), copy.join(f)).unwrap();
    }
    let cp =
        Command::new("cp").args(["-r", "common", "actor", "learner", "tests"]).arg(copy).current_dir(&root).status();
    assert!(cp.unwrap().success());
    let manifest = copy.join("common/Cargo.toml");
    let text = std::fs::read_to_string(&manifest).unwrap();
    assert!(text.contains("\nmemchr = \"2\"\n"), "the pin moved: {text}");
    std::fs::write(&manifest, text.replace("\nmemchr = \"2\"\n", "\n")).unwrap();
    let o = run(copy, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("memchr@2.8.4 (target side): default"), "{err}");
}

/// `deploy/check-summary.py` recomputes the committed FetchReach grid's summary.csv (areas, steps
/// to 0.5 and 0.9, Mann–Whitney p, bootstrap intervals) from the runs' metrics.csv with code of
/// its own and finds every figure equal; after one evaluation of one run is changed, it names the
/// group and the figures that no longer match.
#[test]
fn check_summary_agrees_with_the_committed_fetch_reach_grid_and_catches_an_edit() {
    let root = erher_tests::workspace_root();
    let results = root.join("deploy/results/paper-grid/fetch-reach");
    let script = root.join("deploy/check-summary.py");
    let o = Command::new("python3").arg(&script).arg(&results).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.contains("MISMATCH") && out.contains("(8 groups)"), "{out}");

    let tmp = tempfile::tempdir().unwrap();
    let copy = tmp.path().join("fetch-reach");
    let cp = Command::new("cp").arg("-r").arg(&results).arg(&copy).status().unwrap();
    assert!(cp.success());
    let metrics = copy.join("ER_paper_0.3-s2").join("metrics.csv");
    let text = std::fs::read_to_string(&metrics).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let header: Vec<&str> = lines[0].split(',').collect();
    let col = header.iter().position(|c| *c == "eval_success").unwrap();
    let mut fields: Vec<String> = lines[1].split(',').map(String::from).collect();
    fields[col] = if fields[col] == "0" { "1".into() } else { "0".into() };
    lines[1] = fields.join(",");
    std::fs::write(&metrics, lines.join("\n") + "\n").unwrap();
    let o = Command::new("python3").arg(&script).arg(&copy).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(out.contains("MISMATCH ER_paper_0.3 auc_mean"), "{out}");
}
