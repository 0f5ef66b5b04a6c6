//! Metrics of a run: one row per epoch ([`crate::run::row`]), appended to `metrics.csv`,
//! `metrics.jsonl` and a TensorBoard event file in the run folder.

use std::fs::File;
use std::io::Write;
use std::path::Path;

pub(crate) use crate::run::row::{COLUMNS, MetricsRow};
use crate::run::tensorboard;

/// Appends rows to `metrics.csv` and `metrics.jsonl`, one whole line at a time.
///
/// A row that cannot be written (a full disk) is not an error that stops training: the file is
/// cut back to its last whole line, the row is kept in memory with any earlier pending ones, and
/// the next [`MetricsWriter::write`] tries them all again, in order. So the files never hold half
/// a line, and no row is lost once space is back.
#[derive(Debug)]
pub(crate) struct MetricsWriter {
    csv: AppendFile,
    jsonl: AppendFile,
    /// TensorBoard scalars (see [`crate::run::tensorboard`]), same all-or-nothing appends.
    tb: AppendFile,
}

/// What one [`MetricsWriter::write`] did.
#[derive(Debug)]
pub(crate) enum WriteOutcome {
    /// This row and every pending one are on disk.
    Written,
    /// Not all written; `pending` rows (this one included) wait for the next attempt.
    Deferred { pending: usize, error: std::io::Error },
}

/// An append-only file whose appends are all-or-nothing, with a queue of records not yet written.
#[derive(Debug)]
struct AppendFile {
    file: File,
    path: std::path::PathBuf,
    queue: Vec<u8>,
    queued: usize,
}

impl AppendFile {
    fn open(path: std::path::PathBuf) -> std::io::Result<Self> {
        let file = File::options().create(true).append(true).open(&path)?;
        Ok(Self { file, path, queue: Vec::new(), queued: 0 })
    }

    /// Queues a text record (a whole line, `\n` included) and writes the queue.
    fn push(&mut self, line: &str) -> std::io::Result<()> {
        self.push_bytes(line.as_bytes())
    }

    /// Queues one record and writes the whole queue; on failure truncates the file back to its
    /// length before and keeps the queue. The error names the file.
    fn push_bytes(&mut self, record: &[u8]) -> std::io::Result<()> {
        self.queue.extend_from_slice(record);
        self.queued += 1;
        self.flush()
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.queued == 0 {
            return Ok(());
        }
        let named = |e: std::io::Error, path: &Path| std::io::Error::new(e.kind(), format!("{}: {e}", path.display()));
        let before = self.file.metadata().map_err(|e| named(e, &self.path))?.len();
        if let Err(e) = self.file.write_all(&self.queue) {
            let _ = self.file.set_len(before);
            return Err(named(e, &self.path));
        }
        self.queue.clear();
        self.queued = 0;
        Ok(())
    }
}

impl MetricsWriter {
    /// Opens (appending) the files in `dir`; writes the CSV header if the file is new.
    pub(crate) fn open(dir: &Path) -> std::io::Result<Self> {
        let csv_path = dir.join("metrics.csv");
        // New, or created but its header never made it to disk (a full disk at start).
        let new = std::fs::metadata(&csv_path).map_or(true, |m| m.len() == 0);
        let mut csv = AppendFile::open(csv_path)?;
        if new {
            csv.push(&(COLUMNS.join(",") + "\n"))?;
        }
        let jsonl = AppendFile::open(dir.join("metrics.jsonl"))?;
        let tb_dir = dir.join("tb");
        std::fs::create_dir_all(&tb_dir)?;
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        let mut tb = AppendFile::open(tb_dir.join(tensorboard::file_name(now.as_secs())))?;
        tb.push_bytes(&tensorboard::record(&tensorboard::file_version_event(now.as_secs_f64())))?;
        Ok(MetricsWriter { csv, jsonl, tb })
    }

    /// Opens for a run that continues at epoch `next_epoch` (a resume): rows at or past it were
    /// written after the checkpoint being resumed, before a crash, and are dropped first, so the
    /// curve holds each epoch once. The TensorBoard reader drops such steps by itself.
    pub(crate) fn open_from(dir: &Path, next_epoch: u64) -> std::io::Result<Self> {
        let csv = drop_rows_from(&dir.join("metrics.csv"), next_epoch, |l| l.split(',').next()?.parse().ok())?;
        let jsonl = drop_rows_from(&dir.join("metrics.jsonl"), next_epoch, |l| {
            serde_json::from_str::<serde_json::Value>(l).ok()?["epoch"].as_u64()
        })?;
        if csv + jsonl > 0 {
            tracing::warn!(
                csv,
                jsonl,
                next_epoch,
                "dropped metrics rows written after the checkpoint being resumed (the run had crashed)"
            );
        }
        Self::open(dir)
    }

    /// Writes `row` after any rows still pending; see [`WriteOutcome`].
    pub(crate) fn write(&mut self, row: &MetricsRow) -> WriteOutcome {
        let json = serde_json::to_string(row).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"));
        let csv = self.csv.push(&(row.csv_line() + "\n"));
        let jsonl = self.jsonl.push(&(json + "\n"));
        let wall = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default().as_secs_f64();
        let event = tensorboard::scalars_event(wall, row.env_steps as i64, &tensorboard::row_scalars(row));
        let tb = self.tb.push_bytes(&tensorboard::record(&event));
        match csv.and(jsonl).and(tb) {
            Ok(()) => WriteOutcome::Written,
            Err(error) => WriteOutcome::Deferred { pending: self.pending(), error },
        }
    }

