//! The episode ledger: each actor process's own count of what it produced and delivered, kept in
//! a small file that survives the actor's death, so the learner can count episodes lost in flight.
//!
//! An actor killed by SIGKILL loses the episodes still in its outbox, and possibly some already
//! handed to iceoryx2 that the learner never read. Neither side can count those from the messages
//! alone (the next incarnation starts a new sequence). So every actor rewrites one fixed-width
//! line in `<run dir>/ledger/actor-<id>-<incarnation>.ledger` after each episode:
//!
//! ```text
//! erher-ledger 1 actor=0000000000 incarnation=00000000000000ff pid=0000012345 started_ms=00000001765000000000 produced=00000000000000000042 delivered=00000000000000000041
//! ```
//!
//! One `pwrite` at offset 0 replaces the whole line (the kernel copies it whole, so a SIGKILL
//! never leaves half a line), and the page cache keeps it after the process dies. The learner
//! compares `produced` with the episodes it received from that incarnation: the difference is
//! lost (in the outbox: `produced - delivered`; in flight: the rest).
//!
//! [`parse`] and [`LedgerEntry::line`] are pure; [`LedgerWriter`] and [`read_dir`] do the I/O.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// Format version in the line's second field.
pub const LEDGER_VERSION: u32 = 1;
const MAGIC: &str = "erher-ledger";
/// Extension of ledger files.
pub const EXTENSION: &str = "ledger";

/// One actor incarnation's counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LedgerEntry {
    pub actor_id: u32,
    pub incarnation: u64,
    /// The actor's process id (to tell a live actor from a dead one).
    pub pid: u32,
    /// When the actor started, in ms since the Unix epoch.
    pub started_ms: u64,
    /// Episodes produced and queued for sending (`seq` of the next one).
    pub produced: u64,
    /// Episodes handed to the transport.
    pub delivered: u64,
}

/// A ledger file or line that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum LedgerError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: not an erher ledger line: {why}", path.display())]
    Malformed { path: PathBuf, why: String },
}

impl LedgerEntry {
    /// The fixed-width line (same length for every value, ending in `\n`).
    pub fn line(&self) -> String {
        format!(
            "{MAGIC} {LEDGER_VERSION} actor={:010} incarnation={:016x} pid={:010} started_ms={:020} produced={:020} delivered={:020}\n",
            self.actor_id, self.incarnation, self.pid, self.started_ms, self.produced, self.delivered
        )
    }

    /// The file name of this incarnation's ledger.
    pub fn file_name(actor_id: u32, incarnation: u64) -> String {
        format!("actor-{actor_id}-{incarnation:016x}.{EXTENSION}")
    }
}

/// Parses one ledger line; `why` names the field that is wrong.
pub fn parse(text: &str) -> Result<LedgerEntry, String> {
    let line = text.strip_suffix('\n').unwrap_or(text);
    let mut it = line.split(' ');
    if it.next() != Some(MAGIC) {
        return Err(format!("does not start with {MAGIC:?}"));
    }
    match it.next().map(str::parse::<u32>) {
        Some(Ok(LEDGER_VERSION)) => {}
        Some(Ok(v)) => return Err(format!("version {v}, expected {LEDGER_VERSION}")),
        _ => return Err("no version number".into()),
    }
    let mut field = |key: &str, radix: u32| -> Result<u64, String> {
        let kv = it.next().ok_or_else(|| format!("missing {key}="))?;
        let v = kv
            .strip_prefix(key)
            .and_then(|r| r.strip_prefix('='))
            .ok_or_else(|| format!("expected {key}=, got {kv:?}"))?;
        u64::from_str_radix(v, radix).map_err(|_| format!("{key}={v:?} is not a number"))
    };
    let actor_id = u32::try_from(field("actor", 10)?).map_err(|_| "actor id out of range".to_string())?;
    let incarnation = field("incarnation", 16)?;
    let pid = u32::try_from(field("pid", 10)?).map_err(|_| "pid out of range".to_string())?;
    let started_ms = field("started_ms", 10)?;
    let produced = field("produced", 10)?;
    let delivered = field("delivered", 10)?;
    if it.next().is_some() {
        return Err("trailing fields".into());
    }
    if delivered > produced {
        return Err(format!("delivered {delivered} > produced {produced}"));
    }
    Ok(LedgerEntry { actor_id, incarnation, pid, started_ms, produced, delivered })
}

