//! The renderer: RGB8 frames of the world as one drone camera sees it, written into a
//! caller-provided buffer, with the ground-truth boxes taken from the same rasterisation.
//!
//! * Camera: only `CameraInfo::world_from_camera` / `pixel_ray` / `project_with` from
//!   ipc-types. The ray of pixel `(i, j)` is taken at the pixel centre `(i + 0.5, j + 0.5)`;
//!   since `pixel_ray` is linear in `(u, v)`, the renderer evaluates it at three pixels and
//!   steps it incrementally.
//! * Ground: the plane `z = 0`, i.e. one homography from pixel to ground. With a gimbal
//!   (camera roll 0) a pixel row has constant ray `z`, so each row is an affine walk
//!   through the mip-mapped ground texture (one division per row); otherwise one division
//!   per pixel. Sky above the horizon, haze toward it.
//! * Actors and trees: spheroids (legs, torso, arms, head; canopy) and a cylinder (trunk),
//!   ray-cast per pixel inside their projected bounding box, depth-tested against a depth
//!   buffer, Lambert-shaded from the sun; their shadows darken the ground (projected along
//!   the sun direction, exact ellipses for spheroids).
//! * Truth: an id buffer is written with the depth buffer (0 ground, actor index + 1,
//!   [`ID_TREE`]); see [`Renderer::boxes`] for the box definitions.

use ipc_types::{BoxPx, CameraInfo, Pose, TruthBox};
use nalgebra::{Point3, Vector3};

use crate::ground::{Ground, Level, Light, MipChain, pack};
use crate::world::{Actor, Rgb, Tree, World};

/// Id-buffer value of the ground and sky.
pub const ID_NONE: u16 = 0;
/// Id-buffer value of trees.
pub const ID_TREE: u16 = u16::MAX;
/// Id-buffer value of ground darkened by a shadow (still ground).
const ID_SHADOW: u16 = u16::MAX - 1;

/// Distance over which haze takes half the contrast, m.
const HAZE_M: f64 = 700.0;

/// How frames are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RenderStyle {
    /// The normal, lit picture.
    #[default]
    Shaded,
    /// A debugging / segmentation picture: ground and sky black, trees pure green
    /// (0, 255, 0), actor `i` flat [`key_colour`]`(i)`, no shadows or haze.
    Keyed,
}

/// Flat colour of actor index `i` in [`RenderStyle::Keyed`] frames.
pub fn key_colour(i: usize) -> [u8; 3] {
    [255, (i as u8).wrapping_add(1), 0]
}

/// Colour of keyed trees.
pub const KEY_TREE: [u8; 3] = [0, 255, 0];

/// Why a frame cannot be rendered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    #[error("stride {stride} is shorter than a row of {width} RGB pixels")]
    StrideTooShort { width: u32, stride: usize },
    #[error(
        "buffer of {got} bytes is too small for {width}x{height} at stride {stride} ({needed} needed)"
    )]
    BufferTooSmall {
        width: u32,
        height: u32,
        stride: usize,
        needed: usize,
        got: usize,
    },
    #[error("camera is not valid: {0:?}")]
    InvalidCamera(Box<CameraInfo>),
    #[error("pose is not finite: {0:?}")]
    InvalidPose(Box<Pose>),
    #[error("no drone with index {0}")]
    NoSuchDrone(usize),
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    /// Vertical spheroid: horizontal radius `r`, vertical half-height `h`, centre `c`.
    Spheroid,
    /// Vertical cylinder of radius `r`, axis through `c` (x, y), from world z 0 to `h`.
    Cylinder,
}

/// One primitive, in coordinates relative to the camera position.
#[derive(Debug, Clone, Copy)]
struct Part {
    shape: Shape,
    c: [f32; 3],
    r: f32,
    h: f32,
    albedo: Rgb,
    leafy: bool,
    /// Precomputed (camera-relative): `r / h` and the constant of the quadratic.
    k: f32,
    cc: f32,
    /// `1 / r^2`, `1 / h^2` (normals).
    inv_r2: f32,
    inv_h2: f32,
    /// Lit colour = `lit0 + lit1 * max(0, n . sun)` (0..=255 units).
    lit0: [f32; 3],
    lit1: [f32; 3],
}

#[derive(Debug, Clone, Copy)]
struct Figure {
    id: u16,
    parts: (usize, usize),
    /// Shadow ellipses: (start, end) into the shadow list.
    shadows: (usize, usize),
    /// World-space bounding box: min, max.
    lo: [f64; 3],
    hi: [f64; 3],
}

/// A shadow ellipse on the ground (world x, y): centre, unit major axis, semi-axes.
#[derive(Debug, Clone, Copy)]
struct ShadowEllipse {
    g: [f64; 2],
    along: f64,
    across: f64,
}

/// Per-actor rasterisation counts of the last frame.
#[derive(Debug, Clone, Copy, Default)]
struct ActorCount {
    projected: u32,
    full: Option<[i32; 4]>,
}

/// Per-frame camera set-up: the pixel-to-ray linear map, camera-relative.
#[derive(Debug, Clone, Copy)]
struct View {
    /// Ray at pixel centre (0, 0), and its steps per pixel in u and v.
    r0: Vector3<f64>,
    du: Vector3<f64>,
    dv: Vector3<f64>,
    p: Point3<f64>,
    w: usize,
    h: usize,
}

impl View {
    fn ray(&self, i: f64, j: f64) -> Vector3<f64> {
        self.r0 + self.du * i + self.dv * j
    }

    /// Ground point seen through pixel centre (i, j).
    fn ground(&self, i: f64, j: f64) -> Option<(f64, f64)> {
        let d = self.ray(i, j);
        if d.z >= -1e-12 {
            return None;
        }
        let t = -self.p.z / d.z;
        Some((self.p.x + t * d.x, self.p.y + t * d.y))
    }
}

/// The renderer with its reusable scratch buffers (no allocation per frame once warm).
#[derive(Debug, Clone)]
pub struct Renderer {
    ground: Ground,
    light: Light,
    style: RenderStyle,
    threads: usize,
    /// Horizontal unit vector toward the sun and cot(elevation).
    sun_dir: [f64; 2],
    cot_elev: f64,
    depth: Vec<f32>,
    ids: Vec<u16>,
    parts: Vec<Part>,
    figures: Vec<Figure>,
    shadows: Vec<ShadowEllipse>,
    counts: Vec<ActorCount>,
    boxes: Vec<TruthBox>,
    /// Size of the depth / id buffers and the regions of them the last frame wrote
    /// (`[x0, y0, x1, y1)`): only those are cleared for the next frame.
    buf_size: (usize, usize),
    dirty: Vec<[usize; 4]>,
}