    /// Writes a row, logging (not failing) when it has to wait for disk space.
    pub(crate) fn write_logged(&mut self, row: &MetricsRow) {
        if let WriteOutcome::Deferred { pending, error } = self.write(row) {
            tracing::error!(
                "cannot write metrics ({error}); {pending} row(s) kept in memory, retried at the next epoch"
            );
        }
    }

    /// Tries the pending rows again (at shutdown); the error says how many are still unwritten.
    pub(crate) fn retry(&mut self) -> std::io::Result<()> {
        let (csv, jsonl, tb) = (self.csv.flush(), self.jsonl.flush(), self.tb.flush());
        csv.and(jsonl)
            .and(tb)
            .map_err(|e| std::io::Error::new(e.kind(), format!("{e}; {} metrics row(s) lost", self.pending())))
    }

    /// Rows waiting for the disk (in either file).
    pub(crate) fn pending(&self) -> usize {
        self.csv.queued.max(self.jsonl.queued).max(self.tb.queued)
    }
}

/// Rewrites `path` (atomically) without the lines whose epoch is `next_epoch` or later; lines
/// without an epoch (the CSV header) stay. Returns how many were dropped.
fn drop_rows_from(path: &Path, next_epoch: u64, epoch_of: impl Fn(&str) -> Option<u64>) -> std::io::Result<usize> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(std::io::Error::new(e.kind(), format!("{}: {e}", path.display()))),
    };
    let (mut kept, mut dropped) = (String::with_capacity(text.len()), 0);
    for line in text.lines() {
        if epoch_of(line).is_some_and(|e| e >= next_epoch) {
            dropped += 1;
        } else {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    if dropped > 0 {
        erher_common::atomic::write_atomic(path, kept.as_bytes())?;
    }
    Ok(dropped)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_and_jsonl_have_the_same_columns() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut w = MetricsWriter::open(dir.path()).expect("open");
        let row = MetricsRow { epoch: 3, eval_success: Some(0.5), ..MetricsRow::default() };
        assert!(matches!(w.write(&row), WriteOutcome::Written));
        drop(w);
        let csv = std::fs::read_to_string(dir.path().join("metrics.csv")).expect("csv");
        let mut lines = csv.lines();
        let header: Vec<_> = lines.next().expect("header").split(',').collect();
        assert_eq!(header, COLUMNS);
        let values: Vec<_> = lines.next().expect("row").split(',').collect();
        assert_eq!(values.len(), COLUMNS.len());
        assert_eq!(values[0], "3");
        assert_eq!(values[6], "0.5");
        assert_eq!(values[5], "");
        assert_eq!((values[9], values[10]), ("", "false"));
        let json = std::fs::read_to_string(dir.path().join("metrics.jsonl")).expect("jsonl");
        let v: serde_json::Value = serde_json::from_str(json.trim()).expect("json");
        let keys: Vec<_> = v.as_object().expect("object").keys().cloned().collect();
        assert_eq!(keys.len(), COLUMNS.len());
        for c in COLUMNS {
            assert!(v.get(c).is_some(), "{c}");
        }
    }

    #[test]
    fn a_resume_drops_rows_written_after_its_checkpoint() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut w = MetricsWriter::open(dir.path()).expect("open");
        for epoch in 0..5 {
            assert!(matches!(w.write(&MetricsRow { epoch, ..MetricsRow::default() }), WriteOutcome::Written));
        }
        drop(w);
        // The checkpoint being resumed had 3 rows written: rows 3 and 4 came after it.
        let mut w = MetricsWriter::open_from(dir.path(), 3).expect("open_from");
        assert!(matches!(w.write(&MetricsRow { epoch: 3, ..MetricsRow::default() }), WriteOutcome::Written));
        let csv = std::fs::read_to_string(dir.path().join("metrics.csv")).expect("csv");
        let epochs: Vec<&str> = csv.lines().map(|l| l.split(',').next().unwrap_or_default()).collect();
        assert_eq!(epochs, ["epoch", "0", "1", "2", "3"]);
        let jsonl = std::fs::read_to_string(dir.path().join("metrics.jsonl")).expect("jsonl");
        assert_eq!(jsonl.lines().count(), 4);
        assert!(jsonl.lines().last().is_some_and(|l| l.starts_with("{\"epoch\":3,")), "{jsonl}");
    }
}

/// Rates over the interval since the previous row.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RateClock {
    at: std::time::Instant,
    episodes: u64,
    updates: u64,
}

impl RateClock {
    pub(crate) fn new(episodes: u64, updates: u64) -> Self {
        RateClock { at: std::time::Instant::now(), episodes, updates }
    }

    /// (episodes/s, updates/s) since the last call, and restarts the interval.
    pub(crate) fn lap(&mut self, episodes: u64, updates: u64) -> (f64, f64) {
        let dt = self.at.elapsed().as_secs_f64().max(1e-9);
        let r = ((episodes - self.episodes) as f64 / dt, (updates - self.updates) as f64 / dt);
        *self = RateClock::new(episodes, updates);
        r
    }
}
