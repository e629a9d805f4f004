//! Frames between sites: never the raw shared-memory frame, only a downscaled JPEG (the
//! console's shrinker and encoder), at most `frame_rate_hz` per drone, and only while a
//! remote site subscribes. The receiving side decodes it back to RGB8 for its fabric.

use std::collections::HashMap;

use ipc_types::FrameHeader;
use skyweave_console::preview::{PreviewError, Shrinker, Shrunk, encode_jpeg};

use crate::settings::GatewayConfig;
use crate::wire;

#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error(transparent)]
    Preview(#[from] PreviewError),
    #[error(transparent)]
    Wire(#[from] ipc_types::wire::WireError),
    #[error("JPEG cannot be decoded: {0}")]
    Decode(String),
}

/// Shrinks, encodes and paces the frames that go out.
pub struct FrameOut {
    shrinker: Shrinker,
    quality: u8,
    interval_ns: u64,
    /// Per drone, when its last frame went out.
    last_ns: HashMap<u32, u64>,
}

impl FrameOut {
    pub fn new(s: &GatewayConfig) -> Self {
        Self {
            shrinker: Shrinker::new(s.frame_width),
            quality: s.frame_quality,
            interval_ns: (1e9 / s.frame_rate_hz) as u64,
            last_ns: HashMap::new(),
        }
    }

    /// Whether drone `drone`'s frame at `now_ns` may go out (`frame_rate_hz`); if so, it is
    /// taken as sent.
    pub fn due(&mut self, drone: u32, now_ns: u64) -> bool {
        let last = self.last_ns.get(&drone).copied();
        if last.is_some_and(|t| now_ns.saturating_sub(t) < self.interval_ns) {
            return false;
        }
        self.last_ns.insert(drone, now_ns);
        true
    }

    /// The message of frame `h` with `pixels` (RGB8 as it lies in shared memory): its
    /// header with the JPEG's size, then the JPEG, into `out`.
    pub fn encode(
        &mut self,
        h: &FrameHeader,
        pixels: &[u8],
        sent_ns: u64,
        out: &mut Vec<u8>,
    ) -> Result<(), FrameError> {
        let (w, ht, rgb) = self
            .shrinker
            .shrink(pixels, (h.width, h.height, h.stride))?;
        let shrunk = Shrunk {
            drone: h.origin.drone,
            seq: h.origin.seq,
            capture_ns: h.origin.capture_ns,
            width: w,
            height: ht,
            rgb,
        };
        let jpeg = encode_jpeg(&shrunk, self.quality)?;
        let mut sent = *h;
        sent.width = w;
        sent.height = ht;
        sent.stride = w * 3;
        sent.payload_len = w as u64 * ht as u64 * 3;
        wire::encode_frame(&sent, &jpeg, sent_ns, out)?;
        Ok(())
    }
}

/// A JPEG back to tightly packed RGB8: width, height, pixels.
pub fn decode_jpeg(jpeg: &[u8]) -> Result<(u32, u32, Vec<u8>), FrameError> {
    let img = image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg)
        .map_err(|e| FrameError::Decode(e.to_string()))?
        .into_rgb8();
    let (w, h) = img.dimensions();
    Ok((w, h, img.into_raw()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_goes_out_shrunk_as_jpeg_and_comes_back_as_rgb() {
        let s = GatewayConfig {
            frame_width: 160,
            frame_rate_hz: 2.0,
            ..Default::default()
        };
        let (w, h) = (640u32, 360u32);
        let mut px = vec![0u8; (w * h * 3) as usize];
        for (i, p) in px.chunks_exact_mut(3).enumerate() {
            let x = (i as u32 % w) as u8;
            p.copy_from_slice(&[x, 128, 255 - x]);
        }
        let mut hdr = FrameHeader::default();
        hdr.set_rgb8(ipc_types::Origin::default(), w, h);
        hdr.payload_len = px.len() as u64;
        hdr.origin.seq = 5;
        let mut f = FrameOut::new(&s);
        let mut bytes = Vec::new();
        f.encode(&hdr, &px, 0, &mut bytes).unwrap();
        assert!(bytes.len() < px.len() / 20, "{} bytes", bytes.len());
        let (back, jpeg) = wire::decode_frame(&bytes).unwrap();
        assert_eq!((back.width, back.height, back.origin.seq), (160, 90, 5));
        let (dw, dh, rgb) = decode_jpeg(jpeg).unwrap();
        assert_eq!((dw, dh, rgb.len()), (160, 90, 160 * 90 * 3));
        assert_eq!(back.payload_len, rgb.len() as u64);
        let mid = rgb[(45 * 160 + 80) * 3 + 1];
        assert!((118..=138).contains(&mid), "green channel {mid}");
        assert!(decode_jpeg(b"not a jpeg").is_err());
    }

    #[test]
    fn frames_are_paced_per_drone() {
        let s = GatewayConfig {
            frame_rate_hz: 2.0,
            ..Default::default()
        };
        let mut f = FrameOut::new(&s);
        assert!(f.due(0, 1_000_000_000));
        assert!(f.due(1, 1_000_000_000), "another drone has its own pace");
        assert!(!f.due(0, 1_400_000_000));
        assert!(f.due(0, 1_500_000_000));
    }
}
