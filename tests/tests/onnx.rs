//! The ONNX export (`policy.onnx`, `erher_common::onnx`) against onnxruntime: for every task, a
//! random export (random weights and normalizer statistics) is written with
//! `export::write_policy`, and `deploy/check_onnx.py` (onnxruntime and numpy in the venv
//! `deploy/setup-onnx.sh` makes) runs its `policy.onnx` on 1,000+ random inputs, spread so that
//! both clips act, and on the observations of the task's golden trajectories; the actions must
//! match `ActorPolicy::act` within 1e-5. Truncated, bit-flipped and wrong-shape models are
//! refused with one error line naming the file; `erher-learner export --format onnx` writes the
//! same model as the export.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use erher_common::TaskId;
use erher_common::export::{self, PolicyExport};
use erher_common::normalizer::{NormClip, NormStats};
use erher_common::onnx::{self, Message as _, proto};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

/// Largest difference allowed between onnxruntime's and the Rust forward pass's actions.
const TOL: f32 = 1e-5;
/// Random inputs per task.
const RANDOM_ROWS: usize = 1_200;

/// The venv's python, made by `deploy/setup-onnx.sh` (once per test process).
fn python() -> PathBuf {
    static PY: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    PY.get_or_init(|| {
        let script = erher_tests::workspace_root().join("deploy/setup-onnx.sh");
        let out = Command::new("bash").arg(&script).output().map_err(|e| format!("cannot run {script:?}: {e}"))?;
        if !out.status.success() {
            return Err(format!("{} failed: {}", script.display(), String::from_utf8_lossy(&out.stderr)));
        }
        let stdout = String::from_utf8_lossy(&out.stdout);
        let py = PathBuf::from(stdout.lines().last().unwrap_or_default().trim());
        if py.is_file() { Ok(py) } else { Err(format!("setup-onnx.sh printed no python: {stdout}")) }
    })
    .clone()
    .unwrap_or_else(|e| panic!("{e}"))
}

/// Runs `deploy/check_onnx.py ARGS`.
fn check_onnx(args: &[&Path]) -> Output {
    Command::new(python())
        .arg(erher_tests::workspace_root().join("deploy/check_onnx.py"))
        .args(args)
        .output()
        .expect("run check_onnx.py")
}

/// A random export of `task` with three hidden layers of 64 ([`erher_tests::random_policy`]),
/// clips small enough that the inputs below reach them and an action scale in [0.5, 2).
fn random_export(task: TaskId, seed: u64) -> PolicyExport {
    let mut e = erher_tests::random_policy(task, 64, 3, seed, seed);
    e.clip = NormClip { clip_obs: 8.0, clip: 4.0 };
    e.max_u = ChaCha8Rng::seed_from_u64(!seed).random_range(0.5f32..2.0);
    e
}

/// `n` random inputs: mostly near the statistics, some far outside ±clip_obs.
fn random_inputs(e: &PolicyExport, n: usize, seed: u64) -> Vec<(Vec<f32>, Vec<f32>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draw = |s: &NormStats| -> Vec<f32> {
        s.mean
            .iter()
            .zip(&s.std)
            .map(|(&m, &sd)| match rng.random_range(0..10) {
                0 => rng.random_range(-1e4f32..1e4),
                1 => rng.random_range(-20.0f32..20.0),
                _ => m + sd * rng.random_range(-6.0f32..6.0),
            })
            .collect()
    };
    (0..n).map(|_| (draw(&e.obs_stats), draw(&e.goal_stats))).collect()
}

/// The golden trajectories' inputs of `task`: every recorded observation with its episode's
/// desired goal, and again with an achieved goal of a later step (a goal HER relabels with).
fn recorded_inputs(task: TaskId) -> Vec<(Vec<f32>, Vec<f32>)> {
    let rows = |v: &Value| -> Vec<Vec<f32>> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect())
            .collect()
    };
    let mut out = Vec::new();
    for file in erher_tests::golden_files().expect("reference dir: set ERHER_REFERENCE") {
        let v: Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
        if v["env_id"].as_str().unwrap().parse::<TaskId>().unwrap() != task {
            continue;
        }
        for ep in v["episodes"].as_array().unwrap() {
            let (obs, desired, achieved) =
                (rows(&ep["observation"]), rows(&ep["desired_goal"]), rows(&ep["achieved_goal"]));
            assert_eq!(obs.len(), desired.len());
            for (t, o) in obs.iter().enumerate() {
                out.push((o.clone(), desired[t].clone()));
                out.push((o.clone(), achieved[(t + 7) % achieved.len()].clone()));
            }
        }
    }
    out
}