impl Renderer {
    pub fn new(ground: Ground, light: Light) -> Self {
        let h = (light.sun[0] as f64).hypot(light.sun[1] as f64);
        let sun_dir = if h > 1e-6 {
            [light.sun[0] as f64 / h, light.sun[1] as f64 / h]
        } else {
            [1.0, 0.0]
        };
        let cot_elev = h / (light.sun[2] as f64).max(1e-3);
        Self {
            ground,
            light,
            style: RenderStyle::Shaded,
            threads: 1,
            sun_dir,
            cot_elev,
            depth: Vec::new(),
            ids: Vec::new(),
            parts: Vec::new(),
            figures: Vec::new(),
            shadows: Vec::new(),
            counts: Vec::new(),
            boxes: Vec::new(),
            buf_size: (0, 0),
            dirty: Vec::new(),
        }
    }

    pub fn style(&self) -> RenderStyle {
        self.style
    }

    pub fn set_style(&mut self, style: RenderStyle) {
        self.style = style;
    }

    /// Threads a frame may use (1 or 2; the ground pass is split in two with 2). The
    /// frames are byte-identical either way.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.clamp(1, 2);
    }

    /// Truth boxes of the last rendered frame, one per actor with at least one visible
    /// pixel, in actor order. Boxes are in pixel-edge coordinates: a pixel `(i, j)` spans
    /// `[i, i+1] x [j, j+1]`, so the box of a set of pixels is
    /// `[min i, min j, max i + 1, max j + 1]`.
    /// * `bbox`: tight box of the actor's pixels in the id buffer (after all occlusion).
    /// * `full_bbox`: tight box of all pixels whose ray hits the actor's figure, occluded or
    ///   not, inside the frame.
    /// * `visible_fraction`: visible pixels / pixels whose ray hits the figure on the
    ///   unbounded image plane (pixels beyond the frame edge count as hidden, as the
    ///   message documents).
    pub fn boxes(&self) -> &[TruthBox] {
        &self.boxes
    }

    /// The id buffer of the last frame (row-major, `width` entries per row).
    pub fn ids(&self) -> &[u16] {
        &self.ids
    }

    /// Renders `world` seen by `cam` at `pose` into `out` (RGB8, rows `stride` bytes apart;
    /// bytes between rows are left untouched), and computes [`boxes`](Self::boxes).
    pub fn render(
        &mut self,
        world: &World,
        cam: &CameraInfo,
        pose: &Pose,
        out: &mut [u8],
        stride: usize,
    ) -> Result<(), RenderError> {
        if !cam.is_valid() {
            return Err(RenderError::InvalidCamera(Box::new(*cam)));
        }
        if !pose.is_finite() {
            return Err(RenderError::InvalidPose(Box::new(*pose)));
        }
        let (w, h) = (cam.width as usize, cam.height as usize);
        if stride < w * 3 {
            return Err(RenderError::StrideTooShort {
                width: cam.width,
                stride,
            });
        }
        let needed = stride * (h - 1) + w * 3;
        if out.len() < needed {
            return Err(RenderError::BufferTooSmall {
                width: cam.width,
                height: cam.height,
                stride,
                needed,
                got: out.len(),
            });
        }
        let r0 = cam.pixel_ray(pose, 0.5, 0.5);
        let view = View {
            r0,
            du: cam.pixel_ray(pose, 1.5, 0.5) - r0,
            dv: cam.pixel_ray(pose, 0.5, 1.5) - r0,
            p: pose.position(),
            w,
            h,
        };
        self.clear_buffers(w, h);

        self.draw_ground(&view, out, stride);
        self.build_figures(world, &view);
        if self.style == RenderStyle::Shaded {
            self.draw_shadows(cam, pose, &view, out, stride);
        }
        let rot = cam.world_from_camera(pose);
        self.counts.clear();
        self.counts
            .resize(world.actors.len(), ActorCount::default());
        for f in 0..self.figures.len() {
            self.draw_figure(f, cam, &rot, pose, &view, out, stride);
        }
        self.collect_boxes(w, h);
        Ok(())
    }

    /// Depth to infinity and ids to ground everywhere: all of the buffers after a size
    /// change, else only where the last frame wrote.
    fn clear_buffers(&mut self, w: usize, h: usize) {
        if self.buf_size != (w, h) {
            self.depth.clear();
            self.depth.resize(w * h, f32::INFINITY);
            self.ids.clear();
            self.ids.resize(w * h, ID_NONE);
            self.buf_size = (w, h);
        } else {
            for &[x0, y0, x1, y1] in &self.dirty {
                for j in y0..y1 {
                    self.depth[j * w + x0..j * w + x1].fill(f32::INFINITY);
                    self.ids[j * w + x0..j * w + x1].fill(ID_NONE);
                }
            }
        }
        self.dirty.clear();
    }

    fn sky_colour(&self, d: &Vector3<f64>) -> [u8; 3] {
        if self.style == RenderStyle::Keyed {
            return [0, 0, 0];
        }
        let el = (d.z / d.norm().max(1e-12)).clamp(0.0, 1.0) as f32;
        let b = (self.light.ambient[1] / 0.42).min(1.6);
        let hz = [200.0, 214.0, 228.0];
        let ze = [95.0, 145.0, 215.0];
        let t = el.sqrt();
        std::array::from_fn(|c| ((hz[c] + (ze[c] - hz[c]) * t) * b).min(255.0) as u8)
    }

    /// The ground and sky of every row; split over two threads when
    /// [`threads`](Self::set_threads) allows (rows are independent, so the picture is the
    /// same either way).
    fn draw_ground(&self, v: &View, out: &mut [u8], stride: usize) {
        if self.threads >= 2 && v.h >= 64 {
            let m = v.h / 2;
            let (top, bottom) = out.split_at_mut(m * stride);
            std::thread::scope(|s| {
                s.spawn(|| self.draw_ground_rows(v, top, stride, 0..m));
                self.draw_ground_rows(v, bottom, stride, m..v.h);
            });
        } else {
            self.draw_ground_rows(v, out, stride, 0..v.h);
        }
    }

    /// Rows `rows` of the ground; row `j` starts at `(j - rows.start) * stride` in `out`.
    fn draw_ground_rows(
        &self,
        v: &View,
        out: &mut [u8],
        stride: usize,
        rows: std::ops::Range<usize>,
    ) {
        let keyed = self.style == RenderStyle::Keyed;
        let fast = v.du.z.abs() <= 1e-9 * v.du.norm();
        let haze_rgb = self.sky_colour(&Vector3::new(1.0, 0.0, 0.0));
        let j0 = rows.start;
        for j in rows {
            let o = (j - j0) * stride;
            let row = &mut out[o..o + v.w * 3];
            let a = v.ray(0.0, j as f64);
            let mid = v.ray(v.w as f64 * 0.5, j as f64);
            if mid.z >= -1e-9 && fast {
                let c = self.sky_colour(&mid);
                for px in row.chunks_exact_mut(3) {
                    px.copy_from_slice(&c);
                }
                continue;
            }
            if keyed {
                row.fill(0);
                continue;
            }
            // Footprint of one pixel on the ground (m) picks the mip level.
            let t_mid = if mid.z < -1e-12 { -v.p.z / mid.z } else { 1e9 };
            let fu = t_mid * v.du.x.hypot(v.du.y);
            let g0 = v.ground(v.w as f64 * 0.5, j as f64);
            let g1 = v.ground(v.w as f64 * 0.5, j as f64 + 1.0);
            let fv = match (g0, g1) {
                (Some(a), Some(b)) => (a.0 - b.0).hypot(a.1 - b.1),
                _ => 1e9,
            };
            // LOD from the major axis of the pixel footprint (as GL does): no shimmer
            // along the foreshortened direction, and a small texture working set.
            let foot = fu.max(fv).max(1e-9);
            let haze = 1.0 - (-(t_mid * mid.norm()) / HAZE_M * std::f64::consts::LN_2).exp();
            if haze > 0.985 {
                row.chunks_exact_mut(3)
                    .for_each(|px| px.copy_from_slice(&haze_rgb));
                continue;
            }
            let area = pick_level(&self.ground.area, foot);
            let plain = pick_level(&self.ground.plain, foot);
            if fast {
                let t = -v.p.z / a.z;
                let gx0 = v.p.x + t * a.x;
                let gy0 = v.p.y + t * a.y;
                let (gdx, gdy) = (t * v.du.x, t * v.du.y);
                let hz = (haze > 0.03).then(|| {
                    let k = (haze * 256.0) as u32;
                    Haze {
                        k,
                        rgb_k: haze_rgb.map(|c| c as u32 * k),
                    }
                });
                ground_row_affine(
                    row,
                    [gx0, gy0, gdx, gdy],
                    area,
                    [self.ground.x0, self.ground.y1],
                    plain,
                    hz,
                );
                continue;
            } else {
                for (i, px) in row.chunks_exact_mut(3).enumerate() {
                    let d = a + v.du * i as f64;
                    if d.z >= -1e-9 {
                        px.copy_from_slice(&self.sky_colour(&d));
                        continue;
                    }
                    let t = -v.p.z / d.z;
                    let (gx, gy) = (v.p.x + t * d.x, v.p.y + t * d.y);
                    let c = sample(area, plain, [self.ground.x0, self.ground.y1], gx, gy);
                    px.copy_from_slice(&c.to_le_bytes()[..3]);
                }
            }
            if haze > 0.03 {
                let k = (haze * 256.0) as u32;
                for px in row.chunks_exact_mut(3) {
                    for c in 0..3 {
                        px[c] = ((px[c] as u32 * (256 - k) + haze_rgb[c] as u32 * k) >> 8) as u8;
                    }
                }
            }
        }
    }

    /// Builds the camera-relative primitives of every actor and tree.
    fn build_figures(&mut self, world: &World, v: &View) {
        self.parts.clear();
        self.figures.clear();
        self.shadows.clear();
        for (i, a) in world.actors.iter().enumerate() {
            let p0 = self.parts.len();
            actor_parts(a, &mut self.parts);
            self.push_figure((i + 1).min(ID_SHADOW as usize - 1) as u16, p0, v);
        }
        for t in &world.trees {
            let p0 = self.parts.len();
            tree_parts(t, &mut self.parts);
            self.push_figure(ID_TREE, p0, v);
        }
    }

    /// Turns the world-space parts `p0..` into a figure: bounds, shadows, then makes the
    /// parts camera-relative.
    fn push_figure(&mut self, id: u16, p0: usize, v: &View) {
        let mut lo = [f64::MAX; 3];
        let mut hi = [f64::MIN; 3];
        let s0 = self.shadows.len();
        for part in &mut self.parts[p0..] {
            let c = part.c.map(|x| x as f64);
            let (r, hh) = (part.r as f64, part.h as f64);
            let (zlo, zhi, zc, hz) = match part.shape {
                Shape::Spheroid => (c[2] - hh, c[2] + hh, c[2], hh),
                Shape::Cylinder => (0.0, hh, hh * 0.5, hh * 0.5),
            };
            lo = [lo[0].min(c[0] - r), lo[1].min(c[1] - r), lo[2].min(zlo)];
            hi = [hi[0].max(c[0] + r), hi[1].max(c[1] + r), hi[2].max(zhi)];
            // Shadow of a spheroid (r, r, hz) centred at height zc, projected along the sun:
            // an ellipse, semi-axes r across and sqrt(r^2 + (hz cot e)^2) along.
            let g = [
                c[0] - self.sun_dir[0] * zc * self.cot_elev,
                c[1] - self.sun_dir[1] * zc * self.cot_elev,
            ];
            self.shadows.push(ShadowEllipse {
                g,
                along: (r * r + (hz * self.cot_elev).powi(2)).sqrt(),
                across: r,
            });
            part.c = [
                (c[0] - v.p.x) as f32,
                (c[1] - v.p.y) as f32,
                (c[2] - v.p.z) as f32,
            ];
            let [x, y, z] = part.c;
            part.inv_r2 = 1.0 / (part.r * part.r);
            part.inv_h2 = 1.0 / (part.h * part.h);
            part.lit0 = std::array::from_fn(|c| part.albedo[c] * self.light.ambient[c] * 255.0);
            part.lit1 = std::array::from_fn(|c| part.albedo[c] * self.light.direct[c] * 255.0);
            match part.shape {
                Shape::Spheroid => {
                    part.k = part.r / part.h;
                    let zk = z * part.k;
                    part.cc = x * x + y * y + zk * zk - part.r * part.r;
                }
                Shape::Cylinder => {
                    // the cylinder stands on the ground: its base centre, camera-relative
                    part.c[2] = (0.0 - v.p.z) as f32;
                    part.cc = x * x + y * y - part.r * part.r;
                }
            }
        }
        self.figures.push(Figure {
            id,
            parts: (p0, self.parts.len()),
            shadows: (s0, self.shadows.len()),
            lo,
            hi,
        });
    }

    fn draw_shadows(
        &mut self,
        cam: &CameraInfo,
        pose: &Pose,
        v: &View,
        out: &mut [u8],
        stride: usize,
    ) {
        let rot = cam.world_from_camera(pose);
        let k = (self.light.shadow_factor() * 256.0) as u32;
        for f in &self.figures {
            let ells = &self.shadows[f.shadows.0..f.shadows.1];
            // ground bounding box of the union of ellipses
            let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
            for e in ells {
                let m = e.along.max(e.across);
                lo = [lo[0].min(e.g[0] - m), lo[1].min(e.g[1] - m)];
                hi = [hi[0].max(e.g[0] + m), hi[1].max(e.g[1] + m)];
            }
            let corners = [
                [lo[0], lo[1]],
                [hi[0], lo[1]],
                [lo[0], hi[1]],
                [hi[0], hi[1]],
            ];
            let Some(bb) = screen_bounds(
                cam,
                &rot,
                pose,
                corners.iter().map(|c| Point3::new(c[0], c[1], 0.0)),
                v,
            ) else {
                continue;
            };
            let [x0, y0, x1, y1] = clip(bb, v.w, v.h);
            if x0 < x1 && y0 < y1 {
                self.dirty.push([x0, y0, x1, y1]);
            }
            let (sx, sy) = (self.sun_dir[0], self.sun_dir[1]);
            let fast = v.du.z.abs() <= 1e-9 * v.du.norm();
            for j in y0..y1 {
                let a = v.ray(0.0, j as f64);
                let row_t = -v.p.z / a.z;
                if fast && a.z >= -1e-12 {
                    continue;
                }
                if fast {
                    // Along the row the ground point is affine in i, so each ellipse
                    // covers one span: solve its quadratic instead of testing pixels.
                    let (gx0, gy0) = (v.p.x + row_t * a.x, v.p.y + row_t * a.y);
                    let (gdx, gdy) = (row_t * v.du.x, row_t * v.du.y);
                    for e in ells {
                        let (qx, qy) = (gx0 - e.g[0], gy0 - e.g[1]);
                        let a0 = (qx * sx + qy * sy) / e.along;
                        let a1 = (gdx * sx + gdy * sy) / e.along;
                        let b0 = (qy * sx - qx * sy) / e.across;
                        let b1 = (gdy * sx - gdx * sy) / e.across;
                        let qa = a1 * a1 + b1 * b1;
                        let qb = a0 * a1 + b0 * b1;
                        let qc = a0 * a0 + b0 * b0 - 1.0;
                        let disc = qb * qb - qa * qc;
                        if qa <= 0.0 || disc < 0.0 {
                            continue;
                        }
                        let r = disc.sqrt();
                        let lo = ((-qb - r) / qa).ceil().max(x0 as f64);
                        let hi = ((-qb + r) / qa).floor().min(x1 as f64 - 1.0);
                        if lo > hi {
                            continue;
                        }
                        for i in lo as usize..=hi as usize {
                            let idx = j * v.w + i;
                            if self.ids[idx] == ID_NONE {
                                self.ids[idx] = ID_SHADOW;
                                let o = j * stride + i * 3;
                                for c in &mut out[o..o + 3] {
                                    *c = ((*c as u32 * k) >> 8) as u8;
                                }
                            }
                        }
                    }
                    continue;
                }
                for i in x0..x1 {
                    let idx = j * v.w + i;
                    if self.ids[idx] != ID_NONE {
                        continue;
                    }
                    let Some((gx, gy)) = v.ground(i as f64, j as f64) else {
                        continue;
                    };
                    let inside = ells.iter().any(|e| {
                        let (qx, qy) = (gx - e.g[0], gy - e.g[1]);
                        let a = (qx * sx + qy * sy) / e.along;
                        let b = (qy * sx - qx * sy) / e.across;
                        a * a + b * b <= 1.0
                    });
                    if inside {
                        self.ids[idx] = ID_SHADOW;
                        let o = j * stride + i * 3;
                        for c in &mut out[o..o + 3] {
                            *c = ((*c as u32 * k) >> 8) as u8;
                        }
                    }
                }
            }
        }
    }

    /// Rasterises figure `f`: its pixel window, each part's screen box, then row by row the
    /// nearest part each pixel's ray hits (depth test, id, colour); an actor's hits are
    /// counted for its truth box.
    #[allow(clippy::too_many_arguments)]
    fn draw_figure(
        &mut self,
        f: usize,
        cam: &CameraInfo,
        rot: &nalgebra::Matrix3<f64>,
        pose: &Pose,
        v: &View,
        out: &mut [u8],
        stride: usize,
    ) {
        let fig = self.figures[f];
        let Some(window) = self.figure_window(&fig, cam, rot, pose, v) else {
            return;
        };
        let parts = &self.parts[fig.parts.0..fig.parts.1];
        let part_bb = part_bounds(parts, cam, rot, pose, v);
        let n = parts.len().min(part_bb.len());
        let is_actor = fig.id != ID_TREE;
        let raster = FigureRaster {
            id: fig.id,
            is_actor,
            parts: &parts[..n],
            part_bb: &part_bb[..n],
            window,
            v,
            key: self.key_of(fig.id),
            light: &self.light,
            cam_xyz: [v.p.x as f32, v.p.y as f32, v.p.z as f32],
        };
        let mut target = Target {
            depth: &mut self.depth,
            ids: &mut self.ids,
            out,
            stride,
        };
        let count = raster.draw(&mut target);
        if is_actor && let Some(c) = self.counts.get_mut(fig.id as usize - 1) {
            *c = count;
        }
    }

    /// The flat colour of figure `id` in the keyed style; `None` when shaded.
    fn key_of(&self, id: u16) -> Option<[u8; 3]> {
        match (self.style, id) {
            (RenderStyle::Shaded, _) => None,
            (RenderStyle::Keyed, ID_TREE) => Some(KEY_TREE),
            (RenderStyle::Keyed, _) => Some(key_colour(id as usize - 1)),
        }
    }

    /// The pixels `[x0, y0, x1, y1)` figure `fig` may cover (none when it is off screen),
    /// marked dirty inside the frame. Actors are rasterised beyond the frame edge too
    /// (counting only), so the visible fraction accounts for truncation; limited to one
    /// frame size around.
    fn figure_window(
        &mut self,
        fig: &Figure,
        cam: &CameraInfo,
        rot: &nalgebra::Matrix3<f64>,
        pose: &Pose,
        v: &View,
    ) -> Option<[i64; 4]> {
        let (lo, hi) = (fig.lo, fig.hi);
        let corners = (0..8).map(|k| {
            Point3::new(
                if k & 1 == 0 { lo[0] } else { hi[0] },
                if k & 2 == 0 { lo[1] } else { hi[1] },
                if k & 4 == 0 { lo[2] } else { hi[2] },
            )
        });
        let bb = screen_bounds(cam, rot, pose, corners, v)?;
        let (w, h) = (v.w as i64, v.h as i64);
        let lim = if fig.id != ID_TREE {
            [-w, -h, 2 * w, 2 * h]
        } else {
            [0, 0, w, h]
        };
        let x0 = bb[0].max(lim[0]);
        let y0 = bb[1].max(lim[1]);
        let x1 = bb[2].min(lim[2]);
        let y1 = bb[3].min(lim[3]);
        if x0 >= x1 || y0 >= y1 {
            return None;
        }
        let c = clip([x0, y0, x1, y1], v.w, v.h);
        if c[0] < c[2] && c[1] < c[3] {
            self.dirty.push(c);
        }
        Some([x0, y0, x1, y1])
    }

    fn collect_boxes(&mut self, w: usize, _h: usize) {
        self.boxes.clear();
        for (a, c) in self.counts.iter().enumerate() {
            let Some(full) = c.full else { continue };
            let id = (a + 1) as u16;
            let mut vis = 0u32;
            let mut bb = [i32::MAX, i32::MAX, i32::MIN, i32::MIN];
            for j in full[1]..=full[3] {
                let row = &self.ids[j as usize * w..(j as usize + 1) * w];
                for i in full[0]..=full[2] {
                    if row[i as usize] == id {
                        vis += 1;
                        bb = [bb[0].min(i), bb[1].min(j), bb[2].max(i), bb[3].max(j)];
                    }
                }
            }
            if vis == 0 {
                continue;
            }
            let to_box = |b: [i32; 4]| {
                BoxPx::new(
                    b[0] as f32,
                    b[1] as f32,
                    (b[2] + 1) as f32,
                    (b[3] + 1) as f32,
                )
            };
            self.boxes.push(TruthBox {
                actor_id: a as u32,
                visible_fraction: vis as f32 / c.projected.max(1) as f32,
                bbox: to_box(bb),
                full_bbox: to_box(full),
            });
        }
    }
}

