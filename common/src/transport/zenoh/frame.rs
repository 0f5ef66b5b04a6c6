//! The frames erher sends over Zenoh: the same episode and weights wire bytes as iceoryx2 carries
//! (header as little-endian bytes, then the f32 payload), wrapped in a small envelope that binds
//! them to the run and authenticates them with the run's secret.
//!
//! ```text
//! frame := magic "ERZ1" | kind u8 | 0 0 0 | body_len u32 LE | body | tag (32 bytes)
//! tag   := HMAC-SHA-256(secret, "erher-zenoh-1" | run_id | 0 | kind | body_len | body)
//! ```
//!
//! | kind | body |
//! |---|---|
//! | episode | base u64 (the actor's oldest unacknowledged seq, see [`super::gate`]) + [`EpisodeHeader::to_le_bytes`] + payload (f32 LE, `payload_len` of them) |
//! | weights | [`WeightsHeader::to_le_bytes`] + payload (f32 LE) |
//! | ack | actor_id u32, incarnation u64, next_seq u64 (LE) |
//! | beacon | learner u64, beacon number u64 (LE) |
//!
//! Zenoh's user/password authentication keeps unknown peers off the link; the tag makes every
//! message verifiable on its own (the actor authenticates the learner's weights and acks too, and
//! a frame of another run — another secret or run id — never verifies). [`open`] checks
//! everything before any field is trusted; the wire decoders then validate the contents as they do
//! for iceoryx2. Everything here is pure.

use hmac::{Hmac, Mac};
use sha2::Sha256;

use crate::wire::{EpisodeHeader, WeightsHeader};

/// Envelope magic.
pub const MAGIC: [u8; 4] = *b"ERZ1";
/// Bytes before the body.
pub const PREFIX: usize = 12;
/// Bytes of the tag after the body.
pub const TAG: usize = 32;
/// Largest body accepted (a weights message of `MAX_PARAMS` floats is far beyond any real net;
/// this bounds what one frame may make the receiver hash and copy).
pub const MAX_BODY: usize = 256 << 20;
const DOMAIN: &[u8] = b"erher-zenoh-1";

/// SHA-256 (the `sha2` crate uses the CPU's SHA extensions where present: ~0.3 ms for a
/// FetchPush weights message on an AMD EPYC, against ~2 ms for SHA3-256).
type HmacSha = Hmac<Sha256>;

/// What a frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Episode = 1,
    Weights = 2,
    Ack = 3,
    Beacon = 4,
}

impl Kind {
    fn from_u8(b: u8) -> Option<Kind> {
        Some(match b {
            1 => Kind::Episode,
            2 => Kind::Weights,
            3 => Kind::Ack,
            4 => Kind::Beacon,
            _ => return None,
        })
    }
}

/// Why a frame was refused (the counters use [`FrameError::reason`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("frame of {len} bytes is shorter than its envelope")]
    Short { len: usize },
    #[error("bad magic (not an erher frame)")]
    Magic,
    #[error("unknown frame kind {0}")]
    UnknownKind(u8),
    #[error("frame kind {got:?} where {expected:?} was expected")]
    WrongKind { expected: Kind, got: Kind },
    #[error("body length {declared} does not match the frame ({actual} bytes)")]
    Length { declared: usize, actual: usize },
    #[error("authentication tag does not verify (another secret or run, or a corrupted frame)")]
    Tag,
    #[error("body of {len} bytes is not a valid {what}")]
    Body { what: &'static str, len: usize },
}

impl FrameError {
    /// A short, stable name for counters.
    pub fn reason(&self) -> &'static str {
        match self {
            FrameError::Short { .. } => "short",
            FrameError::Magic => "magic",
            FrameError::UnknownKind(_) => "unknown_kind",
            FrameError::WrongKind { .. } => "wrong_kind",
            FrameError::Length { .. } => "length",
            FrameError::Tag => "bad_tag",
            FrameError::Body { .. } => "body",
        }
    }
}

/// The key both sides of a run share: the secret and the run id it is for.
#[derive(Clone)]
pub struct FrameKey {
    mac: HmacSha,
}

impl std::fmt::Debug for FrameKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FrameKey(..)")
    }
}

