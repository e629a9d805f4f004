//! Preview frames: a drone's RGB8 frame, read where it lies (shared memory), shrunk to the
//! preview size, then JPEG-encoded on another thread.
//!
//! The shrink runs in the event loop straight from the received sample (no copy of the full
//! frame); the JPEG encoding, the costlier half, runs on the encoder thread, handed over
//! through a channel of one slot: a frame that finds the slot taken is dropped and counted,
//! never queued. The encoder is `jpeg-encoder`: pure Rust (nothing to install on a ground
//! PC, no C library to keep patched), maintained, with AVX2 colour conversion and DCT when
//! the CPU has it. Its time is counted in the health counters (`preview_encode_us`).

use fast_image_resize as fir;

/// A shrunk frame waiting for its JPEG.
#[derive(Debug, Clone)]
pub struct Shrunk {
    pub drone: u32,
    pub seq: u64,
    pub capture_ns: u64,
    pub width: u32,
    pub height: u32,
    /// RGB8, tightly packed.
    pub rgb: Vec<u8>,
}

#[derive(Debug, thiserror::Error)]
pub enum PreviewError {
    #[error("frame {width}x{height} with stride {stride} and {len} bytes cannot be read: {why}")]
    Frame {
        width: u32,
        height: u32,
        stride: u32,
        len: usize,
        why: String,
    },
    #[error("JPEG encoding failed: {0}")]
    Jpeg(String),
}

/// The preview size of a `w` x `h` frame at preview width `pw` (never wider than the frame,
/// at least 1 pixel high).
pub fn preview_size(w: u32, h: u32, pw: u32) -> (u32, u32) {
    let pw = pw.min(w).max(1);
    let ph = ((h as u64 * pw as u64 + w as u64 / 2) / w.max(1) as u64).max(1) as u32;
    (pw, ph)
}

/// Shrinks frames to the preview width.
pub struct Shrinker {
    resizer: fir::Resizer,
    options: fir::ResizeOptions,
    width: u32,
}

impl Shrinker {
    pub fn new(preview_width: u32) -> Self {
        Self {
            resizer: fir::Resizer::new(),
            options: fir::ResizeOptions::new()
                .resize_alg(fir::ResizeAlg::Convolution(fir::FilterType::Bilinear)),
            width: preview_width,
        }
    }

    /// The RGB8 frame `pixels` (`width` x `height`, rows `stride` bytes apart), shrunk.
    pub fn shrink(
        &mut self,
        pixels: &[u8],
        (width, height, stride): (u32, u32, u32),
    ) -> Result<(u32, u32, Vec<u8>), PreviewError> {
        let bad = |why: String| PreviewError::Frame {
            width,
            height,
            stride,
            len: pixels.len(),
            why,
        };
        if stride % 3 != 0 || stride < width * 3 || width == 0 || height == 0 {
            return Err(bad("stride is not a whole number of RGB pixels".into()));
        }
        let need = stride as usize * height as usize;
        if pixels.len() < need {
            return Err(bad(format!("{need} bytes needed")));
        }
        let full_w = stride / 3;
        let src = fir::images::ImageRef::new(full_w, height, &pixels[..need], fir::PixelType::U8x3)
            .map_err(|e| bad(e.to_string()))?;
        let (pw, ph) = preview_size(width, height, self.width);
        let mut dst = fir::images::Image::new(pw, ph, fir::PixelType::U8x3);
        let r = if full_w != width {
            let view = fir::images::CroppedImage::new(&src, 0, 0, width, height)
                .map_err(|e| bad(e.to_string()))?;
            self.resizer.resize(&view, &mut dst, &self.options)
        } else {
            self.resizer.resize(&src, &mut dst, &self.options)
        };
        r.map_err(|e| bad(e.to_string()))?;
        Ok((pw, ph, dst.into_vec()))
    }
}

/// JPEG of a shrunk frame at `quality` (1-100).
pub fn encode_jpeg(s: &Shrunk, quality: u8) -> Result<Vec<u8>, PreviewError> {
    let mut out = Vec::with_capacity(s.rgb.len() / 8);
    let w = u16::try_from(s.width).map_err(|e| PreviewError::Jpeg(e.to_string()))?;
    let h = u16::try_from(s.height).map_err(|e| PreviewError::Jpeg(e.to_string()))?;
    jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100))
        .encode(&s.rgb, w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| PreviewError::Jpeg(e.to_string()))?;
    Ok(out)
}

/// One preview as the page receives it (a binary WebSocket message): `b'F'`, drone (u32
/// LE), seq (u64 LE), capture time (u64 LE), width and height (u16 LE each), then the JPEG.
pub fn preview_message(s: &Shrunk, jpeg: &[u8]) -> Vec<u8> {
    let mut m = Vec::with_capacity(25 + jpeg.len());
    m.push(b'F');
    m.extend_from_slice(&s.drone.to_le_bytes());
    m.extend_from_slice(&s.seq.to_le_bytes());
    m.extend_from_slice(&s.capture_ns.to_le_bytes());
    m.extend_from_slice(&(s.width as u16).to_le_bytes());
    m.extend_from_slice(&(s.height as u16).to_le_bytes());
    m.extend_from_slice(jpeg);
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_shrinks_to_the_preview_width_and_encodes_as_jpeg() {
        assert_eq!(preview_size(640, 360, 320), (320, 180));
        assert_eq!(preview_size(64, 48, 320), (64, 48));
        // Left half red, right half blue, rows padded by 6 bytes.
        let (w, h, stride) = (64u32, 32u32, 64 * 3 + 6);
        let mut px = vec![0u8; (stride * h) as usize];
        for y in 0..h {
            for x in 0..w {
                let i = (y * stride + x * 3) as usize;
                px[i..i + 3].copy_from_slice(if x < w / 2 {
                    &[255, 0, 0]
                } else {
                    &[0, 0, 255]
                });
            }
        }
        let mut s = Shrinker::new(32);
        let (pw, ph, rgb) = s.shrink(&px, (w, h, stride)).unwrap();
        assert_eq!((pw, ph, rgb.len()), (32, 16, 32 * 16 * 3));
        assert_eq!(&rgb[..3], &[255, 0, 0]);
        assert_eq!(&rgb[rgb.len() - 3..], &[0, 0, 255]);
        let shrunk = Shrunk {
            drone: 2,
            seq: 9,
            capture_ns: 5,
            width: pw,
            height: ph,
            rgb,
        };
        let jpeg = encode_jpeg(&shrunk, 80).unwrap();
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8], "JPEG start of image");
        assert_eq!(&jpeg[jpeg.len() - 2..], &[0xFF, 0xD9], "JPEG end of image");
        let m = preview_message(&shrunk, &jpeg);
        assert_eq!(m[0], b'F');
        assert_eq!(u32::from_le_bytes(m[1..5].try_into().unwrap()), 2);
        assert_eq!(u64::from_le_bytes(m[5..13].try_into().unwrap()), 9);
        assert_eq!(&m[25..], &jpeg[..]);
        assert!(s.shrink(&px[..100], (w, h, stride)).is_err());
        assert!(s.shrink(&px, (w, h, 100)).is_err());
    }
}