/// What [`read_dir`] found: the entries, one per actor process, and the files it could not read.
#[derive(Debug, Default)]
pub struct LedgerScan {
    pub entries: Vec<LedgerEntry>,
    pub unreadable: Vec<LedgerError>,
}

/// Reads every `*.ledger` file of a folder (a missing folder is an empty ledger). A file that does
/// not parse is read once more after a moment (it may have been caught mid-write) and otherwise
/// listed in [`LedgerScan::unreadable`], so one bad file does not hide the others.
pub fn read_dir(dir: &Path) -> Result<LedgerScan, LedgerError> {
    let io = |path: &Path, source| LedgerError::Io { path: path.to_path_buf(), source };
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(LedgerScan::default()),
        Err(e) => return Err(io(dir, e)),
    };
    let mut scan = LedgerScan::default();
    for entry in rd {
        let path = entry.map_err(|e| io(dir, e))?.path();
        if path.extension().and_then(|e| e.to_str()) != Some(EXTENSION) {
            continue;
        }
        let read = |path: &Path| {
            let text = std::fs::read_to_string(path).map_err(|e| io(path, e))?;
            parse(&text).map_err(|why| LedgerError::Malformed { path: path.to_path_buf(), why })
        };
        match read(&path).or_else(|_| {
            std::thread::sleep(std::time::Duration::from_millis(5));
            read(&path)
        }) {
            Ok(e) => scan.entries.push(e),
            Err(e) => scan.unreadable.push(e),
        }
    }
    scan.entries.sort_by_key(|e| (e.actor_id, e.incarnation, e.started_ms));
    scan.entries.dedup_by_key(|e| (e.actor_id, e.incarnation));
    scan.entries.sort_by_key(|e| (e.actor_id, e.started_ms, e.incarnation));
    Ok(scan)
}

/// The actor's side: creates its ledger file and rewrites it in place.
#[derive(Debug)]
pub struct LedgerWriter {
    file: File,
    path: PathBuf,
    entry: LedgerEntry,
}

