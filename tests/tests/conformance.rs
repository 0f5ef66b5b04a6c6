//! Conformance of the five tasks with gymnasium-robotics 1.4.2 on Debian's MuJoCo 2.2.2: replays
//! every golden file in `reference/mujoco-2.2.2/` (through the library and through the
//! `erher-actor replay` binary) and checks setup constants, trajectories, rewards and success
//! flags, plus the error paths (unknown task, missing assets, corrupt XML, malformed reference).

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use erher_actor::env::{EnvError, GoalEnv};
use erher_actor::mujoco::{Data, Model};
use erher_actor::replay::{self, ReplayEpisode};
use erher_actor::tasks::{self, FetchConfig, FetchEnv, HandEnv};
use erher_common::{TaskId, goal};
use rand::SeedableRng;
use serde_json::Value;

/// Tolerance of the observation/goal comparison (tasks.md allows 1e-12; we require 1e-9 on
/// everything and much tighter on the state below).
const TOL: f64 = 1e-9;
/// Tolerance on qpos/qvel after each step (observed: exact).
const STATE_TOL: f64 = 1e-12;

fn assets() -> PathBuf {
    tasks::find_assets_dir().expect("assets dir: source .deps/env.sh or run deploy/setup.sh")
}

fn golden() -> Vec<PathBuf> {
    let files = erher_tests::golden_files().expect("reference dir: set ERHER_REFERENCE");
    assert!(files.len() >= 6, "expected the 6 golden files, found {files:?}");
    assert!(
        files.iter().any(|f| f.ends_with("FetchPush-v4_scripted_seed1.json")),
        "the contact-rich scripted file must be covered"
    );
    files
}

