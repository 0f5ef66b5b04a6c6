//! A literally full disk: `erher-learner serial` writes its run folder on a small tmpfs (in a
//! private mount namespace), the test fills the tmpfs while it trains, then frees the space.
//!
//! While the disk is full, checkpoints and metrics rows fail with a clear error naming the file and
//! training goes on with its state in memory; once space is back, the pending metrics rows are
//! written (none lost, no half line, in the CSV, the JSON lines and the TensorBoard file) and the
//! final checkpoint is whole and loads.

#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

use erher_tests::{learner_bin, tail};

/// Runs inside `unshare --mount`: $1 the mount point, $2 the learner, $3 its config, $4 a folder
/// outside the tmpfs for the results. Prints `phase: ...` lines the test checks.
const SCRIPT: &str = r#"
set -u
mnt=$1 learner=$2 config=$3 out=$4
mount -t tmpfs -o size=32m tmpfs "$mnt" || exit 90
run="$mnt/run"
"$learner" serial --config "$config" --run-dir "$run" --env-steps 1000000 --threads 1 >"$out/learner.out" 2>&1 &
pid=$!
rows() { [ -f "$run/metrics.csv" ] && echo $(( $(wc -l <"$run/metrics.csv") - 1 )) || echo 0; }
waitfor() { # $1 = what, then the condition
  local what=$1; shift
  for _ in $(seq 1 1200); do "$@" && return 0; kill -0 "$pid" 2>/dev/null || { echo "phase: learner exited before $what"; return 1; }; sleep 0.1; done
  echo "phase: timed out waiting for $what"; return 1
}
has_rows() { (( $(rows) >= 2 )); }
waitfor "two metrics rows" has_rows || { cp -r "$run" "$out/"; exit 91; }
echo "phase: rows before the disk filled: $(rows)"
dd if=/dev/zero of="$mnt/filler" bs=64k 2>/dev/null
echo "phase: disk full: $(df --output=avail -k "$mnt" | tail -n1 | tr -d ' ') KiB available"
failed() { grep -q "checkpoint failed" "$out/learner.out" && grep -q "cannot write metrics" "$out/learner.out"; }
waitfor "a failed checkpoint and a failed metrics row" failed || { rm -f "$mnt/filler"; wait "$pid"; cp -r "$run" "$out/"; exit 92; }
echo "phase: rows while the disk was full: $(rows)"
rm -f "$mnt/filler"
freed=$(rows)
echo "phase: space freed at $freed rows"
more_rows() { (( $(rows) >= freed + 2 )); }
waitfor "two more rows after freeing space" more_rows || { wait "$pid"; cp -r "$run" "$out/"; exit 93; }
kill -TERM "$pid"
wait "$pid"; rc=$?
echo "phase: learner exited with $rc"
cp -r "$run" "$out/"
exit $rc
"#;

fn count_lines(path: &Path) -> usize {
    std::fs::read_to_string(path).map(|t| t.lines().count()).unwrap_or(0)
}

