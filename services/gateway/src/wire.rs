//! A message between sites: a 24-byte header (magic `SKYW`, version, topic kind, two zero
//! bytes, the sender's send time: u64 little-endian ns of its `CLOCK_MONOTONIC`, then its
//! `CLOCK_MONOTONIC - CLOCK_REALTIME` at that time: i64 little-endian ns), then the
//! message's wire form ([`ipc_types::wire`]: bincode 2, field by field). A frame's body is
//! its [`FrameHeader`] (width and height of the JPEG) then the JPEG bytes.
//!
//! Each host's monotonic clock is its own (since its boot), so capture times and trace
//! stamps of another host mean nothing here as they are; [`clock_shift_ns`] moves them
//! onto the receiver's clock by way of the wall clocks, which hosts keep in step.

use ipc_types::FrameHeader;
use ipc_types::wire::{self, Wire, WireError};

use crate::topics::Kind;

pub const MAGIC: [u8; 4] = *b"SKYW";
/// The wire version this build speaks; a message of another is refused (`bad_version`).
/// 2: the header carries the sender's monotonic - wall clock difference.
pub const VERSION: u8 = 2;
pub const HEADER_LEN: usize = 24;

/// Why a message from another site is refused; each is a health counter of that name.
#[derive(Debug, thiserror::Error)]
pub enum Refused {
    #[error("not a skyweave message (magic {0:02x?})")]
    BadMagic([u8; 4]),
    #[error("wire version {0}, this gateway speaks {VERSION}")]
    BadVersion(u8),
    #[error("topic kind {got} on a key of kind {want:?}")]
    BadKind { got: u8, want: Kind },
    #[error("cannot decode: {0}")]
    BadMessage(#[from] WireError),
}

impl Refused {
    /// The health counter of this refusal.
    pub fn kind(&self) -> &'static str {
        match self {
            Refused::BadMagic(_) => "bad_magic",
            Refused::BadVersion(_) => "bad_version",
            Refused::BadKind { .. } => "bad_kind",
            Refused::BadMessage(_) => "bad_message",
        }
    }
}

fn header(kind: Kind, sent_ns: u64, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&[VERSION, kind as u8, 0, 0]);
    out.extend_from_slice(&sent_ns.to_le_bytes());
    out.extend_from_slice(&ipc_types::clock::monotonic_minus_realtime_ns().to_le_bytes());
}

/// `msg` of `kind` as it crosses, sent at `sent_ns`, into `out` (cleared first).
pub fn encode<T: Wire>(
    kind: Kind,
    msg: &T,
    sent_ns: u64,
    out: &mut Vec<u8>,
) -> Result<(), WireError> {
    header(kind, sent_ns, out);
    wire::encode_into(msg, out)
}

/// A frame's JPEG with its header (width and height those of the JPEG), into `out`.
pub fn encode_frame(
    h: &FrameHeader,
    jpeg: &[u8],
    sent_ns: u64,
    out: &mut Vec<u8>,
) -> Result<(), WireError> {
    header(Kind::Frame, sent_ns, out);
    wire::encode_frame(h, jpeg, out)
}

/// The sender's send time of a message whose header [`open`] accepted.
pub fn sent_ns(bytes: &[u8]) -> Option<u64> {
    let b: [u8; 8] = bytes.get(8..16)?.try_into().ok()?;
    Some(u64::from_le_bytes(b))
}

/// What to add to a time of the sender's `CLOCK_MONOTONIC` in `bytes` to have it on ours,
/// given our `CLOCK_MONOTONIC - CLOCK_REALTIME` now (`ours_ns`): the difference of the two
/// hosts' differences, rounded to whole milliseconds. Its error is the wall clocks'
/// disagreement (plus half a millisecond); on one host it is exactly 0 (the two clocks'
/// difference does not move by half a millisecond between two reads).
pub fn clock_shift_ns(bytes: &[u8], ours_ns: i64) -> Option<i64> {
    let b: [u8; 8] = bytes.get(16..24)?.try_into().ok()?;
    let theirs = i64::from_le_bytes(b);
    let d = ours_ns as i128 - theirs as i128;
    let ms = (d + d.signum() * 500_000) / 1_000_000;
    Some((ms * 1_000_000) as i64)
}

/// Checks the header of `bytes` against the kind its key names; the body after it.
pub fn open(bytes: &[u8], want: Kind) -> Result<&[u8], Refused> {
    if bytes.len() < HEADER_LEN || bytes[..4] != MAGIC {
        let mut m = [0u8; 4];
        let n = bytes.len().min(4);
        m[..n].copy_from_slice(&bytes[..n]);
        return Err(Refused::BadMagic(m));
    }
    if bytes[4] != VERSION {
        return Err(Refused::BadVersion(bytes[4]));
    }
    if bytes[5] != want as u8 {
        return Err(Refused::BadKind {
            got: bytes[5],
            want,
        });
    }
    Ok(&bytes[HEADER_LEN..])
}