fn load(file: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap()
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn task_of(v: &Value) -> TaskId {
    v["env_id"].as_str().unwrap().parse().unwrap()
}

/// Compares a `T × d` matrix with the golden one; returns the max abs error.
fn cmp_matrix(what: &str, got: &[Vec<f64>], want: &Value, tol: f64) -> f64 {
    let want = want.as_array().unwrap_or_else(|| panic!("{what}: not an array"));
    assert_eq!(got.len(), want.len(), "{what}: row count");
    let mut max = 0.0f64;
    for (t, (g, w)) in got.iter().zip(want).enumerate() {
        let w = numbers(w);
        assert_eq!(g.len(), w.len(), "{what}[{t}]: length");
        for (k, (a, b)) in g.iter().zip(&w).enumerate() {
            let e = (a - b).abs();
            assert!(e <= tol, "{what}[{t}][{k}]: got {a:e}, golden {b:e} (|Δ| = {e:e} > {tol:e})");
            max = max.max(e);
        }
    }
    max
}

/// Compares a nullable per-step series bit for bit (reward: the sign of −0.0 matters).
fn cmp_series_bits(what: &str, got: &[Option<f64>], want: &Value) {
    let want = want.as_array().unwrap();
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (t, (g, w)) in got.iter().zip(want).enumerate() {
        match (g, w.as_f64()) {
            (None, None) => assert!(w.is_null(), "{what}[{t}]"),
            (Some(g), Some(w)) => assert_eq!(g.to_bits(), w.to_bits(), "{what}[{t}]: got {g:?}, golden {w:?}"),
            _ => panic!("{what}[{t}]: got {g:?}, golden {w}"),
        }
    }
}

/// Everything the output file contains, against the golden episode.
fn check_outputs(file: &Path, got: &ReplayEpisode, want: &Value) {
    let name = file.file_name().unwrap().to_string_lossy();
    cmp_matrix(&format!("{name}: observation"), &got.observation, &want["observation"], TOL);
    cmp_matrix(&format!("{name}: achieved_goal"), &got.achieved_goal, &want["achieved_goal"], TOL);
    cmp_matrix(&format!("{name}: desired_goal"), &got.desired_goal, &want["desired_goal"], TOL);
    cmp_series_bits(&format!("{name}: reward"), &got.reward, &want["reward"]);
    cmp_series_bits(&format!("{name}: is_success"), &got.is_success, &want["is_success"]);
}

#[test]
fn library_replay_matches_every_golden_file() {
    let assets = assets();
    for file in golden() {
        let v = load(&file);
        let out = replay::replay_file(&file, &assets).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(out.env_id, v["env_id"].as_str().unwrap());
        let eps = v["episodes"].as_array().unwrap();
        assert_eq!(out.episodes.len(), eps.len());
        for (got, want) in out.episodes.iter().zip(eps) {
            check_outputs(&file, got, want);
            let name = file.file_name().unwrap().to_string_lossy();
            let eq = cmp_matrix(&format!("{name}: qpos"), &got.qpos, &want["qpos"], STATE_TOL);
            let ev = cmp_matrix(&format!("{name}: qvel"), &got.qvel, &want["qvel"], STATE_TOL);
            eprintln!("{name}: max |Δqpos| = {eq:e}, max |Δqvel| = {ev:e}");
            if let Some(time) = want.get("time") {
                assert_eq!(got.time, numbers(time), "{name}: time");
            }
            if let Some(tr) = want.get("truncated") {
                for (t, w) in tr.as_array().unwrap().iter().enumerate().skip(1) {
                    assert_eq!(Some(got.truncated[t]), w.as_bool(), "{name}: truncated[{t}]");
                }
            }
            if let Some(te) = want.get("terminated") {
                assert!(te.as_array().unwrap().iter().skip(1).all(|x| x == &Value::Bool(false)), "{name}");
            }
        }
    }
}

#[test]
fn scripted_push_has_fourteen_successes_with_negative_zero_reward() {
    let file = erher_tests::reference_dir().join("mujoco-2.2.2/FetchPush-v4_scripted_seed1.json");
    let out = replay::replay_file(&file, &assets()).unwrap();
    let ep = &out.episodes[0];
    let succ: Vec<usize> = (1..ep.is_success.len()).filter(|&t| ep.is_success[t] == Some(1.0)).collect();
    assert_eq!(succ, (16..=29).collect::<Vec<_>>());
    for &t in &succ {
        assert_eq!(ep.reward[t].unwrap().to_bits(), (-0.0f64).to_bits(), "reward[{t}]");
    }
    // The reward is recomputable from (ag, g) alone, as HER needs.
    for t in 1..ep.reward.len() {
        let r = goal::sparse_reward(&ep.achieved_goal[t], &ep.desired_goal[t], 0.05);
        assert_eq!(r.to_bits(), ep.reward[t].unwrap().to_bits());
    }
    assert!(ep.truncated[50] && !ep.truncated[49]);
}

#[test]
fn binary_replay_matches_every_golden_file() {
    let bin = erher_tests::actor_bin().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    for file in golden() {
        let out = tmp.path().join(file.file_name().unwrap());
        let o = Command::new(&bin)
            .args(["replay", "--reference"])
            .arg(&file)
            .arg("--out")
            .arg(&out)
            .arg("--assets")
            .arg(assets())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}: {}", file.display(), String::from_utf8_lossy(&o.stderr));
        let got = load(&out);
        let want = load(&file);
        assert_eq!(got["env_id"], want["env_id"]);
        let (ge, we) = (got["episodes"].as_array().unwrap(), want["episodes"].as_array().unwrap());
        assert_eq!(ge.len(), we.len());
        for (g, w) in ge.iter().zip(we) {
            assert_eq!(g.as_object().unwrap().len(), 5, "exactly the five output keys");
            let mat = |k: &str| -> Vec<Vec<f64>> { g[k].as_array().unwrap().iter().map(numbers).collect() };
            let ser = |k: &str| -> Vec<Option<f64>> { g[k].as_array().unwrap().iter().map(Value::as_f64).collect() };
            let rec = ReplayEpisode {
                observation: mat("observation"),
                achieved_goal: mat("achieved_goal"),
                desired_goal: mat("desired_goal"),
                reward: ser("reward"),
                is_success: ser("is_success"),
                qpos: vec![],
                qvel: vec![],
                time: vec![],
                truncated: vec![],
            };
            check_outputs(&file, &rec, w);
        }
    }
    // Nothing but the outputs is left behind (the temp file of the atomic write was renamed).
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), golden().len());
}

