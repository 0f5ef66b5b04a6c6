//! TensorBoard event files: every metrics row also goes to `RUN/tb/events.out.tfevents.*` as
//! scalars at step = env steps, so `tensorboard --logdir runs/` shows the curves live.
//!
//! The format is TFRecord framing (`u64 length`, masked CRC-32C of the length, the data, masked
//! CRC-32C of the data) around `tensorflow.Event` protobuf messages. Only the few fields needed
//! are encoded, by hand (no protobuf dependency):
//!
//! ```text
//! Event   { 1: double wall_time, 2: int64 step, 3: string file_version, 5: Summary summary }
//! Summary { 1: repeated Value value }
//! Value   { 1: string tag, 2: float simple_value }
//! ```
//!
//! The encoders are pure; [`crate::run::metrics::MetricsWriter`] does the file I/O.

use crate::run::row::MetricsRow;

/// The first event of every file.
pub(crate) const FILE_VERSION: &str = "brain.Event:2";

/// TFRecord's masked CRC-32C.
pub(crate) fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord around `data`.
pub(crate) fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field (wire type 2).
fn bytes_field(field: u32, data: &[u8], out: &mut Vec<u8>) {
    varint(u64::from(field << 3 | 2), out);
    varint(data.len() as u64, out);
    out.extend_from_slice(data);
}

/// The file-version event that opens a file.
pub(crate) fn file_version_event(wall_time: f64) -> Vec<u8> {
    let mut e = vec![0x09];
    e.extend_from_slice(&wall_time.to_le_bytes());
    bytes_field(3, FILE_VERSION.as_bytes(), &mut e);
    e
}

/// An event with one scalar per `(tag, value)` at `step`.
pub(crate) fn scalars_event(wall_time: f64, step: i64, scalars: &[(&str, f32)]) -> Vec<u8> {
    let mut summary = Vec::new();
    for (tag, v) in scalars {
        let mut value = Vec::new();
        bytes_field(1, tag.as_bytes(), &mut value);
        value.push(0x15); // field 2, fixed32
        value.extend_from_slice(&v.to_le_bytes());
        bytes_field(1, &value, &mut summary);
    }
    let mut e = vec![0x09];
    e.extend_from_slice(&wall_time.to_le_bytes());
    e.push(0x10); // field 2, varint
    varint(step as u64, &mut e);
    bytes_field(5, &summary, &mut e);
    e
}

/// The scalars of one metrics row (absent values are left out).
pub(crate) fn row_scalars(row: &MetricsRow) -> Vec<(&'static str, f32)> {
    let kept = (row.rank_proposed > 0).then(|| row.rank_kept as f64 / row.rank_proposed as f64);
    // An incomplete evaluation (written at stop) is not a point of the curve.
    let eval = |v: Option<f64>| v.filter(|_| row.eval_complete);
    [
        ("eval/success", eval(row.eval_success)),
        ("eval/final_distance", eval(row.eval_final_distance)),
        ("train/success", row.train_success),
        ("loss/critic", row.critic_loss),
        ("loss/actor", row.actor_loss),
        ("q/mean", row.mean_q),
        ("ranking/kept_fraction", kept),
        ("ranking/threshold", row.threshold),
        ("rate/episodes_per_sec", Some(row.episodes_per_sec)),
        ("rate/updates_per_sec", Some(row.updates_per_sec)),
        ("policy_lag", row.policy_lag),
        ("buffer/transitions", Some(row.buffer_transitions as f64)),
    ]
    .into_iter()
    .filter_map(|(k, v)| v.map(|v| (k, v as f32)))
    .collect()
}