/// Screen box of each of the first 8 parts (camera-relative, as [`View`] sees them): a
/// pixel outside it cannot hit the part. A part straddling the camera plane gets no useful
/// bound (all pixels), one wholly behind it none.
fn part_bounds(
    parts: &[Part],
    cam: &CameraInfo,
    rot: &nalgebra::Matrix3<f64>,
    pose: &Pose,
    v: &View,
) -> [[i64; 4]; 8] {
    let mut part_bb = [[0i64; 4]; 8];
    for (pb, p) in part_bb.iter_mut().zip(parts) {
        let c = [
            p.c[0] as f64 + v.p.x,
            p.c[1] as f64 + v.p.y,
            p.c[2] as f64 + v.p.z,
        ];
        let (r, hh) = (p.r as f64, p.h as f64);
        let (zlo, zhi) = match p.shape {
            Shape::Spheroid => (c[2] - hh, c[2] + hh),
            Shape::Cylinder => (0.0, hh),
        };
        let corners = (0..8).map(|k| {
            Point3::new(
                c[0] + if k & 1 == 0 { -r } else { r },
                c[1] + if k & 2 == 0 { -r } else { r },
                if k & 4 == 0 { zlo } else { zhi },
            )
        });
        *pb = screen_bounds(cam, rot, pose, corners, v).unwrap_or([0, 0, -1, -1]);
        if *pb == [0, 0, v.w as i64, v.h as i64] {
            // straddles the camera plane: no useful bound
            *pb = [i64::MIN, i64::MIN, i64::MAX, i64::MAX];
        }
    }
    part_bb
}