fn fetch_env(task: TaskId) -> FetchEnv {
    FetchEnv::new(task, tasks::load_model(task, &assets()).unwrap()).unwrap()
}

fn hand_env() -> HandEnv {
    HandEnv::new(tasks::load_model(TaskId::HandReach, &assets()).unwrap()).unwrap()
}

#[test]
fn setup_constants_equal_the_golden_files_exactly() {
    let mut checked = 0;
    for file in golden() {
        let v = load(&file);
        if v.get("initial_qpos_after_setup").is_none() {
            continue; // the scripted file has no setup constants
        }
        let task = task_of(&v);
        let (qpos, qvel, time) = if task == TaskId::HandReach {
            let env = hand_env();
            let s = env.setup_constants();
            assert_eq!(s.palm_xpos.to_vec(), numbers(&v["palm_xpos"]), "{task}: palm_xpos");
            assert_eq!(s.initial_goal.to_vec(), numbers(&v["initial_goal"]), "{task}: initial_goal");
            (s.initial_qpos.clone(), s.initial_qvel.clone(), s.initial_time)
        } else {
            let env = fetch_env(task);
            let s = env.setup_constants();
            assert_eq!(s.initial_gripper_xpos.to_vec(), numbers(&v["initial_gripper_xpos"]), "{task}");
            assert_eq!(s.height_offset, v.get("height_offset").and_then(Value::as_f64), "{task}: height_offset");
            (s.initial_qpos.clone(), s.initial_qvel.clone(), s.initial_time)
        };
        assert_eq!(qpos, numbers(&v["initial_qpos_after_setup"]), "{task}: initial qpos");
        assert_eq!(qvel, numbers(&v["initial_qvel_after_setup"]), "{task}: initial qvel");
        assert_eq!(time.to_bits(), v["initial_time"].as_f64().unwrap().to_bits(), "{task}: initial_time");
        checked += 1;
    }
    assert_eq!(checked, 5);
}

#[test]
fn reset_to_state_matches_golden_index_zero() {
    for file in golden() {
        let v = load(&file);
        let task = task_of(&v);
        let parsed = replay::parse_reference(&file).unwrap();
        let mut env = tasks::make_env(task, tasks::load_model(task, &assets()).unwrap()).unwrap();
        let ep = &parsed.episodes[0];
        env.reset_to(&ep.goal, ep.object_xy).unwrap();
        let w = &v["episodes"][0];
        let d: &Data = env.data();
        assert_eq!(d.qpos(), numbers(&w["qpos"][0]).as_slice(), "{task}: qpos[0]");
        assert_eq!(d.qvel(), numbers(&w["qvel"][0]).as_slice(), "{task}: qvel[0]");
        assert_eq!(d.ctrl(), numbers(&w["ctrl"][0]).as_slice(), "{task}: ctrl[0] (mj_resetData zeroes it)");
        if let Some(mp) = w.get("mocap_pos") {
            assert_eq!(d.mocap_pos(), numbers(&mp[0]).as_slice(), "{task}: mocap_pos[0]");
            assert_eq!(d.mocap_quat(), numbers(&w["mocap_quat"][0]).as_slice(), "{task}: mocap_quat[0]");
        }
        // After one step ctrl/mocap are what set_action + MuJoCo leave (normalised quaternion).
        env.step(&ep.actions[0]).unwrap();
        let d = env.data();
        cmp_matrix(
            &format!("{task}: ctrl[1]"),
            &[d.ctrl().to_vec()],
            &Value::Array(vec![w["ctrl"][1].clone()]),
            STATE_TOL,
        );
        if let Some(mp) = w.get("mocap_pos") {
            cmp_matrix(
                &format!("{task}: mocap_pos[1]"),
                &[d.mocap_pos().to_vec()],
                &Value::Array(vec![mp[1].clone()]),
                STATE_TOL,
            );
            let mq = Value::Array(vec![w["mocap_quat"][1].clone()]);
            cmp_matrix(&format!("{task}: mocap_quat[1]"), &[d.mocap_quat().to_vec()], &mq, STATE_TOL);
        }
    }
}

fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}