/// Decodes the message of `want` in `bytes` into `msg`, in place.
pub fn decode<T: Wire>(bytes: &[u8], want: Kind, msg: &mut T) -> Result<(), Refused> {
    let body = open(bytes, want)?;
    wire::decode_into(body, msg)?;
    Ok(())
}

/// A frame's header and JPEG bytes (borrowed from `bytes`).
pub fn decode_frame(bytes: &[u8]) -> Result<(FrameHeader, &[u8]), Refused> {
    let body = open(bytes, Kind::Frame)?;
    Ok(wire::decode_frame(body)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{GlobalTracks, Targets, Traced};

    fn targets() -> Targets {
        let mut t = Targets::default();
        t.origin.drone = 3;
        t.origin.seq = 41;
        t.origin.capture_ns = 1_000_000;
        t.targets.push(ipc_types::Target {
            track_id: 7,
            x: 12.5,
            y: -3.0,
            ..Default::default()
        });
        t
    }

    #[test]
    fn a_message_round_trips_with_its_header() {
        let t = targets();
        let mut bytes = Vec::new();
        encode(Kind::Targets, &t, 77, &mut bytes).unwrap();
        assert_eq!(&bytes[..6], b"SKYW\x02\x04");
        assert_eq!(sent_ns(&bytes), Some(77));
        let mut back = Targets::default();
        decode(&bytes, Kind::Targets, &mut back).unwrap();
        assert_eq!(back, t);
        let g = GlobalTracks {
            step: 9,
            count: 4,
            ..Default::default()
        };
        encode(Kind::Global, &g, 0, &mut bytes).unwrap();
        let mut back = GlobalTracks::default();
        decode(&bytes, Kind::Global, &mut back).unwrap();
        assert_eq!(back, g);
    }

    #[test]
    fn an_unknown_version_and_other_damage_are_refused_by_kind() {
        let mut bytes = Vec::new();
        encode(Kind::Targets, &targets(), 0, &mut bytes).unwrap();
        let mut back = Targets::default();
        for v in [1, 3] {
            let mut other = bytes.clone();
            other[4] = v;
            let e = decode(&other, Kind::Targets, &mut back).unwrap_err();
            assert_eq!(e.kind(), "bad_version", "{e}");
            assert!(e.to_string().contains(&format!("version {v}")), "{e}");
        }
        let e = decode(&bytes, Kind::Tracks, &mut ipc_types::Tracks::default()).unwrap_err();
        assert_eq!(e.kind(), "bad_kind");
        let e = decode(b"JUNK", Kind::Targets, &mut back).unwrap_err();
        assert_eq!(e.kind(), "bad_magic");
        let e = decode(&bytes[..bytes.len() - 1], Kind::Targets, &mut back).unwrap_err();
        assert_eq!(e.kind(), "bad_message");
        let mut long = bytes.clone();
        long.push(0);
        let e = decode(&long, Kind::Targets, &mut back).unwrap_err();
        assert_eq!(e.kind(), "bad_message", "trailing bytes");
    }

    #[test]
    fn another_hosts_times_are_moved_onto_ours_and_ours_stay() {
        let mut bytes = Vec::new();
        encode(Kind::Targets, &targets(), 5, &mut bytes).unwrap();
        let ours = ipc_types::clock::monotonic_minus_realtime_ns();
        assert_eq!(clock_shift_ns(&bytes, ours), Some(0), "one host: no shift");
        // A sender booted 7200.0004 s after us: its monotonic clock is that far behind
        // ours, its monotonic - wall difference that much smaller.
        let theirs = ours - 7_200_000_400_000;
        bytes[16..24].copy_from_slice(&theirs.to_le_bytes());
        let shift = clock_shift_ns(&bytes, ours).unwrap();
        assert_eq!(shift, 7_200_000_000_000, "rounded to the millisecond");
        let mut t = targets();
        t.trace.stamp(ipc_types::Stage::LocalizerSend, 2_000_000);
        t.shift_clock(shift);
        assert_eq!(t.origin.capture_ns, 1_000_000 + shift as u64);
        assert_eq!(
            t.trace.get(ipc_types::Stage::LocalizerSend),
            Some(2_000_000 + shift as u64)
        );
        assert_eq!(
            t.trace.get(ipc_types::Stage::IngestSend),
            None,
            "unset stays unset"
        );
        bytes[16..24].copy_from_slice(&(ours + 3_000_000_600_000).to_le_bytes());
        assert_eq!(clock_shift_ns(&bytes, ours), Some(-3_000_001_000_000));
        assert_eq!(clock_shift_ns(&bytes[..20], ours), None);
    }

    #[test]
    fn a_frame_carries_its_jpeg() {
        let mut h = FrameHeader::default();
        h.origin.drone = 1;
        h.width = 4;
        h.height = 2;
        let jpeg = [0xFF, 0xD8, 1, 2, 3, 0xFF, 0xD9];
        let mut bytes = Vec::new();
        encode_frame(&h, &jpeg, 0, &mut bytes).unwrap();
        let (back, px) = decode_frame(&bytes).unwrap();
        assert_eq!((back, px), (h, &jpeg[..]));
    }
}
