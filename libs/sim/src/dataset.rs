//! Dataset export: renders simulator steps and writes detector training data.
//!
//! Layout under `dir`:
//! * `single/images/sSSSSSS_dDD.png` one drone frame (step `S`, drone id `D`), with
//!   `single/labels/sSSSSSS_dDD.txt`;
//! * `mosaic/images/sSSSSSS_gG.png` the 2x2 mosaic of drone group `G` (drones in config
//!   order, four per group: 0 top-left, 1 top-right, 2 bottom-left, 3 bottom-right; each
//!   quadrant is the largest frame size of the group, a smaller frame sits at its quadrant's
//!   top-left, an empty quadrant is black; 1280x720 for 640x360 cameras), as the detector
//!   sees it, with `mosaic/labels/...txt`;
//! * or, with [`DatasetLayout::Grid`], `grid/images/sSSSSSS_gG.png` image `G` of the
//!   detector's grid layout for an 832x832 input (`ipc_types::layout::grid_groups`: the
//!   frames shared evenly among as many images as the mosaic, each group in the grid of cells
//!   that gives it the largest scale; one drone alone, two or three stacked), at the frames'
//!   own resolution, with `grid/labels/...txt`;
//! * `single/annotations.json`, `mosaic/annotations.json` (or `grid/`): the same boxes as
//!   COCO.
//!
//! Labels are YOLO lines `class cx cy w h`, normalised to the image size, class 0 = person.
//! A box is labelled when its actor's `visible_fraction >= `[`MIN_VISIBLE_FRACTION`] and its
//! visible box (`TruthBox::bbox`) is at least [`MIN_BOX_PX`] pixels wide and high. COCO
//! boxes are `[x, y, w, h]` in pixels, category id 1 = person (COCO ids start at 1).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use ipc_types::config::DeploymentConfig;
use ipc_types::layout;
use ipc_types::{BoxPx, TruthBox};
use serde_json::{Value, json};

use crate::settings::SimConfig;
use crate::simulator::{SimError, Simulator};

/// The model input the grid layout is planned for (the bundled detector's).
pub const GRID_INPUT: u32 = 832;

/// How the export lays out each step's frames for the detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DatasetLayout {
    /// The paper's 2x2 mosaic of four drones (`mosaic/`).
    #[default]
    Mosaic,
    /// The detector's `mode = "grid"` (`grid/`).
    Grid,
}

impl DatasetLayout {
    /// The directory its images go to.
    pub fn dir(self) -> &'static str {
        match self {
            Self::Mosaic => "mosaic",
            Self::Grid => "grid",
        }
    }
}

/// Actors less visible than this are not labelled.
pub const MIN_VISIBLE_FRACTION: f32 = 0.3;
/// Boxes narrower or lower than this (pixels) are not labelled.
pub const MIN_BOX_PX: f32 = 2.0;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: cannot encode PNG: {source}")]
    Png {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
}

/// What an export wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DatasetSummary {
    pub single_images: usize,
    pub mosaic_images: usize,
    /// Labelled boxes in the single-frame set (the mosaics hold the same boxes).
    pub boxes: usize,
}

impl std::fmt::Display for DatasetSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} frames + {} mosaics with {} person boxes",
            self.single_images, self.mosaic_images, self.boxes
        )
    }
}

/// Whether a truth box gets a label.
pub fn labelled(b: &TruthBox) -> bool {
    b.visible_fraction >= MIN_VISIBLE_FRACTION
        && b.bbox.width() >= MIN_BOX_PX
        && b.bbox.height() >= MIN_BOX_PX
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

struct Coco {
    images: Vec<Value>,
    annotations: Vec<Value>,
}

impl Coco {
    fn new() -> Self {
        Self {
            images: Vec::new(),
            annotations: Vec::new(),
        }
    }

    /// Adds an image and its boxes; returns the YOLO label text.
    fn add(&mut self, file: &str, w: u32, h: u32, boxes: &[(BoxPx, u32, f32)]) -> String {
        let image_id = self.images.len() + 1;
        self.images.push(json!({
            "id": image_id, "file_name": file, "width": w, "height": h,
        }));
        let mut txt = String::new();
        for (b, actor, vis) in boxes {
            let (bw, bh) = (b.width(), b.height());
            let (cx, cy) = b.centre();
            let _ = writeln!(
                txt,
                "0 {:.6} {:.6} {:.6} {:.6}",
                cx / w as f32,
                cy / h as f32,
                bw / w as f32,
                bh / h as f32
            );
            self.annotations.push(json!({
                "id": self.annotations.len() + 1,
                "image_id": image_id,
                "category_id": 1,
                "bbox": [b.x1, b.y1, bw, bh],
                "area": bw * bh,
                "iscrowd": 0,
                "actor_id": actor,
                "visible_fraction": vis,
            }));
        }
        txt
    }

    fn write(&self, path: &Path) -> Result<(), DatasetError> {
        let doc = json!({
            "info": { "description": "skyweave simulator export" },
            "images": self.images,
            "annotations": self.annotations,
            "categories": [{ "id": 1, "name": "person", "supercategory": "person" }],
        });
        let text = serde_json::to_string_pretty(&doc).map_err(|e| DatasetError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other(e),
        })?;
        std::fs::write(path, text).map_err(io(path))
    }
}

