//! The procedural ground texture: a square, mip-mapped texture covering the area (plus a
//! margin), and a small tiling "plain" texture that continues the ground beyond it.
//!
//! Texel `(i, j)` of level 0 covers world `x in [x0 + i*t, x0 + (i+1)*t)`,
//! `y in (y1 - (j+1)*t, y1 - j*t]` (row `j` runs southward). Lighting (sun and brightness)
//! is baked in: the light does not change during a run.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::settings::{GroundStyle, SimConfig};
use crate::world::Rgb;

/// Wanted size of a level-0 texel, m.
const TARGET_TEXEL_M: f64 = 0.03;
/// Largest level-0 texture side, texels.
pub const MAX_SIZE: usize = 2048;
/// Texel size of the plain continuation texture, m; its side in texels.
const PLAIN_TEXEL_M: f64 = 0.06;
const PLAIN_SIZE: usize = 512;

/// One square level of a mip chain, packed `0x00BBGGRR`, stored in 4x4-texel tiles (one
/// 64-byte cache line each) so that walks across the texture in any direction stay
/// cache-friendly; see [`Level::index`].
#[derive(Debug, Clone)]
pub struct Level {
    pub size: usize,
    pub texels: Vec<u32>,
}

impl Level {
    /// Index into `texels` of texel `(x, y)` (x east, y south), both `< size`.
    #[inline(always)]
    pub fn index(size: usize, x: usize, y: usize) -> usize {
        (((y >> 2) * (size >> 2) + (x >> 2)) << 4) | ((y & 3) << 2) | (x & 3)
    }

    #[inline(always)]
    pub fn at(&self, x: usize, y: usize) -> u32 {
        self.texels[Self::index(self.size, x, y)]
    }

    fn tiled(size: usize, row_major: &[u32]) -> Self {
        let mut texels = vec![0u32; size * size];
        for y in 0..size {
            for x in 0..size {
                texels[Self::index(size, x, y)] = row_major[y * size + x];
            }
        }
        Self { size, texels }
    }
}

/// A mip chain: level `k` has texels `2^k` times the level-0 size.
#[derive(Debug, Clone)]
pub struct MipChain {
    pub levels: Vec<Level>,
    /// Level-0 texel size, m.
    pub texel_m: f64,
}

impl MipChain {
    /// Builds the chain from a row-major level 0 (`size` a power of two, at least 4).
    fn from_level0(size: usize, texels: Vec<u32>, texel_m: f64) -> Self {
        let mut rows = vec![Level { size, texels }];
        while rows.last().map(|l| l.size).unwrap_or(1) > 4 {
            let prev = rows.last().expect("non-empty");
            let n = prev.size / 2;
            let mut out = vec![0u32; n * n];
            for j in 0..n {
                for i in 0..n {
                    let at = |x: usize, y: usize| prev.texels[y * prev.size + x];
                    let q = [
                        at(2 * i, 2 * j),
                        at(2 * i + 1, 2 * j),
                        at(2 * i, 2 * j + 1),
                        at(2 * i + 1, 2 * j + 1),
                    ];
                    let mut px = 0u32;
                    for c in 0..3 {
                        let s: u32 = q.iter().map(|t| (t >> (8 * c)) & 0xff).sum();
                        px |= ((s + 2) / 4) << (8 * c);
                    }
                    out[j * n + i] = px;
                }
            }
            rows.push(Level {
                size: n,
                texels: out,
            });
        }
        let levels = rows
            .iter()
            .map(|l| Level::tiled(l.size, &l.texels))
            .collect();
        Self { levels, texel_m }
    }
}

/// The light as the renderer and the texture baker see it.
#[derive(Debug, Clone, Copy)]
pub struct Light {
    /// Unit vector toward the sun (ENU).
    pub sun: [f32; 3],
    /// Ambient (sky) light colour, multiplied by albedo.
    pub ambient: [f32; 3],
    /// Direct sunlight colour, multiplied by albedo and `max(0, n . sun)`.
    pub direct: [f32; 3],
}