fn write_f32(path: &Path, rows: &[(Vec<f32>, Vec<f32>)]) {
    let bytes: Vec<u8> = rows.iter().flat_map(|(o, g)| o.iter().chain(g)).flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

/// How many input values each clip changes: (raw ±clip_obs, normalized ±norm_clip).
fn clip_counts(e: &PolicyExport, rows: &[(Vec<f32>, Vec<f32>)]) -> (usize, usize) {
    let (mut raw, mut norm) = (0, 0);
    for (o, g) in rows {
        for (v, s) in [(o, &e.obs_stats), (g, &e.goal_stats)] {
            for ((&x, &m), &sd) in v.iter().zip(&s.mean).zip(&s.std) {
                let c = x.clamp(-e.clip.clip_obs, e.clip.clip_obs);
                raw += usize::from(c != x);
                norm += usize::from(((c - m) / sd).abs() > e.clip.clip);
            }
        }
    }
    (raw, norm)
}

/// onnxruntime's actions on `rows` against `ActorPolicy::act`: the max abs difference.
fn max_diff(model: &Path, e: &PolicyExport, rows: &[(Vec<f32>, Vec<f32>)], dir: &Path, tag: &str) -> f32 {
    let (input, output) = (dir.join(format!("{tag}.in.f32")), dir.join(format!("{tag}.out.f32")));
    write_f32(&input, rows);
    let out = check_onnx(&[model, Path::new("--inputs"), &input, Path::new("--out"), &output]);
    assert!(out.status.success(), "check_onnx.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let got: Vec<f32> =
        std::fs::read(&output).unwrap().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
    let act_dim = e.task.spec().act_dim;
    assert_eq!(got.len(), rows.len() * act_dim, "{tag}: actions of every row");
    let mut pi = e.to_actor_policy().unwrap();
    let mut u = vec![0.0f32; act_dim];
    let mut max = 0.0f32;
    for (i, ((o, g), ort)) in rows.iter().zip(got.chunks_exact(act_dim)).enumerate() {
        pi.act(o, g, &mut u);
        for (a, b) in u.iter().zip(ort) {
            let d = (a - b).abs();
            assert!(d <= TOL, "{tag} row {i}: rust {u:?}, onnxruntime {ort:?} (|Δ| = {d:e} > {TOL:e})");
            max = max.max(d);
        }
    }
    max
}

#[test]
fn onnxruntime_matches_the_rust_forward_pass_on_every_task() {
    let dir = tempfile::tempdir().unwrap();
    let mut report = Vec::new();
    for (k, task) in TaskId::ALL.into_iter().enumerate() {
        let e = random_export(task, 100 + k as u64);
        let pdir = dir.path().join(task.name()).join(export::POLICY_SUBDIR);
        export::write_policy(&pdir, &e).unwrap();
        let model = pdir.join(export::ONNX_FILE);
        assert_eq!(std::fs::read(&model).unwrap(), onnx::to_bytes(&e).unwrap(), "{task}: the export's policy.onnx");

        let random = random_inputs(&e, RANDOM_ROWS, 7 + k as u64);
        let recorded = recorded_inputs(task);
        assert!(recorded.len() >= 100, "{task}: {} recorded inputs", recorded.len());
        let (raw, norm) = clip_counts(&e, &random);
        let values = random.len() * (task.spec().obs_dim + task.spec().goal_dim);
        assert!(
            raw > values / 20 && norm > values / 20 && norm < values / 2,
            "{task}: clips hit {raw}, {norm} of {values}"
        );

        let d_random = max_diff(&model, &e, &random, dir.path(), &format!("{task}-random"));
        let d_recorded = max_diff(&model, &e, &recorded, dir.path(), &format!("{task}-recorded"));
        // The same inputs through the identity clip settings of a trained run.
        let mut wide = e.clone();
        wide.clip = NormClip::default();
        let wide_model = dir.path().join(format!("{task}-default-clips.onnx"));
        onnx::write_onnx(&wide_model, &wide).unwrap();
        let d_default = max_diff(&wide_model, &wide, &recorded, dir.path(), &format!("{task}-default"));
        report.push(format!(
            "{task}: {} random inputs (clip_obs hit {raw}, norm_clip hit {norm} of {values} values): max |Δ| {d_random:e}; \
             {} recorded: {d_recorded:e}; recorded, default clips: {d_default:e}",
            random.len(),
            recorded.len()
        ));
    }
    for line in &report {
        eprintln!("{line}");
    }
}

/// The model bytes with `edit` applied, re-encoded with a valid CRC entry (so that what refuses
/// the result is onnxruntime's loader, not the checksum).
fn edited(e: &PolicyExport, edit: impl FnOnce(&mut proto::ModelProto)) -> Vec<u8> {
    let bytes = onnx::to_bytes(e).unwrap();
    let mut m = onnx::decode_checked(Path::new("policy.onnx"), &bytes).unwrap();
    edit(&mut m);
    onnx::encode(&m)
}

fn initializer<'a>(m: &'a mut proto::ModelProto, name: &str) -> &'a mut proto::TensorProto {
    let g = m.graph.as_mut().unwrap();
    g.initializer.iter_mut().find(|t| t.name.as_deref() == Some(name)).unwrap()
}