/// The buffers a figure is drawn into: depth and ids (`View::w` per row), and the RGB8
/// frame (`stride` bytes per row).
struct Target<'a> {
    depth: &'a mut [f32],
    ids: &'a mut [u16],
    out: &'a mut [u8],
    stride: usize,
}

/// The columns of one row each part of a figure can hit (inclusive; `(0, -1)`: none).
type RowSpans = [(i64, i64); 8];

/// One figure set up for rasterisation (see [`Renderer::draw_figure`]).
struct FigureRaster<'a> {
    id: u16,
    is_actor: bool,
    /// At most 8 parts, with their screen boxes.
    parts: &'a [Part],
    part_bb: &'a [[i64; 4]],
    /// Pixels `[x0, y0, x1, y1)` to scan (beyond the frame for an actor).
    window: [i64; 4],
    v: &'a View,
    /// The flat colour of the keyed style; `None` shades.
    key: Option<[u8; 3]>,
    light: &'a Light,
    cam_xyz: [f32; 3],
}

impl FigureRaster<'_> {
    /// Scans the window row by row; what an actor's rays hit, counted.
    fn draw(&self, t: &mut Target) -> ActorCount {
        let r0 = self.v.r0.map(|x| x as f32);
        let du = self.v.du.map(|x| x as f32);
        let dv = self.v.dv.map(|x| x as f32);
        let mut count = ActorCount::default();
        for j in self.window[1]..self.window[3] {
            let Some((spans, lo, hi)) = self.row_spans(j) else {
                continue;
            };
            let rj = r0 + dv * j as f32;
            for i in lo..=hi {
                self.pixel(i, j, rj + du * i as f32, &spans, t, &mut count);
            }
        }
        count
    }

    /// Columns of row `j` each part can hit (inclusive), from its screen box and the
    /// analytic span of its discriminant, and the row's hull of them (`None`: no part).
    #[inline]
    fn row_spans(&self, j: i64) -> Option<(RowSpans, i64, i64)> {
        let v = self.v;
        let [x0, _, x1, _] = self.window;
        let mut spans = [(0i64, -1i64); 8];
        let (mut row_lo, mut row_hi) = (i64::MAX, i64::MIN);
        let rjd = v.r0 + v.dv * j as f64;
        for ((sp, p), pb) in spans.iter_mut().zip(self.parts).zip(self.part_bb) {
            if j < pb[1] || j >= pb[3] {
                continue;
            }
            let (lo, hi) = row_span(p, &rjd, &v.du, pb[0].max(x0), pb[2].min(x1) - 1);
            if lo <= hi {
                *sp = (lo, hi);
                row_lo = row_lo.min(lo);
                row_hi = row_hi.max(hi);
            }
        }
        (row_lo <= row_hi).then_some((spans, row_lo, row_hi))
    }

    /// Pixel `(i, j)` with ray `d`: the nearest part hit, counted for an actor; inside the
    /// frame and nearer than what is there, it takes the pixel's depth, id and colour.
    #[inline(always)]
    fn pixel(
        &self,
        i: i64,
        j: i64,
        d: Vector3<f32>,
        spans: &RowSpans,
        t: &mut Target,
        count: &mut ActorCount,
    ) {
        let d = [d.x, d.y, d.z];
        let Some((best, k)) = nearest_hit(self.parts, spans, i, d, self.cam_xyz[2]) else {
            return;
        };
        let v = self.v;
        let inside = j >= 0 && j < v.h as i64 && i >= 0 && i < v.w as i64;
        if self.is_actor {
            count.add(i, j, inside);
        }
        if !inside {
            return;
        }
        let idx = j as usize * v.w + i as usize;
        if best >= t.depth[idx] {
            return;
        }
        t.depth[idx] = best;
        t.ids[idx] = self.id;
        let rgb = match self.key {
            Some(key) => key,
            None => self.shade(&self.parts[k], d, best),
        };
        let o = j as usize * t.stride + i as usize * 3;
        t.out[o..o + 3].copy_from_slice(&rgb);
    }

    /// Lit colour of part `p` where ray `d` hits it at `t`: ambient plus sun on its normal,
    /// leaves jittered per 25 cm cell.
    #[inline(always)]
    fn shade(&self, p: &Part, d: [f32; 3], t: f32) -> [u8; 3] {
        let hit = [d[0] * t, d[1] * t, d[2] * t];
        let n = normal(p, hit);
        let sun = self.light.sun;
        let lam = (n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2]).max(0.0);
        let mut c: [f32; 3] = std::array::from_fn(|k| p.lit0[k] + p.lit1[k] * lam);
        if p.leafy {
            let q = |k: usize| floor_i32((hit[k] + self.cam_xyz[k]) * 4.0);
            let hsh = (q(0).wrapping_mul(73_856_093)
                ^ q(1).wrapping_mul(19_349_663)
                ^ q(2).wrapping_mul(83_492_791)) as u32;
            let jit = 0.8 + 0.4 * ((hsh >> 8) & 0xff) as f32 / 255.0;
            c = c.map(|x| x * jit);
        }
        let u = pack(c).to_le_bytes();
        [u[0], u[1], u[2]]
    }
}