impl FrameKey {
    pub fn new(secret: &[u8], run_id: &str) -> FrameKey {
        // HMAC takes keys of any length; `new_from_slice` cannot fail for it.
        let mut mac = <HmacSha as Mac>::new_from_slice(secret).unwrap_or_else(|_| unreachable!("HMAC accepts any key"));
        mac.update(DOMAIN);
        mac.update(run_id.as_bytes());
        mac.update(&[0]);
        FrameKey { mac }
    }

    fn mac(&self, kind: Kind, body: &[u8]) -> HmacSha {
        let mut m = self.mac.clone();
        m.update(&[kind as u8]);
        m.update(&(body.len() as u32).to_le_bytes());
        m.update(body);
        m
    }

    /// Appends the frame of `body` to `out` (cleared first).
    pub fn seal_into(&self, kind: Kind, body: &[u8], out: &mut Vec<u8>) {
        out.clear();
        out.reserve(PREFIX + body.len() + TAG);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&[kind as u8, 0, 0, 0]);
        out.extend_from_slice(&(body.len() as u32).to_le_bytes());
        out.extend_from_slice(body);
        out.extend_from_slice(&self.mac(kind, body).finalize().into_bytes());
    }

    /// The frame of `body`.
    pub fn seal(&self, kind: Kind, body: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        self.seal_into(kind, body, &mut out);
        out
    }

    /// Checks the envelope and the tag of `frame` and returns its body.
    pub fn open<'a>(&self, expected: Kind, frame: &'a [u8]) -> Result<&'a [u8], FrameError> {
        if frame.len() < PREFIX + TAG {
            return Err(FrameError::Short { len: frame.len() });
        }
        if frame[..4] != MAGIC {
            return Err(FrameError::Magic);
        }
        let kind = Kind::from_u8(frame[4]).ok_or(FrameError::UnknownKind(frame[4]))?;
        if kind != expected {
            return Err(FrameError::WrongKind { expected, got: kind });
        }
        let declared = u32::from_le_bytes([frame[8], frame[9], frame[10], frame[11]]) as usize;
        let actual = frame.len() - PREFIX - TAG;
        if declared != actual || frame[5..8] != [0, 0, 0] || declared > MAX_BODY {
            return Err(FrameError::Length { declared, actual });
        }
        let body = &frame[PREFIX..PREFIX + actual];
        self.mac(kind, body).verify_slice(&frame[PREFIX + actual..]).map_err(|_| FrameError::Tag)?;
        Ok(body)
    }
}

/// Bytes of an episode body before the header: the base.
pub const BASE_BYTES: usize = 8;

/// The body of an episode frame; its base can be set again before each send ([`set_base`]).
pub fn episode_body(base: u64, header: &EpisodeHeader, payload: &[f32], out: &mut Vec<u8>) {
    out.clear();
    out.reserve(BASE_BYTES + EpisodeHeader::BYTES + 4 * payload.len());
    out.extend_from_slice(&base.to_le_bytes());
    out.extend_from_slice(&header.to_le_bytes());
    extend_f32(out, payload);
}

/// Sets the base of an episode body made by [`episode_body`].
pub fn set_base(body: &mut [u8], base: u64) {
    if let Some(b) = body.first_chunk_mut::<BASE_BYTES>() {
        *b = base.to_le_bytes();
    }
}

/// The body of a weights frame.
pub fn weights_body(header: &WeightsHeader, payload: &[f32], out: &mut Vec<u8>) {
    out.clear();
    out.reserve(WeightsHeader::BYTES + 4 * payload.len());
    out.extend_from_slice(&header.to_le_bytes());
    extend_f32(out, payload);
}

fn extend_f32(out: &mut Vec<u8>, v: &[f32]) {
    out.extend(v.iter().flat_map(|x| x.to_le_bytes()));
}

/// Splits an episode body into its base, header and payload (into `payload`, reused). The header
/// is untrusted: the wire decoder validates it against the payload.
pub fn parse_episode(body: &[u8], payload: &mut Vec<f32>) -> Result<(u64, EpisodeHeader), FrameError> {
    let (base, body) = split_header::<BASE_BYTES>(body, "episode")?;
    let (h, rest) = split_header::<{ EpisodeHeader::BYTES }>(body, "episode")?;
    let header = EpisodeHeader::from_le_bytes(h);
    read_f32(rest, header.payload_len as usize, "episode", payload)?;
    Ok((u64::from_le_bytes(*base), header))
}