#[test]
fn seeded_resets_are_reproducible_and_follow_the_sampling_rules() {
    for task in TaskId::ALL {
        let model = tasks::load_model(task, &assets()).unwrap();
        let mut env = tasks::make_env(task, model.clone()).unwrap();
        let a = env.reset(&mut rng(7)).clone();
        let qa = env.data().qpos().to_vec();
        let b = env.reset(&mut rng(7)).clone();
        assert_eq!(a, b, "{task}: same seed, same obs and goal");
        assert_eq!(qa, env.data().qpos(), "{task}: same seed, same state");
        // Different seeds give different goals (HandReach returns the initial goal with
        // probability 0.1, so look at a few seeds).
        let differ = (8..13).filter(|&s| env.reset(&mut rng(s)).desired_goal != a.desired_goal).count();
        assert!(differ >= 3, "{task}: only {differ} of 5 other seeds gave a different goal");
        // A second env on the shared model agrees.
        let mut other = tasks::make_env(task, model).unwrap();
        assert_eq!(other.reset(&mut rng(7)), &a, "{task}: env on a shared model");
        assert_eq!(a.desired_goal.len(), task.spec().goal_dim);
        assert_eq!(a.observation.len(), task.spec().obs_dim);
    }
    // Sampling ranges (tasks.md §4.4, §4.5).
    for task in [TaskId::FetchReach, TaskId::FetchPush, TaskId::FetchPickAndPlace, TaskId::FetchSlide] {
        let mut env = fetch_env(task);
        let cfg = *FetchConfig::of(task).unwrap();
        let s = env.setup_constants().clone();
        let g0 = s.initial_gripper_xpos;
        let mut r = rng(42);
        let mut in_air = 0;
        for _ in 0..200 {
            env.reset(&mut r);
            let goal = env.obs().desired_goal.clone();
            for k in 0..2 {
                let off = goal[k] - g0[k] - cfg.target_offset[k];
                assert!(off.abs() <= cfg.target_range, "{task}: goal[{k}] off by {off}");
            }
            if let Some(h) = s.height_offset {
                let q = env.data().qpos();
                let d = ((q[15] - g0[0]).powi(2) + (q[16] - g0[1]).powi(2)).sqrt();
                assert!(d >= 0.1, "{task}: object too close to the gripper ({d})");
                assert!((q[15] - g0[0]).abs() <= cfg.obj_range && (q[16] - g0[1]).abs() <= cfg.obj_range);
                assert_eq!(q[17], s.initial_qpos[17], "{task}: object z kept");
                if cfg.target_in_the_air {
                    assert!(goal[2] >= h && goal[2] <= h + 0.45);
                    in_air += usize::from(goal[2] > h);
                } else {
                    assert_eq!(goal[2], h, "{task}: goal z = height_offset");
                }
            } else {
                assert!((goal[2] - g0[2]).abs() <= cfg.target_range);
            }
        }
        if cfg.target_in_the_air && cfg.has_object {
            assert!((60..140).contains(&in_air), "{task}: about half the goals in the air, got {in_air}/200");
        }
    }
    // HandReach: about 10% of the goals are the initial goal (distance 0 after reset).
    let mut env = hand_env();
    let g0 = env.setup_constants().initial_goal;
    let mut r = rng(3);
    let initial = (0..300).filter(|_| env.reset(&mut r).desired_goal == g0).count();
    assert!((10..60).contains(&initial), "{initial}/300 initial goals");
}

#[test]
fn episode_rules_truncation_and_reward() {
    for task in TaskId::ALL {
        let mut env = tasks::make_env(task, tasks::load_model(task, &assets()).unwrap()).unwrap();
        env.reset(&mut rng(1));
        let a = vec![0.3; task.spec().act_dim];
        for t in 1..=50 {
            let o = env.step(&a).unwrap();
            assert_eq!(o.truncated, t == 50, "{task}: truncated at {t}");
            let obs = env.obs();
            let thr = task.spec().distance_threshold;
            assert_eq!(o.reward.to_bits(), goal::sparse_reward(&obs.achieved_goal, &obs.desired_goal, thr).to_bits());
            assert_eq!(o.is_success, goal::is_success(&obs.achieved_goal, &obs.desired_goal, thr));
        }
        let bad = vec![0.0; task.spec().act_dim + 1];
        assert!(matches!(env.step(&bad), Err(EnvError::ActionShape { .. })), "{task}");
        assert!(matches!(env.reset_to(&[0.0; 2], None), Err(EnvError::GoalShape { .. })), "{task}");
    }
}

