//! Writing a file so that a reader sees the old content or the new one, never a part of it, and
//! a crash leaves one of the two on disk: a temporary file in the same folder, fsync, rename over
//! the target, fsync of the folder. The one helper every writer of run files uses (config,
//! metrics rewrites, checkpoints, exports, summaries, plots, ledgers, replays).
//!
//! Errors keep their [`std::io::ErrorKind`] (a full disk stays `StorageFull`) and name the path.
//!
//! Only a regular file (or nothing) is replaced: a path that names a device, a FIFO, a socket or a
//! folder (directly or through a symlink) is refused with `InvalidInput` before anything is
//! written, so `--out /dev/full` cannot turn a device into a GIF.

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

/// What a path that is not a regular file is, for the error: `None` for a regular file, a
/// symlink to one, or a path that does not exist yet.
pub fn non_regular_kind(path: &Path) -> Option<&'static str> {
    use std::os::unix::fs::FileTypeExt as _;
    std::fs::symlink_metadata(path).ok()?;
    // Follow a symlink: what would be replaced is what the user named.
    let t = match std::fs::metadata(path) {
        Ok(m) => m.file_type(),
        Err(_) => return None, // a dangling symlink: replacing the link loses nothing
    };
    if t.is_file() {
        None
    } else if t.is_dir() {
        Some("a folder")
    } else if t.is_char_device() {
        Some("a character device")
    } else if t.is_block_device() {
        Some("a block device")
    } else if t.is_fifo() {
        Some("a FIFO")
    } else if t.is_socket() {
        Some("a socket")
    } else {
        Some("not a regular file")
    }
}

/// Refuses a `path` that exists and is not a regular file (see the module docs).
pub fn check_replaceable(path: &Path) -> std::io::Result<()> {
    match non_regular_kind(path) {
        None => Ok(()),
        Some(kind) => Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!(
                "{}: is {kind}; only a regular file is replaced (give the path of a file to write)",
                path.display()
            ),
        )),
    }
}

/// Writes `bytes` into the temporary file `create` makes, then [`publish`]es it over `path`.
fn write_via(
    path: &Path,
    bytes: &[u8],
    create: impl FnOnce(&Path) -> std::io::Result<std::fs::File>,
) -> std::io::Result<()> {
    check_replaceable(path)?;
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
    let done = check_replaceable(path)
        .and_then(|()| std::fs::File::open(tmp))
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

/// Fsyncs the folder that holds `path` (after a rename into it).
pub fn sync_parent(path: &Path) -> std::io::Result<()> {
    std::fs::File::open(folder_of(path)).and_then(|d| d.sync_all())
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
    fn only_regular_files_are_replaced() {
        let dir = tempfile::tempdir().expect("tempdir");
        let fifo = dir.path().join("fifo");
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().expect("mkfifo").success());
        let folder = dir.path().join("folder");
        std::fs::create_dir(&folder).expect("mkdir");
        let to_null = dir.path().join("null-link");
        std::os::unix::fs::symlink("/dev/null", &to_null).expect("symlink");
        for (p, kind) in [(&fifo, "a FIFO"), (&folder, "a folder"), (&to_null, "a character device")] {
            let e = write_atomic(p, b"x").expect_err("refused");
            assert_eq!(e.kind(), std::io::ErrorKind::InvalidInput, "{e}");
            assert!(e.to_string().contains(&p.display().to_string()) && e.to_string().contains(kind), "{e}");
            let e = write_atomic_private(p, b"x").expect_err("refused");
            assert_eq!(e.kind(), std::io::ErrorKind::InvalidInput, "{e}");
        }
        // Untouched: still a FIFO, a folder, a link to the device; no temporary file left.
        use std::os::unix::fs::FileTypeExt as _;
        assert!(std::fs::metadata(&fifo).expect("fifo").file_type().is_fifo());
        assert!(folder.is_dir());
        assert_eq!(std::fs::read_link(&to_null).expect("link"), Path::new("/dev/null"));
        let leftovers: Vec<_> = std::fs::read_dir(dir.path())
            .expect("list")
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
        // publish() (the plot's path) refuses too, and removes its temporary file.
        let tmp = dir.path().join(".x.tmp");
        std::fs::write(&tmp, b"x").expect("tmp");
        assert_eq!(publish(&tmp, &folder).expect_err("refused").kind(), std::io::ErrorKind::InvalidInput);
        assert!(!tmp.exists());
        // A regular file, a symlink to one and a dangling symlink are replaced.
        let file = dir.path().join("file");
        std::fs::write(&file, b"old").expect("file");
        write_atomic(&file, b"new").expect("regular");
        assert_eq!(std::fs::read(&file).expect("read"), b"new");
        let dangling = dir.path().join("dangling");
        std::os::unix::fs::symlink(dir.path().join("nowhere"), &dangling).expect("symlink");
        write_atomic(&dangling, b"x").expect("dangling link replaced");
    }

    #[test]
    fn errors_keep_their_kind_and_name_the_path() {
        let e = write_atomic(Path::new("/no/such/folder/x"), b"x").expect_err("no folder");
        assert_eq!(e.kind(), std::io::ErrorKind::NotFound);
        assert!(e.to_string().contains("/no/such/folder/.x.tmp"), "{e}");
    }
}
