//! Writing a file so that a reader sees the old content or the new one, never a part of it, and
//! a crash leaves one of the two on disk: a temporary file in the same folder, fsync, rename over
//! the target, fsync of the folder. The one helper every writer of run files uses (config,
//! metrics rewrites, checkpoints, exports, summaries, plots, ledgers, replays).
//!
//! Errors keep their [`std::io::ErrorKind`] (a full disk stays `StorageFull`) and name the path.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The temporary file [`write_atomic`] writes before renaming it over `path`: `.NAME.tmp` beside
/// it. The name is fixed (no PID) so that a leftover from a crash is overwritten by the next
/// write instead of piling up, and so that a test can name the file whose rename it interrupts.
/// Two processes never write one file: a run folder has one owner (see `owner`).
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    folder_of(path).join(format!(".{name}.tmp"))
}

fn folder_of(path: &Path) -> &Path {
    path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// An I/O error of `op` on `path`, keeping its kind.
pub fn named(path: &Path, op: &str, e: std::io::Error) -> std::io::Error {
    std::io::Error::new(e.kind(), format!("{}: {op}: {e}", path.display()))
}

/// Writes `bytes` to `path` atomically (see the module docs).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_via(path, bytes, |tmp: &Path| std::fs::File::create(tmp))
}

/// Like [`write_atomic`], for a file only its owner may read (mode 0600 from its creation: a
/// secret is never readable by others, not even as the temporary file).
pub fn write_atomic_private(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt as _;
    // A leftover temporary file could have another mode; `mode` applies only when creating.
    let _ = std::fs::remove_file(temp_path(path));
    fn create_private(tmp: &Path) -> std::io::Result<std::fs::File> {
        std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(tmp)
    }
    write_via(path, bytes, create_private)
}

/// Writes `bytes` into the temporary file `create` makes, then [`publish`]es it over `path`.
fn write_via(
    path: &Path,
    bytes: &[u8],
    create: impl FnOnce(&Path) -> std::io::Result<std::fs::File>,
) -> std::io::Result<()> {
    let tmp = temp_path(path);
    let written = create(&tmp)
        .map_err(|e| named(&tmp, "cannot create", e))
        .and_then(|mut f| f.write_all(bytes).map_err(|e| named(&tmp, "cannot write", e)));
    match written {
        Ok(()) => publish(&tmp, path),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Makes a complete temporary file `tmp` (in `path`'s folder) the content of `path`: fsync,
/// rename, fsync of the folder. `tmp` is removed on failure.
pub fn publish(tmp: &Path, path: &Path) -> std::io::Result<()> {
    let done = std::fs::File::open(tmp)
        .and_then(|f| f.sync_all())
        .map_err(|e| named(tmp, "cannot fsync", e))
        .and_then(|()| std::fs::rename(tmp, path).map_err(|e| named(path, "cannot rename the temporary file over", e)));
    if done.is_err() {
        let _ = std::fs::remove_file(tmp);
    }
    done?;
    let dir = folder_of(path);
    std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(|e| named(dir, "cannot fsync the folder", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_files_and_leaves_no_temporary_behind() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("a.json");
        write_atomic(&p, b"one").expect("first");
        write_atomic(&p, b"two").expect("second");
        assert_eq!(std::fs::read(&p).expect("read"), b"two");
        let names: Vec<_> = std::fs::read_dir(dir.path()).expect("list").flatten().map(|e| e.file_name()).collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn errors_keep_their_kind_and_name_the_path() {
        let e = write_atomic(Path::new("/no/such/folder/x"), b"x").expect_err("no folder");
        assert_eq!(e.kind(), std::io::ErrorKind::NotFound);
        assert!(e.to_string().contains("/no/such/folder/.x.tmp"), "{e}");
    }
}
