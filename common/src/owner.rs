//! One owner per run: advisory file locks (`flock`), held for a process's life and released by
//! the kernel when it dies, so a crash never leaves a run locked.
//!
//! - the learner locks its run folder (`RUN/.lock`) and its run id
//!   (`/dev/shm/erherlock_<run_id>_learner`): a second learner, a `--resume` of a live run or a
//!   `clean-run` of a live run id is refused with the owner's PID;
//! - an actor locks `(run id, actor id)` (`/dev/shm/erherlock_<run_id>_actor-<id>`): a second
//!   process with the same actor id is refused while the first lives;
//! - the learner's lock file records its incarnation (the random id its weights carry), so actors
//!   follow the learner that owns the run, and adopt a new owner (after a resume) by reading it,
//!   not because its weights arrived last.
//!
//! The lock files are not under the run's iceoryx2 prefix (`erher_<run_id>_`), so removing a
//! run's shared memory never removes a live owner's lock; a clean exit removes its file.

use std::fs::{File, TryLockError};
use std::io::{Read, Seek, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Where per-run-id lock files live (the host's shared memory, like the run's services).
pub const LOCK_DIR: &str = "/dev/shm";

/// Why a lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum OwnerError {
    #[error("{what} is in use by PID {pid} ({path}); stop that process first{hint}")]
    Busy { what: String, pid: String, path: PathBuf, hint: String },
    #[error("{path}: cannot take the lock: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// What a lock file says about its owner.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct OwnerRecord {
    pub pid: Option<u32>,
    /// The learner's incarnation (learner locks only).
    pub learner: Option<u64>,
}

impl OwnerRecord {
    fn parse(text: &str) -> OwnerRecord {
        let mut r = OwnerRecord::default();
        for field in text.split_whitespace() {
            match field.split_once('=') {
                Some(("pid", v)) => r.pid = v.parse().ok(),
                Some(("learner", v)) => r.learner = u64::from_str_radix(v, 16).ok(),
                _ => {}
            }
        }
        r
    }

    fn line(&self) -> String {
        let mut s = format!("pid={}", self.pid.unwrap_or(0));
        if let Some(l) = self.learner {
            s.push_str(&format!(" learner={l:016x}"));
        }
        s + "\n"
    }
}

/// A held lock; dropping it removes the file and releases the lock.
#[derive(Debug)]
pub struct OwnerLock {
    file: File,
    path: PathBuf,
}

/// The run folder's lock file.
pub fn run_dir_lock(run_dir: &Path) -> PathBuf {
    run_dir.join(".lock")
}

/// The lock file of `role` (`learner`, `actor-3`) of run `run_id`.
pub fn run_id_lock(run_id: &str, role: &str) -> PathBuf {
    Path::new(LOCK_DIR).join(format!("erherlock_{run_id}_{role}"))
}

/// Reads a lock file's record (`None` if there is no file).
pub fn read_record(path: &Path) -> Option<OwnerRecord> {
    std::fs::read_to_string(path).ok().map(|t| OwnerRecord::parse(&t))
}

/// The incarnation of the learner that owns run `run_id` now, if one does.
pub fn run_owner(run_id: &str) -> Option<OwnerRecord> {
    let path = run_id_lock(run_id, "learner");
    let file = File::open(&path).ok()?;
    // Held by a live process? A free lock is a dead owner's leftover.
    match file.try_lock_shared() {
        Ok(()) => {
            let _ = file.unlock();
            None
        }
        Err(_) => read_record(&path),
    }
}

