//! erher-tests: workspace-level integration tests (see `tests/`), plus the helpers they share:
//! locating the workspace, the reference data and the workspace binaries.
//!
//! The tests that run `erher-actor` as a process need the binary of the same profile next to the
//! test executable (`target/<profile>/erher-actor`). [`runtime_bins`] builds them with
//! `cargo build -p erher-learner -p erher-actor --bins` (launch.sh's command) on first use (a
//! no-op when they are up to date), so `cargo test -p erher-tests` works on its own.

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

/// Whether the running tests are a debug build (scripts then get `--debug`, to reuse its binaries).
pub fn debug_build() -> bool {
    profile_dir().is_none_or(|p| p.file_name().is_some_and(|n| n == "debug"))
}

/// The path of a workspace binary of the running profile (not built; see [`actor_bin`]).
pub fn bin_path(name: &str) -> Option<PathBuf> {
    Some(profile_dir()?.join(format!("{name}{}", std::env::consts::EXE_SUFFIX)))
}

/// The `erher-actor` binary, built (once per test process) if needed.
pub fn actor_bin() -> Result<PathBuf, String> {
    runtime_bins().map(|(_, actor)| actor)
}

/// The transport benchmark (the `bench_transport` example of `erher-common`), built (once per
/// test process) if needed, with the learner in the package selection (see [`cargo_build`]).
pub fn bench_transport_bin() -> Result<PathBuf, String> {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BUILT
        .get_or_init(|| {
            let path = profile_dir().ok_or("cannot locate target/<profile>")?.join("examples").join("bench_transport");
            cargo_build(&["-p", "erher-common", "-p", "erher-learner", "--example", "bench_transport"])?;
            if path.is_file() { Ok(path) } else { Err(format!("{} missing after cargo build", path.display())) }
        })
        .clone()
}

/// The `erher-learner` binary, built (once per test process) if needed.
pub fn learner_bin() -> Result<PathBuf, String> {
    runtime_bins().map(|(learner, _)| learner)
}

/// `cargo build --quiet ARGS` for the running test's profile and target directory, with the
/// remote transport (the tests run remote actors), as `deploy/test.sh` builds: it writes the
/// marker that keeps later builds of the scripts there with it (`deploy/cargo-features.sh`).
///
/// Every build here names `erher-learner` among its packages, as `deploy/launch.sh` and
/// `deploy/test.sh` do: cargo resolves features over the selected packages, and a selection
/// without the learner (whose build-dependencies pin the host-side features) would build bindgen
/// and iceoryx2 again and swap the workspace's binaries for differently-featured ones.
fn cargo_build(args: &[&str]) -> Result<(), String> {
    let profile_dir = profile_dir().ok_or("cannot locate target/<profile>")?;
    let target_dir = profile_dir.parent().ok_or("target/<profile> has no parent")?;
    let profile = profile_dir.file_name().and_then(|n| n.to_str()).unwrap_or("debug");
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(workspace_root()).args(["build", "--quiet"]).args(args).arg("--target-dir").arg(target_dir);
    cmd.args(["--features", REMOTE_FEATURES]);
    if profile == "release" {
        cmd.arg("--release");
    } else if profile != "debug" {
        cmd.args(["--profile", profile]);
    }
    let status = cmd.status().map_err(|e| format!("cannot run cargo build {}: {e}", args.join(" ")))?;
    if !status.success() {
        return Err(format!("cargo build {} failed ({status})", args.join(" ")));
    }
    let marker = profile_dir.join(".erher-remote");
    std::fs::write(&marker, b"").map_err(|e| format!("cannot write {}: {e}", marker.display()))
}

/// The features of the remote transport, as `deploy/cargo-features.sh` names them.
pub const REMOTE_FEATURES: &str = "erher-learner/remote,erher-actor/remote";