#[test]
fn full_disk_is_a_clear_error_and_nothing_learned_is_lost() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (res, out) = on_a_small_tmpfs(tmp.path(), SCRIPT, "full-disk");
    let stdout = String::from_utf8_lossy(&res.stdout);
    let log = std::fs::read_to_string(out.join("learner.out")).unwrap_or_default();
    assert_ne!(
        res.status.code(),
        Some(90),
        "cannot mount a tmpfs in a private mount namespace (needs root, or unprivileged user namespaces): {}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert!(
        res.status.success(),
        "status {:?}\n{stdout}\n{}\nlearner:\n{log}",
        res.status,
        String::from_utf8_lossy(&res.stderr)
    );
    assert!(stdout.contains("phase: disk full: 0 KiB available"), "{stdout}");

    // Clear errors naming the file and the cause; training went on.
    let ckpt_err = log.lines().find(|l| l.contains("checkpoint failed")).expect("a failed checkpoint is logged");
    assert!(ckpt_err.contains("No space left on device") && ckpt_err.contains("ckpt-"), "{ckpt_err}");
    assert!(ckpt_err.contains("training state kept in memory"), "{ckpt_err}");
    let metrics_err = log.lines().find(|l| l.contains("cannot write metrics")).expect("a failed metrics row is logged");
    assert!(metrics_err.contains("metrics.csv") || metrics_err.contains("metrics.jsonl"), "{metrics_err}");
    assert!(metrics_err.contains("No space left on device") && metrics_err.contains("kept in memory"), "{metrics_err}");

    // Every epoch's row is there once, in order, whole; both files have all of them.
    let run = out.join("run");
    let csv = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics.csv");
    let lines: Vec<&str> = csv.lines().collect();
    let width = lines[0].split(',').count();
    let epochs: Vec<u64> = lines[1..]
        .iter()
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            assert_eq!(cells.len(), width, "a half-written row: {l:?}");
            cells[0].parse().expect("epoch")
        })
        .collect();
    let n = epochs.len();
    assert!(n >= 6, "too few rows:\n{stdout}\n{csv}");
    assert_eq!(epochs, (0..n as u64).collect::<Vec<_>>(), "a metrics row was lost or doubled:\n{csv}");
    assert_eq!(count_lines(&run.join("metrics.jsonl")), n);
    // The TensorBoard file: whole records only, the file-version event and one per row.
    let tb: Vec<_> = std::fs::read_dir(run.join("tb")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(tb.len(), 1, "{tb:?}");
    let bytes = std::fs::read(&tb[0]).unwrap();
    let (mut at, mut records) = (0, 0);
    while at < bytes.len() {
        assert!(at + 12 <= bytes.len(), "a cut record header at byte {at}");
        let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
        assert!(at + 16 + len <= bytes.len(), "a cut record at byte {at}");
        at += 16 + len;
        records += 1;
    }
    assert_eq!(records, 1 + n);

    // The final checkpoint holds the whole run, loads, and no temp file was left behind.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).expect("summary")).unwrap();
    let updates = summary["updates"].as_u64().expect("updates");
    assert_eq!(summary["stop_reason"], "signal", "{summary}");
    // A signal stops within one update (serial.rs): the run stops in the epoch after its last
    // row, which has no row of its own (a resume finishes it), or, a budget stop, in the epoch of
    // its last (partial) row. So the updates lie between the last row's epoch and the next one's
    // end (80 per epoch: 2 cycles of 40).
    assert!(updates > (n as u64 - 1) * 80 && updates < (n as u64 + 1) * 80, "{n} rows: {summary}");
    let names: Vec<String> = std::fs::read_dir(run.join("checkpoint"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.contains(&format!("ckpt-{updates:012}.erher")), "{names:?}");
    assert!(names.iter().all(|n| n.starts_with("ckpt-") && n.ends_with(".erher")), "temp files left: {names:?}");
    // It loads: resuming it (checksum checked) with a budget already spent stops after a cycle.
    let resumed = Command::new(learner_bin().expect("erher-learner"))
        .args(["serial", "--threads", "1", "--env-steps", "1", "--resume"])
        .arg(&run)
        .output()
        .expect("run erher-learner --resume");
    assert!(
        resumed.status.success(),
        "the final checkpoint does not load: {}\n{}",
        String::from_utf8_lossy(&resumed.stderr),
        tail(&run.join("learner.log"), 20)
    );
    assert!(
        String::from_utf8_lossy(&resumed.stderr).contains(&format!("ckpt-{updates:012}.erher")),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
}

/// Runs inside `unshare --mount` like [`SCRIPT`], but the disk stays full until the learner is
/// stopped, so its final checkpoint fails too.
const STAYS_FULL: &str = r#"
set -u
mnt=$1 learner=$2 config=$3 out=$4
mount -t tmpfs -o size=32m tmpfs "$mnt" || exit 90
run="$mnt/run"
"$learner" serial --config "$config" --run-dir "$run" --env-steps 1000000 --threads 1 >"$out/learner.out" 2>"$out/learner.err" &
pid=$!
for _ in $(seq 1 1200); do [ -f "$run/metrics.csv" ] && (( $(wc -l <"$run/metrics.csv") >= 2 )) && break; sleep 0.1; done
dd if=/dev/zero of="$mnt/filler" bs=64k 2>/dev/null
for _ in $(seq 1 1200); do grep -q "checkpoint failed" "$out/learner.err" && break; sleep 0.1; done
kill -TERM "$pid"
wait "$pid"; rc=$?
echo "phase: learner exited with $rc"
exit 0
"#;

/// A disk that fills and stays full: the final checkpoint fails, and the run says so as its last
/// line and exits non-zero (issue 25: it used to end 0 with a normal-looking last line).
#[test]
fn a_final_checkpoint_that_fails_is_a_non_zero_exit_said_last() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (res, out) = on_a_small_tmpfs(tmp.path(), STAYS_FULL, "stays-full");
    assert_ne!(res.status.code(), Some(90), "cannot mount a tmpfs: {}", String::from_utf8_lossy(&res.stderr));
    let stdout = String::from_utf8_lossy(&res.stdout);
    assert!(res.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&res.stderr));
    let err = std::fs::read_to_string(out.join("learner.err")).unwrap_or_default();
    let rc: i32 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("phase: learner exited with ")?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no exit code:\n{stdout}\n{err}"));
    assert_ne!(rc, 0, "a run whose final checkpoint failed exited 0:\n{err}");
    let last = err.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or_default();
    assert!(last.starts_with("error: ") && last.contains("final checkpoint"), "last line: {last}\n{err}");
}

/// `configs/fetch-reach.toml` without its `solved` stop: these tests need a run that goes on
/// (FetchReach's default setting solves it in a few thousand env steps).
fn fetch_reach_to_its_cap() -> String {
    let base = std::fs::read_to_string(erher_tests::workspace_root().join("configs/fetch-reach.toml")).unwrap();
    base.lines().filter(|l| !l.trim_start().starts_with("solved")).collect::<Vec<_>>().join("\n")
}

