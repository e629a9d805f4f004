//! How the drones' frames share the detector's model input: which drones go into which
//! image, and in what grid of cells. Written once for the detector's input plan and for the
//! simulator's dataset export, so that the model trains on the layout it runs on.
//!
//! A cell is the group's largest frame; frames fill the grid row by row, each at its cell's
//! top-left, and the whole grid is letterboxed into the input.

/// One image of the model input: drones `first..first + len` (config order) in a
/// `cols` x `rows` grid of cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Group {
    pub first: usize,
    pub len: usize,
    pub cols: u32,
    pub rows: u32,
}

impl Group {
    /// The drone slots of the group.
    pub fn slots(&self) -> std::ops::Range<usize> {
        self.first..self.first + self.len
    }
}

/// The cell of a group: its largest frame's width and height.
pub fn cell(group: &[(u32, u32)]) -> (u32, u32) {
    let cw = group.iter().map(|f| f.0).max().unwrap_or(1);
    let ch = group.iter().map(|f| f.1).max().unwrap_or(1);
    (cw, ch)
}

/// The grid (columns, rows) that gives `group`'s cells the largest scale in an
/// `input_w` x `input_h` input; at a tie, the fewer columns. Four 16:9 frames in a square
/// input: 2 x 2 (the paper's mosaic); one: the whole input; two or three: stacked.
pub fn best_grid(group: &[(u32, u32)], input_w: u32, input_h: u32) -> (u32, u32) {
    let (cw, ch) = cell(group);
    let k = group.len().max(1) as u32;
    let scale = |(c, r): (u32, u32)| {
        (input_w as f64 / (c * cw) as f64).min(input_h as f64 / (r * ch) as f64)
    };
    let mut best = (1, k);
    for g in (2..=k).map(|c| (c, k.div_ceil(c))) {
        if scale(g) > scale(best) + 1e-9 {
            best = g;
        }
    }
    best
}

/// The paper's mosaic: four drones an image in a 2 x 2 grid, in config order.
pub fn mosaic_groups(frames: usize) -> Vec<Group> {
    (0..frames.div_ceil(4))
        .map(|g| Group {
            first: g * 4,
            len: (frames - g * 4).min(4),
            cols: 2,
            rows: 2,
        })
        .collect()
}

/// The grid layout: as many images as the mosaic, the frames shared among them evenly (five
/// drones: three and two), each image in its [`best_grid`].
pub fn grid_groups(frames: &[(u32, u32)], input_w: u32, input_h: u32) -> Vec<Group> {
    let images = frames.len().div_ceil(4);
    let mut out = Vec::with_capacity(images);
    let mut first = 0;
    for g in 0..images {
        let len = (frames.len() - first).div_ceil(images - g);
        let (cols, rows) = best_grid(&frames[first..first + len], input_w, input_h);
        out.push(Group {
            first,
            len,
            cols,
            rows,
        });
        first += len;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_16_9_frames_make_the_papers_2x2_and_fewer_are_stacked() {
        let g = |n: usize, f: (u32, u32)| grid_groups(&vec![f; n], 832, 832);
        assert_eq!(g(4, (640, 360))[0], mosaic_groups(4)[0]);
        assert_eq!(
            (g(1, (1280, 720))[0].cols, g(1, (1280, 720))[0].rows),
            (1, 1)
        );
        assert_eq!(
            (g(2, (1280, 720))[0].cols, g(2, (1280, 720))[0].rows),
            (1, 2)
        );
        assert_eq!((g(3, (640, 360))[0].cols, g(3, (640, 360))[0].rows), (1, 3));
    }

    #[test]
    fn beyond_four_drones_the_images_share_them_evenly() {
        let lens = |n: usize| {
            grid_groups(&vec![(640, 360); n], 832, 832)
                .iter()
                .map(|g| (g.first, g.len))
                .collect::<Vec<_>>()
        };
        assert_eq!(lens(5), vec![(0, 3), (3, 2)]);
        assert_eq!(lens(6), vec![(0, 3), (3, 3)]);
        assert_eq!(lens(9), vec![(0, 3), (3, 3), (6, 3)]);
        let m: Vec<_> = mosaic_groups(6).iter().map(|g| (g.first, g.len)).collect();
        assert_eq!(m, vec![(0, 4), (4, 2)]);
    }
}