/// The event file name for a run started at `unix_secs`.
pub(crate) fn file_name(unix_secs: u64) -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map_or_else(|_| "localhost".into(), |h| h.trim().to_string());
    format!("events.out.tfevents.{unix_secs}.{host}.erher")
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A minimal, independent protobuf reader for the test: (field, wire type, payload).
    fn fields(mut b: &[u8]) -> Vec<(u32, u8, Vec<u8>)> {
        fn varint(b: &mut &[u8]) -> u64 {
            let (mut v, mut shift) = (0u64, 0);
            loop {
                let byte = b[0];
                *b = &b[1..];
                v |= u64::from(byte & 0x7f) << shift;
                if byte < 0x80 {
                    return v;
                }
                shift += 7;
            }
        }
        let mut out = Vec::new();
        while !b.is_empty() {
            let key = varint(&mut b);
            let (field, wt) = ((key >> 3) as u32, (key & 7) as u8);
            let payload = match wt {
                0 => varint(&mut b).to_le_bytes().to_vec(),
                1 => {
                    let (p, rest) = b.split_at(8);
                    b = rest;
                    p.to_vec()
                }
                2 => {
                    let n = varint(&mut b) as usize;
                    let (p, rest) = b.split_at(n);
                    b = rest;
                    p.to_vec()
                }
                5 => {
                    let (p, rest) = b.split_at(4);
                    b = rest;
                    p.to_vec()
                }
                _ => panic!("wire type {wt}"),
            };
            out.push((field, wt, payload));
        }
        out
    }

    #[test]
    fn crc32c_matches_the_standard_check_value_and_tfrecord_masking() {
        // CRC-32C("123456789") = 0xE3069283 (the Castagnoli check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        // TFRecord's mask, ((crc >> 15) | (crc << 17)) + 0xa282ead8 mod 2^32, worked by hand.
        assert_eq!(masked_crc32c(b"123456789"), 0xC78A_B0E5);
    }

    #[test]
    fn records_frame_the_data_with_checked_lengths() {
        let data = file_version_event(1.5);
        let r = record(&data);
        assert_eq!(r.len(), data.len() + 16);
        assert_eq!(u64::from_le_bytes(r[..8].try_into().unwrap()), data.len() as u64);
        assert_eq!(u32::from_le_bytes(r[8..12].try_into().unwrap()), masked_crc32c(&r[..8]));
        assert_eq!(&r[12..12 + data.len()], &data[..]);
        assert_eq!(u32::from_le_bytes(r[12 + data.len()..].try_into().unwrap()), masked_crc32c(&data));
        let f = fields(&data);
        assert_eq!(f[0], (1, 1, 1.5f64.to_le_bytes().to_vec()));
        assert_eq!(f[1], (3, 2, FILE_VERSION.as_bytes().to_vec()));
    }

    #[test]
    fn a_scalar_event_decodes_to_its_tags_and_values() {
        let data = scalars_event(10.25, 300_000, &[("eval/success", 0.75), ("loss/critic", -2.5)]);
        let f = fields(&data);
        assert_eq!(f[0], (1, 1, 10.25f64.to_le_bytes().to_vec()));
        assert_eq!((f[1].0, f[1].1), (2, 0));
        assert_eq!(u64::from_le_bytes(f[1].2.clone().try_into().unwrap()), 300_000);
        assert_eq!((f[2].0, f[2].1), (5, 2));
        let values: Vec<(String, f32)> = fields(&f[2].2)
            .into_iter()
            .map(|(field, wt, v)| {
                assert_eq!((field, wt), (1, 2));
                let inner = fields(&v);
                assert_eq!((inner[0].0, inner[1].0, inner[1].1), (1, 2, 5));
                (
                    String::from_utf8(inner[0].2.clone()).unwrap(),
                    f32::from_le_bytes(inner[1].2.clone().try_into().unwrap()),
                )
            })
            .collect();
        assert_eq!(values, [("eval/success".to_string(), 0.75), ("loss/critic".to_string(), -2.5)]);
    }

    #[test]
    fn row_scalars_leave_out_what_is_absent() {
        let row = MetricsRow {
            eval_success: Some(0.5),
            eval_complete: true,
            rank_proposed: 4,
            rank_kept: 3,
            ..MetricsRow::default()
        };
        let s = row_scalars(&row);
        assert!(s.contains(&("eval/success", 0.5)) && s.contains(&("ranking/kept_fraction", 0.75)));
        let partial = row_scalars(&MetricsRow { eval_complete: false, ..row });
        assert!(!partial.iter().any(|(k, _)| *k == "eval/success"), "an incomplete evaluation is no point");
        assert!(!s.iter().any(|(k, _)| *k == "train/success" || *k == "policy_lag"));
    }
}
