//! The per-run secret that authenticates remote actors: made at launch, handed to actor hosts as a
//! file, never sent over the network.
//!
//! The file is one line, `erher-secret 1 run=<run id> key=<64 hex digits>`, mode 0600. Loading
//! refuses a file that others may read (as ssh does with keys), a malformed line, or a secret of
//! another run, and every error names the file.

use std::os::unix::fs::PermissionsExt as _;
use std::path::Path;

use crate::transport::TransportError;

const MAGIC: &str = "erher-secret 1";
const KEY_BYTES: usize = 32;

/// A run's secret.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret {
    run_id: String,
    key: [u8; KEY_BYTES],
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Secret").field("run_id", &self.run_id).finish_non_exhaustive()
    }
}

fn err(path: &Path, reason: impl Into<String>) -> TransportError {
    TransportError::Secret { path: path.display().to_string(), reason: reason.into() }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

impl Secret {
    /// A fresh secret for `run_id` from the OS's entropy.
    pub fn generate(run_id: &str) -> Result<Secret, TransportError> {
        use rand::TryRngCore as _;
        crate::transport::ipc::validate_run_id(run_id)?;
        let mut key = [0u8; KEY_BYTES];
        rand::rngs::OsRng
            .try_fill_bytes(&mut key)
            .map_err(|e| TransportError::InvalidConfig { field: "secret", reason: format!("no OS entropy: {e}") })?;
        Ok(Secret { run_id: run_id.to_string(), key })
    }

    /// For tests: a secret from given bytes.
    pub fn from_bytes(run_id: &str, key: [u8; KEY_BYTES]) -> Secret {
        Secret { run_id: run_id.to_string(), key }
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    #[cfg_attr(not(feature = "remote"), allow(dead_code))]
    pub(crate) fn key(&self) -> &[u8] {
        &self.key
    }

    /// The Zenoh user/password password (the key in hex).
    #[cfg_attr(not(feature = "remote"), allow(dead_code))]
    pub(crate) fn password(&self) -> String {
        hex(&self.key)
    }

    /// The file's line.
    pub fn line(&self) -> String {
        format!("{MAGIC} run={} key={}\n", self.run_id, hex(&self.key))
    }

    /// Parses the file's line; `path` only names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Secret, TransportError> {
        let expected =
            "expected one line `erher-secret 1 run=<run id> key=<64 hex digits>` (made by deploy/launch.sh --listen)";
        let line = text.strip_suffix('\n').unwrap_or(text);
        let Some(rest) = line.strip_prefix(MAGIC).and_then(|r| r.strip_prefix(" run=")) else {
            return Err(err(path, format!("not an erher secret: {expected}")));
        };
        let Some((run_id, key_hex)) = rest.split_once(" key=") else {
            return Err(err(path, format!("no key: {expected}")));
        };
        crate::transport::ipc::validate_run_id(run_id).map_err(|e| err(path, e.to_string()))?;
        if key_hex.len() != 2 * KEY_BYTES || !key_hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(err(path, format!("the key is not 64 hex digits: {expected}")));
        }
        let mut key = [0u8; KEY_BYTES];
        for (i, k) in key.iter_mut().enumerate() {
            *k = u8::from_str_radix(&key_hex[2 * i..2 * i + 2], 16).map_err(|e| err(path, e.to_string()))?;
        }
        Ok(Secret { run_id: run_id.to_string(), key })
    }

    /// Reads the secret of run `run_id` from `path`, refusing a file others may read.
    pub fn load(path: &Path, run_id: &str) -> Result<Secret, TransportError> {
        let meta = std::fs::metadata(path).map_err(|e| err(path, format!("cannot read the secret: {e}")))?;
        if meta.permissions().mode() & 0o077 != 0 {
            return Err(err(
                path,
                format!(
                    "the secret is readable by others (mode {:o}); `chmod 600 {}`",
                    meta.permissions().mode() & 0o777,
                    path.display()
                ),
            ));
        }
        let text = crate::input::read_to_string(path).map_err(|e| err(path, format!("cannot read the secret: {e}")))?;
        let s = Secret::parse(&text, path)?;
        if s.run_id != run_id {
            return Err(err(path, format!("the secret is for run `{}`, not `{run_id}`", s.run_id)));
        }
        Ok(s)
    }

    /// Writes the secret to `path` (mode 0600, atomically: a temporary file renamed over it).
    pub fn save(&self, path: &Path) -> Result<(), TransportError> {
        write_private(path, self.line().as_bytes())
    }

    /// Writes Zenoh's user/password dictionary (`run_id:password`) to `path`, mode 0600.
    #[cfg_attr(not(feature = "remote"), allow(dead_code))]
    pub(crate) fn write_users_file(&self, path: &Path) -> Result<(), TransportError> {
        write_private(path, format!("{}:{}\n", self.run_id, self.password()).as_bytes())
    }
}

fn write_private(path: &Path, bytes: &[u8]) -> Result<(), TransportError> {
    crate::atomic::write_atomic_private(path, bytes)
        .map_err(|e| TransportError::Io { path: path.display().to_string(), source: e })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_saved_secret_loads_back_and_is_private() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("secret");
        let s = Secret::generate("run-1").unwrap();
        assert_ne!(s, Secret::generate("run-1").unwrap(), "fresh entropy each time");
        s.save(&p).unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(Secret::load(&p, "run-1").unwrap(), s);
        let e = Secret::load(&p, "run-2").unwrap_err().to_string();
        assert!(e.contains("secret") && e.contains("`run-1`, not `run-2`"), "{e}");
    }

    #[test]
    fn a_readable_missing_or_malformed_file_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("secret");
        Secret::generate("r").unwrap().save(&p).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = Secret::load(&p, "r").unwrap_err().to_string();
        assert!(e.contains("readable by others") && e.contains("chmod 600") && e.contains("secret"), "{e}");
        let e = Secret::load(&dir.path().join("nope"), "r").unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("cannot read"), "{e}");
        for (text, says) in [
            ("hello\n", "not an erher secret"),
            ("erher-secret 1 run=r\n", "no key"),
            ("erher-secret 1 run=r key=abc\n", "64 hex digits"),
            (&format!("erher-secret 1 run=r key={}\n", "g".repeat(64)), "64 hex digits"),
            (&format!("erher-secret 1 run=bad_id key={}\n", "0".repeat(64)), "run id"),
        ] {
            let e = Secret::parse(text, &p).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("secret"), "{text}: {e}");
        }
    }
}
