//! One pixel to one ground point.
//!
//! **The point.** The ray through pixel `(u, v)` of [`CameraInfo::pixel_ray`] (the full
//! rotation world <- camera: drone yaw, gimbal off-nadir angle, and roll and pitch for a
//! body-fixed camera) meets the plane `z = ground_z` in [`CameraInfo::ground_point`]. For a
//! gimbal with roll 0 this is exactly the paper's equations 1-12 (a test checks it); for
//! every other case it is the same ray-plane intersection with the rotation the paper
//! leaves out.
//!
//! **Refusals.** A ray that does not descend (at or above the horizon) meets no ground:
//! [`Refusal::Horizon`]. A ray whose angle to the ground normal (0 = straight down) exceeds
//! `max_incidence` meets it so obliquely that a pixel of box noise moves the point by metres:
//! [`Refusal::Grazing`]. Neither ever yields a point.
//!
//! **Covariance, first order, analytic.** With `h = z_cam - ground_z`, ray `d` and
//! `a = -d_z > 0`, the ground point is `g = p + h d_xy / a`. With `d = R [(u-cx)/fx,
//! (v-cy)/fy, 1]`, `dd/du = R e_x / fx` and `dd/dv = R e_y / fy`, so
//!
//! ```text
//! dg/du = h (dd/du_xy a + d_xy dd/du_z) / a^2      (same for v)
//! dg/dh = d_xy / a
//! cov   = sigma_px^2 (J_u J_u^T + J_v J_v^T) + sigma_h^2 (dg/dh)(dg/dh)^T
//! ```
//!
//! `u` and `v` are taken as independent with the same `pixel_sigma_px`, the height noise
//! as independent of both. A unit test checks the Jacobians against central differences
//! of [`CameraInfo::ground_point`].

use ipc_types::{BoxPx, CameraInfo, Pose};
use nalgebra::{Matrix2, Vector2, Vector3};

use crate::settings::{FootPoint, Settings};

/// Why a pixel has no ground point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// The ray does not descend: at or above the horizon.
    #[error("horizon")]
    Horizon,
    /// The ray meets the ground more obliquely than `max_incidence`.
    #[error("grazing")]
    Grazing,
    /// The camera is not above the ground plane.
    #[error("camera not above the ground plane")]
    CameraNotAboveGround,
    /// A non-finite pixel or pose, or a camera that is not valid.
    #[error("invalid input (non-finite pixel or pose, or invalid camera)")]
    InvalidInput,
}

impl Refusal {
    /// Health counter / JSONL error name.
    pub fn kind(&self) -> &'static str {
        match self {
            Refusal::Horizon => "horizon",
            Refusal::Grazing => "grazing",
            Refusal::CameraNotAboveGround => "camera_not_above_ground",
            Refusal::InvalidInput => "invalid_input",
        }
    }
}

/// A ground point with its uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundFix {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    /// Row-major 2x2 covariance of (x, y), m^2.
    pub cov: [f64; 4],
    /// Angle between the ray and the ground normal, radians.
    pub incidence_rad: f64,
    /// Distance from the camera to the point, metres.
    pub range_m: f64,
}

/// The pixel of `b` taken as the target's feet.
///
/// [`FootPoint::BottomCentre`]: the middle of the bottom edge. [`FootPoint::VerticalAxis`]:
/// a standing figure lies along the image of the world vertical through it, which off the
/// image centre of a tilted camera is not the image column: the figure leans, its box is
/// the box of the leaning figure, and the feet sit toward one bottom corner. The image of
/// the vertical at pixel `c` has the direction `(fx (d_x - x_n d_z), fy (d_y - y_n d_z))`
/// with `d` the world's down direction in camera axes and `(x_n, y_n)` the normalised
/// coordinates of `c` (the derivative of the projection of `P + t d` at `t = 0`; no
/// depth needed). The foot is where that line through the box centre meets the bottom
/// edge, kept within the box; where the vertical is nearly horizontal in the image (a
/// camera looking at the horizon) it falls back to the bottom-centre.
pub fn foot_pixel(camera: &CameraInfo, pose: &Pose, b: &BoxPx, model: FootPoint) -> (f64, f64) {
    let (bu, bv) = b.bottom_centre();
    let (bu, bv) = (bu as f64, bv as f64);
    if model == FootPoint::BottomCentre {
        return (bu, bv);
    }
    let (cu, cv) = b.centre();
    let (cu, cv) = (cu as f64, cv as f64);
    let down = camera.world_from_camera(pose).transpose() * Vector3::new(0.0, 0.0, -1.0);
    let (xn, yn) = ((cu - camera.cx) / camera.fx, (cv - camera.cy) / camera.fy);
    let du = camera.fx * (down.x - xn * down.z);
    let dv = camera.fy * (down.y - yn * down.z);
    // Downward in the image within 60 degrees of the column, or no correction (NaN too).
    let steep = dv > 0.5 * du.hypot(dv);
    if !steep {
        return (bu, bv);
    }
    let u = cu + du / dv * (bv - cv);
    (u.clamp(b.x1 as f64, b.x2 as f64), bv)
}

