//! Why a receiver refuses a message, with one name for each reason, and the checks of a
//! message's origin that every stage makes the same way. A refused message is counted under
//! [`Rejected::kind`] in the receiver's health and logged once (see the runtime's counters).

use crate::camera::{CameraInfo, Pose};
use crate::geometry::BoxPx;
use crate::messages::{Origin, TargetSelection};

/// Why a received message was refused. `what` names the message kind (`"detections"`,
/// `"tracks"`, `"targets"`) in the text.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejected {
    #[error("{what} of drone {got} on drone {want}'s topic, skipped")]
    WrongDrone {
        what: &'static str,
        got: u32,
        want: u32,
    },
    #[error("{what} message whose list length exceeds its capacity, skipped")]
    CorruptList { what: &'static str },
    #[error("frame {seq} received twice, skipped")]
    Duplicate { seq: u64 },
    #[error("frame {seq} arrived after frame {last}, skipped")]
    OutOfOrder { seq: u64, last: u64 },
    /// Capture time not after the last message's: a duplicate or a late message.
    #[error(
        "{what} message captured at {capture_ns} ns, not after the last one ({last_ns} ns), skipped"
    )]
    NotNewer {
        what: &'static str,
        capture_ns: u64,
        last_ns: u64,
    },
    #[error("{what} message with a non-finite pose, skipped")]
    InvalidPose { what: &'static str },
    /// The frame had no autopilot pose near its capture time ([`Origin::no_pose`]).
    #[error(
        "{what} of drone {drone} frame {seq}, which had no pose within ingest.pose_max_age_ms \
         of its capture, refused (never placed with a stale pose)"
    )]
    NoPose {
        what: &'static str,
        drone: u32,
        seq: u64,
    },
    #[error(
        "{what} message whose camera is not valid ({width}x{height}, intrinsics or mount), skipped"
    )]
    InvalidCamera {
        what: &'static str,
        width: u32,
        height: u32,
    },
    #[error("{what} message with follow status {status} (not 0..=3), skipped")]
    InvalidFollowStatus { what: &'static str, status: u32 },
    /// A box of the message with a non-finite corner or no area (`x2 <= x1` or `y2 <= y1`).
    #[error("{what} box {bbox:?} is not finite or is inverted, dropped")]
    InvalidBox { what: &'static str, bbox: BoxPx },
    /// A box that cannot have been seen in its frame (see [`bbox`]).
    #[error("{what} box {bbox:?} lies outside the {width}x{height} frame, dropped")]
    BoxOutsideFrame {
        what: &'static str,
        bbox: BoxPx,
        width: u32,
        height: u32,
    },
    #[error("selection for drone {got} on drone {want}'s topic, ignored")]
    SelectWrongDrone { got: u32, want: u32 },
    #[error(
        "selection of track {track_id} made before this tracker started (a track id of an \
         earlier run), ignored"
    )]
    SelectStale { track_id: u64 },
}

impl Rejected {
    /// The health counter a refusal is counted under.
    pub fn kind(&self) -> &'static str {
        match self {
            Rejected::WrongDrone { .. } => "wrong_drone",
            Rejected::CorruptList { .. } => "corrupt_list",
            Rejected::Duplicate { .. } => "duplicate_seq",
            Rejected::OutOfOrder { .. } => "out_of_order",
            Rejected::NotNewer { .. } => "not_newer",
            Rejected::InvalidPose { .. } => "invalid_pose",
            Rejected::NoPose { .. } => "no_pose",
            Rejected::InvalidCamera { .. } => "invalid_camera",
            Rejected::InvalidFollowStatus { .. } => "invalid_follow_status",
            Rejected::InvalidBox { .. } => "invalid_box",
            Rejected::BoxOutsideFrame { .. } => "box_outside_frame",
            Rejected::SelectWrongDrone { .. } => "select_wrong_drone",
            Rejected::SelectStale { .. } => "select_stale",
        }
    }
}

/// The origin names drone `want`: a message on drone `want`'s topic from another drone is
/// refused.
pub fn drone(what: &'static str, origin: &Origin, want: u32) -> Result<(), Rejected> {
    if origin.drone == want {
        Ok(())
    } else {
        Err(Rejected::WrongDrone {
            what,
            got: origin.drone,
            want,
        })
    }
}

/// The origin's frame had a pose: one flagged "no pose" by ingest is refused.
pub fn has_pose(what: &'static str, origin: &Origin) -> Result<(), Rejected> {
    if origin.no_pose() {
        Err(Rejected::NoPose {
            what,
            drone: origin.drone,
            seq: origin.seq,
        })
    } else {
        Ok(())
    }
}

/// A fixed list of a message is within its capacity (`corrupt` is the list's own check).
pub fn list(what: &'static str, corrupt: bool) -> Result<(), Rejected> {
    if corrupt {
        Err(Rejected::CorruptList { what })
    } else {
        Ok(())
    }
}

