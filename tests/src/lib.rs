//! erher-tests: workspace-level integration tests (see `tests/`), plus the helpers they share:
//! locating the workspace, the reference data and the workspace binaries.
//!
//! The tests that run `erher-actor` as a process need the binary of the same profile next to the
//! test executable (`target/<profile>/erher-actor`). [`actor_bin`] builds it with
//! `cargo build -p erher-actor --bin erher-actor` on first use (a no-op when it is up to date), so
//! `cargo test -p erher-tests` works on its own; building the binaries first
//! (`cargo build -p erher-actor && cargo test -p erher-tests`) does the same ahead of time.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The workspace root (the parent of this crate).
pub fn workspace_root() -> PathBuf {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    here.parent().map_or_else(|| here.to_path_buf(), Path::to_path_buf)
}

/// The reference directory: `$ERHER_REFERENCE`, else `<workspace>/../shared/reference`.
pub fn reference_dir() -> PathBuf {
    match std::env::var_os("ERHER_REFERENCE") {
        Some(v) if !v.is_empty() => PathBuf::from(v),
        _ => workspace_root().join("..").join("shared").join("reference"),
    }
}

/// The golden files for Debian's MuJoCo 2.2.2: every `*.json` in `reference/mujoco-2.2.2/`,
/// sorted.
pub fn golden_files() -> std::io::Result<Vec<PathBuf>> {
    let dir = reference_dir().join("mujoco-2.2.2");
    let mut files = Vec::new();
    for entry in std::fs::read_dir(&dir)? {
        let p = entry?.path();
        if p.extension().is_some_and(|e| e == "json") {
            files.push(p);
        }
    }
    files.sort();
    Ok(files)
}

/// `target/<profile>/`, the directory of the workspace binaries for the running test's profile:
/// the test executable lives in `target/<profile>/deps/`.
pub fn profile_dir() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    Some(exe.parent()?.parent()?.to_path_buf())
}

/// The path of a workspace binary of the running profile (not built; see [`actor_bin`]).
pub fn bin_path(name: &str) -> Option<PathBuf> {
    Some(profile_dir()?.join(format!("{name}{}", std::env::consts::EXE_SUFFIX)))
}

/// The `erher-actor` binary, built (once per test process) if needed.
pub fn actor_bin() -> Result<PathBuf, String> {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BUILT.get_or_init(|| build_bin("erher-actor", "erher-actor")).clone()
}

/// The `erher-learner` binary, built (once per test process) if needed.
pub fn learner_bin() -> Result<PathBuf, String> {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BUILT.get_or_init(|| build_bin("erher-learner", "erher-learner")).clone()
}

fn build_bin(package: &str, bin: &str) -> Result<PathBuf, String> {
    let path = bin_path(bin).ok_or("cannot locate the test executable's target directory")?;
    let profile_dir = profile_dir().ok_or("cannot locate target/<profile>")?;
    let target_dir = profile_dir.parent().ok_or("target/<profile> has no parent")?;
    let profile = profile_dir.file_name().and_then(|n| n.to_str()).unwrap_or("debug");
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(workspace_root())
        .args(["build", "--quiet", "-p", package, "--bin", bin, "--target-dir"])
        .arg(target_dir);
    if profile == "release" {
        cmd.arg("--release");
    } else if profile != "debug" {
        cmd.args(["--profile", profile]);
    }
    let status = cmd.status().map_err(|e| format!("cannot run cargo build for {bin}: {e}"))?;
    if !status.success() {
        return Err(format!("cargo build -p {package} --bin {bin} failed ({status})"));
    }
    if path.is_file() { Ok(path) } else { Err(format!("{} missing after cargo build", path.display())) }
}