/// `erher-learner` and `erher-actor`, built (once per test process) with the one cargo command
/// `deploy/launch.sh` uses (`cargo build -p erher-learner -p erher-actor --bins`), so a later
/// build by the launcher with the same target directory is a no-op.
pub fn runtime_bins() -> Result<(PathBuf, PathBuf), String> {
    static BUILT: OnceLock<Result<(PathBuf, PathBuf), String>> = OnceLock::new();
    BUILT
        .get_or_init(|| {
            let learner = bin_path("erher-learner").ok_or("cannot locate the test executable's target directory")?;
            let actor = bin_path("erher-actor").ok_or("cannot locate the test executable's target directory")?;
            cargo_build(&["-p", "erher-learner", "-p", "erher-actor", "--bins"])?;
            for p in [&learner, &actor] {
                if !p.is_file() {
                    return Err(format!("{} missing after cargo build", p.display()));
                }
            }
            Ok((learner, actor))
        })
        .clone()
}

// ---------------------------------------------------------------------------------------------
// Helpers of the distributed-runtime tests (`tests/distributed.rs`): real learner and actor
// processes, bounded in time, leaving nothing behind.

use std::os::unix::process::{CommandExt as _, ExitStatusExt as _};
use std::process::{Child, ExitStatus};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError, mpsc};
use std::time::{Duration, Instant};

/// The target directory of the running test (`target/`, the parent of [`profile_dir`]).
pub fn target_dir() -> Option<PathBuf> {
    profile_dir()?.parent().map(Path::to_path_buf)
}

/// A run id unique on this host (pid, a counter and the clock), valid for the transport
/// (1–32 characters of `[A-Za-z0-9-]`). `tag` (letters and digits, up to 6) makes it readable.
pub fn unique_run_id(tag: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    let tag: String = tag.chars().filter(char::is_ascii_alphanumeric).take(6).collect();
    let mut id = format!("t{tag}-{:x}-{n:x}-{nanos:x}", std::process::id());
    id.truncate(32);
    id
}

/// The iceoryx2 file prefix of a run (`erher_<run_id>_`, as `erher_common::transport::ipc`).
pub fn run_file_prefix(run_id: &str) -> String {
    format!("erher_{run_id}_")
}

/// Every file of run `run_id` still in `/dev/shm` or under the iceoryx2 root path.
pub fn run_files_left(run_id: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, depth: usize, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let p = e.path();
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                if depth < 6 {
                    walk(&p, prefix, depth + 1, out);
                }
            } else if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(p);
            }
        }
    }
    let prefix = run_file_prefix(run_id);
    let root = iceoryx2::config::Config::global_config().global.root_path().as_str().to_string();
    let mut out = Vec::new();
    for dir in ["/dev/shm", root.as_str()] {
        walk(Path::new(dir), &prefix, 0, &mut out);
    }
    out
}

/// Every process (other than this one) whose command line contains `needle`: `(pid, cmdline)`.
pub fn processes_with(needle: &str) -> Vec<(u32, String)> {
    let me = std::process::id();
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else { return out };
    for e in entries.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
        if pid == me {
            continue;
        }
        let Ok(raw) = std::fs::read(e.path().join("cmdline")) else { continue };
        let cmdline = String::from_utf8_lossy(&raw).replace('\0', " ");
        if cmdline.contains(needle) {
            out.push((pid, cmdline.trim_end().to_string()));
        }
    }
    out
}

/// CPU time (user + system) a process has used so far, from `/proc/<pid>/stat`.
pub fn cpu_time(pid: u32) -> Option<Duration> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may contain spaces): state is field 3, utime 14, stime 15.
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    let hz = if hz > 0 { hz as u64 } else { 100 };
    Some(Duration::from_nanos(ticks.saturating_mul(1_000_000_000) / hz))
}

/// Sends `sig` to `pid` (a process group if `pid` is negative). Whether it was delivered.
pub fn send_signal(pid: i32, sig: i32) -> bool {
    // SAFETY: kill has no memory-safety preconditions.
    unsafe { libc::kill(pid, sig) == 0 }
}

struct Entry {
    name: String,
    child: Child,
    /// Leads its own process group (killed as a group, e.g. a launcher script and its children).
    group: bool,
    status: Option<ExitStatus>,
}