/// The nearest hit `(t, part index)` of ray `d` among the parts whose span of this row
/// holds column `i`.
#[inline(always)]
fn nearest_hit(
    parts: &[Part],
    spans: &RowSpans,
    i: i64,
    d: [f32; 3],
    cam_z: f32,
) -> Option<(f32, usize)> {
    let mut best = f32::INFINITY;
    let mut best_k = usize::MAX;
    for (k, (p, sp)) in parts.iter().zip(spans).enumerate() {
        if i < sp.0 || i > sp.1 {
            continue;
        }
        let t = intersect(p, d, cam_z);
        if t < best {
            best = t;
            best_k = k;
        }
    }
    (best_k != usize::MAX).then_some((best, best_k))
}

impl ActorCount {
    /// One more pixel whose ray hits the actor; `inside` the frame it widens the full box.
    #[inline(always)]
    fn add(&mut self, i: i64, j: i64, inside: bool) {
        self.projected += 1;
        if inside {
            let (ii, jj) = (i as i32, j as i32);
            self.full = Some(match self.full {
                None => [ii, jj, ii, jj],
                Some(b) => [b[0].min(ii), b[1].min(jj), b[2].max(ii), b[3].max(jj)],
            });
        }
    }
}

fn pick_level(chain: &MipChain, foot_m: f64) -> (&Level, f64) {
    let f = foot_m / chain.texel_m;
    let k = if f <= 1.0 { 0 } else { f.log2() as usize };
    let k = k.min(chain.levels.len() - 1);
    (&chain.levels[k], chain.texel_m * (1u64 << k) as f64)
}

