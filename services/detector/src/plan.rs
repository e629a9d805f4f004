//! Where each drone's frame goes in the model input, and the way back: a box in model-input
//! pixels to the drone's own pixels.
//!
//! Mosaic mode follows ingest's dataset export (so the model sees what it was trained on):
//! drones in config order, four per mosaic, 0 top-left, 1 top-right, 2 bottom-left,
//! 3 bottom-right; each quadrant is the largest frame of the group; a smaller frame sits at its
//! quadrant's top-left. The 2x2 mosaic is letterboxed into the model input like YOLO (one
//! scale, centred, padded). Grid mode places up to four frames the same way in the grid of
//! cells (columns x rows) that gives them the largest scale in the input, so that one, two or
//! three drones are not shrunk into quadrants of an empty mosaic. Batch and single mode
//! letterbox each frame into an image of its own.

use crate::settings::DetectorMode;
use ipc_types::BoxPx;
use ipc_types::layout;

/// Letterbox padding, as YOLO's training pipeline pads (114 of 255).
pub const PAD_VALUE: f32 = 114.0 / 255.0;
/// Inside the mosaic but outside any frame (an empty quadrant, the rest of a cell around a
/// smaller frame): black, as in ingest's mosaics.
pub const EMPTY_VALUE: f32 = 0.0;

/// A rectangle in model-input pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    pub x0: u32,
    pub y0: u32,
    pub w: u32,
    pub h: u32,
}

impl Rect {
    fn contains(&self, x: f32, y: f32) -> bool {
        x >= self.x0 as f32
            && y >= self.y0 as f32
            && x < (self.x0 + self.w) as f32
            && y < (self.y0 + self.h) as f32
    }
}

/// The place of one drone's frame: image `image` of the input batch, rectangle `rect`, where
/// its `src_w` x `src_h` frame is resized to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tile {
    pub image: usize,
    pub rect: Rect,
    pub src_w: u32,
    pub src_h: u32,
}

/// The layout of all drones in the model input.
#[derive(Debug, Clone, PartialEq)]
pub struct InputPlan {
    pub input_w: u32,
    pub input_h: u32,
    /// Images of the input (mosaics, or one per drone).
    pub images: usize,
    /// One per drone slot (config order).
    pub tiles: Vec<Tile>,
    /// Per image: the letterboxed content (a mosaic, or one frame); outside is padding.
    pub content: Vec<Rect>,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlanError {
    #[error("no drones")]
    NoDrones,
    #[error("frame {w}x{h} cannot be letterboxed into {input_w}x{input_h}")]
    TooSmall {
        w: u32,
        h: u32,
        input_w: u32,
        input_h: u32,
    },
}

/// Scale, size and offset of `w` x `h` letterboxed into `input_w` x `input_h`.
fn letterbox(w: u32, h: u32, input_w: u32, input_h: u32) -> (f64, Rect) {
    let s = (input_w as f64 / w as f64).min(input_h as f64 / h as f64);
    let nw = ((w as f64 * s).round() as u32).clamp(1, input_w);
    let nh = ((h as f64 * s).round() as u32).clamp(1, input_h);
    (
        s,
        Rect {
            x0: (input_w - nw) / 2,
            y0: (input_h - nh) / 2,
            w: nw,
            h: nh,
        },
    )
}

/// Places `group` (image `g`) in a `cols` x `rows` grid of its largest frame, filled row by
/// row, each frame at its cell's top-left; the grid is letterboxed into the input.
fn place_group(
    g: usize,
    group: &[(u32, u32)],
    (cols, rows): (u32, u32),
    input_w: u32,
    input_h: u32,
    tiles: &mut Vec<Tile>,
    content: &mut Vec<Rect>,
) -> Result<(), PlanError> {
    let (cw, ch) = layout::cell(group);
    let (s, lb) = letterbox(cols * cw, rows * ch, input_w, input_h);
    content.push(lb);
    for (q, &(fw, fh)) in group.iter().enumerate() {
        let (qx, qy) = (q as u32 % cols, q as u32 / cols);
        let x0 = lb.x0 + (qx as f64 * cw as f64 * s).round() as u32;
        let y0 = lb.y0 + (qy as f64 * ch as f64 * s).round() as u32;
        let w = ((fw as f64 * s).round() as u32).min((lb.x0 + lb.w).saturating_sub(x0));
        let h = ((fh as f64 * s).round() as u32).min((lb.y0 + lb.h).saturating_sub(y0));
        if w == 0 || h == 0 {
            return Err(PlanError::TooSmall {
                w: fw,
                h: fh,
                input_w,
                input_h,
            });
        }
        tiles.push(Tile {
            image: g,
            rect: Rect { x0, y0, w, h },
            src_w: fw,
            src_h: fh,
        });
    }
    Ok(())
}

impl InputPlan {
    /// Plans `frames` (width, height per drone slot, config order) for `mode`.
    pub fn new(
        mode: DetectorMode,
        frames: &[(u32, u32)],
        input_w: u32,
        input_h: u32,
    ) -> Result<Self, PlanError> {
        if frames.is_empty() {
            return Err(PlanError::NoDrones);
        }
        let mut tiles = Vec::with_capacity(frames.len());
        let mut content = Vec::new();
        match mode {
            DetectorMode::Mosaic | DetectorMode::Grid => {
                let groups = if mode == DetectorMode::Mosaic {
                    layout::mosaic_groups(frames.len())
                } else {
                    layout::grid_groups(frames, input_w, input_h)
                };
                for (g, group) in groups.iter().enumerate() {
                    let grid = (group.cols, group.rows);
                    let members = &frames[group.slots()];
                    place_group(g, members, grid, input_w, input_h, &mut tiles, &mut content)?;
                }
            }
            DetectorMode::Batch | DetectorMode::Single => {
                for (i, &(fw, fh)) in frames.iter().enumerate() {
                    let (_, lb) = letterbox(fw, fh, input_w, input_h);
                    content.push(lb);
                    tiles.push(Tile {
                        image: i,
                        rect: lb,
                        src_w: fw,
                        src_h: fh,
                    });
                }
            }
        }
        Ok(Self {
            input_w,
            input_h,
            images: content.len(),
            tiles,
            content,
        })
    }

