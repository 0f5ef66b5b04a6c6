//! Metrics of a run: one row per epoch-equivalent, written as CSV and JSON lines in the run folder.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use serde::Serialize;

/// One metrics row. Optional values are empty in CSV and `null` in JSON.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct MetricsRow {
    pub epoch: u64,
    pub wall_secs: f64,
    pub env_steps: u64,
    pub episodes: u64,
    pub updates: u64,
    pub train_success: Option<f64>,
    pub eval_success: Option<f64>,
    pub eval_final_distance: Option<f64>,
    pub eval_episodes: u64,
    pub rank_proposed: u64,
    pub rank_kept: u64,
    pub threshold: Option<f64>,
    pub critic_loss: Option<f64>,
    pub actor_loss: Option<f64>,
    pub mean_q: Option<f64>,
    pub episodes_per_sec: f64,
    pub updates_per_sec: f64,
    pub policy_lag: Option<f64>,
    pub buffer_transitions: u64,
}

/// The CSV header, in field order.
pub const COLUMNS: [&str; 19] = [
    "epoch",
    "wall_secs",
    "env_steps",
    "episodes",
    "updates",
    "train_success",
    "eval_success",
    "eval_final_distance",
    "eval_episodes",
    "rank_proposed",
    "rank_kept",
    "threshold",
    "critic_loss",
    "actor_loss",
    "mean_q",
    "episodes_per_sec",
    "updates_per_sec",
    "policy_lag",
    "buffer_transitions",
];

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

impl MetricsRow {
    fn csv_line(&self) -> String {
        [
            self.epoch.to_string(),
            format!("{:.3}", self.wall_secs),
            self.env_steps.to_string(),
            self.episodes.to_string(),
            self.updates.to_string(),
            opt(self.train_success),
            opt(self.eval_success),
            opt(self.eval_final_distance),
            self.eval_episodes.to_string(),
            self.rank_proposed.to_string(),
            self.rank_kept.to_string(),
            opt(self.threshold),
            opt(self.critic_loss),
            opt(self.actor_loss),
            opt(self.mean_q),
            format!("{:.3}", self.episodes_per_sec),
            format!("{:.3}", self.updates_per_sec),
            opt(self.policy_lag),
            self.buffer_transitions.to_string(),
        ]
        .join(",")
    }
}

/// Appends rows to `metrics.csv` and `metrics.jsonl`, flushing after each row.
#[derive(Debug)]
pub struct MetricsWriter {
    csv: BufWriter<File>,
    jsonl: BufWriter<File>,
}

impl MetricsWriter {
    /// Opens (appending) the files in `dir`; writes the CSV header if the file is new.
    pub fn open(dir: &Path) -> std::io::Result<Self> {
        let csv_path = dir.join("metrics.csv");
        let new = !csv_path.exists();
        let mut csv = BufWriter::new(File::options().create(true).append(true).open(&csv_path)?);
        if new {
            writeln!(csv, "{}", COLUMNS.join(","))?;
        }
        let jsonl = BufWriter::new(File::options().create(true).append(true).open(dir.join("metrics.jsonl"))?);
        Ok(MetricsWriter { csv, jsonl })
    }

    pub fn write(&mut self, row: &MetricsRow) -> std::io::Result<()> {
        writeln!(self.csv, "{}", row.csv_line())?;
        serde_json::to_writer(&mut self.jsonl, row)?;
        writeln!(self.jsonl)?;
        self.csv.flush()?;
        self.jsonl.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_and_jsonl_have_the_same_columns() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut w = MetricsWriter::open(dir.path()).expect("open");
        let row = MetricsRow { epoch: 3, eval_success: Some(0.5), ..MetricsRow::default() };
        w.write(&row).expect("write");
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
        let json = std::fs::read_to_string(dir.path().join("metrics.jsonl")).expect("jsonl");
        let v: serde_json::Value = serde_json::from_str(json.trim()).expect("json");
        let keys: Vec<_> = v.as_object().expect("object").keys().cloned().collect();
        assert_eq!(keys.len(), COLUMNS.len());
        for c in COLUMNS {
            assert!(v.get(c).is_some(), "{c}");
        }
    }
}

/// Rates over the interval since the previous row.
#[derive(Debug, Clone, Copy)]
pub struct RateClock {
    at: std::time::Instant,
    episodes: u64,
    updates: u64,
}

impl RateClock {
    pub fn new(episodes: u64, updates: u64) -> Self {
        RateClock { at: std::time::Instant::now(), episodes, updates }
    }

    /// (episodes/s, updates/s) since the last call, and restarts the interval.
    pub fn lap(&mut self, episodes: u64, updates: u64) -> (f64, f64) {
        let dt = self.at.elapsed().as_secs_f64().max(1e-9);
        let r = ((episodes - self.episodes) as f64 / dt, (updates - self.updates) as f64 / dt);
        *self = RateClock::new(episodes, updates);
        r
    }
}

impl MetricsRow {
    /// A row from the trainer's counters and the window of statistics since the last row.
    pub fn from_window(
        epoch: u64,
        wall_secs: f64,
        t: &crate::trainer::Trainer,
        w: &crate::trainer::Window,
        rates: (f64, f64),
        policy_lag: Option<f64>,
    ) -> MetricsRow {
        let c = t.counters;
        MetricsRow {
            epoch,
            wall_secs,
            env_steps: c.env_steps,
            episodes: c.episodes,
            updates: c.updates,
            train_success: w.train_success(),
            eval_success: w.eval_success(),
            eval_final_distance: w.eval_final_distance(),
            eval_episodes: w.eval_episodes,
            rank_proposed: w.rank.proposed,
            rank_kept: w.rank.kept,
            threshold: t.threshold(),
            critic_loss: w.critic_loss(),
            actor_loss: w.actor_loss(),
            mean_q: w.mean_q(),
            episodes_per_sec: rates.0,
            updates_per_sec: rates.1,
            policy_lag,
            buffer_transitions: t.buffer.transitions() as u64,
        }
    }
}