/// Offset that keeps plain-texture coordinates positive (a multiple of every level size).
const PLAIN_OFFSET: f64 = (1u64 << 22) as f64;

#[inline]
fn sample(area: (&Level, f64), plain: (&Level, f64), origin: [f64; 2], gx: f64, gy: f64) -> u32 {
    let (lv, ts) = area;
    let tx = (gx - origin[0]) / ts;
    let ty = (origin[1] - gy) / ts;
    if tx >= 0.0 && ty >= 0.0 && (tx as usize) < lv.size && (ty as usize) < lv.size {
        return lv.at(tx as usize, ty as usize);
    }
    let (pl, ps) = plain;
    let m = pl.size - 1;
    let px = ((gx / ps + PLAIN_OFFSET) as usize) & m;
    let py = ((PLAIN_OFFSET - gy / ps) as usize) & m;
    pl.at(px, py)
}

/// `floor` of a finite f32 as i32 (saturating), without a libm call.
#[inline]
fn floor_i32(x: f32) -> i32 {
    let i = x as i32;
    i - (x < i as f32) as i32
}

/// Real interval of `i` where `0 <= t0 + i * dt < size`.
fn axis_span(t0: f64, dt: f64, size: f64) -> (f64, f64) {
    if dt.abs() < 1e-12 {
        if t0 >= 0.0 && t0 < size {
            (f64::NEG_INFINITY, f64::INFINITY)
        } else {
            (0.0, -1.0)
        }
    } else {
        let (a, b) = (-t0 / dt, (size - t0) / dt);
        (a.min(b), a.max(b))
    }
}

/// Haze of a row: weight `k` of 256 and the haze colour premultiplied by it.
#[derive(Clone, Copy)]
struct Haze {
    k: u32,
    rgb_k: [u32; 3],
}

#[inline(always)]
fn blend<const HAZE: bool>(c: u32, hz: Haze) -> u32 {
    if HAZE {
        let k1 = 256 - hz.k;
        let r = ((c & 0xff) * k1 + hz.rgb_k[0]) >> 8;
        let g = (((c >> 8) & 0xff) * k1 + hz.rgb_k[1]) >> 8;
        let b = (((c >> 16) & 0xff) * k1 + hz.rgb_k[2]) >> 8;
        r | (g << 8) | (b << 16)
    } else {
        c
    }
}