impl Light {
    pub fn from_config(cfg: &SimConfig) -> Self {
        let e = cfg.sun_elevation_deg.to_radians();
        let az = cfg.sun_azimuth_deg.to_radians();
        let sun = [
            (e.cos() * az.cos()) as f32,
            (e.cos() * az.sin()) as f32,
            e.sin() as f32,
        ];
        let b = cfg.brightness as f32;
        // A low sun is warmer and the sky relatively bluer.
        let warm = (1.0 - sun[2]).clamp(0.0, 1.0);
        let direct = [
            0.75 * b,
            0.75 * b * (1.0 - 0.12 * warm),
            0.75 * b * (1.0 - 0.30 * warm),
        ];
        let ambient = [0.40 * b, 0.42 * b, 0.48 * b];
        Self {
            sun,
            ambient,
            direct,
        }
    }

    /// Lit colour of `albedo` for a surface with normal `n`, in 0..=255 units.
    #[inline]
    pub fn shade(&self, albedo: Rgb, n: [f32; 3]) -> [f32; 3] {
        let d = (n[0] * self.sun[0] + n[1] * self.sun[1] + n[2] * self.sun[2]).max(0.0);
        std::array::from_fn(|c| albedo[c] * (self.ambient[c] + self.direct[c] * d) * 255.0)
    }

    /// Factor by which a shadow darkens the flat ground (ambient only / ambient + sun).
    pub fn shadow_factor(&self) -> f32 {
        let lit = self.ambient[1] + self.direct[1] * self.sun[2].max(0.0);
        (self.ambient[1] / lit).clamp(0.0, 1.0)
    }
}

#[inline]
pub fn pack(c: [f32; 3]) -> u32 {
    let q = |v: f32| (v.clamp(0.0, 255.0) + 0.5) as u32;
    q(c[0]) | (q(c[1]) << 8) | (q(c[2]) << 16)
}

/// The ground: the area texture and its plain continuation.
#[derive(Debug, Clone)]
pub struct Ground {
    pub area: MipChain,
    /// World x of the texture's west edge, y of its north edge.
    pub x0: f64,
    pub y1: f64,
    pub plain: MipChain,
}

fn hash(ix: i64, iy: i64, seed: u64) -> u64 {
    let mut h = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    h
}