/// Asserts the checker refuses `file`: exit status 2, one `check_onnx: error:` line naming it.
fn assert_refused(file: &Path, what: &str, expect: &[&str]) -> String {
    let out = check_onnx(&[file]);
    let err = String::from_utf8_lossy(&out.stderr).trim().to_string();
    assert_eq!(out.status.code(), Some(2), "{what}: {err}");
    assert!(err.starts_with("check_onnx: error: ") && err.lines().count() == 1, "{what}: {err}");
    assert!(err.contains(&file.display().to_string()), "{what}: the error names the file: {err}");
    for e in expect {
        assert!(err.contains(e), "{what}: `{e}` in {err}");
    }
    eprintln!("{what}: {err}");
    err
}

#[test]
fn corrupt_and_wrong_shape_models_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let e = random_export(TaskId::FetchPush, 3);
    let good = onnx::to_bytes(&e).unwrap();
    let path = dir.path().join("policy.onnx");
    std::fs::write(&path, &good).unwrap();
    let out = check_onnx(&[&path]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("FetchPush-v4"));

    // Truncated: the protobuf no longer parses (onnxruntime's loader refuses it).
    for cut in [good.len() / 2, good.len() - 30, 7] {
        std::fs::write(&path, &good[..cut]).unwrap();
        assert_refused(&path, &format!("truncated to {cut} bytes"), &["onnxruntime refuses the model"]);
    }
    // A flipped byte in the structure (the graph's length prefix): the loader refuses it.
    // prost writes the fields in tag order: the graph (field 7) follows fields 1-6.
    let mut b = good.clone();
    let mut head = onnx::model(&e).unwrap();
    (head.graph, head.opset_import, head.metadata_props) = (None, vec![], vec![]);
    let at = head.encode_to_vec().len();
    assert_eq!(b[at], 0x3a, "the graph's tag");
    assert!(b[at + 1] & b[at + 2] & 0x80 != 0 && b[at + 3] & 0x80 == 0, "a 3-byte length");
    b[at + 3] ^= 0x40; // the length now runs 1 MiB past the end of the file
    std::fs::write(&path, &b).unwrap();
    assert_refused(&path, "flipped graph length", &["onnxruntime refuses the model"]);
    // A flipped bit in a weight is still a valid model: the CRC-32 refuses it.
    let mut b = good.clone();
    let w = onnx::model(&e).unwrap().graph.unwrap().initializer[8].raw_data.clone().unwrap();
    let at = b.windows(w.len()).position(|x| x == w.as_slice()).unwrap() + w.len() / 2;
    b[at] ^= 0x10;
    std::fs::write(&path, &b).unwrap();
    assert_refused(&path, "flipped weight bit", &["CRC-32", "corrupted"]);
    // Garbage.
    std::fs::write(&path, b"not a model at all").unwrap();
    assert_refused(&path, "garbage", &["onnxruntime refuses the model"]);

    // Wrong shapes, with valid checksums: onnxruntime's loader refuses the graph.
    let wrong = dir.path().join("wrong.onnx");
    std::fs::write(
        &wrong,
        edited(&e, |m| {
            let t = initializer(m, "actor.l1.weight");
            t.dims = vec![64, 63];
            t.raw_data.as_mut().unwrap().truncate(64 * 63 * 4);
        }),
    )
    .unwrap();
    assert_refused(&wrong, "a 64 × 63 hidden weight", &["onnxruntime refuses the model", "l1_gemm"]);
    std::fs::write(
        &wrong,
        edited(&e, |m| {
            let t = initializer(m, "obs_mean");
            t.raw_data.as_mut().unwrap().truncate(4 * 24);
        }),
    )
    .unwrap();
    assert_refused(&wrong, "obs_mean with 24 of its 25 values", &["onnxruntime refuses the model", "obs_mean"]);
    // A model of another width than the inputs it is given.
    let reach = dir.path().join("reach.onnx");
    onnx::write_onnx(&reach, &random_export(TaskId::FetchReach, 4)).unwrap();
    let input = dir.path().join("push.in.f32");
    write_f32(&input, &random_inputs(&e, 3, 1));
    let out = check_onnx(&[&reach, Path::new("--inputs"), &input]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("push.in.f32") && err.contains("rows of 10 + 3"), "{err}");
}

#[test]
fn the_export_command_writes_the_exports_model() {
    let learner = erher_tests::learner_bin().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let e = random_export(TaskId::HandReach, 5);
    let run = dir.path().join("run");
    export::write_policy(&run.join(export::POLICY_SUBDIR), &e).unwrap();
    let out_file = dir.path().join("hand.onnx");
    let out = Command::new(&learner)
        .args(["export", "--format", "onnx", "--policy"])
        .arg(&run)
        .arg("--out")
        .arg(&out_file)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read(&out_file).unwrap(), onnx::to_bytes(&e).unwrap());
    let out = check_onnx(&[&out_file]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // A folder as --out, and a --policy that holds no export: one error line, exit 2.
    for (policy, target, expect) in [(&run, dir.path(), "a folder"), (&dir.path().join("none"), &out_file, "none")] {
        let out = Command::new(&learner)
            .args(["export", "--format", "onnx", "--policy"])
            .arg(policy)
            .arg("--out")
            .arg(target)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.starts_with("error: ") && err.trim().lines().count() == 1 && err.contains(expect), "{err}");
    }
}