/// Runs `script` (named `name`) in a private mount namespace with `$1` a mount point for its
/// tmpfs, `$2` the learner, `$3` a FetchReach config with short epochs (200 env steps, 80 updates,
/// so metrics rows come often enough to fill the last page of the metrics files while the disk is
/// full) and checkpoints every 1.2 s, `$4` a folder outside the tmpfs for the results (returned).
fn on_a_small_tmpfs(tmp: &Path, script: &str, name: &str) -> (std::process::Output, std::path::PathBuf) {
    let (mnt, out) = (tmp.join("mnt"), tmp.join("out"));
    std::fs::create_dir_all(&mnt).unwrap();
    std::fs::create_dir_all(&out).unwrap();
    let config = tmp.join("config.toml");
    let base = fetch_reach_to_its_cap();
    assert!(base.contains("cycles_per_epoch = 10"), "{base}");
    let base = base.replace("cycles_per_epoch = 10", "cycles_per_epoch = 2");
    std::fs::write(&config, format!("{base}\n[checkpoint]\nevery_minutes = 0.02\n")).unwrap();
    let learner = learner_bin().expect("erher-learner");
    // As root a private mount namespace suffices; otherwise map the user to root in a new user
    // namespace (where the kernel allows unprivileged user namespaces).
    let mut unshare = Command::new("unshare");
    if effective_uid() != 0 {
        unshare.arg("--map-root-user");
    }
    let res = unshare
        .args(["--mount", "--propagation", "private", "bash", "-c", script, name])
        .args([&mnt, &learner, &config, &out])
        .output()
        .expect("run unshare (util-linux)");
    (res, out)
}

/// The effective user id, from `/proc/self/status`.
fn effective_uid() -> u32 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find_map(|l| l.strip_prefix("Uid:")?.split_whitespace().nth(1)?.parse().ok()))
        .unwrap_or(u32::MAX)
}

/// A learner killed in the middle of writing a checkpoint: `strace` delivers SIGKILL at the
/// `rename` that would publish the second checkpoint, after its bytes are written and synced
/// (strace 6.1 matches a rename by its source path, the temporary file).
/// The first checkpoint stays the newest readable one, the half-published temp file is ignored,
/// and `--resume` continues from the first checkpoint with the metrics rows written after it
/// dropped, so the curve holds each epoch once.
#[test]
fn a_kill_while_a_checkpoint_is_written_leaves_the_previous_one_and_resume_continues() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    // A checkpoint at every epoch end (every 0.06 s of wall time is always due).
    let config = tmp.path().join("config.toml");
    let base = fetch_reach_to_its_cap();
    std::fs::write(&config, format!("{base}\n[checkpoint]\nevery_minutes = 0.001\nkeep = 5\n")).unwrap();
    let learner = learner_bin().expect("erher-learner");
    let second = run.join("checkpoint").join("ckpt-000000000800.erher");
    let out = Command::new("strace")
        .args(["-f", "-qq", "-o", "/dev/null", "-P"])
        .arg(erher_common::atomic::temp_path(&second))
        .args(["-e", "trace=rename,renameat,renameat2", "-e", "inject=rename,renameat,renameat2:signal=KILL"])
        .arg(&learner)
        .args(["serial", "--threads", "1", "--env-steps", "3000", "--progress", "never", "--config"])
        .arg(&config)
        .arg("--run-dir")
        .arg(&run)
        .output()
        .expect("run strace (deploy/setup.sh installs it)");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the learner was not killed: {err}");
    let names: Vec<String> = std::fs::read_dir(run.join("checkpoint"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.contains(&"ckpt-000000000400.erher".to_string()), "{names:?}\n{err}");
    assert!(!second.exists(), "the second checkpoint was published: {names:?}");
    assert!(names.contains(&".ckpt-000000000800.erher.tmp".to_string()), "no half-written temp file left: {names:?}");
    let rows_before = std::fs::read_to_string(run.join("metrics.csv")).unwrap().lines().count() - 1;
    assert_eq!(rows_before, 2, "epoch 1's row was written before its checkpoint");

    let resumed = Command::new(&learner)
        .args(["serial", "--threads", "1", "--progress", "never", "--resume"])
        .arg(&run)
        .output()
        .expect("run erher-learner --resume");
    let rerr = String::from_utf8_lossy(&resumed.stderr);
    assert!(resumed.status.success(), "{rerr}");
    assert!(rerr.contains("ckpt-000000000400.erher") && rerr.contains("resuming"), "{rerr}");
    assert!(rerr.contains("dropped metrics rows"), "{rerr}");
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let col = |name: &str| -> Vec<String> {
        let mut lines = csv.lines();
        let i = lines.next().unwrap().split(',').position(|c| c == name).unwrap();
        lines.map(|l| l.split(',').nth(i).unwrap().to_string()).collect()
    };
    assert_eq!(col("epoch"), ["0", "1", "2"], "{csv}");
    assert_eq!(col("env_steps"), ["1000", "2000", "3000"], "{csv}");
    assert_eq!(col("updates"), ["400", "800", "1200"], "{csv}");
}