/// Uniform in `[0, 1)` from a lattice point.
fn hash01(ix: i64, iy: i64, seed: u64) -> f32 {
    (hash(ix, iy, seed) >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise in `[0, 1)` with lattice spacing `scale` metres.
fn value_noise(x: f64, y: f64, scale: f64, seed: u64) -> f32 {
    let (fx, fy) = (x / scale, y / scale);
    let (ix, iy) = (fx.floor(), fy.floor());
    let (tx, ty) = ((fx - ix) as f32, (fy - iy) as f32);
    let (ix, iy) = (ix as i64, iy as i64);
    let s = |t: f32| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(tx), s(ty));
    let a = hash01(ix, iy, seed);
    let b = hash01(ix + 1, iy, seed);
    let c = hash01(ix, iy + 1, seed);
    let d = hash01(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

fn fbm(x: f64, y: f64, scale: f64, seed: u64) -> f32 {
    0.55 * value_noise(x, y, scale, seed)
        + 0.30 * value_noise(x, y, scale / 2.3, seed + 1)
        + 0.15 * value_noise(x, y, scale / 5.1, seed + 2)
}

fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    std::array::from_fn(|c| a[c] + (b[c] - a[c]) * t)
}

fn scale(a: Rgb, k: f32) -> Rgb {
    a.map(|v| v * k)
}

/// A wavy band: `y' = amp * sin(x' * freq + phase)` in a frame rotated by `angle` and
/// shifted by `offset`.
#[derive(Debug, Clone, Copy)]
struct Band {
    cos: f64,
    sin: f64,
    offset: f64,
    amp: f64,
    freq: f64,
    phase: f64,
    half_width: f64,
}

impl Band {
    fn random(rng: &mut ChaCha8Rng, extent: f64, half_width: f64, wavy: bool) -> Self {
        let angle: f64 = rng.random_range(0.0..std::f64::consts::PI);
        Self {
            cos: angle.cos(),
            sin: angle.sin(),
            offset: rng.random_range(-0.6..0.6) * extent,
            amp: if wavy {
                rng.random_range(0.05..0.2) * extent
            } else {
                0.0
            },
            freq: rng.random_range(0.5..1.5) / extent.max(1.0),
            phase: rng.random_range(0.0..std::f64::consts::TAU),
            half_width,
        }
    }

    /// (across, along): approximate signed distance from the centre line, and the
    /// coordinate along it.
    fn coords(&self, x: f64, y: f64) -> (f64, f64) {
        let u = x * self.cos + y * self.sin;
        let v = -x * self.sin + y * self.cos - self.offset;
        let c = self.amp * (u * self.freq + self.phase).sin();
        let slope = self.amp * self.freq * (u * self.freq + self.phase).cos();
        ((v - c) / (1.0 + slope * slope).sqrt(), u)
    }
}

struct Layout {
    style: GroundStyle,
    seed: u64,
    roads: Vec<Band>,
    paths: Vec<Band>,
    /// planters: centre, half sizes, rotation cos/sin
    planters: Vec<([f64; 2], [f64; 2])>,
    tile_angle: (f64, f64),
    /// Only for [`GroundStyle::Randomized`].
    look: Option<RandomLook>,
}

/// A periodic surface pattern of the randomised ground.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pattern {
    None,
    Stripes,
    Grid,
    Bricks,
}

/// What one seed of [`GroundStyle::Randomized`] looks like. Every parameter is drawn
/// wide on purpose (domain randomisation): the detector should find people on any ground,
/// not only on the few it was trained on.
#[derive(Debug, Clone)]
struct RandomLook {
    colours: [Rgb; 3],
    /// Lattice spacing of the colour noise, m.
    noise_m: f64,
    /// Share of the area the third colour covers in patches, 0..1.
    patch_share: f32,
    patch_m: f64,
    pattern: Pattern,
    /// Pattern cell size along and across, m.
    period: [f64; 2],
    /// Pattern frame rotation (cos, sin).
    angle: (f64, f64),
    /// Width of the joints between cells, as a share of the cell.
    joint: f64,
    joint_colour: Rgb,
    /// How much each cell's brightness varies, 0..1.
    cell_jitter: f32,
    /// Fine texel noise amplitude, 0..1.
    grain: f32,
    /// Flat rectangles of their own colour: centre, half sizes, colour.
    patches: Vec<([f64; 2], [f64; 2], Rgb)>,
}

/// A colour from hue (0..1), saturation and value.
fn hsv(h: f32, s: f32, v: f32) -> Rgb {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let f = h6 - h6.floor();
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match h6 as u32 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

impl RandomLook {
    fn random(rng: &mut ChaCha8Rng, half_extent: [f64; 2]) -> Self {
        let colour = |rng: &mut ChaCha8Rng| {
            hsv(
                rng.random_range(0.0..1.0),
                rng.random_range(0.0f32..0.7).powf(1.3),
                rng.random_range(0.15..0.85),
            )
        };
        let base = colour(rng);
        // the second colour stays near the first more often than not, as on real grounds
        let near = rng.random_bool(0.6);
        let second = if near {
            scale(base, rng.random_range(0.7..1.3))
        } else {
            colour(rng)
        };
        let colours = [base, second, colour(rng)];
        let pattern = match rng.random_range(0..4) {
            0 => Pattern::None,
            1 => Pattern::Stripes,
            2 => Pattern::Grid,
            _ => Pattern::Bricks,
        };
        let along: f64 = rng.random_range(0.15..2.5);
        let across = if rng.random_bool(0.5) {
            along
        } else {
            rng.random_range(0.15..2.5)
        };
        let a: f64 = rng.random_range(0.0..std::f64::consts::PI);
        let joint_colour = if rng.random_bool(0.5) {
            scale(base, rng.random_range(0.35..0.8))
        } else {
            colour(rng)
        };
        let patches = (0..rng.random_range(0..=6))
            .map(|_| {
                let c = [
                    rng.random_range(-0.9..0.9) * half_extent[0],
                    rng.random_range(-0.9..0.9) * half_extent[1],
                ];
                let h = [rng.random_range(0.5..4.0), rng.random_range(0.5..4.0)];
                (c, h, colour(rng))
            })
            .collect();
        Self {
            colours,
            noise_m: rng.random_range(0.5..12.0),
            patch_share: rng.random_range(0.0..0.5),
            patch_m: rng.random_range(0.8..6.0),
            pattern,
            period: [along, across],
            angle: (a.cos(), a.sin()),
            joint: rng.random_range(0.03..0.25),
            joint_colour,
            cell_jitter: rng.random_range(0.0..0.35),
            grain: rng.random_range(0.0..0.35),
            patches,
        }
    }

    fn albedo(&self, x: f64, y: f64, seed: u64, fine: f32) -> Rgb {
        let n = fbm(x, y, self.noise_m, seed);
        let mut c = mix(self.colours[0], self.colours[1], n);
        let patch = value_noise(x, y, self.patch_m, seed + 5);
        if patch > 1.0 - self.patch_share {
            let t = ((patch - (1.0 - self.patch_share)) * 8.0).min(1.0);
            c = mix(c, self.colours[2], t);
        }
        if self.pattern != Pattern::None {
            let (cs, sn) = self.angle;
            let u = (x * cs + y * sn) / self.period[0];
            let v = (-x * sn + y * cs) / self.period[1];
            let row = v.floor();
            // bricks: every other row shifted by half a cell
            let u = if self.pattern == Pattern::Bricks && row.rem_euclid(2.0) >= 1.0 {
                u + 0.5
            } else {
                u
            };
            let col = u.floor();
            let (fu, fv) = (u - col, v - row);
            let joint = match self.pattern {
                Pattern::Stripes => fv < self.joint,
                _ => fu < self.joint || fv < self.joint,
            };
            if joint {
                c = self.joint_colour;
            } else {
                let cell_col = if self.pattern == Pattern::Stripes {
                    0
                } else {
                    col as i64
                };
                let j = hash01(cell_col, row as i64, seed + 13) - 0.5;
                c = scale(c, 1.0 + 2.0 * self.cell_jitter * j);
            }
        }
        for (pc, ph, colour) in &self.patches {
            if (x - pc[0]).abs() < ph[0] && (y - pc[1]).abs() < ph[1] {
                c = *colour;
            }
        }
        scale(c, 1.0 + 2.0 * self.grain * fine)
    }
}

impl Layout {
    fn new(cfg: &SimConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x6752_0002);
        let ext = cfg.half_extent[0].max(cfg.half_extent[1]);
        let mut l = Layout {
            style: cfg.ground,
            seed: cfg.seed,
            roads: Vec::new(),
            paths: Vec::new(),
            planters: Vec::new(),
            tile_angle: (1.0, 0.0),
            look: None,
        };
        match cfg.ground {
            GroundStyle::Park => {
                l.roads.push(Band::random(&mut rng, ext, 3.5, false));
                for _ in 0..rng.random_range(2..=3) {
                    let w = rng.random_range(0.6..0.9);
                    l.paths.push(Band::random(&mut rng, ext, w, true));
                }
            }
            GroundStyle::Plaza => {
                l.roads.push(Band::random(&mut rng, ext, 3.5, false));
                let a: f64 = rng.random_range(0.0..std::f64::consts::FRAC_PI_2);
                l.tile_angle = (a.cos(), a.sin());
                for _ in 0..rng.random_range(4..=8) {
                    let c = [
                        rng.random_range(-0.8..0.8) * cfg.half_extent[0],
                        rng.random_range(-0.8..0.8) * cfg.half_extent[1],
                    ];
                    let h = [rng.random_range(0.8..2.5), rng.random_range(0.8..2.5)];
                    l.planters.push((c, h));
                }
            }
            GroundStyle::Field => {
                for _ in 0..rng.random_range(2..=3) {
                    l.paths.push(Band::random(&mut rng, ext, 1.1, true));
                }
            }
            GroundStyle::Randomized => {
                if rng.random_bool(0.5) {
                    let w = rng.random_range(2.5..4.5);
                    l.roads.push(Band::random(&mut rng, ext, w, false));
                }
                for _ in 0..rng.random_range(0..=3) {
                    let w = rng.random_range(0.5..1.2);
                    l.paths.push(Band::random(&mut rng, ext, w, true));
                }
                l.look = Some(RandomLook::random(&mut rng, cfg.half_extent));
            }
        }
        l
    }

    /// Base colour of the style, with its large-scale variation (also the plain
    /// continuation beyond the area).
    fn base(&self, x: f64, y: f64) -> Rgb {
        let s = self.seed;
        let fine = hash01((x * 40.0) as i64, (y * 40.0) as i64, s + 7) - 0.5;
        match self.style {
            GroundStyle::Park => {
                let n = fbm(x, y, 6.0, s);
                let g = mix([0.20, 0.36, 0.10], [0.34, 0.52, 0.16], n);
                scale(g, 1.0 + 0.18 * fine)
            }
            GroundStyle::Plaza => {
                let (c, sn) = self.tile_angle;
                let u = x * c + y * sn;
                let v = -x * sn + y * c;
                let (tu, tv) = ((u / 0.6).floor(), (v / 0.6).floor());
                let (fu, fv) = (u / 0.6 - tu, v / 0.6 - tv);
                let t = hash01(tu as i64, tv as i64, s + 3);
                let tile = mix([0.55, 0.53, 0.50], [0.70, 0.66, 0.58], t);
                let grout = fu < 0.05 || fv < 0.05;
                let c = if grout { [0.33, 0.32, 0.30] } else { tile };
                scale(c, 1.0 + 0.08 * fine)
            }
            GroundStyle::Field => {
                let n = fbm(x, y, 8.0, s);
                let patch = value_noise(x, y, 3.0, s + 5);
                let c = mix([0.55, 0.47, 0.28], [0.70, 0.62, 0.38], n);
                let c = mix(c, [0.45, 0.38, 0.26], (patch - 0.6).max(0.0) * 2.0);
                scale(c, 1.0 + 0.2 * fine)
            }
            GroundStyle::Randomized => match &self.look {
                Some(look) => look.albedo(x, y, s, fine),
                None => [0.5, 0.5, 0.5],
            },
        }
    }

    /// Albedo at a world point inside the area; `fade` (1 inside, 0 at the texture edge)
    /// fades roads and paths into the plain continuation.
    fn albedo(&self, x: f64, y: f64, fade: f32) -> Rgb {
        let s = self.seed;
        let mut c = self.base(x, y);
        if fade <= 0.0 {
            return c;
        }
        let speck = hash01((x * 33.0) as i64, (y * 33.0) as i64, s + 11);
        for p in &self.paths {
            let (d, along) = p.coords(x, y);
            let d = d.abs();
            match self.style {
                GroundStyle::Field => {
                    // two tyre ruts 1.6 m apart
                    let rut = (d - 0.8).abs();
                    if rut < 0.22 {
                        let dirt = scale([0.46, 0.36, 0.24], 0.85 + 0.3 * speck);
                        c = mix(c, dirt, fade * (1.0 - (rut / 0.22) as f32 * 0.4));
                    } else if d < 0.6 {
                        c = mix(c, [0.52, 0.45, 0.28], 0.4 * fade);
                    }
                }
                _ => {
                    if d < p.half_width {
                        let gravel = scale([0.62, 0.57, 0.48], 0.75 + 0.5 * speck);
                        let edge = ((p.half_width - d) / 0.15).clamp(0.0, 1.0) as f32;
                        c = mix(c, gravel, fade * edge);
                    }
                    let _ = along;
                }
            }
        }
        for r in &self.roads {
            let (d, along) = r.coords(x, y);
            let ad = d.abs();
            if ad < r.half_width {
                let asphalt = scale([0.30, 0.30, 0.32], 0.9 + 0.2 * speck);
                let mut a = asphalt;
                // dashed centre line
                if ad < 0.07 && along.rem_euclid(6.0) < 3.0 {
                    a = [0.85, 0.85, 0.80];
                }
                // edge lines
                if (ad - (r.half_width - 0.3)).abs() < 0.06 {
                    a = [0.80, 0.80, 0.76];
                }
                c = mix(c, a, fade);
            } else if ad < r.half_width + 0.25 {
                c = mix(c, [0.62, 0.62, 0.60], fade);
            }
        }
        for (pc, ph) in &self.planters {
            let (dx, dy) = ((x - pc[0]).abs(), (y - pc[1]).abs());
            if dx < ph[0] && dy < ph[1] {
                let rim = dx > ph[0] - 0.2 || dy > ph[1] - 0.2;
                let a = if rim {
                    [0.72, 0.70, 0.66]
                } else {
                    let shrub = fbm(x, y, 0.5, s + 21);
                    mix(
                        [0.30, 0.22, 0.15],
                        [0.16, 0.38, 0.12],
                        (shrub * 1.6 - 0.3).clamp(0.0, 1.0),
                    )
                };
                c = mix(c, a, fade);
            }
        }
        c
    }
}

impl Ground {
    pub fn new(cfg: &SimConfig, light: &Light) -> Self {
        let layout = Layout::new(cfg);
        let half = 1.2 * cfg.half_extent[0].max(cfg.half_extent[1]);
        let want = (2.0 * half / TARGET_TEXEL_M).ceil() as usize;
        let size = want.next_power_of_two().clamp(256, MAX_SIZE);
        let texel = 2.0 * half / size as f64;
        let lit = |a: Rgb| pack(light.shade(a, [0.0, 0.0, 1.0]));
        let (x0, y1) = (-half, half);
        let edge = 0.1 * half;
        let texels = texture(size, |i, j| {
            let y = y1 - (j as f64 + 0.5) * texel;
            let x = x0 + (i as f64 + 0.5) * texel;
            let to_edge = (half - x.abs()).min(half - y.abs());
            let fade = (to_edge / edge).clamp(0.0, 1.0) as f32;
            lit(layout.albedo(x, y, fade))
        });
        let plain = texture(PLAIN_SIZE, |i, j| {
            // sample a tile far outside the area so it has no features
            let x = 10_000.0 + i as f64 * PLAIN_TEXEL_M;
            let y = 10_000.0 - j as f64 * PLAIN_TEXEL_M;
            lit(layout.base(x, y))
        });
        Self {
            area: MipChain::from_level0(size, texels, texel),
            x0,
            y1,
            plain: MipChain::from_level0(PLAIN_SIZE, plain, PLAIN_TEXEL_M),
        }
    }
}

/// A `size` x `size` texture of `texel(column, row)`, its rows split over the machine's
/// cores (at most 4): every texel depends on its coordinates alone, so the texture is the
/// same however it is split. This is most of a simulated ingest's start, so of its restart.
fn texture(size: usize, texel: impl Fn(usize, usize) -> u32 + Sync) -> Vec<u32> {
    let mut out = vec![0u32; size * size];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get().min(4));
    let rows_each = size.div_ceil(threads).max(1);
    let fill = |first_row: usize, chunk: &mut [u32]| {
        for (k, row) in chunk.chunks_exact_mut(size).enumerate() {
            for (i, t) in row.iter_mut().enumerate() {
                *t = texel(i, first_row + k);
            }
        }
    };
    std::thread::scope(|s| {
        for (n, chunk) in out.chunks_mut(rows_each * size).enumerate() {
            let fill = &fill;
            s.spawn(move || fill(n * rows_each, chunk));
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_texture_is_the_same_however_its_rows_are_split() {
        let f = |i: usize, j: usize| (i * 7919 + j * 104_729) as u32;
        let t = texture(37, f);
        for j in 0..37 {
            for i in 0..37 {
                assert_eq!(t[j * 37 + i], f(i, j));
            }
        }
    }

    #[test]
    fn styles_and_seeds_give_different_ground() {
        let mut cfg = SimConfig {
            half_extent: [4.0, 4.0],
            ..SimConfig::default()
        };
        let light = Light::from_config(&cfg);
        let a = Ground::new(&cfg, &light);
        cfg.seed += 1;
        let b = Ground::new(&cfg, &light);
        cfg.ground = GroundStyle::Plaza;
        let c = Ground::new(&cfg, &light);
        assert_ne!(a.area.levels[0].texels, b.area.levels[0].texels);
        assert_ne!(b.area.levels[0].texels, c.area.levels[0].texels);
        assert_eq!(a.area.levels.last().map(|l| l.size), Some(4));
    }

    #[test]
    fn randomized_ground_differs_from_seed_to_seed() {
        let mut cfg = SimConfig {
            half_extent: [4.0, 4.0],
            ground: GroundStyle::Randomized,
            ..SimConfig::default()
        };
        let light = Light::from_config(&cfg);
        let mean = |g: &Ground| {
            let top = g.area.levels.last().expect("levels");
            let t = top.texels.iter();
            let n = top.texels.len() as f64;
            std::array::from_fn::<f64, 3, _>(|c| {
                t.clone()
                    .map(|v| ((v >> (8 * c)) & 0xff) as f64)
                    .sum::<f64>()
                    / n
            })
        };
        let looks: Vec<[f64; 3]> = (0..12)
            .map(|k| {
                cfg.seed = 1000 + k;
                mean(&Ground::new(&cfg, &light))
            })
            .collect();
        // each seed its own look, and the looks spread wide in every channel
        for (i, a) in looks.iter().enumerate() {
            for b in &looks[i + 1..] {
                assert_ne!(a, b);
            }
        }
        for c in 0..3 {
            let lo = looks.iter().map(|m| m[c]).fold(f64::MAX, f64::min);
            let hi = looks.iter().map(|m| m[c]).fold(f64::MIN, f64::max);
            assert!(hi - lo > 30.0, "channel {c}: {lo}..{hi} over {looks:?}");
        }
    }

    #[test]
    fn shadow_darkens() {
        let l = Light::from_config(&SimConfig::default());
        let f = l.shadow_factor();
        assert!(f > 0.2 && f < 0.8, "{f}");
    }
}