#[derive(Default)]
struct ProcTable {
    entries: Mutex<Vec<Entry>>,
}

impl ProcTable {
    fn lock(&self) -> MutexGuard<'_, Vec<Entry>> {
        self.entries.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn kill_all(&self) {
        let mut entries = self.lock();
        for e in entries.iter_mut() {
            let pid = e.child.id() as i32;
            if e.group {
                send_signal(-pid, libc::SIGKILL);
            }
            if e.status.is_none() {
                send_signal(pid, libc::SIGKILL);
                e.status = e.child.wait().ok();
            }
        }
    }
}

/// The child processes of a test. Every child is SIGKILLed (its process group too, for one
/// spawned with `group`) when the guard is dropped, so a failing test leaves no process behind.
/// Direct children also get `PR_SET_PDEATHSIG(SIGKILL)`, in case the test process dies first.
pub struct ProcessGuard {
    table: Arc<ProcTable>,
}

impl Default for ProcessGuard {
    fn default() -> Self {
        Self::new()
    }
}

impl ProcessGuard {
    pub fn new() -> Self {
        ProcessGuard { table: Arc::new(ProcTable::default()) }
    }

    /// Spawns `cmd` as child `name`; with `group`, in a new process group (killed as a whole).
    pub fn spawn(&self, name: &str, cmd: &mut Command, group: bool) -> std::io::Result<u32> {
        if group {
            cmd.process_group(0);
        } else {
            // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
            unsafe {
                cmd.pre_exec(|| {
                    if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL, 0, 0, 0) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    Ok(())
                });
            }
        }
        let child = cmd.spawn()?;
        let pid = child.id();
        self.table.lock().push(Entry { name: name.to_string(), child, group, status: None });
        Ok(pid)
    }

    /// The exit status of child `pid` if it has exited (reaping it), else `None`.
    pub fn try_status(&self, pid: u32) -> Option<ExitStatus> {
        let mut entries = self.table.lock();
        let e = entries.iter_mut().find(|e| e.child.id() == pid)?;
        if e.status.is_none() {
            e.status = e.child.try_wait().ok().flatten();
        }
        e.status
    }

    /// Takes the piped stderr of child `pid` (spawned with `Stdio::piped()`).
    pub fn take_stderr(&self, pid: u32) -> Option<std::process::ChildStderr> {
        self.table.lock().iter_mut().find(|e| e.child.id() == pid)?.child.stderr.take()
    }

    /// Whether child `pid` is still running.
    pub fn alive(&self, pid: u32) -> bool {
        self.try_status(pid).is_none()
    }

    /// Waits up to `timeout` for child `pid` to exit (polling; `stop` ends the wait early).
    pub fn wait(&self, pid: u32, timeout: Duration, stop: &dyn Fn() -> bool) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_status(pid) {
                return Some(s);
            }
            if Instant::now() >= deadline || stop() {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sends `sig` to child `pid` if it has not been reaped. Whether it was sent.
    pub fn signal(&self, pid: u32, sig: i32) -> bool {
        self.try_status(pid).is_none() && send_signal(pid as i32, sig)
    }

    /// SIGTERMs every running child, waits up to `grace` for them, then SIGKILLs what is left.
    /// Returns the names of the children that needed SIGKILL.
    pub fn stop_all(&self, grace: Duration) -> Vec<String> {
        let pids: Vec<u32> = self.table.lock().iter().filter(|e| e.status.is_none()).map(|e| e.child.id()).collect();
        for &p in &pids {
            self.signal(p, libc::SIGTERM);
        }
        let deadline = Instant::now() + grace;
        while pids.iter().any(|&p| self.alive(p)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        let killed: Vec<String> = self
            .table
            .lock()
            .iter()
            .filter(|e| e.status.is_none() && pids.contains(&e.child.id()))
            .map(|e| e.name.clone())
            .collect();
        self.table.kill_all();
        killed
    }

    /// SIGKILLs every child (and process group) and reaps it.
    pub fn kill_all(&self) {
        self.table.kill_all();
    }

    /// A handle that can kill every child from another thread (for a [`Watchdog`]).
    pub fn killer(&self) -> Killer {
        Killer { table: Arc::clone(&self.table) }
    }
}

impl Drop for ProcessGuard {
    fn drop(&mut self) {
        self.table.kill_all();
    }
}

/// Kills every child of a [`ProcessGuard`] from another thread.
#[derive(Clone)]
pub struct Killer {
    table: Arc<ProcTable>,
}

impl Killer {
    pub fn kill_all(&self) {
        self.table.kill_all();
    }
}

/// Bounds a test in time: after `limit` it SIGKILLs every child of the guard (so every wait of
/// the test ends) and marks itself fired; if the test is still not over a minute later it
/// aborts the test process. Dropping it disarms it.
pub struct Watchdog {
    limit: Duration,
    fired: Arc<AtomicBool>,
    disarm: Option<mpsc::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Watchdog {
    pub fn start(limit: Duration, what: &str, killer: Killer) -> Watchdog {
        let (tx, rx) = mpsc::channel::<()>();
        let fired = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&fired);
        let what = what.to_string();
        let thread = std::thread::spawn(move || {
            if rx.recv_timeout(limit) != Err(mpsc::RecvTimeoutError::Timeout) {
                return;
            }
            flag.store(true, Ordering::SeqCst);
            eprintln!("watchdog: {what} exceeded {limit:?}: killing its processes");
            killer.kill_all();
            if rx.recv_timeout(Duration::from_secs(60)) == Err(mpsc::RecvTimeoutError::Timeout) {
                eprintln!("watchdog: {what} still running a minute after its processes were killed: aborting");
                std::process::abort();
            }
        });
        Watchdog { limit, fired, disarm: Some(tx), thread: Some(thread) }
    }

    /// Whether the limit passed.
    pub fn fired(&self) -> bool {
        self.fired.load(Ordering::SeqCst)
    }

    /// Panics if the limit passed.
    pub fn check(&self) {
        assert!(!self.fired(), "watchdog: the test exceeded {:?}; its processes were killed", self.limit);
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        drop(self.disarm.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// How a process ended, for messages: `exit 0`, `signal 9`.
pub fn describe_status(s: &ExitStatus) -> String {
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => format!("{s}"),
    }
}

/// The last `n` lines of a text file (empty if unreadable).
pub fn tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// A random valid policy export of `task` (`layers` × `hidden` hidden units, stamped
/// `version`), the same for the same `seed`: weights of about unit gain and normalizer means and
/// stds over three decades, with the clips and action scale an actor takes from a default config
/// (the weights message carries neither).
pub fn random_policy(
    task: erher_common::TaskId,
    hidden: usize,
    layers: usize,
    version: u64,
    seed: u64,
) -> erher_common::export::PolicyExport {
    use erher_common::normalizer::{NormClip, NormStats};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    let spec = task.spec();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let shape = erher_common::policy::MlpShape::new(spec.obs_dim + spec.goal_dim, hidden, layers, spec.act_dim);
    let mut params = Vec::with_capacity(shape.n_params());
    for (_, _, n_in, n_out) in shape.layers() {
        let a = 1.7 / (n_in as f32).sqrt();
        params.extend((0..n_in * n_out).map(|_| rng.random_range(-a..a)));
        params.extend((0..n_out).map(|_| rng.random_range(-0.2f32..0.2)));
    }
    let mut stats = |d: usize| {
        let scale = |rng: &mut ChaCha8Rng| 10f32.powf(rng.random_range(-2.0f32..1.0));
        let mean = (0..d).map(|_| rng.random_range(-1.0f32..1.0) * scale(&mut rng)).collect();
        let std = (0..d).map(|_| scale(&mut rng)).collect();
        NormStats { mean, std }
    };
    let obs_stats = stats(spec.obs_dim);
    let goal_stats = stats(spec.goal_dim);
    erher_common::export::PolicyExport {
        task,
        shape,
        params,
        obs_stats,
        goal_stats,
        clip: NormClip::default(),
        max_u: 1.0,
        policy_version: version,
    }
}