/// Splits a weights body into its header and payload (into `payload`, reused).
pub fn parse_weights(body: &[u8], payload: &mut Vec<f32>) -> Result<WeightsHeader, FrameError> {
    let (h, rest) = split_header::<{ WeightsHeader::BYTES }>(body, "weights message")?;
    let header = WeightsHeader::from_le_bytes(h);
    read_f32(rest, header.payload_len as usize, "weights message", payload)?;
    Ok(header)
}

fn split_header<'a, const N: usize>(body: &'a [u8], what: &'static str) -> Result<(&'a [u8; N], &'a [u8]), FrameError> {
    let Some((h, rest)) = body.split_first_chunk::<N>() else {
        return Err(FrameError::Body { what, len: body.len() });
    };
    Ok((h, rest))
}

fn read_f32(rest: &[u8], declared: usize, what: &'static str, out: &mut Vec<f32>) -> Result<(), FrameError> {
    if rest.len() != 4 * declared {
        return Err(FrameError::Body { what, len: rest.len() });
    }
    out.clear();
    out.extend(rest.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
    Ok(())
}

/// "The learner holds every episode of `(actor_id, incarnation)` before `next_seq`."
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    pub actor_id: u32,
    pub incarnation: u64,
    pub next_seq: u64,
}

impl Ack {
    pub const BYTES: usize = 20;

    pub fn to_bytes(self) -> [u8; Self::BYTES] {
        let mut b = [0; Self::BYTES];
        b[..4].copy_from_slice(&self.actor_id.to_le_bytes());
        b[4..12].copy_from_slice(&self.incarnation.to_le_bytes());
        b[12..].copy_from_slice(&self.next_seq.to_le_bytes());
        b
    }

    pub fn parse(body: &[u8]) -> Result<Ack, FrameError> {
        let b: &[u8; Self::BYTES] = body.try_into().map_err(|_| FrameError::Body { what: "ack", len: body.len() })?;
        let (a, rest) = b.split_at(4);
        let (i, n) = rest.split_at(8);
        Ok(Ack {
            actor_id: u32::from_le_bytes(a.try_into().unwrap_or_default()),
            incarnation: u64::from_le_bytes(i.try_into().unwrap_or_default()),
            next_seq: u64::from_le_bytes(n.try_into().unwrap_or_default()),
        })
    }
}

/// "Learner `learner` is listening" (its `n`-th beacon).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Beacon {
    pub learner: u64,
    pub n: u64,
}

impl Beacon {
    pub const BYTES: usize = 16;

    pub fn to_bytes(self) -> [u8; Self::BYTES] {
        let mut b = [0; Self::BYTES];
        b[..8].copy_from_slice(&self.learner.to_le_bytes());
        b[8..].copy_from_slice(&self.n.to_le_bytes());
        b
    }

