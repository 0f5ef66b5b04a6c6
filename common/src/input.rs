//! Reading an input file the user named: only a regular file (or a symlink to one) is opened, so
//! a FIFO, a device or a folder given as a config, secret, reference or checkpoint is a clear
//! error at once instead of a read that blocks forever (deaf to SIGTERM) or never ends.

use std::path::Path;

/// Refuses `path` unless it is a regular file; the error keeps the OS error's kind when the path
/// cannot be looked at, and is `InvalidInput` naming what it is otherwise.
pub fn check_regular(path: &Path) -> std::io::Result<()> {
    let meta = std::fs::metadata(path)?;
    if meta.is_file() {
        return Ok(());
    }
    let kind = crate::atomic::non_regular_kind(path).unwrap_or("not a regular file");
    Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("is {kind}, not a regular file")))
}

/// [`std::fs::read`] of a regular file only.
pub fn read(path: &Path) -> std::io::Result<Vec<u8>> {
    check_regular(path)?;
    std::fs::read(path)
}

/// [`std::fs::read_to_string`] of a regular file only.
pub fn read_to_string(path: &Path) -> std::io::Result<String> {
    check_regular(path)?;
    std::fs::read_to_string(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifos_folders_and_devices_are_refused_without_blocking() {
        let dir = tempfile::tempdir().expect("tempdir");
        let fifo = dir.path().join("fifo");
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().expect("mkfifo").success());
        // Opening a FIFO for reading with no writer would block forever: this must return.
        let e = read_to_string(&fifo).expect_err("fifo");
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidInput);
        assert!(e.to_string().contains("a FIFO"), "{e}");
        assert!(read(dir.path()).expect_err("folder").to_string().contains("a folder"));
        assert!(read(Path::new("/dev/zero")).expect_err("device").to_string().contains("a character device"));
        assert_eq!(read(&dir.path().join("none")).expect_err("missing").kind(), std::io::ErrorKind::NotFound);
        let f = dir.path().join("f");
        std::fs::write(&f, "x").expect("write");
        assert_eq!(read_to_string(&f).expect("regular"), "x");
    }
}