#[test]
fn actions_are_clipped() {
    let mut a = fetch_env(TaskId::FetchPickAndPlace);
    let mut b = fetch_env(TaskId::FetchPickAndPlace);
    a.reset_to(&[1.3, 0.7, 0.5], Some([1.2, 0.6])).unwrap();
    b.reset_to(&[1.3, 0.7, 0.5], Some([1.2, 0.6])).unwrap();
    a.step(&[5.0, -7.0, 1.5, 9.0]).unwrap();
    b.step(&[1.0, -1.0, 1.0, 1.0]).unwrap();
    assert_eq!(a.obs(), b.obs());
}

#[test]
fn envs_on_one_model_run_in_parallel_threads_like_sequentially() {
    let model: Arc<Model> = tasks::load_model(TaskId::FetchPush, &assets()).unwrap();
    let run = |model: Arc<Model>, seed: u64| {
        let mut env = tasks::make_env(TaskId::FetchPush, model).unwrap();
        env.reset(&mut rng(seed));
        for _ in 0..10 {
            env.step(&[0.5, -0.2, 0.1, 0.0]).unwrap();
        }
        env.obs().clone()
    };
    let seq: Vec<_> = (0..2).map(|s| run(model.clone(), s)).collect();
    let par: Vec<_> = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..2)
            .map(|s| {
                let m = model.clone();
                sc.spawn(move || run(m, s))
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(seq, par);
}

#[test]
fn unknown_task_id_is_an_error() {
    let e = "FetchReach-v1".parse::<TaskId>().unwrap_err().to_string();
    assert!(e.contains("FetchReach-v1"), "{e}");
    // A model of the wrong task names what is missing.
    let hand_model = tasks::load_model(TaskId::HandReach, &assets()).unwrap();
    let e = tasks::make_env(TaskId::FetchPush, hand_model).err().unwrap().to_string();
    assert!(e.contains("robot0:grip") && e.contains("reach.xml"), "{e}");
}

#[test]
fn missing_asset_dir_is_named() {
    let e = tasks::load_model(TaskId::FetchPush, Path::new("/nonexistent/erher-assets")).unwrap_err();
    assert!(matches!(e, EnvError::AssetsMissing(_)));
    let s = e.to_string();
    assert!(s.contains("/nonexistent/erher-assets") && s.contains("deploy/setup.sh"), "{s}");
    // An assets dir without the task's XML names the file.
    let tmp = tempfile::tempdir().unwrap();
    let s = tasks::load_model(TaskId::FetchSlide, tmp.path()).unwrap_err().to_string();
    assert!(s.contains("fetch/slide.xml") && s.contains("does not exist"), "{s}");
}

#[test]
fn corrupt_xml_gives_mujocos_error_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir(tmp.path().join("fetch")).unwrap();
    let xml = tmp.path().join("fetch/reach.xml");
    let good = std::fs::read_to_string(assets().join("fetch/reach.xml")).unwrap();
    std::fs::write(&xml, &good[..good.len() / 2]).unwrap();
    let s = tasks::load_model(TaskId::FetchReach, tmp.path()).unwrap_err().to_string();
    assert!(s.contains("fetch/reach.xml") && s.contains("could not load"), "{s}");
    assert!(!s.contains('\n'));
}

/// Runs `erher-actor replay` on `reference`; returns (exit code, stderr).
fn run_replay(reference: &Path, extra: &[&str]) -> (Option<i32>, String, PathBuf) {
    let bin = erher_tests::actor_bin().unwrap();
    let out = reference.with_extension("out.json");
    let o = Command::new(bin)
        .args(["replay", "--reference"])
        .arg(reference)
        .arg("--out")
        .arg(&out)
        .args(extra)
        .output()
        .unwrap();
    (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned(), out)
}