/// The ground point seen at pixel `(u, v)` by `camera` on a drone at `pose`.
pub fn localize_pixel(
    camera: &CameraInfo,
    pose: &Pose,
    u: f64,
    v: f64,
    s: &Settings,
) -> Result<GroundFix, Refusal> {
    if !(camera.is_valid() && pose.is_finite() && u.is_finite() && v.is_finite()) {
        return Err(Refusal::InvalidInput);
    }
    let h = pose.z - s.ground_z;
    if h.is_nan() || h <= 0.0 {
        return Err(Refusal::CameraNotAboveGround);
    }
    let r = camera.world_from_camera(pose);
    let d = camera.pixel_ray(pose, u, v);
    let norm = d.norm();
    let cos_inc = -d.z / norm;
    // NaN (a zero ray) is refused too.
    if cos_inc.is_nan() || cos_inc <= 1e-12 {
        return Err(Refusal::Horizon);
    }
    let incidence = cos_inc.min(1.0).acos();
    if incidence > s.max_incidence_rad() {
        return Err(Refusal::Grazing);
    }
    let g = camera
        .ground_point(pose, u, v, s.ground_z)
        .ok_or(Refusal::Horizon)?;

    let a = -d.z;
    let d_xy = Vector2::new(d.x, d.y);
    let jac = |dd: nalgebra::Vector3<f64>| -> Vector2<f64> {
        (Vector2::new(dd.x, dd.y) * a + d_xy * dd.z) * (h / (a * a))
    };
    let ju = jac(r.column(0) / camera.fx);
    let jv = jac(r.column(1) / camera.fy);
    let jh = d_xy / a;
    let sp2 = s.pixel_sigma_px * s.pixel_sigma_px;
    let sh2 = s.altitude_sigma_m * s.altitude_sigma_m;
    let c: Matrix2<f64> =
        (ju * ju.transpose() + jv * jv.transpose()) * sp2 + jh * jh.transpose() * sh2;
    // Symmetric by construction; average the off-diagonal against rounding.
    let off = 0.5 * (c[(0, 1)] + c[(1, 0)]);
    Ok(GroundFix {
        x: g.x,
        y: g.y,
        z: s.ground_z,
        cov: [c[(0, 0)], off, off, c[(1, 1)]],
        incidence_rad: incidence,
        range_m: (g - pose.position()).norm(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::CameraMount;
    use nalgebra::Point3;
    use rand::{Rng, SeedableRng};
    use std::f64::consts::{FRAC_PI_2, PI};

    fn cam(off_nadir_deg: f64, mount: CameraMount) -> CameraInfo {
        let mut c = CameraInfo::from_hfov(640, 360, 90f64.to_radians(), off_nadir_deg.to_radians());
        c.mount = mount as u32;
        c
    }

    fn wide() -> Settings {
        Settings {
            max_incidence_deg: 89.9,
            ..Settings::default()
        }
    }

    /// A thin standing figure (a vertical segment from the feet up 1.75 m) anywhere in view
    /// of a tilted camera: its box is the box of the two projected ends. The vertical-axis
    /// foot pixel is the projected feet (to 1e-6 px), so its ground point is the feet;
    /// the bottom-centre is off by the lean wherever the figure is off the image centre.
    #[test]
    fn the_vertical_axis_foot_pixel_of_a_standing_figure_is_its_feet() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (mut checked, mut leaned) = (0, 0);
        for _ in 0..4000 {
            let pose = Pose {
                x: rng.random_range(-20.0..20.0),
                y: rng.random_range(-20.0..20.0),
                z: rng.random_range(8.0..30.0),
                yaw: rng.random_range(-PI..PI),
                ..Pose::default()
            };
            let c = cam(rng.random_range(0.0..60.0), CameraMount::Gimbal);
            let reach = 2.0 * pose.z;
            let feet = Point3::new(
                pose.x + rng.random_range(-reach..reach),
                pose.y + rng.random_range(-reach..reach),
                0.0,
            );
            let head = Point3::new(feet.x, feet.y, 1.75);
            let (Some((fu, fv, _)), Some((hu, hv, _))) =
                (c.project(&pose, &feet), c.project(&pose, &head))
            else {
                continue;
            };
            let inside = |u: f64, v: f64| (0.0..640.0).contains(&u) && (0.0..360.0).contains(&v);
            // Feet lowest in the image: a camera looking down at the figure.
            if !(inside(fu, fv) && inside(hu, hv) && fv > hv + 1.0) {
                continue;
            }
            let b = BoxPx::new(fu.min(hu) as f32, hv as f32, fu.max(hu) as f32, fv as f32);
            let (u, v) = foot_pixel(&c, &pose, &b, FootPoint::VerticalAxis);
            let (bu, bv) = foot_pixel(&c, &pose, &b, FootPoint::BottomCentre);
            if fv - hv <= 0.5 * (fu - hu).hypot(fv - hv) {
                // Lying more than 60 degrees off the column: no correction.
                assert_eq!((u, v), (bu, bv));
                continue;
            }
            // The box corners are f32: compare at that precision.
            assert!(
                (u - fu).abs() < 2e-3 && (v - fv).abs() < 2e-3,
                "foot pixel ({u}, {v}) for feet at ({fu}, {fv}), head ({hu}, {hv})"
            );
            if (bu - fu).abs() > 0.5 {
                leaned += 1;
            }
            checked += 1;
        }
        assert!(
            checked > 500 && leaned > checked / 4,
            "{checked} figures, {leaned} leaning"
        );
    }

    /// Random poses and cameras, yaw in each quadrant, both mounts: a ground point projected
    /// through the camera model comes back within 1e-6 m.
    #[test]
    fn projected_ground_points_come_back_within_a_micrometre() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut checked = [[0usize; 2]; 4];
        let mut worst = 0.0f64;
        for trial in 0..16000 {
            let quadrant = trial % 4;
            let mount = if trial % 8 < 4 {
                CameraMount::Gimbal
            } else {
                CameraMount::BodyFixed
            };
            let ground_z = if trial % 3 == 0 {
                rng.random_range(-5.0..5.0)
            } else {
                0.0
            };
            let pose = Pose {
                x: rng.random_range(-100.0..100.0),
                y: rng.random_range(-100.0..100.0),
                z: ground_z + rng.random_range(2.0..80.0),
                roll: rng.random_range(-0.35..0.35),
                pitch: rng.random_range(-0.35..0.35),
                yaw: quadrant as f64 * FRAC_PI_2 + rng.random_range(0.01..FRAC_PI_2 - 0.01) - PI,
            };
            let c = cam(rng.random_range(0.0..75.0), mount);
            let s = Settings { ground_z, ..wide() };
            let h = pose.z - ground_z;
            let reach = 3.0 * h;
            let world = Point3::new(
                pose.x + rng.random_range(-reach..reach),
                pose.y + rng.random_range(-reach..reach),
                ground_z,
            );
            let Some((u, v, _)) = c.project(&pose, &world) else {
                continue;
            };
            if !(0.0..640.0).contains(&u) || !(0.0..360.0).contains(&v) {
                continue;
            }
            let fix = match localize_pixel(&c, &pose, u, v, &s) {
                Ok(f) => f,
                Err(Refusal::Grazing) => continue,
                Err(e) => panic!("{e:?} for a point in view: {pose:?} {world:?}"),
            };
            let err = ((fix.x - world.x).powi(2) + (fix.y - world.y).powi(2)).sqrt();
            worst = worst.max(err);
            assert!(
                err < 1e-6,
                "error {err} m at {pose:?}, {world:?}, {mount:?}"
            );
            assert_eq!(fix.z, ground_z);
            checked[quadrant][mount as usize] += 1;
        }
        eprintln!("round trips per yaw quadrant x mount: {checked:?}, worst {worst:e} m");
        for q in checked {
            for n in q {
                assert!(n > 250, "{checked:?}");
            }
        }
    }

    /// The paper's equations 1-12 (gimbal, roll 0, pitch = off-nadir, square pixels at the
    /// principal point in the image centre) give the same point.
    #[test]
    fn gimbal_matches_the_papers_equations() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..500 {
            let pitch = rng.random_range(0.0..70f64.to_radians());
            let c = CameraInfo::from_hfov(1280, 720, 1.2, pitch);
            let pose = Pose {
                x: rng.random_range(-50.0..50.0),
                y: rng.random_range(-50.0..50.0),
                z: rng.random_range(5.0..40.0),
                yaw: rng.random_range(-PI..PI),
                ..Default::default()
            };
            let (u, v) = (rng.random_range(0.0..1280.0), rng.random_range(0.0..720.0));
            let (umax, vmax) = (1280.0, 720.0);
            // Equations 1-4 (normalising does not change the line), 5, 8, 10, 11.
            let x1 = ((vmax - v) - c.cy) / c.fy;
            let y1 = ((umax - u) - c.cx) / c.fx;
            let z1 = 1.0;
            let x2 = pitch.cos() * x1 + pitch.sin() * z1;
            let y2 = y1;
            let z2 = -pitch.sin() * x1 + pitch.cos() * z1;
            if z2 <= 0.05 {
                continue;
            }
            let (xi, yi) = (x2 * pose.z / z2, y2 * pose.z / z2);
            let xt = pose.yaw.cos() * xi - pose.yaw.sin() * yi + pose.x;
            let yt = pose.yaw.sin() * xi + pose.yaw.cos() * yi + pose.y;
            let fix = localize_pixel(&c, &pose, u, v, &wide()).unwrap();
            assert!(
                (fix.x - xt).abs() < 1e-6 && (fix.y - yt).abs() < 1e-6,
                "ours ({}, {}) paper ({xt}, {yt})",
                fix.x,
                fix.y
            );
        }
    }

    #[test]
    fn rays_at_or_above_the_horizon_and_grazing_rays_are_refused() {
        let pose = Pose {
            z: 20.0,
            yaw: 0.7,
            ..Default::default()
        };
        let s = Settings::default(); // max incidence 85 deg
        // Off nadir 75 deg, vertical half-FOV ~29 deg: the top rows look above the horizon.
        let c = cam(75.0, CameraMount::Gimbal);
        let horizon_v = c.cy - c.fy * 15f64.to_radians().tan();
        assert_eq!(
            localize_pixel(&c, &pose, 320.0, 0.0, &s),
            Err(Refusal::Horizon)
        );
        assert_eq!(
            localize_pixel(&c, &pose, 320.0, horizon_v, &s),
            Err(Refusal::Horizon),
            "exactly at the horizon"
        );
        assert_eq!(
            localize_pixel(&c, &pose, 320.0, horizon_v + 5.0, &s),
            Err(Refusal::Grazing)
        );
        let ok = localize_pixel(&c, &pose, 320.0, 300.0, &s).unwrap();
        assert!(ok.incidence_rad < 85f64.to_radians());
        // A camera looking at the horizon: the centre row is refused whatever the limit.
        let c = cam(90.0, CameraMount::Gimbal);
        let s = Settings {
            max_incidence_deg: 89.99,
            ..s
        };
        assert_eq!(
            localize_pixel(&c, &pose, 320.0, 180.0, &s),
            Err(Refusal::Horizon)
        );
        // A body-fixed camera pitched up by the airframe sees sky where a gimbal sees ground.
        let mut c = cam(60.0, CameraMount::BodyFixed);
        let up = Pose { pitch: 0.6, ..pose };
        assert_eq!(
            localize_pixel(&c, &up, 320.0, 40.0, &s),
            Err(Refusal::Horizon)
        );
        c.mount = CameraMount::Gimbal as u32;
        assert!(localize_pixel(&c, &up, 320.0, 40.0, &s).is_ok());
    }

    #[test]
    fn bad_input_is_refused() {
        let c = cam(45.0, CameraMount::Gimbal);
        let pose = Pose {
            z: 10.0,
            ..Default::default()
        };
        let s = Settings::default();
        assert_eq!(
            localize_pixel(&c, &pose, f64::NAN, 100.0, &s),
            Err(Refusal::InvalidInput)
        );
        let mut bad = c;
        bad.fx = 0.0;
        assert_eq!(
            localize_pixel(&bad, &pose, 1.0, 1.0, &s),
            Err(Refusal::InvalidInput)
        );
        let low = Settings {
            ground_z: 10.0,
            ..s
        };
        assert_eq!(
            localize_pixel(&c, &pose, 320.0, 300.0, &low),
            Err(Refusal::CameraNotAboveGround)
        );
    }

    fn cov_numeric(c: &CameraInfo, pose: &Pose, u: f64, v: f64, s: &Settings) -> [f64; 4] {
        let g = |p: &Pose, u: f64, v: f64| c.ground_point(p, u, v, s.ground_z).unwrap();
        let (e, eh) = (1e-3, 1e-4);
        let ju = (g(pose, u + e, v) - g(pose, u - e, v)) / (2.0 * e);
        let jv = (g(pose, u, v + e) - g(pose, u, v - e)) / (2.0 * e);
        let up = Pose {
            z: pose.z + eh,
            ..*pose
        };
        let dn = Pose {
            z: pose.z - eh,
            ..*pose
        };
        let jh = (g(&up, u, v) - g(&dn, u, v)) / (2.0 * eh);
        let (sp2, sh2) = (s.pixel_sigma_px.powi(2), s.altitude_sigma_m.powi(2));
        let m = |i: usize, j: usize| (ju[i] * ju[j] + jv[i] * jv[j]) * sp2 + jh[i] * jh[j] * sh2;
        [m(0, 0), m(0, 1), m(1, 0), m(1, 1)]
    }

    #[test]
    fn covariance_matches_central_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for i in 0..300 {
            let mount = if i % 2 == 0 {
                CameraMount::Gimbal
            } else {
                CameraMount::BodyFixed
            };
            let c = cam(rng.random_range(0.0..65.0), mount);
            let pose = Pose {
                x: rng.random_range(-20.0..20.0),
                y: rng.random_range(-20.0..20.0),
                z: rng.random_range(5.0..50.0),
                roll: rng.random_range(-0.2..0.2),
                pitch: rng.random_range(-0.2..0.2),
                yaw: rng.random_range(-PI..PI),
            };
            let s = Settings {
                pixel_sigma_px: rng.random_range(0.5..4.0),
                altitude_sigma_m: rng.random_range(0.0..1.0),
                ..Settings::default()
            };
            let (u, v) = (rng.random_range(0.0..640.0), rng.random_range(0.0..360.0));
            let Ok(fix) = localize_pixel(&c, &pose, u, v, &s) else {
                continue;
            };
            let num = cov_numeric(&c, &pose, u, v, &s);
            let scale = fix.cov[0].abs() + fix.cov[3].abs();
            for k in 0..4 {
                assert!(
                    (fix.cov[k] - num[k]).abs() <= 1e-5 * scale + 1e-12,
                    "analytic {:?} numeric {num:?}",
                    fix.cov
                );
            }
            assert_eq!(fix.cov[1], fix.cov[2]);
            // Positive semi-definite.
            assert!(fix.cov[0] >= 0.0 && fix.cov[3] >= 0.0);
            assert!(fix.cov[0] * fix.cov[3] - fix.cov[1] * fix.cov[2] >= -1e-9 * scale * scale);
        }
    }

    #[test]
    fn covariance_grows_with_range_and_with_sigma() {
        let c = cam(53.2392, CameraMount::Gimbal);
        let pose = Pose {
            z: 15.0,
            yaw: 1.0,
            ..Default::default()
        };
        let s = Settings::default();
        let trace = |f: &GroundFix| f.cov[0] + f.cov[3];
        // Down the centre column from the bottom (near) to the top (far) of the image.
        let mut last: Option<GroundFix> = None;
        for v in [350.0, 300.0, 250.0, 200.0, 150.0, 100.0, 50.0] {
            let f = localize_pixel(&c, &pose, 320.0, v, &s).unwrap();
            if let Some(l) = last {
                assert!(f.range_m > l.range_m);
                assert!(trace(&f) > trace(&l), "v {v}: {f:?} vs {l:?}");
            }
            last = Some(f);
        }
        // Higher camera, same pixel: further and less certain.
        let near = localize_pixel(&c, &pose, 320.0, 200.0, &s).unwrap();
        let high = Pose { z: 30.0, ..pose };
        let far = localize_pixel(&c, &high, 320.0, 200.0, &s).unwrap();
        assert!(far.range_m > near.range_m && trace(&far) > trace(&near));
        // Each sigma scales its part quadratically; zero sigmas give zero covariance.
        let px2 = Settings {
            pixel_sigma_px: 2.0 * s.pixel_sigma_px,
            altitude_sigma_m: 0.0,
            ..s
        };
        let px1 = Settings {
            altitude_sigma_m: 0.0,
            ..s
        };
        let a = localize_pixel(&c, &pose, 320.0, 200.0, &px1).unwrap();
        let b = localize_pixel(&c, &pose, 320.0, 200.0, &px2).unwrap();
        assert!((trace(&b) / trace(&a) - 4.0).abs() < 1e-9);
        let alt = Settings {
            altitude_sigma_m: 1.0,
            ..s
        };
        assert!(trace(&localize_pixel(&c, &pose, 320.0, 200.0, &alt).unwrap()) > trace(&near));
        let zero = Settings {
            pixel_sigma_px: 0.0,
            altitude_sigma_m: 0.0,
            ..s
        };
        let z = localize_pixel(&c, &pose, 320.0, 200.0, &zero).unwrap();
        assert_eq!(z.cov, [0.0; 4]);
    }
}
