//! SORT's constant-velocity box filter (Bewley et al. 2016, `KalmanBoxTracker` of the
//! reference `sort.py`, built on filterpy's `KalmanFilter`).
//!
//! State `[x, y, s, r, x', y', s']`: box centre, area (scale), aspect ratio w/h, and the
//! per-frame velocities of centre and area. Measurement `[x, y, s, r]`. One step is one
//! frame (the reference's `F` has unit time step).

use ipc_types::geometry::BoxPx;
use nalgebra::{SMatrix, SVector};

pub type State = SVector<f64, 7>;
pub type Meas = SVector<f64, 4>;

/// `[x1, y1, x2, y2]` in f64, the reference's box form.
pub type BoxF64 = [f64; 4];

pub fn box_from_px(b: &BoxPx) -> BoxF64 {
    [b.x1 as f64, b.y1 as f64, b.x2 as f64, b.y2 as f64]
}

pub fn box_to_px(b: &BoxF64) -> BoxPx {
    BoxPx::new(b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32)
}

/// `[x1, y1, x2, y2]` -> `[x, y, s, r]` (the reference's `convert_bbox_to_z`).
pub fn bbox_to_z(b: &BoxF64) -> Meas {
    let w = b[2] - b[0];
    let h = b[3] - b[1];
    Meas::new(b[0] + w / 2.0, b[1] + h / 2.0, w * h, w / h)
}

/// `[x, y, s, r, ...]` -> `[x1, y1, x2, y2]` (the reference's `convert_x_to_bbox`); NaN when
/// `s * r < 0`, as there.
pub fn x_to_bbox(x: &State) -> BoxF64 {
    let w = (x[2] * x[3]).sqrt();
    let h = x[2] / w;
    [
        x[0] - w / 2.0,
        x[1] - h / 2.0,
        x[0] + w / 2.0,
        x[1] + h / 2.0,
    ]
}

/// The Kalman filter of one track, with the reference's matrices.
#[derive(Debug, Clone)]
pub struct BoxFilter {
    pub x: State,
    pub p: SMatrix<f64, 7, 7>,
}

fn f_matrix() -> SMatrix<f64, 7, 7> {
    let mut f = SMatrix::<f64, 7, 7>::identity();
    f[(0, 4)] = 1.0;
    f[(1, 5)] = 1.0;
    f[(2, 6)] = 1.0;
    f
}

fn h_matrix() -> SMatrix<f64, 4, 7> {
    let mut h = SMatrix::<f64, 4, 7>::zeros();
    for i in 0..4 {
        h[(i, i)] = 1.0;
    }
    h
}

fn q_matrix() -> SMatrix<f64, 7, 7> {
    // Q = I; Q[-1,-1] *= 0.01; Q[4:,4:] *= 0.01
    let mut q = SMatrix::<f64, 7, 7>::identity();
    q[(6, 6)] *= 0.01;
    for i in 4..7 {
        for j in 4..7 {
            q[(i, j)] *= 0.01;
        }
    }
    q
}

fn r_matrix() -> SMatrix<f64, 4, 4> {
    // R = I; R[2:,2:] *= 10
    let mut r = SMatrix::<f64, 4, 4>::identity();
    for i in 2..4 {
        for j in 2..4 {
            r[(i, j)] *= 10.0;
        }
    }
    r
}

impl BoxFilter {
    /// A filter started at `bbox` with zero velocity.
    pub fn new(bbox: &BoxF64) -> Self {
        // P = I; P[4:,4:] *= 1000; P *= 10
        let mut p = SMatrix::<f64, 7, 7>::identity();
        for i in 4..7 {
            for j in 4..7 {
                p[(i, j)] *= 1000.0;
            }
        }
        p *= 10.0;
        let mut x = State::zeros();
        x.fixed_rows_mut::<4>(0).copy_from(&bbox_to_z(bbox));
        Self { x, p }
    }

    /// The reference's area-velocity clamp, then `x = F x`, `P = F P F' + Q`.
    pub fn predict(&mut self) {
        if self.x[6] + self.x[2] <= 0.0 {
            self.x[6] *= 0.0;
        }
        let f = f_matrix();
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + q_matrix();
    }

    /// filterpy's update with the Joseph-form covariance. A singular innovation covariance
    /// (which the reference's matrices never give) leaves the state unchanged.
    pub fn update(&mut self, bbox: &BoxF64) {
        let z = bbox_to_z(bbox);
        let h = h_matrix();
        let r = r_matrix();
        let y = z - h * self.x;
        let pht = self.p * h.transpose();
        let s = h * pht + r;
        let Some(si) = s.lu().try_inverse() else {
            return;
        };
        let k = pht * si;
        self.x += k * y;
        let i_kh = SMatrix::<f64, 7, 7>::identity() - k * h;
        self.p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
    }

    pub fn bbox(&self) -> BoxF64 {
        x_to_bbox(&self.x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn z_round_trip() {
        let b = [10.0, 20.0, 50.0, 100.0];
        let mut x = State::zeros();
        x.fixed_rows_mut::<4>(0).copy_from(&bbox_to_z(&b));
        let back = x_to_bbox(&x);
        for k in 0..4 {
            assert!((back[k] - b[k]).abs() < 1e-9);
        }
    }

    #[test]
    fn initial_covariances_are_the_references() {
        let f = BoxFilter::new(&[0.0, 0.0, 10.0, 10.0]);
        assert_eq!(f.p[(0, 0)], 10.0);
        assert_eq!(f.p[(4, 4)], 10000.0);
        let q = q_matrix();
        assert_eq!(q[(4, 4)], 0.01);
        assert!((q[(6, 6)] - 0.0001).abs() < 1e-15);
        assert_eq!(q[(3, 3)], 1.0);
        assert_eq!(r_matrix()[(2, 2)], 10.0);
    }

    #[test]
    fn a_moving_box_is_followed() {
        let mut f = BoxFilter::new(&[0.0, 0.0, 10.0, 20.0]);
        for k in 1..20 {
            f.predict();
            let dx = 2.0 * k as f64;
            f.update(&[dx, 0.0, dx + 10.0, 20.0]);
        }
        f.predict();
        let b = f.bbox();
        assert!((b[0] - 40.0).abs() < 0.5, "{b:?}");
        assert!((f.x[4] - 2.0).abs() < 0.1);
    }
}