/// Walks `n` pixels through a tiled texture level in 16.16 fixed point from `(fx, fy)` by
/// `(dx, dy)` per pixel, writing RGB at the start of `out`. `mask` wraps (a plain, tiling
/// texture) when `WRAP`, else clamps to `[0, mask]`. All pixels but the last are written
/// with one 4-byte store (its 4th byte is overwritten by the next pixel), so nothing past
/// the `3 * n` bytes is touched.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn walk<const HAZE: bool, const WRAP: bool>(
    out: &mut [u8],
    n: usize,
    lv: &Level,
    [mut fx, mut fy]: [i64; 2],
    [dx, dy]: [i64; 2],
    hz: Haze,
) {
    if n == 0 {
        return;
    }
    let out = &mut out[..3 * n];
    let size = lv.size;
    let mask = (size - 1) as i64;
    let tex = &lv.texels[..];
    for k in 0..n - 1 {
        let c = texel::<HAZE, WRAP>(tex, size, mask, fx, fy, hz);
        fx = fx.wrapping_add(dx);
        fy = fy.wrapping_add(dy);
        out[3 * k..3 * k + 4].copy_from_slice(&c.to_le_bytes());
    }
    let c = texel::<HAZE, WRAP>(tex, size, mask, fx, fy, hz).to_le_bytes();
    out[3 * n - 3..].copy_from_slice(&c[..3]);
}

#[inline(always)]
fn texel<const HAZE: bool, const WRAP: bool>(
    tex: &[u32],
    size: usize,
    mask: i64,
    fx: i64,
    fy: i64,
    hz: Haze,
) -> u32 {
    let (ix, iy) = if WRAP {
        (((fx >> 16) & mask) as usize, ((fy >> 16) & mask) as usize)
    } else {
        // rounding at the span ends may step a hair outside the texture
        (
            (fx >> 16).clamp(0, mask) as usize,
            (fy >> 16).clamp(0, mask) as usize,
        )
    };
    let c = tex[Level::index(size, ix, iy)];
    blend::<HAZE>(c, hz)
}

/// 16.16 fixed point.
const FP: f64 = 65536.0;

/// One ground row whose ground point is affine in the column: `g = g0 + i * dg`. The row
/// is split into the span inside the area texture and the plain spans either side; each is
/// walked in 16.16 fixed point.
fn ground_row_affine(
    row: &mut [u8],
    g: [f64; 4],
    area: (&Level, f64),
    origin: [f64; 2],
    plain: (&Level, f64),
    haze: Option<Haze>,
) {
    match haze {
        Some(h) => ground_row::<true>(row, g, area, origin, plain, h),
        None => ground_row::<false>(
            row,
            g,
            area,
            origin,
            plain,
            Haze {
                k: 0,
                rgb_k: [0; 3],
            },
        ),
    }
}

fn ground_row<const HAZE: bool>(
    row: &mut [u8],
    g: [f64; 4],
    area: (&Level, f64),
    origin: [f64; 2],
    plain: (&Level, f64),
    hz: Haze,
) {
    let w = row.len() / 3;
    let [gx0, gy0, gdx, gdy] = g;
    let (lv, ts) = area;
    let txd = (gx0 - origin[0]) / ts;
    let tyd = (origin[1] - gy0) / ts;
    let dtxd = gdx / ts;
    let dtyd = -gdy / ts;
    let size = lv.size;
    let (ax0, ax1) = axis_span(txd, dtxd, size as f64);
    let (ay0, ay1) = axis_span(tyd, dtyd, size as f64);
    let lo = ax0.max(ay0).ceil().clamp(0.0, w as f64) as usize;
    let hi = (ax1.min(ay1).ceil().clamp(0.0, w as f64) as usize).max(lo);

    let (pl, ps) = plain;
    // Plain texture: start from a wrapped origin so the fixed-point values stay small;
    // wrapping arithmetic and the mask keep it tiling in both directions.
    let pbx = (gx0 / ps).rem_euclid(pl.size as f64);
    let pby = (-gy0 / ps).rem_euclid(pl.size as f64);
    let pd = [(gdx / ps * FP) as i64, (-gdy / ps * FP) as i64];
    let pstart = |i: usize| {
        [
            (pbx * FP) as i64 + i as i64 * pd[0],
            (pby * FP) as i64 + i as i64 * pd[1],
        ]
    };
    walk::<HAZE, true>(row, lo, pl, pstart(0), pd, hz);
    walk::<HAZE, true>(&mut row[3 * hi..], w - hi, pl, pstart(hi), pd, hz);
    let d = [(dtxd * FP) as i64, (dtyd * FP) as i64];
    let start = [
        ((txd + lo as f64 * dtxd) * FP) as i64,
        ((tyd + lo as f64 * dtyd) * FP) as i64,
    ];
    walk::<HAZE, false>(&mut row[3 * lo..], hi - lo, lv, start, d, hz);
}

/// Pixel bounds `[x0, y0, x1, y1)` (x1, y1 exclusive) of world points, or `None` when all
/// are behind the camera. Points near or behind the camera plane widen the box to the
/// whole frame (the figure then straddles the camera).
fn screen_bounds(
    cam: &CameraInfo,
    rot: &nalgebra::Matrix3<f64>,
    pose: &Pose,
    pts: impl Iterator<Item = Point3<f64>>,
    v: &View,
) -> Option<[i64; 4]> {
    let mut b = [i64::MAX, i64::MAX, i64::MIN, i64::MIN];
    let (mut any_front, mut any_behind) = (false, false);
    for p in pts {
        match cam.project_with(rot, pose, &p) {
            Some((u, vv, d)) if d > 0.05 => {
                any_front = true;
                let (u, vv) = (u.clamp(-1e6, 1e6), vv.clamp(-1e6, 1e6));
                b = [
                    b[0].min(u.floor() as i64 - 1),
                    b[1].min(vv.floor() as i64 - 1),
                    b[2].max(u.ceil() as i64 + 1),
                    b[3].max(vv.ceil() as i64 + 1),
                ];
            }
            _ => any_behind = true,
        }
    }
    if !any_front {
        return None;
    }
    if any_behind {
        return Some([0, 0, v.w as i64, v.h as i64]);
    }
    Some(b)
}

fn clip(b: [i64; 4], w: usize, h: usize) -> [usize; 4] {
    let c = |x: i64, m: usize| x.clamp(0, m as i64) as usize;
    [c(b[0], w), c(b[1], h), c(b[2], w), c(b[3], h)]
}