impl LedgerWriter {
    /// Creates `dir` if needed and this incarnation's file, with zero counts.
    pub fn create(dir: &Path, actor_id: u32, incarnation: u64) -> Result<Self, LedgerError> {
        let io = |path: &Path, source| LedgerError::Io { path: path.to_path_buf(), source };
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        let path = dir.join(LedgerEntry::file_name(actor_id, incarnation));
        let started_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX));
        let entry =
            LedgerEntry { actor_id, incarnation, pid: std::process::id(), started_ms, produced: 0, delivered: 0 };
        // The first line appears whole: a reader never sees an empty file.
        crate::atomic::write_atomic(&path, entry.line().as_bytes()).map_err(|e| io(&path, e))?;
        let file = File::options().write(true).open(&path).map_err(|e| io(&path, e))?;
        Ok(Self { file, path, entry })
    }

    /// Rewrites the counts. Both only grow: a smaller value than recorded is ignored, and an
    /// unchanged pair is not rewritten.
    pub fn record(&mut self, produced: u64, delivered: u64) -> Result<(), LedgerError> {
        let produced = produced.max(self.entry.produced);
        let delivered = delivered.max(self.entry.delivered).min(produced);
        if (produced, delivered) == (self.entry.produced, self.entry.delivered) {
            return Ok(());
        }
        self.entry.produced = produced;
        self.entry.delivered = delivered;
        self.file
            .write_all_at(self.entry.line().as_bytes(), 0)
            .map_err(|source| LedgerError::Io { path: self.path.clone(), source })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn entry(&self) -> &LedgerEntry {
        &self.entry
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn entry() -> LedgerEntry {
        LedgerEntry {
            actor_id: 3,
            incarnation: 0xdead_beef,
            pid: 4242,
            started_ms: 1_765_000_000_000,
            produced: 42,
            delivered: 40,
        }
    }

    #[test]
    fn line_round_trips_and_has_a_fixed_width() {
        let e = entry();
        assert_eq!(parse(&e.line()).unwrap(), e);
        let max = LedgerEntry {
            actor_id: u32::MAX,
            incarnation: u64::MAX,
            pid: u32::MAX,
            started_ms: u64::MAX,
            produced: u64::MAX,
            delivered: u64::MAX,
        };
        let zero = LedgerEntry { actor_id: 0, incarnation: 0, pid: 0, started_ms: 0, produced: 0, delivered: 0 };
        assert_eq!(parse(&max.line()).unwrap(), max);
        // Every line has one length, so rewriting at offset 0 never leaves a stale tail.
        assert_eq!(max.line().len(), zero.line().len());
        assert_eq!(e.line().len(), zero.line().len());
    }

    #[test]
    fn malformed_lines_name_the_field() {
        let good = entry().line();
        let cases = [
            (good.replace("erher-ledger", "other"), "does not start"),
            (good.replacen(" 1 ", " 2 ", 1), "version 2"),
            (good.replace("produced=", "producd="), "expected produced="),
            (good.replace("pid=0000004242", "pid=00000042x2"), "pid="),
            (
                good.replace("delivered=00000000000000000040", "delivered=00000000000000000043"),
                "delivered 43 > produced 42",
            ),
            (good.trim_end().to_string() + " extra", "trailing"),
            (good.split(" incarnation").next().unwrap().to_string(), "missing incarnation="),
        ];
        for (text, want) in cases {
            let err = parse(&text).unwrap_err();
            assert!(err.contains(want), "{text:?}: {err}");
        }
    }

    #[test]
    fn writer_rewrites_in_place_and_read_dir_finds_it() {
        let dir = tempfile::tempdir().unwrap();
        let ledger = dir.path().join("ledger");
        assert!(read_dir(&ledger).unwrap().entries.is_empty(), "a missing folder is an empty ledger");
        let mut w = LedgerWriter::create(&ledger, 7, 0xabc).unwrap();
        assert_eq!(read_dir(&ledger).unwrap().entries[0].produced, 0, "readable from creation on");
        w.record(5, 3).unwrap();
        w.record(6, 6).unwrap();
        w.record(4, 2).unwrap();
        assert_eq!((w.entry().produced, w.entry().delivered), (6, 6), "counts never go back");
        let mut other = LedgerWriter::create(&ledger, 1, 9).unwrap();
        other.record(2, 1).unwrap();
        std::fs::write(ledger.join("notes.txt"), "ignored").unwrap();
        let all = read_dir(&ledger).unwrap().entries;
        assert_eq!(all.len(), 2);
        assert_eq!((all[0].actor_id, all[0].produced, all[0].delivered), (1, 2, 1));
        assert_eq!((all[1].actor_id, all[1].incarnation, all[1].produced, all[1].delivered), (7, 0xabc, 6, 6));
        assert_eq!(all[1].pid, std::process::id());
        assert_eq!(std::fs::read_to_string(w.path()).unwrap(), w.entry().line());
        std::fs::write(ledger.join("bad.ledger"), "garbage").unwrap();
        let scan = read_dir(&ledger).unwrap();
        assert_eq!(scan.entries.len(), 2, "a bad file does not hide the others");
        let err = scan.unreadable[0].to_string();
        assert!(
            scan.unreadable.len() == 1 && err.contains("bad.ledger") && err.contains("not an erher ledger"),
            "{err}"
        );
    }
}
