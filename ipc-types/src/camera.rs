//! The pinhole camera model shared by the renderer (world -> pixel) and the localizer
//! (pixel -> ground). One model, so the simulator and the localizer can never disagree
//! on conventions (ENU world, OpenCV camera axes, off-nadir gimbal; the book: concepts.md).

use bytemuck::Zeroable;
use iceoryx2::prelude::ZeroCopySend;
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};

/// Drone pose in the world: position in ENU metres, attitude in radians.
/// Yaw is counter-clockwise from +x (east); roll and pitch follow the aerospace sense
/// (roll positive right wing down, pitch positive nose up) about the body's FLU axes.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

impl Pose {
    pub fn position(&self) -> Point3<f64> {
        Point3::new(self.x, self.y, self.z)
    }

    pub fn is_finite(&self) -> bool {
        [self.x, self.y, self.z, self.roll, self.pitch, self.yaw]
            .iter()
            .all(|v| v.is_finite())
    }
}

/// How the camera is carried: a gimbal holds roll 0 and a fixed off-nadir angle whatever the
/// airframe does; a body-fixed camera tilts with the drone's roll and pitch.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Deserialize,
    serde::Serialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum CameraMount {
    /// Roll 0 and the configured off-nadir angle, whatever the airframe does.
    #[default]
    Gimbal = 0,
    /// Tilts with the drone's roll and pitch.
    BodyFixed = 1,
}

impl CameraMount {
    /// Decodes the wire value; `None` for a value no sender should write.
    pub fn from_wire(v: u32) -> Option<Self> {
        match v {
            0 => Some(Self::Gimbal),
            1 => Some(Self::BodyFixed),
            _ => None,
        }
    }
}

/// Intrinsics and mounting of one drone camera: everything needed to project or unproject,
/// carried in every message so no stage has to look the camera up.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct CameraInfo {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    /// Angle between the optical axis and straight down, radians (0 = nadir).
    pub off_nadir: f64,
    /// [`CameraMount`] as its wire value (an enum read from another process's memory
    /// must not be trusted to hold a valid discriminant).
    pub mount: u32,
    pub _reserved: u32,
}

impl CameraInfo {
    /// Intrinsics of an ideal pinhole with a given horizontal field of view and square pixels,
    /// principal point at the image centre.
    pub fn from_hfov(width: u32, height: u32, hfov_rad: f64, off_nadir: f64) -> Self {
        let fx = (width as f64 / 2.0) / (hfov_rad / 2.0).tan();
        Self {
            fx,
            fy: fx,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            width,
            height,
            off_nadir,
            mount: CameraMount::Gimbal as u32,
            _reserved: 0,
        }
    }

    /// Rotation from the body frame (FLU: x forward, y left, z up, yaw applied) to the camera
    /// frame axes expressed in the body: columns are the camera's x (right), y (down) and
    /// z (forward) axes.
    fn body_from_camera(&self) -> Matrix3<f64> {
        let (s, c) = self.off_nadir.sin_cos();
        let forward = Vector3::new(s, 0.0, -c);
        let right = Vector3::new(0.0, -1.0, 0.0);
        let down = forward.cross(&right);
        Matrix3::from_columns(&[right, down, forward])
    }