    pub fn parse(body: &[u8]) -> Result<Beacon, FrameError> {
        let b: &[u8; Self::BYTES] =
            body.try_into().map_err(|_| FrameError::Body { what: "beacon", len: body.len() })?;
        let (l, n) = b.split_at(8);
        Ok(Beacon {
            learner: u64::from_le_bytes(l.try_into().unwrap_or_default()),
            n: u64::from_le_bytes(n.try_into().unwrap_or_default()),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::episode::Episode;
    use crate::task::TaskId;
    use crate::wire::tests::{sample_episode, sample_weights};
    use crate::wire::{self, WeightsMsg};

    fn key() -> FrameKey {
        FrameKey::new(&[7u8; 32], "run-a")
    }

    #[test]
    fn a_sealed_frame_opens_to_its_body() {
        let f = key().seal(Kind::Ack, b"hello");
        assert_eq!(f.len(), PREFIX + 5 + TAG);
        assert_eq!(key().open(Kind::Ack, &f).unwrap(), b"hello");
        let empty = key().seal(Kind::Beacon, b"");
        assert_eq!(key().open(Kind::Beacon, &empty).unwrap(), b"");
    }

    #[test]
    fn another_secret_or_run_or_kind_does_not_open() {
        let f = key().seal(Kind::Episode, b"body");
        assert_eq!(FrameKey::new(&[8u8; 32], "run-a").open(Kind::Episode, &f), Err(FrameError::Tag));
        assert_eq!(FrameKey::new(&[7u8; 32], "run-b").open(Kind::Episode, &f), Err(FrameError::Tag));
        assert_eq!(
            key().open(Kind::Weights, &f),
            Err(FrameError::WrongKind { expected: Kind::Weights, got: Kind::Episode })
        );
        // Relabelling the kind in place breaks the tag (the kind is authenticated).
        let mut relabelled = f.clone();
        relabelled[4] = Kind::Weights as u8;
        assert_eq!(key().open(Kind::Weights, &relabelled), Err(FrameError::Tag));
    }

    #[test]
    fn every_single_bit_flip_is_refused() {
        let f = key().seal(Kind::Ack, &Ack { actor_id: 3, incarnation: 9, next_seq: 11 }.to_bytes());
        for i in 0..f.len() {
            for bit in 0..8 {
                let mut g = f.clone();
                g[i] ^= 1 << bit;
                assert!(key().open(Kind::Ack, &g).is_err(), "flip of bit {bit} of byte {i} was accepted");
            }
        }
    }

    #[test]
    fn truncated_extended_and_lying_frames_are_refused_with_their_reason() {
        let f = key().seal(Kind::Ack, b"0123456789");
        assert_eq!(key().open(Kind::Ack, &f[..10]).unwrap_err().reason(), "short");
        assert_eq!(key().open(Kind::Ack, &f[..f.len() - 1]).unwrap_err().reason(), "length");
        let mut longer = f.clone();
        longer.push(0);
        assert_eq!(key().open(Kind::Ack, &longer).unwrap_err().reason(), "length");
        let mut bad = f.clone();
        bad[0] = b'X';
        assert_eq!(key().open(Kind::Ack, &bad).unwrap_err().reason(), "magic");
        bad = f.clone();
        bad[4] = 99;
        assert_eq!(key().open(Kind::Ack, &bad).unwrap_err().reason(), "unknown_kind");
    }

    #[test]
    fn episodes_round_trip_through_frames_with_the_wire_bytes_unchanged() {
        let task = TaskId::FetchPush;
        let ep = sample_episode(task, 50, 17);
        let mut payload = Vec::new();
        let header = wire::encode_episode(&ep, &mut payload).unwrap();
        let mut body = Vec::new();
        episode_body(3, &header, &payload, &mut body);
        set_base(&mut body, 11);
        let frame = key().seal(Kind::Episode, &body);
        let mut back = Vec::new();
        let (base, h) = parse_episode(key().open(Kind::Episode, &frame).unwrap(), &mut back).unwrap();
        assert_eq!((base, h, &back), (11, header, &payload));
        let mut out = Episode::with_capacity(task, 50);
        wire::decode_episode(&h, &back, task, &mut out).unwrap();
        assert_eq!(out, ep);
        // A body whose payload disagrees with its header's length is refused before decoding.
        body.extend_from_slice(&[0; 4]);
        assert_eq!(parse_episode(&body, &mut back).unwrap_err().reason(), "body");
        assert_eq!(parse_episode(&body[..10], &mut back).unwrap_err().reason(), "body");
    }

    #[test]
    fn weights_round_trip_through_frames() {
        let task = TaskId::FetchReach;
        let msg = sample_weights(task, 300, 5);
        let mut payload = Vec::new();
        let header = wire::encode_weights_msg(&msg, &mut payload).unwrap();
        let mut body = Vec::new();
        weights_body(&header, &payload, &mut body);
        let frame = key().seal(Kind::Weights, &body);
        let mut back = Vec::new();
        let h = parse_weights(key().open(Kind::Weights, &frame).unwrap(), &mut back).unwrap();
        let mut out = WeightsMsg::empty(task);
        wire::decode_weights(&h, &back, task, Some(300), &mut out).unwrap();
        assert_eq!(out, msg);
    }

    #[test]
    fn acks_and_beacons_round_trip_and_refuse_other_sizes() {
        let a = Ack { actor_id: u32::MAX, incarnation: 0x0123_4567_89ab_cdef, next_seq: 42 };
        assert_eq!(Ack::parse(&a.to_bytes()).unwrap(), a);
        assert!(Ack::parse(&[0; 19]).is_err());
        let b = Beacon { learner: 5, n: u64::MAX };
        assert_eq!(Beacon::parse(&b.to_bytes()).unwrap(), b);
        assert!(Beacon::parse(&[0; 17]).is_err());
    }
}