#[test]
fn malformed_references_fail_with_one_line_naming_the_field_and_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let base = load(&erher_tests::reference_dir().join("mujoco-2.2.2/FetchPush-v4.json"));
    let mut cases: Vec<(&str, String, &str)> = Vec::new();
    let mut v = base.clone();
    v["episodes"][0]["goal"] = serde_json::json!([1.0, 2.0]);
    cases.push(("short_goal", v.to_string(), "episodes[0].goal: expected 3 numbers, got 2"));
    let mut v = base.clone();
    v["episodes"][0]["goal"][1] = serde_json::json!("x");
    cases.push(("string_in_goal", v.to_string(), "episodes[0].goal[1]: expected a number, got a string"));
    let mut v = base.clone();
    v["env_id"] = serde_json::json!("FetchFoo-v4");
    cases.push(("unknown_env", v.to_string(), "env_id: unknown task `FetchFoo-v4`"));
    let mut v = base.clone();
    v["actions"][3] = serde_json::json!([0.1, 0.2, 0.3]);
    cases.push(("short_action", v.to_string(), "actions[3]: expected 4 numbers, got 3"));
    let mut v = base.clone();
    v["episodes"][0].as_object_mut().unwrap().remove("qpos_after_reset");
    v["episodes"][0].as_object_mut().unwrap().remove("qpos");
    cases.push(("no_object_xy", v.to_string(), "episodes[0].qpos_after_reset: missing"));
    let mut v = base.clone();
    v.as_object_mut().unwrap().remove("episodes");
    cases.push(("no_episodes", v.to_string(), "episodes: missing"));
    cases.push(("truncated_json", base.to_string()[..500].to_string(), "invalid JSON"));
    cases.push(("not_an_object", "[1, 2]".to_string(), "expected a JSON object"));

    for (name, text, msg) in &cases {
        let file = tmp.path().join(format!("{name}.json"));
        std::fs::write(&file, text).unwrap();
        let (code, stderr, out) = run_replay(&file, &[]);
        assert_eq!(code, Some(2), "{name}: {stderr}");
        let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
        assert_eq!(lines.len(), 1, "{name}: {stderr}");
        assert!(lines[0].contains(&file.display().to_string()) && lines[0].contains(msg), "{name}: {stderr}");
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
        assert!(!out.exists(), "{name}: no output on error");
    }

    // A missing reference file and a missing assets dir.
    let missing = tmp.path().join("nope.json");
    let (code, stderr, _) = run_replay(&missing, &[]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("nope.json") && stderr.contains("cannot read"), "{stderr}");
    let good = erher_tests::reference_dir().join("mujoco-2.2.2/FetchReach-v4.json");
    let copy = tmp.path().join("reach.json");
    std::fs::copy(&good, &copy).unwrap();
    let (code, stderr, _) = run_replay(&copy, &["--assets", "/nonexistent/erher-assets"]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("/nonexistent/erher-assets") && stderr.contains("deploy/setup.sh"), "{stderr}");
}

#[test]
fn replay_accepts_the_other_layout_and_dense_ids() {
    // Move the goal and the actions of a random-action file into the scripted layout (goal at
    // the top level, object xy from qpos[0]) and rename it to the Dense id.
    let tmp = tempfile::tempdir().unwrap();
    let src = erher_tests::reference_dir().join("mujoco-2.2.2/FetchSlide-v4.json");
    let mut v = load(&src);
    let ep = v["episodes"][0].as_object_mut().unwrap();
    let g = ep.remove("goal").unwrap();
    ep.remove("qpos_after_reset");
    v["goal"] = g;
    v["env_id"] = serde_json::json!("FetchSlideDense-v4");
    let file = tmp.path().join("slide_dense.json");
    std::fs::write(&file, v.to_string()).unwrap();
    let out = replay::replay_file(&file, &assets()).unwrap();
    let golden = load(&src);
    let ep = &out.episodes[0];
    cmp_matrix("observation", &ep.observation, &golden["episodes"][0]["observation"], TOL);
    for t in 1..ep.reward.len() {
        let d = goal::goal_distance(&ep.achieved_goal[t], &ep.desired_goal[t]);
        assert_eq!(ep.reward[t], Some(-d), "dense reward at {t}");
    }
}