    /// Rotation world <- camera for a drone at `pose`.
    pub fn world_from_camera(&self, pose: &Pose) -> Matrix3<f64> {
        let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), pose.yaw);
        let world_from_body = match CameraMount::from_wire(self.mount) {
            Some(CameraMount::Gimbal) | None => yaw,
            Some(CameraMount::BodyFixed) => {
                yaw * Rotation3::from_axis_angle(&Vector3::y_axis(), -pose.pitch)
                    * Rotation3::from_axis_angle(&Vector3::x_axis(), pose.roll)
            }
        };
        world_from_body.matrix() * self.body_from_camera()
    }

    /// Projects a world point to pixel coordinates. `None` when the point is behind the
    /// camera (or on its plane). Returns `(u, v, depth)`, depth along the optical axis.
    pub fn project(&self, pose: &Pose, world: &Point3<f64>) -> Option<(f64, f64, f64)> {
        let r = self.world_from_camera(pose);
        self.project_with(&r, pose, world)
    }

    /// As [`project`](Self::project) with the rotation precomputed (hot loops).
    pub fn project_with(
        &self,
        world_from_camera: &Matrix3<f64>,
        pose: &Pose,
        world: &Point3<f64>,
    ) -> Option<(f64, f64, f64)> {
        let p = world_from_camera.transpose() * (world - pose.position());
        if p.z <= 1e-9 {
            return None;
        }
        Some((
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
            p.z,
        ))
    }

    /// The viewing ray through pixel `(u, v)` as a world direction (not normalised; its
    /// camera-frame z component is 1).
    pub fn pixel_ray(&self, pose: &Pose, u: f64, v: f64) -> Vector3<f64> {
        let d = Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0);
        self.world_from_camera(pose) * d
    }

    /// Where the ray through `(u, v)` meets the horizontal plane `z = ground_z`.
    /// `None` when the ray does not descend to it (at or above the horizon).
    pub fn ground_point(&self, pose: &Pose, u: f64, v: f64, ground_z: f64) -> Option<Point3<f64>> {
        let d = self.pixel_ray(pose, u, v);
        let dz = ground_z - pose.z;
        if d.z >= -1e-12 || dz >= 0.0 {
            return None;
        }
        let t = dz / d.z;
        Some(pose.position() + d * t)
    }

    pub fn is_valid(&self) -> bool {
        self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite()
            && self.width > 0
            && self.height > 0
            && self.off_nadir.is_finite()
            && CameraMount::from_wire(self.mount).is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(off_nadir_deg: f64) -> CameraInfo {
        CameraInfo::from_hfov(640, 360, 90f64.to_radians(), off_nadir_deg.to_radians())
    }

    #[test]
    fn nadir_camera_sees_point_below_at_image_centre() {
        let pose = Pose {
            z: 20.0,
            ..Default::default()
        };
        let (u, v, d) = cam(0.0)
            .project(&pose, &Point3::new(0.0, 0.0, 0.0))
            .unwrap();
        assert!((u - 320.0).abs() < 1e-9 && (v - 180.0).abs() < 1e-9);
        assert!((d - 20.0).abs() < 1e-9);
    }

    #[test]
    fn nadir_camera_has_forward_at_image_top_and_left_at_image_left() {
        // yaw 0: forward is +x (east), left is +y (north)
        let pose = Pose {
            z: 10.0,
            ..Default::default()
        };
        let c = cam(0.0);
        let (_, v_fwd, _) = c.project(&pose, &Point3::new(2.0, 0.0, 0.0)).unwrap();
        assert!(v_fwd < 180.0);
        let (u_left, _, _) = c.project(&pose, &Point3::new(0.0, 2.0, 0.0)).unwrap();
        assert!(u_left < 320.0);
    }

    #[test]
    fn tilted_camera_centre_ray_hits_ground_at_tan_off_nadir() {
        let pose = Pose {
            z: 10.0,
            yaw: std::f64::consts::FRAC_PI_2,
            ..Default::default()
        };
        let g = cam(45.0).ground_point(&pose, 320.0, 180.0, 0.0).unwrap();
        // yaw 90 deg faces +y (north)
        assert!(g.x.abs() < 1e-9 && (g.y - 10.0).abs() < 1e-9 && g.z.abs() < 1e-12);
    }

    #[test]
    fn horizon_ray_has_no_ground_point() {
        let pose = Pose {
            z: 10.0,
            ..Default::default()
        };
        assert!(cam(90.0).ground_point(&pose, 320.0, 180.0, 0.0).is_none());
        assert!(cam(90.0).ground_point(&pose, 320.0, 0.0, 0.0).is_none());
    }

    #[test]
    fn project_then_unproject_round_trips_with_body_fixed_mount() {
        let mut c = cam(30.0);
        c.mount = CameraMount::BodyFixed as u32;
        let pose = Pose {
            x: 3.0,
            y: -4.0,
            z: 15.0,
            roll: 0.1,
            pitch: -0.2,
            yaw: 2.5,
        };
        let world = Point3::new(-2.0, -12.0, 0.0);
        let (u, v, _) = c.project(&pose, &world).unwrap();
        let back = c.ground_point(&pose, u, v, 0.0).unwrap();
        assert!((back - world).norm() < 1e-9);
    }
}