fn save_png(path: &Path, rgb: &[u8], w: u32, h: u32) -> Result<(), DatasetError> {
    image::save_buffer_with_format(
        path,
        rgb,
        w,
        h,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|source| DatasetError::Png {
        path: path.to_path_buf(),
        source,
    })
}

/// Renders `steps` simulator steps of `cfg` (at `1 / fabric.rate_hz` each) in the world of
/// `settings` (its `[sim]` section) and writes every `every_n`-th (0 counts as 1) as
/// described in the module docs, the detector's images in `layout`.
pub fn export_dataset(
    cfg: &DeploymentConfig,
    settings: &SimConfig,
    dir: &Path,
    steps: u64,
    every_n: u64,
    layout: DatasetLayout,
) -> Result<DatasetSummary, DatasetError> {
    let every = every_n.max(1);
    let dt = 1.0 / cfg.fabric.rate_hz;
    let mut sim = Simulator::with_settings(cfg, settings)?;
    let dirs = [
        dir.join("single/images"),
        dir.join("single/labels"),
        dir.join(layout.dir()).join("images"),
        dir.join(layout.dir()).join("labels"),
    ];
    for d in &dirs {
        std::fs::create_dir_all(d).map_err(io(d))?;
    }
    let n = sim.drone_count();
    let mut frames: Vec<Vec<u8>> = (0..n)
        .map(|i| {
            let c = sim.camera(i);
            vec![0u8; c.width as usize * c.height as usize * 3]
        })
        .collect();
    let mut single = Coco::new();
    let mut mosaic = Coco::new();
    let mut summary = DatasetSummary::default();
    let mut mosaic_buf = Vec::new();
    for k in 1..=steps {
        sim.step(dt);
        if k % every != 0 {
            continue;
        }
        let seq = sim.seq();
        let mut labels: Vec<Vec<(BoxPx, u32, f32)>> = Vec::with_capacity(n);
        for (i, frame) in frames.iter_mut().enumerate() {
            let c = sim.camera(i);
            sim.render_into(i, frame, c.width as usize * 3)?;
            let boxes: Vec<(BoxPx, u32, f32)> = sim
                .truth_boxes(i)?
                .iter()
                .filter(|b| labelled(b))
                .map(|b| (b.bbox, b.actor_id, b.visible_fraction))
                .collect();
            let name = format!("s{seq:06}_d{:02}", sim.drone_id(i));
            let img = format!("images/{name}.png");
            save_png(&dir.join("single").join(&img), frame, c.width, c.height)?;
            let txt = single.add(&img, c.width, c.height, &boxes);
            let lp = dir.join(format!("single/labels/{name}.txt"));
            std::fs::write(&lp, txt).map_err(io(&lp))?;
            summary.single_images += 1;
            summary.boxes += boxes.len();
            labels.push(boxes);
        }
        let sizes: Vec<(u32, u32)> = (0..n)
            .map(|i| (sim.camera(i).width, sim.camera(i).height))
            .collect();
        let groups = match layout {
            DatasetLayout::Mosaic => layout::mosaic_groups(n),
            DatasetLayout::Grid => layout::grid_groups(&sizes, GRID_INPUT, GRID_INPUT),
        };
        for (g, group) in groups.iter().enumerate() {
            let (cw, ch) = layout::cell(&sizes[group.slots()]);
            let (mw, mh) = (cw * group.cols, ch * group.rows);
            mosaic_buf.clear();
            mosaic_buf.resize(mw as usize * mh as usize * 3, 0u8);
            let mut boxes = Vec::new();
            for (q, i) in group.slots().enumerate() {
                let c = sim.camera(i);
                let q = q as u32;
                let (ox, oy) = ((q % group.cols) * cw, (q / group.cols) * ch);
                let row = c.width as usize * 3;
                for j in 0..c.height as usize {
                    let dst = ((oy as usize + j) * mw as usize + ox as usize) * 3;
                    mosaic_buf[dst..dst + row].copy_from_slice(&frames[i][j * row..(j + 1) * row]);
                }
                for (b, a, v) in &labels[i] {
                    let (fx, fy) = (ox as f32, oy as f32);
                    boxes.push((
                        BoxPx::new(b.x1 + fx, b.y1 + fy, b.x2 + fx, b.y2 + fy),
                        *a,
                        *v,
                    ));
                }
            }
            let name = format!("s{seq:06}_g{g}");
            let img = format!("images/{name}.png");
            let out = dir.join(layout.dir());
            save_png(&out.join(&img), &mosaic_buf, mw, mh)?;
            let txt = mosaic.add(&img, mw, mh, &boxes);
            let lp = out.join(format!("labels/{name}.txt"));
            std::fs::write(&lp, txt).map_err(io(&lp))?;
            summary.mosaic_images += 1;
        }
    }
    single.write(&dir.join("single/annotations.json"))?;
    mosaic.write(&dir.join(layout.dir()).join("annotations.json"))?;
    Ok(summary)
}
