//! A message between sites: a 16-byte header (magic `SKYW`, version, topic kind, two zero
//! bytes, the sender's send time: u64 little-endian ns of its `CLOCK_MONOTONIC`), then the
//! message's wire form ([`ipc_types::wire`]: bincode 2, field by field). A frame's body is
//! its [`FrameHeader`] (width and height of the JPEG) then the JPEG bytes.

use ipc_types::FrameHeader;
use ipc_types::wire::{self, Wire, WireError};

use crate::topics::Kind;

pub const MAGIC: [u8; 4] = *b"SKYW";
/// The wire version this build speaks; a message of another is refused (`bad_version`).
pub const VERSION: u8 = 1;
pub const HEADER_LEN: usize = 16;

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
    use ipc_types::{GlobalTracks, Targets};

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
        assert_eq!(&bytes[..6], b"SKYW\x01\x04");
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
        let mut v2 = bytes.clone();
        v2[4] = 2;
        let e = decode(&v2, Kind::Targets, &mut back).unwrap_err();
        assert_eq!(e.kind(), "bad_version", "{e}");
        assert!(e.to_string().contains("version 2"), "{e}");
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