/// Columns `lo..=hi` (within the given bounds) of the row whose rays `r + i * du` can hit
/// part `p`: where the discriminant of [`intersect`]'s quadratic, itself quadratic in `i`,
/// is not negative, widened by a pixel for rounding. Misses are cut, never hits.
fn row_span(p: &Part, r: &Vector3<f64>, du: &Vector3<f64>, lo: i64, hi: i64) -> (i64, i64) {
    if lo > hi {
        return (0, -1);
    }
    let kz = match p.shape {
        Shape::Spheroid => p.k as f64,
        Shape::Cylinder => 0.0,
    };
    let rp = [r.x, r.y, r.z * kz];
    let up = [du.x, du.y, du.z * kz];
    let cp = [p.c[0] as f64, p.c[1] as f64, p.c[2] as f64 * kz];
    let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let cc = p.cc as f64;
    let (a2, a1, a0) = (dot(&up, &up), 2.0 * dot(&rp, &up), dot(&rp, &rp));
    let (b1, b0) = (dot(&up, &cp), dot(&rp, &cp));
    let q2 = b1 * b1 - a2 * cc;
    let q1 = 2.0 * b0 * b1 - a1 * cc;
    let q0 = b0 * b0 - a0 * cc;
    if q2 >= -1e-12 {
        // not a bounded interval (camera inside or degenerate): keep the bounds
        return (lo, hi);
    }
    let disc = q1 * q1 - 4.0 * q2 * q0;
    if disc < 0.0 {
        return (0, -1);
    }
    let sq = disc.sqrt();
    let (ra, rb) = ((-q1 + sq) / (2.0 * q2), (-q1 - sq) / (2.0 * q2));
    let (r0, r1) = (ra.min(rb), ra.max(rb));
    let l = (r0.floor() - 1.0).clamp(lo as f64, (hi + 1) as f64) as i64;
    let h = (r1.ceil() + 1.0).clamp((lo - 1) as f64, hi as f64) as i64;
    (l.max(lo), h.min(hi))
}

/// Ray (from the camera, direction `d`, camera-relative) parameter of the first hit, or
/// infinity. `cam_z` is the camera's height (the ground is at `-cam_z`).
#[inline]
fn intersect(p: &Part, d: [f32; 3], cam_z: f32) -> f32 {
    match p.shape {
        Shape::Spheroid => {
            let dz = d[2] * p.k;
            let a = d[0] * d[0] + d[1] * d[1] + dz * dz;
            let b = d[0] * p.c[0] + d[1] * p.c[1] + dz * (p.c[2] * p.k);
            let disc = b * b - a * p.cc;
            if disc < 0.0 {
                return f32::INFINITY;
            }
            let t = (b - disc.sqrt()) / a;
            if t > 0.0 { t } else { f32::INFINITY }
        }
        Shape::Cylinder => {
            let a = d[0] * d[0] + d[1] * d[1];
            if a < 1e-12 {
                return f32::INFINITY;
            }
            let b = d[0] * p.c[0] + d[1] * p.c[1];
            let disc = b * b - a * p.cc;
            if disc < 0.0 {
                return f32::INFINITY;
            }
            let t = (b - disc.sqrt()) / a;
            let z = t * d[2] + cam_z; // world height of the hit
            if t > 0.0 && z >= 0.0 && z <= p.h {
                t
            } else {
                f32::INFINITY
            }
        }
    }
}

#[inline]
fn normal(p: &Part, hit: [f32; 3]) -> [f32; 3] {
    let q = [hit[0] - p.c[0], hit[1] - p.c[1], hit[2] - p.c[2]];
    let n = match p.shape {
        Shape::Spheroid => [q[0] * p.inv_r2, q[1] * p.inv_r2, q[2] * p.inv_h2],
        Shape::Cylinder => [q[0], q[1], 0.0],
    };
    let inv = 1.0 / (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
    n.map(|x| x * inv)
}

fn spheroid(c: [f64; 3], r: f64, h: f64, albedo: Rgb) -> Part {
    Part {
        shape: Shape::Spheroid,
        c: c.map(|x| x as f32),
        r: r as f32,
        h: h as f32,
        albedo,
        leafy: false,
        k: 1.0,
        cc: 0.0,
        inv_r2: 0.0,
        inv_h2: 0.0,
        lit0: [0.0; 3],
        lit1: [0.0; 3],
    }
}

/// The figure of a person (world coordinates): two legs, torso, two arms, head.
fn actor_parts(a: &Actor, out: &mut Vec<Part>) {
    let (hh, s) = (a.height, a.width / 0.45);
    let (sn, cs) = a.heading.sin_cos();
    let left = [-sn, cs];
    let at = |side: f64, z: f64| [a.pos[0] + left[0] * side, a.pos[1] + left[1] * side, z];
    let leg = 0.47 * hh;
    for side in [-1.0, 1.0] {
        out.push(spheroid(
            at(side * 0.09 * s, leg / 2.0),
            0.075 * s,
            leg / 2.0 + 0.02,
            a.trousers,
        ));
    }
    out.push(spheroid(at(0.0, 0.66 * hh), 0.15 * s, 0.20 * hh, a.shirt));
    for side in [-1.0, 1.0] {
        out.push(spheroid(
            at(side * 0.175 * s, 0.645 * hh),
            0.05 * s,
            0.17 * hh,
            a.shirt,
        ));
    }
    let head_h = 0.115 * hh / 1.75;
    out.push(spheroid(at(0.0, hh - head_h), 0.09 * s, head_h, a.skin));
}

fn tree_parts(t: &Tree, out: &mut Vec<Part>) {
    out.push(Part {
        shape: Shape::Cylinder,
        c: [t.pos[0] as f32, t.pos[1] as f32, 0.0],
        r: t.trunk_radius as f32,
        h: t.trunk_height as f32,
        albedo: [0.35, 0.25, 0.16],
        leafy: false,
        k: 1.0,
        cc: 0.0,
        inv_r2: 0.0,
        inv_h2: 0.0,
        lit0: [0.0; 3],
        lit1: [0.0; 3],
    });
    let mut c = spheroid(
        [t.pos[0], t.pos[1], t.canopy_z],
        t.canopy_radius,
        t.canopy_half_height,
        t.leaves,
    );
    c.leafy = true;
    out.push(c);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere_ahead() -> Part {
        // a 1 m sphere 10 m ahead along +x of a camera at the origin
        let mut p = spheroid([10.0, 0.0, 0.0], 1.0, 1.0, [0.5; 3]);
        p.k = 1.0;
        p.cc = 100.0 - 1.0;
        p
    }

    #[test]
    fn row_span_handles_empty_bounds_and_misses() {
        let p = sphere_ahead();
        let r = Vector3::new(1.0, -0.5, 0.0);
        let du = Vector3::new(0.0, 0.01, 0.0);
        // empty column bounds: no span, no panic
        assert_eq!(row_span(&p, &r, &du, 642, 640), (0, -1));
        // the row through the centre: rays y = -0.5 + 0.01 i hit for |y| < 0.1 (i ~ 40..60)
        let (lo, hi) = row_span(&p, &r, &du, 0, 100);
        assert!(lo <= 41 && hi >= 59 && lo >= 38 && hi <= 62, "{lo} {hi}");
        // a row that misses the sphere entirely
        let high = Vector3::new(1.0, -0.5, 0.5);
        assert_eq!(row_span(&p, &high, &du, 0, 100), (0, -1));
    }
}
