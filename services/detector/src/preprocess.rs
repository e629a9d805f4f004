//! Frames (RGB8, still in shared memory) into the model's NCHW f32 input, in one pass per
//! frame: each frame is resized (SIMD, `fast_image_resize`) into a small reusable RGB scratch
//! of its tile's size, then a tight loop converts that HWC u8 scratch into the tile's place
//! in the planar, normalised tensor. The scratch is one tile (416x234 for the paper's
//! mosaic), not an intermediate full-size mosaic, and the frame is never copied out of
//! shared memory: the resizer reads it where it lies.

use fast_image_resize as fir;

use crate::plan::{EMPTY_VALUE, InputPlan, PAD_VALUE, Rect};

/// One RGB8 frame, borrowed (from a shared-memory sample or any buffer).
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: usize,
    pub pixels: &'a [u8],
}

impl<'a> FrameView<'a> {
    /// A tightly packed frame.
    pub fn packed(width: u32, height: u32, pixels: &'a [u8]) -> Self {
        Self {
            width,
            height,
            stride: width as usize * 3,
            pixels,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PreprocessError {
    #[error("frame is {got_w}x{got_h}, the plan expects {want_w}x{want_h}")]
    Size {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("row stride {stride} is not a whole number of RGB pixels of at least {width}")]
    Stride { stride: usize, width: u32 },
    #[error("{len} bytes of pixels, {need} needed")]
    Short { len: usize, need: usize },
    #[error("resize: {0}")]
    Resize(String),
}

/// Writes frames into the input tensor of an [`InputPlan`].
pub struct Preprocessor {
    plan: InputPlan,
    resizer: fir::Resizer,
    options: fir::ResizeOptions,
    scratch: Vec<u8>,
    tensor: Vec<f32>,
    lut: [f32; 256],
}

fn lut() -> [f32; 256] {
    let mut t = [0.0f32; 256];
    for (i, v) in t.iter_mut().enumerate() {
        *v = i as f32 / 255.0;
    }
    t
}

impl Preprocessor {
    pub fn new(plan: InputPlan) -> Self {
        let plane = plan.input_w as usize * plan.input_h as usize;
        let mut tensor = vec![PAD_VALUE; plan.images * 3 * plane];
        for (img, r) in plan.content.iter().enumerate() {
            fill_rect(&mut tensor, &plan, img, r, EMPTY_VALUE);
        }
        let largest = plan
            .tiles
            .iter()
            .map(|t| t.rect.w as usize * t.rect.h as usize * 3)
            .max()
            .unwrap_or(0);
        Self {
            plan,
            resizer: fir::Resizer::new(),
            // Bilinear like OpenCV's INTER_LINEAR, which YOLO's letterbox uses.
            options: fir::ResizeOptions::new()
                .resize_alg(fir::ResizeAlg::Interpolation(fir::FilterType::Bilinear)),
            scratch: vec![0; largest],
            tensor,
            lut: lut(),
        }
    }

    pub fn plan(&self) -> &InputPlan {
        &self.plan
    }

    /// The whole input, `images x 3 x H x W`.
    pub fn tensor(&self) -> &[f32] {
        &self.tensor
    }

    /// Elements of one image.
    pub fn image_len(&self) -> usize {
        3 * self.plan.input_w as usize * self.plan.input_h as usize
    }

    /// Writes drone slot `slot`'s frame into its tile, or, for `None`, leaves its tile empty.
    pub fn write(
        &mut self,
        slot: usize,
        frame: Option<&FrameView<'_>>,
    ) -> Result<(), PreprocessError> {
        let tile = self.plan.tiles[slot];
        let Some(f) = frame else {
            fill_rect(
                &mut self.tensor,
                &self.plan,
                tile.image,
                &tile.rect,
                EMPTY_VALUE,
            );
            return Ok(());
        };
        if (f.width, f.height) != (tile.src_w, tile.src_h) {
            return Err(PreprocessError::Size {
                got_w: f.width,
                got_h: f.height,
                want_w: tile.src_w,
                want_h: tile.src_h,
            });
        }
        if f.stride % 3 != 0 || f.stride < f.width as usize * 3 {
            return Err(PreprocessError::Stride {
                stride: f.stride,
                width: f.width,
            });
        }
        let need = f.stride * f.height as usize;
        if f.pixels.len() < need {
            return Err(PreprocessError::Short {
                len: f.pixels.len(),
                need,
            });
        }
        // A padded row is a wider image cropped to the frame.
        let full_w = (f.stride / 3) as u32;
        let src =
            fir::images::ImageRef::new(full_w, f.height, &f.pixels[..need], fir::PixelType::U8x3)
                .map_err(|e| PreprocessError::Resize(e.to_string()))?;
        let r = tile.rect;
        let len = r.w as usize * r.h as usize * 3;
        let mut dst = fir::images::Image::from_slice_u8(
            r.w,
            r.h,
            &mut self.scratch[..len],
            fir::PixelType::U8x3,
        )
        .map_err(|e| PreprocessError::Resize(e.to_string()))?;
        let resized = if full_w != f.width {
            // A cropped view (not a crop option, whose filter would reach past the frame).
            let view = fir::images::CroppedImage::new(&src, 0, 0, f.width, f.height)
                .map_err(|e| PreprocessError::Resize(e.to_string()))?;
            self.resizer.resize(&view, &mut dst, &self.options)
        } else {
            self.resizer.resize(&src, &mut dst, &self.options)
        };
        resized.map_err(|e| PreprocessError::Resize(e.to_string()))?;
        hwc_to_planar(
            &self.scratch[..len],
            &mut self.tensor,
            &self.plan,
            tile.image,
            &r,
            &self.lut,
        );
        Ok(())
    }
}

/// The three planes of image `img`.
fn planes<'t>(tensor: &'t mut [f32], plan: &InputPlan, img: usize) -> [&'t mut [f32]; 3] {
    let plane = plan.input_w as usize * plan.input_h as usize;
    let image = &mut tensor[img * 3 * plane..(img + 1) * 3 * plane];
    let (p0, rest) = image.split_at_mut(plane);
    let (p1, p2) = rest.split_at_mut(plane);
    [p0, p1, p2]
}

fn fill_rect(tensor: &mut [f32], plan: &InputPlan, img: usize, r: &Rect, v: f32) {
    let w = plan.input_w as usize;
    for p in planes(tensor, plan, img) {
        for y in r.y0 as usize..(r.y0 + r.h) as usize {
            p[y * w + r.x0 as usize..y * w + (r.x0 + r.w) as usize].fill(v);
        }
    }
}

/// The tight loop: HWC u8 `src` (`r.w` x `r.h`) into the planes of image `img` at `r`, /255.
fn hwc_to_planar(
    src: &[u8],
    tensor: &mut [f32],
    plan: &InputPlan,
    img: usize,
    r: &Rect,
    lut: &[f32; 256],
) {
    let w = plan.input_w as usize;
    let (rw, x0) = (r.w as usize, r.x0 as usize);
    let [p0, p1, p2] = planes(tensor, plan, img);
    for (y, row) in src.chunks_exact(rw * 3).enumerate() {
        let o = (r.y0 as usize + y) * w + x0;
        let (d0, d1, d2) = (&mut p0[o..o + rw], &mut p1[o..o + rw], &mut p2[o..o + rw]);
        for (((px, a), b), c) in row
            .chunks_exact(3)
            .zip(d0.iter_mut())
            .zip(d1.iter_mut())
            .zip(d2.iter_mut())
        {
            *a = lut[px[0] as usize];
            *b = lut[px[1] as usize];
            *c = lut[px[2] as usize];
        }
    }
}

/// The way this module avoids, for comparison (benchmark, tests): stitch the full 2x2 mosaic
/// (1280x720 for four 640x360 frames), resize it to the letterboxed size, then convert.
/// Four equal, packed frames; writes image 0 of `out` (pre-filled with padding by the caller).
pub struct StitchThenResize {
    mosaic: Vec<u8>,
    resized: Vec<u8>,
    resizer: fir::Resizer,
    lut: [f32; 256],
}

impl Default for StitchThenResize {
    fn default() -> Self {
        Self {
            mosaic: Vec::new(),
            resized: Vec::new(),
            resizer: fir::Resizer::new(),
            lut: lut(),
        }
    }
}

impl StitchThenResize {
    pub fn run(
        &mut self,
        plan: &InputPlan,
        frames: &[FrameView<'_>],
        out: &mut [f32],
    ) -> Result<(), PreprocessError> {
        let (fw, fh) = (frames[0].width as usize, frames[0].height as usize);
        let (mw, mh) = (2 * fw, 2 * fh);
        self.mosaic.clear();
        self.mosaic.resize(mw * mh * 3, 0);
        for (q, f) in frames.iter().enumerate().take(4) {
            let (ox, oy) = ((q % 2) * fw, (q / 2) * fh);
            for y in 0..fh {
                let d = ((oy + y) * mw + ox) * 3;
                self.mosaic[d..d + fw * 3]
                    .copy_from_slice(&f.pixels[y * f.stride..y * f.stride + fw * 3]);
            }
        }
        let r = plan.content[0];
        self.resized.resize(r.w as usize * r.h as usize * 3, 0);
        let src =
            fir::images::ImageRef::new(mw as u32, mh as u32, &self.mosaic, fir::PixelType::U8x3)
                .map_err(|e| PreprocessError::Resize(e.to_string()))?;
        let mut dst =
            fir::images::Image::from_slice_u8(r.w, r.h, &mut self.resized, fir::PixelType::U8x3)
                .map_err(|e| PreprocessError::Resize(e.to_string()))?;
        let opts = fir::ResizeOptions::new()
            .resize_alg(fir::ResizeAlg::Interpolation(fir::FilterType::Bilinear));
        self.resizer
            .resize(&src, &mut dst, &opts)
            .map_err(|e| PreprocessError::Resize(e.to_string()))?;
        hwc_to_planar(&self.resized, out, plan, 0, &r, &self.lut);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::DetectorMode;

    const COLOURS: [[u8; 3]; 4] = [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0]];

    fn solid(w: u32, h: u32, c: [u8; 3]) -> Vec<u8> {
        c.iter()
            .copied()
            .cycle()
            .take(w as usize * h as usize * 3)
            .collect()
    }

    fn at(p: &Preprocessor, img: usize, c: usize, x: u32, y: u32) -> f32 {
        let plan = p.plan();
        let plane = plan.input_w as usize * plan.input_h as usize;
        p.tensor()[img * 3 * plane + c * plane + y as usize * plan.input_w as usize + x as usize]
    }

    #[test]
    fn each_drones_colour_lands_in_its_quadrant_normalised_with_yolo_padding() {
        let plan = InputPlan::new(DetectorMode::Mosaic, &[(640, 360); 4], 832, 832).unwrap();
        let mut p = Preprocessor::new(plan);
        let frames: Vec<Vec<u8>> = COLOURS.iter().map(|&c| solid(640, 360, c)).collect();
        for (i, f) in frames.iter().enumerate() {
            p.write(i, Some(&FrameView::packed(640, 360, f))).unwrap();
        }
        // Quadrant centres and corners.
        for (q, (x0, y0)) in [(0, 182), (416, 182), (0, 416), (416, 416)]
            .into_iter()
            .enumerate()
        {
            for (x, y) in [(x0, y0), (x0 + 208, y0 + 117), (x0 + 415, y0 + 233)] {
                for (c, &v) in COLOURS[q].iter().enumerate() {
                    let want = v as f32 / 255.0;
                    assert!(
                        (at(&p, 0, c, x, y) - want).abs() < 1e-6,
                        "q{q} c{c} at ({x},{y})"
                    );
                }
            }
        }
        // Letterbox padding above and below the 832x468 mosaic.
        for (x, y) in [(0, 0), (500, 181), (831, 650), (3, 831)] {
            for c in 0..3 {
                assert_eq!(at(&p, 0, c, x, y), 114.0 / 255.0, "({x},{y})");
            }
        }
    }

    #[test]
    fn a_missing_drone_leaves_its_quadrant_empty() {
        let plan = InputPlan::new(DetectorMode::Mosaic, &[(64, 36); 4], 64, 64).unwrap();
        let mut p = Preprocessor::new(plan);
        let f = solid(64, 36, [200, 100, 50]);
        for i in 0..4 {
            p.write(i, Some(&FrameView::packed(64, 36, &f))).unwrap();
        }
        // Drone 3 is late this time: its old pixels must not stay.
        p.write(3, None).unwrap();
        assert!((at(&p, 0, 0, 40, 40) - 0.0).abs() < 1e-6);
        assert!((at(&p, 0, 0, 10, 20) - 200.0 / 255.0).abs() < 1e-6);
    }

    #[test]
    fn batch_mode_gives_each_drone_its_own_letterboxed_image() {
        let plan = InputPlan::new(DetectorMode::Batch, &[(640, 360); 2], 832, 832).unwrap();
        let mut p = Preprocessor::new(plan);
        let a = solid(640, 360, COLOURS[0]);
        let b = solid(640, 360, COLOURS[2]);
        p.write(0, Some(&FrameView::packed(640, 360, &a))).unwrap();
        p.write(1, Some(&FrameView::packed(640, 360, &b))).unwrap();
        assert_eq!(at(&p, 0, 0, 400, 400), 1.0);
        assert_eq!(at(&p, 1, 2, 400, 400), 1.0);
        assert_eq!(at(&p, 1, 0, 400, 400), 0.0);
        assert_eq!(at(&p, 1, 1, 400, 100), 114.0 / 255.0);
    }

    #[test]
    fn padded_rows_are_read_in_place() {
        let plan = InputPlan::new(DetectorMode::Single, &[(8, 4)], 16, 16).unwrap();
        let mut p = Preprocessor::new(plan);
        // stride of 10 pixels, the last two of each row are garbage.
        let mut px = Vec::new();
        for _ in 0..4 {
            px.extend(solid(8, 1, [10, 20, 30]));
            px.extend(solid(2, 1, [255, 255, 255]));
        }
        let f = FrameView {
            width: 8,
            height: 4,
            stride: 30,
            pixels: &px,
        };
        p.write(0, Some(&f)).unwrap();
        assert!(
            (at(&p, 0, 0, 15, 6) - 10.0 / 255.0).abs() < 1e-6,
            "{}",
            at(&p, 0, 0, 15, 6) * 255.0
        );
        let bad = FrameView { stride: 29, ..f };
        assert!(matches!(
            p.write(0, Some(&bad)),
            Err(PreprocessError::Stride { .. })
        ));
        let wrong = FrameView::packed(4, 4, &px);
        assert!(matches!(
            p.write(0, Some(&wrong)),
            Err(PreprocessError::Size { .. })
        ));
    }

    #[test]
    fn fused_resize_matches_stitch_then_resize() {
        let plan = InputPlan::new(DetectorMode::Mosaic, &[(640, 360); 4], 832, 832).unwrap();
        // A smooth gradient per drone, so bilinear filtering differs only at the borders.
        let frames: Vec<Vec<u8>> = (0..4)
            .map(|q| {
                (0..360 * 640)
                    .flat_map(|i| {
                        let (x, y) = (i % 640, i / 640);
                        [(x / 3) as u8, (y / 2) as u8, (q * 60) as u8]
                    })
                    .collect()
            })
            .collect();
        let views: Vec<FrameView> = frames
            .iter()
            .map(|f| FrameView::packed(640, 360, f))
            .collect();
        let mut fused = Preprocessor::new(plan.clone());
        for (i, v) in views.iter().enumerate() {
            fused.write(i, Some(v)).unwrap();
        }
        let mut reference = vec![PAD_VALUE; fused.tensor().len()];
        StitchThenResize::default()
            .run(&plan, &views, &mut reference)
            .unwrap();
        let mut worst = 0.0f32;
        for (i, (a, b)) in fused.tensor().iter().zip(&reference).enumerate() {
            let (x, y) = ((i % 832) as i32, ((i / 832) % 832) as i32);
            // Skip the pixels next to a quadrant border, where the stitched mosaic mixes drones.
            if (x - 416).abs() <= 2 || (y - 416).abs() <= 2 {
                continue;
            }
            worst = worst.max((a - b).abs());
        }
        assert!(worst <= 2.0 / 255.0 + 1e-6, "worst difference {worst}");
    }
}