impl OwnerLock {
    /// Takes the lock at `path` without waiting, and writes `record` (this process's pid added)
    /// into it. `what` names the thing locked in the error (e.g. `run folder runs/x`), `hint`
    /// follows it.
    pub fn acquire(path: &Path, mut record: OwnerRecord, what: &str, hint: &str) -> Result<OwnerLock, OwnerError> {
        let io = |source| OwnerError::Io { path: path.to_path_buf(), source };
        record.pid = Some(std::process::id());
        let mut tries = 0;
        loop {
            let mut file =
                File::options().create(true).read(true).write(true).truncate(false).open(path).map_err(io)?;
            match file.try_lock() {
                Ok(()) => {}
                // A reader ([`run_owner`]) holds a shared lock for an instant: look again.
                Err(TryLockError::WouldBlock) if tries < 3 => {
                    tries += 1;
                    std::thread::sleep(std::time::Duration::from_millis(20));
                    continue;
                }
                Err(TryLockError::WouldBlock) => {
                    let mut text = String::new();
                    let _ = file.read_to_string(&mut text);
                    let pid = OwnerRecord::parse(&text).pid.map_or_else(|| "unknown".to_string(), |p| p.to_string());
                    return Err(OwnerError::Busy {
                        what: what.to_string(),
                        pid,
                        path: path.to_path_buf(),
                        hint: hint.to_string(),
                    });
                }
                Err(TryLockError::Error(e)) => return Err(io(e)),
            }
            // The previous owner may have removed the file between our open and our lock: then
            // we hold a lock on a file nobody else can see; start again on the path's file.
            let same = match (file.metadata(), std::fs::metadata(path)) {
                (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
                _ => false,
            };
            if !same {
                continue;
            }
            file.set_len(0).map_err(io)?;
            file.rewind().map_err(io)?;
            file.write_all(record.line().as_bytes()).map_err(io)?;
            return Ok(OwnerLock { file, path: path.to_path_buf() });
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for OwnerLock {
    fn drop(&mut self) {
        // Remove while still holding the lock, so nobody locks the file we are about to unlink.
        let _ = std::fs::remove_file(&self.path);
        let _ = self.file.unlock();
    }
}

/// Whether every lock file of run `run_id` is free (no process of the run alive); the owner of
/// the first busy one otherwise.
pub fn run_id_free(run_id: &str) -> Result<(), OwnerError> {
    let prefix = format!("erherlock_{run_id}_");
    let Ok(entries) = std::fs::read_dir(LOCK_DIR) else { return Ok(()) };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(role) = name.strip_prefix(&prefix) else { continue };
        let path = e.path();
        let Ok(file) = File::open(&path) else { continue };
        if let Err(TryLockError::WouldBlock) = file.try_lock_shared() {
            let pid = read_record(&path).and_then(|r| r.pid).map_or_else(|| "unknown".to_string(), |p| p.to_string());
            return Err(OwnerError::Busy { what: format!("run {run_id} ({role})"), pid, path, hint: String::new() });
        }
        let _ = file.unlock();
    }
    Ok(())
}

/// Removes the lock files of run `run_id` (after [`run_id_free`] said none is held). Returns how
/// many were removed.
pub fn remove_run_id_locks(run_id: &str) -> usize {
    let prefix = format!("erherlock_{run_id}_");
    let Ok(entries) = std::fs::read_dir(LOCK_DIR) else { return 0 };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_owner_is_refused_with_the_first_ones_pid_and_a_dropped_lock_is_free() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join(".lock");
        let first =
            OwnerLock::acquire(&p, OwnerRecord { pid: None, learner: Some(0xAB) }, "run folder x", "").expect("first");
        let rec = read_record(&p).expect("record");
        assert_eq!((rec.pid, rec.learner), (Some(std::process::id()), Some(0xAB)));
        // flock is per open file: a second open in the same process is refused like another process.
        let e = OwnerLock::acquire(&p, OwnerRecord::default(), "run folder x", "; or pick another").expect_err("busy");
        let msg = e.to_string();
        assert!(msg.contains("run folder x") && msg.contains(&std::process::id().to_string()), "{msg}");
        drop(first);
        assert!(!p.exists(), "a clean exit removes its lock file");
        let again = OwnerLock::acquire(&p, OwnerRecord::default(), "run folder x", "").expect("free again");
        assert_eq!(again.path(), p);
    }

    #[test]
    fn records_parse_what_they_write() {
        let r = OwnerRecord { pid: Some(42), learner: Some(0x0123_4567_89AB_CDEF) };
        assert_eq!(OwnerRecord::parse(&r.line()), r);
        assert_eq!(OwnerRecord::parse("garbage"), OwnerRecord::default());
    }

    #[test]
    fn a_run_id_is_free_unless_a_lock_is_held() {
        let run = format!("t-owner-{}", std::process::id());
        assert!(run_id_free(&run).is_ok());
        let l = OwnerLock::acquire(&run_id_lock(&run, "actor-3"), OwnerRecord::default(), "actor 3", "").expect("lock");
        let e = run_id_free(&run).expect_err("held");
        assert!(e.to_string().contains("actor-3"), "{e}");
        assert_eq!(run_owner(&run), None, "no learner owns it");
        drop(l);
        assert!(run_id_free(&run).is_ok());
        let learner =
            OwnerLock::acquire(&run_id_lock(&run, "learner"), OwnerRecord { pid: None, learner: Some(7) }, "run", "")
                .expect("learner");
        assert_eq!(run_owner(&run).and_then(|r| r.learner), Some(7));
        drop(learner);
        assert_eq!(remove_run_id_locks(&run), 0, "nothing left behind");
    }
}