    /// Maps a box in model-input pixels of `image` to (drone slot, box in that drone's own
    /// pixels). The box belongs to the tile that holds its centre and is clipped to it; a box
    /// whose centre is in the padding (or in no frame) gives `None`.
    pub fn map_box(&self, image: usize, b: &BoxPx) -> Option<(usize, BoxPx)> {
        map_box(&self.tiles, image, b)
    }
}

/// See [`InputPlan::map_box`].
pub fn map_box(tiles: &[Tile], image: usize, b: &BoxPx) -> Option<(usize, BoxPx)> {
    if !b.is_finite() {
        return None;
    }
    let (cx, cy) = b.centre();
    let (slot, t) = tiles
        .iter()
        .enumerate()
        .find(|(_, t)| t.image == image && t.rect.contains(cx, cy))?;
    let r = t.rect;
    let c = b.clipped(
        r.x0 as f32,
        r.y0 as f32,
        (r.x0 + r.w) as f32,
        (r.y0 + r.h) as f32,
    );
    let (sx, sy) = (t.src_w as f32 / r.w as f32, t.src_h as f32 / r.h as f32);
    let out = BoxPx::new(
        (c.x1 - r.x0 as f32) * sx,
        (c.y1 - r.y0 as f32) * sy,
        (c.x2 - r.x0 as f32) * sx,
        (c.y2 - r.y0 as f32) * sy,
    );
    out.is_valid().then_some((slot, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: BoxPx, b: BoxPx) -> bool {
        [(a.x1, b.x1), (a.y1, b.y1), (a.x2, b.x2), (a.y2, b.y2)]
            .iter()
            .all(|(p, q)| (p - q).abs() < 1e-3)
    }

    fn paper() -> InputPlan {
        InputPlan::new(DetectorMode::Mosaic, &[(640, 360); 4], 832, 832).unwrap()
    }

    #[test]
    fn four_640x360_frames_make_the_papers_832x468_mosaic() {
        let p = paper();
        assert_eq!(p.images, 1);
        assert_eq!(
            p.content[0],
            Rect {
                x0: 0,
                y0: 182,
                w: 832,
                h: 468
            }
        );
        let rects: Vec<_> = p.tiles.iter().map(|t| t.rect).collect();
        let r = |x0, y0| Rect {
            x0,
            y0,
            w: 416,
            h: 234,
        };
        assert_eq!(rects, vec![r(0, 182), r(416, 182), r(0, 416), r(416, 416)]);
    }

    #[test]
    fn a_box_in_each_quadrant_maps_to_its_drone() {
        let p = paper();
        // 416 model px = 640 drone px: scale 640/416 = 1/0.65.
        let k = 1.0 / 0.65;
        for (q, (ox, oy)) in [(0.0, 182.0), (416.0, 182.0), (0.0, 416.0), (416.0, 416.0)]
            .into_iter()
            .enumerate()
        {
            let b = BoxPx::new(ox + 13.0, oy + 26.0, ox + 39.0, oy + 65.0);
            let (slot, m) = p.map_box(0, &b).expect("inside a quadrant");
            assert_eq!(slot, q);
            assert!(
                close(m, BoxPx::new(13.0 * k, 26.0 * k, 39.0 * k, 65.0 * k)),
                "{m:?}"
            );
        }
    }

    #[test]
    fn a_box_centred_in_the_padding_is_dropped() {
        let p = paper();
        assert_eq!(p.map_box(0, &BoxPx::new(100.0, 10.0, 140.0, 60.0)), None);
        assert_eq!(p.map_box(0, &BoxPx::new(100.0, 700.0, 140.0, 800.0)), None);
        // Even if it reaches into the mosaic.
        assert_eq!(p.map_box(0, &BoxPx::new(100.0, 150.0, 140.0, 200.0)), None);
        // No such image.
        assert_eq!(p.map_box(1, &BoxPx::new(10.0, 200.0, 40.0, 260.0)), None);
        assert_eq!(
            p.map_box(0, &BoxPx::new(f32::NAN, 200.0, 40.0, 260.0)),
            None
        );
    }

    #[test]
    fn a_box_across_a_border_belongs_to_its_centres_quadrant_and_is_clipped() {
        let p = paper();
        // Crosses the vertical border at x = 416, centre at x = 426 (quadrant 1).
        let (slot, m) = p
            .map_box(0, &BoxPx::new(396.0, 200.0, 456.0, 260.0))
            .unwrap();
        assert_eq!(slot, 1);
        let k = 1.0 / 0.65;
        assert!(
            close(m, BoxPx::new(0.0, 18.0 * k, 40.0 * k, 78.0 * k)),
            "{m:?}"
        );
        // Crosses the horizontal border at y = 416 and the padding, centre in quadrant 2.
        let (slot, m) = p
            .map_box(0, &BoxPx::new(100.0, 400.0, 130.0, 700.0))
            .unwrap();
        assert_eq!(slot, 2);
        assert!(
            close(m, BoxPx::new(100.0 * k, 0.0, 130.0 * k, 360.0)),
            "{m:?}"
        );
    }

    #[test]
    fn a_smaller_frame_sits_top_left_in_its_quadrant_and_keeps_its_own_scale() {
        let p = InputPlan::new(
            DetectorMode::Mosaic,
            &[(640, 360), (320, 180), (640, 360)],
            832,
            832,
        )
        .unwrap();
        let t = p.tiles[1];
        assert_eq!(
            t.rect,
            Rect {
                x0: 416,
                y0: 182,
                w: 208,
                h: 117
            }
        );
        // Centre in quadrant 1 but right of the smaller frame: in no frame.
        assert_eq!(p.map_box(0, &BoxPx::new(700.0, 200.0, 720.0, 220.0)), None);
        let (slot, m) = p
            .map_box(0, &BoxPx::new(416.0, 182.0, 624.0, 299.0))
            .unwrap();
        assert_eq!(slot, 1);
        assert!(close(m, BoxPx::new(0.0, 0.0, 320.0, 180.0)), "{m:?}");
        // Quadrant 3 has no drone.
        assert_eq!(p.map_box(0, &BoxPx::new(500.0, 500.0, 520.0, 520.0)), None);
    }

    #[test]
    fn grid_mode_keeps_the_papers_mosaic_for_four_drones() {
        let frames = [(640, 360); 4];
        let g = InputPlan::new(DetectorMode::Grid, &frames, 832, 832).unwrap();
        let m = InputPlan::new(DetectorMode::Mosaic, &frames, 832, 832).unwrap();
        assert_eq!(g, m);
        let frames = [(1280, 720); 4];
        let g = InputPlan::new(DetectorMode::Grid, &frames, 832, 832).unwrap();
        let m = InputPlan::new(DetectorMode::Mosaic, &frames, 832, 832).unwrap();
        assert_eq!(g, m);
    }

    #[test]
    fn grid_mode_gives_fewer_drones_the_larger_scale() {
        // One 1280x720 frame: the whole input's width (x0.65), not a quarter of it (x0.325).
        let p = InputPlan::new(DetectorMode::Grid, &[(1280, 720)], 832, 832).unwrap();
        assert_eq!(p.images, 1);
        assert_eq!(
            p.tiles[0].rect,
            Rect {
                x0: 0,
                y0: 182,
                w: 832,
                h: 468
            }
        );
        let m = InputPlan::new(DetectorMode::Mosaic, &[(1280, 720)], 832, 832).unwrap();
        assert_eq!(m.tiles[0].rect.w, 416);
        // Two: stacked, 1280x1440 letterboxed (x0.578).
        let p = InputPlan::new(DetectorMode::Grid, &[(1280, 720); 2], 832, 832).unwrap();
        let r: Vec<Rect> = p.tiles.iter().map(|t| t.rect).collect();
        assert_eq!(
            r,
            [
                Rect {
                    x0: 46,
                    y0: 0,
                    w: 740,
                    h: 416
                },
                Rect {
                    x0: 46,
                    y0: 416,
                    w: 740,
                    h: 416
                },
            ]
        );
        // Three 640x360: stacked, 640x1080 (x0.770).
        let p = InputPlan::new(DetectorMode::Grid, &[(640, 360); 3], 832, 832).unwrap();
        assert_eq!(
            p.content[0],
            Rect {
                x0: 169,
                y0: 0,
                w: 493,
                h: 832
            }
        );
        assert!(p.tiles.iter().all(|t| t.rect.x0 == 169 && t.rect.w == 493));
        // The way back: a box in the second frame maps to drone 1 at its own scale.
        let t = p.tiles[1].rect;
        let b = BoxPx::new(
            t.x0 as f32 + 77.0,
            t.y0 as f32 + 77.0,
            t.x0 as f32 + 154.0,
            t.y0 as f32 + 154.0,
        );
        let (slot, m) = p.map_box(0, &b).expect("inside the second frame");
        assert_eq!(slot, 1);
        assert!(
            (m.x1 - 100.0).abs() < 0.5 && (m.y2 - 200.0).abs() < 0.5,
            "{m:?}"
        );
    }

    #[test]
    fn grid_mode_shares_images_evenly_beyond_four_drones() {
        let p = InputPlan::new(DetectorMode::Grid, &[(640, 360); 6], 832, 832).unwrap();
        assert_eq!(p.images, 2);
        let per: Vec<usize> = (0..2)
            .map(|i| p.tiles.iter().filter(|t| t.image == i).count())
            .collect();
        assert_eq!(per, [3, 3]);
        let p = InputPlan::new(DetectorMode::Grid, &[(640, 360); 5], 832, 832).unwrap();
        let per: Vec<usize> = (0..2)
            .map(|i| p.tiles.iter().filter(|t| t.image == i).count())
            .collect();
        assert_eq!(per, [3, 2]);
        // Config order is kept: drones 0-2 in image 0.
        assert!(p.tiles[..3].iter().all(|t| t.image == 0));
    }

    #[test]
    fn more_than_four_drones_make_more_mosaics() {
        let p = InputPlan::new(DetectorMode::Mosaic, &[(640, 360); 6], 832, 832).unwrap();
        assert_eq!(p.images, 2);
        assert_eq!(p.tiles[4].image, 1);
        assert_eq!(p.tiles[5].rect.x0, 416);
    }

    #[test]
    fn batch_mode_letterboxes_each_drone_alone() {
        let p = InputPlan::new(DetectorMode::Batch, &[(640, 360); 2], 832, 832).unwrap();
        assert_eq!(p.images, 2);
        assert_eq!(
            p.tiles[1].rect,
            Rect {
                x0: 0,
                y0: 182,
                w: 832,
                h: 468
            }
        );
        let (slot, m) = p.map_box(1, &BoxPx::new(0.0, 182.0, 832.0, 650.0)).unwrap();
        assert_eq!(slot, 1);
        assert!(close(m, BoxPx::new(0.0, 0.0, 640.0, 360.0)), "{m:?}");
    }
}