/// Every number of the pose is finite.
pub fn pose(what: &'static str, pose: &Pose) -> Result<(), Rejected> {
    if pose.is_finite() {
        Ok(())
    } else {
        Err(Rejected::InvalidPose { what })
    }
}

/// The camera of a message is usable: positive finite focal lengths, a finite principal
/// point and off-nadir angle, a frame size and a known mount.
pub fn camera(what: &'static str, camera: &CameraInfo) -> Result<(), Rejected> {
    if camera.is_valid() {
        Ok(())
    } else {
        Err(Rejected::InvalidCamera {
            what,
            width: camera.width,
            height: camera.height,
        })
    }
}

/// One box of a message in its drone's `width` x `height` frame: finite, with positive width
/// and height, overlapping the frame, and no corner more than one frame size beyond an edge
/// (a coasting track's prediction may drift out of view; a box farther out, or wholly
/// outside, cannot have been seen in this frame). With an unknown frame size (0) only
/// finiteness and orientation are checked.
pub fn bbox(what: &'static str, b: &BoxPx, width: u32, height: u32) -> Result<(), Rejected> {
    if !b.is_valid() {
        return Err(Rejected::InvalidBox { what, bbox: *b });
    }
    if width == 0 || height == 0 {
        return Ok(());
    }
    let (w, h) = (width as f32, height as f32);
    let overlaps = b.x2 > 0.0 && b.y2 > 0.0 && b.x1 < w && b.y1 < h;
    let near = b.x1 >= -w && b.y1 >= -h && b.x2 <= 2.0 * w && b.y2 <= 2.0 * h;
    if overlaps && near {
        Ok(())
    } else {
        Err(Rejected::BoxOutsideFrame {
            what,
            bbox: *b,
            width,
            height,
        })
    }
}

/// A selection on drone `want`'s topic names drone `want`.
pub fn selection(sel: &TargetSelection, want: u32) -> Result<(), Rejected> {
    if sel.drone == want {
        Ok(())
    } else {
        Err(Rejected::SelectWrongDrone {
            got: sel.drone,
            want,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_refusal_has_its_counter_and_names_the_message() {
        let o = Origin {
            drone: 2,
            ..Origin::default()
        };
        let e = drone("tracks", &o, 1).unwrap_err();
        assert_eq!(e.kind(), "wrong_drone");
        assert_eq!(
            e.to_string(),
            "tracks of drone 2 on drone 1's topic, skipped"
        );
        assert_eq!(drone("tracks", &o, 2), Ok(()));
        assert_eq!(list("targets", true).unwrap_err().kind(), "corrupt_list");
        assert_eq!(list("targets", false), Ok(()));
        let mut p = Pose::default();
        assert_eq!(pose("tracks", &p), Ok(()));
        p.x = f64::NAN;
        assert_eq!(pose("tracks", &p).unwrap_err().kind(), "invalid_pose");
        let mut o = Origin {
            drone: 3,
            seq: 9,
            ..Origin::default()
        };
        assert_eq!(has_pose("tracks", &o), Ok(()));
        o.set_no_pose(true);
        let e = has_pose("tracks", &o).unwrap_err();
        assert_eq!(e.kind(), "no_pose");
        assert!(
            e.to_string().starts_with("tracks of drone 3 frame 9,"),
            "{e}"
        );
        o.set_no_pose(false);
        assert_eq!((has_pose("tracks", &o), o._reserved), (Ok(()), 0));
    }

    #[test]
    fn a_box_must_be_finite_upright_and_in_its_frame() {
        let ok = BoxPx::new(10.0, 10.0, 20.0, 30.0);
        assert_eq!(bbox("detections", &ok, 64, 48), Ok(()));
        // Partly out of view (clipped by nobody, or a coasting prediction): kept.
        assert_eq!(
            bbox("tracks", &BoxPx::new(-5.0, 40.0, 8.0, 60.0), 64, 48),
            Ok(())
        );
        let inverted = BoxPx::new(20.0, 10.0, 10.0, 30.0);
        assert_eq!(
            bbox("detections", &inverted, 64, 48).unwrap_err().kind(),
            "invalid_box"
        );
        for out in [
            BoxPx::new(70.0, 10.0, 80.0, 20.0),
            BoxPx::new(-20.0, -20.0, -1.0, -1.0),
            BoxPx::new(-1e30, 10.0, 1e30, 20.0),
        ] {
            let e = bbox("detections", &out, 64, 48).unwrap_err();
            assert_eq!(e.kind(), "box_outside_frame", "{out:?}");
            assert!(e.to_string().contains("64x48 frame"), "{e}");
        }
        assert_eq!(
            bbox("tracks", &BoxPx::new(70.0, 10.0, 80.0, 20.0), 0, 0),
            Ok(())
        );
    }
}
