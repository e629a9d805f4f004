//! Axis-aligned boxes in pixel coordinates, and the box maths every stage shares
//! (IoU for tracking, NMS and evaluation live here once).

use bytemuck::Zeroable;
use iceoryx2::prelude::ZeroCopySend;

/// An axis-aligned box `[x1, y1, x2, y2]` in pixels of one drone's own frame
/// (origin top-left, x right, y down).
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct BoxPx {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
}

impl BoxPx {
    pub const fn new(x1: f32, y1: f32, x2: f32, y2: f32) -> Self {
        Self { x1, y1, x2, y2 }
    }

    /// From MOTChallenge's `left, top, width, height`.
    pub fn from_ltwh(left: f32, top: f32, width: f32, height: f32) -> Self {
        Self::new(left, top, left + width, top + height)
    }

    pub fn width(&self) -> f32 {
        self.x2 - self.x1
    }

    pub fn height(&self) -> f32 {
        self.y2 - self.y1
    }

    pub fn area(&self) -> f32 {
        self.width().max(0.0) * self.height().max(0.0)
    }

    pub fn centre(&self) -> (f32, f32) {
        (0.5 * (self.x1 + self.x2), 0.5 * (self.y1 + self.y2))
    }

    /// The bottom-centre point: where a standing target touches the ground.
    pub fn bottom_centre(&self) -> (f32, f32) {
        (0.5 * (self.x1 + self.x2), self.y2)
    }

    pub fn is_finite(&self) -> bool {
        self.x1.is_finite() && self.y1.is_finite() && self.x2.is_finite() && self.y2.is_finite()
    }

    /// A box with positive width and height and finite corners.
    pub fn is_valid(&self) -> bool {
        self.is_finite() && self.x2 > self.x1 && self.y2 > self.y1
    }

    pub fn intersection(&self, other: &BoxPx) -> f32 {
        let w = self.x2.min(other.x2) - self.x1.max(other.x1);
        let h = self.y2.min(other.y2) - self.y1.max(other.y1);
        if w <= 0.0 || h <= 0.0 { 0.0 } else { w * h }
    }

    /// Intersection over union; 0 for disjoint or degenerate boxes.
    pub fn iou(&self, other: &BoxPx) -> f32 {
        let inter = self.intersection(other);
        if inter <= 0.0 {
            return 0.0;
        }
        let union = self.area() + other.area() - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }

    /// Clipped to `[x_min, x_max] x [y_min, y_max]`.
    pub fn clipped(&self, x_min: f32, y_min: f32, x_max: f32, y_max: f32) -> BoxPx {
        BoxPx::new(
            self.x1.clamp(x_min, x_max),
            self.y1.clamp(y_min, y_max),
            self.x2.clamp(x_min, x_max),
            self.y2.clamp(y_min, y_max),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_identical_boxes_is_one_and_of_disjoint_is_zero() {
        let a = BoxPx::new(0.0, 0.0, 10.0, 10.0);
        assert_eq!(a.iou(&a), 1.0);
        assert_eq!(a.iou(&BoxPx::new(20.0, 20.0, 30.0, 30.0)), 0.0);
    }

    #[test]
    fn iou_of_half_overlap() {
        let a = BoxPx::new(0.0, 0.0, 10.0, 10.0);
        let b = BoxPx::new(5.0, 0.0, 15.0, 10.0);
        // intersection 50, union 150
        assert!((a.iou(&b) - 1.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn degenerate_boxes_have_zero_iou() {
        let a = BoxPx::new(0.0, 0.0, 0.0, 10.0);
        assert_eq!(a.iou(&a), 0.0);
        assert!(!a.is_valid());
        assert!(!BoxPx::new(f32::NAN, 0.0, 1.0, 1.0).is_valid());
    }
}
