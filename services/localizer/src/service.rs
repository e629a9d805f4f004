//! One drone's localizer as the service runs it, free of IPC: checks a `tracks` message and
//! writes the `targets` message in place, and says what to count ([`Processed::count`]). The
//! shell in `main.rs` receives, loans, stamps the trace and sends.
//!
//! Choices made here:
//! - **Foot point.** `[localizer] foot_point`: by default where the image of the vertical
//!   through the box centre meets the box bottom (a standing figure leans along it, see
//!   [`foot_pixel`]); `bottom_centre` is the paper's bottom-centre of the box
//!   ([`BoxPx::bottom_centre`]).
//! - **Which tracks.** Every track of the message with its state (confirmed, tentative,
//!   coasting): consumers choose; the state travels in `track_state`.
//! - **Pose and camera.** Those of the message's `Origin` (the drone at capture time), never
//!   the config's: a camera that is not valid or a non-finite pose makes the whole message
//!   unusable ([`Rejected`], checked as every stage checks an origin: [`ipc_types::checks`]);
//!   so does a corrupt list length or another drone's id.
//! - **Refused tracks.** A box whose ray meets no ground (horizon) or meets it too obliquely
//!   (grazing) yields no target and is counted in the message's `rejected_horizon` /
//!   `rejected_grazing`. A non-finite or inverted box is dropped and counted
//!   ([`Processed::invalid_boxes`]). A box outside the frame is a coasting track's
//!   prediction (the tracker drops detections outside it, [`checks::bbox`]) and is
//!   localized like any other.
//!
//! [`BoxPx::bottom_centre`]: ipc_types::BoxPx::bottom_centre

pub use ipc_types::Rejected;
use ipc_types::checks;
use ipc_types::health::Counters;
use ipc_types::messages::{Target, Targets, Tracks};

use crate::geometry::{Refusal, foot_pixel, localize_pixel};
use crate::settings::Settings;

/// What one processed message amounted to (for the health counters).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Processed {
    pub targets: usize,
    pub horizon: u32,
    pub grazing: u32,
    /// Tracks dropped for a non-finite or inverted box.
    pub invalid_boxes: usize,
    /// Camera at or below the ground plane (the ground plane is set wrong, or the pose is).
    pub not_above_ground: usize,
    /// Targets that did not fit into the message.
    pub overflow: usize,
}

impl Processed {
    /// Registers the service's own counters, so that they are published (at 0) from the
    /// start.
    pub fn register(c: &mut Counters) {
        c.register_all(&[
            "targets_out",
            "rejected_horizon",
            "rejected_grazing",
            "overflow",
            "no_pose",
        ]);
    }

    /// Adds this message's figures to the health counters.
    pub fn count(&self, c: &mut Counters) {
        c.add_to("rejected_horizon", self.horizon as u64);
        c.add_to("rejected_grazing", self.grazing as u64);
        c.add_to("overflow", self.overflow as u64);
        for _ in 0..self.invalid_boxes {
            c.problem("invalid_box", "non-finite or inverted track box dropped");
        }
        for _ in 0..self.not_above_ground {
            c.problem(
                "camera_not_above_ground",
                "camera at or below localizer.ground_z: no ground point (check the pose and \
                 [localizer] ground_z)",
            );
        }
    }

    /// Adds what the `targets` message sent from this one carried.
    pub fn count_sent(&self, c: &mut Counters) {
        c.add_to("targets_out", self.targets as u64);
    }
}

/// One drone's localizer.
#[derive(Debug, Clone)]
pub struct Localizer {
    drone: u32,
    settings: Settings,
}

impl Localizer {
    pub fn new(drone: u32, settings: Settings) -> Self {
        Self { drone, settings }
    }

    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// Localizes every track of `tracks` into `out` (overwritten whole: origin, trace,
    /// counts and targets; the caller stamps the localizer's stages).
    pub fn process(&self, tracks: &Tracks, out: &mut Targets) -> Result<Processed, Rejected> {
        let o = &tracks.origin;
        checks::drone("tracks", o, self.drone)?;
        // A frame without the autopilot's pose near its capture: never placed with a stale one.
        checks::has_pose("tracks", o)?;
        checks::list("tracks", tracks.tracks.is_corrupt())?;
        checks::camera("tracks", &o.camera)?;
        checks::pose("tracks", &o.pose)?;
        out.origin = *o;
        out.trace = tracks.trace;
        out.rejected_horizon = 0;
        out.rejected_grazing = 0;
        out.targets.clear();
        let mut p = Processed::default();
        for t in tracks.tracks.iter() {
            if !t.bbox.is_valid() {
                p.invalid_boxes += 1;
                continue;
            }
            let (u, v) = foot_pixel(&o.camera, &o.pose, &t.bbox, self.settings.foot_point);
            match localize_pixel(&o.camera, &o.pose, u, v, &self.settings) {
                Ok(fix) => {
                    // A coasting track's box is a prediction: its place is less sure by
                    // `coast_sigma_m` for every frame since its last match.
                    let grow = (t.frames_since_update as f64 * self.settings.coast_sigma_m).powi(2);
                    let pushed = out.targets.push(Target {
                        track_id: t.id,
                        x: fix.x,
                        y: fix.y,
                        z: fix.z,
                        cov: [fix.cov[0] + grow, fix.cov[1], fix.cov[2], fix.cov[3] + grow],
                        bbox: t.bbox,
                        track_state: t.state,
                        frames_since_update: t.frames_since_update,
                    });
                    if pushed {
                        p.targets += 1;
                    } else {
                        p.overflow += 1;
                    }
                }
                Err(Refusal::Horizon) => p.horizon += 1,
                Err(Refusal::Grazing) => p.grazing += 1,
                Err(Refusal::CameraNotAboveGround) => p.not_above_ground += 1,
                // Pixel finite (valid box), camera and pose checked above.
                Err(Refusal::InvalidInput) => p.invalid_boxes += 1,
            }
        }
        out.rejected_horizon = p.horizon;
        out.rejected_grazing = p.grazing;
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{BoxPx, CameraInfo, Origin, Pose, Stage, Track, TrackState};
    use nalgebra::Point3;

    fn tracks() -> Tracks {
        let pose = Pose {
            x: 3.0,
            y: -2.0,
            z: 20.0,
            yaw: 2.2,
            ..Default::default()
        };
        let camera = CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 75f64.to_radians());
        let mut m = Tracks {
            origin: Origin {
                drone: 1,
                seq: 42,
                capture_ns: 123,
                pose,
                camera,
                ..Default::default()
            },
            ..Default::default()
        };
        m.trace.stamp(Stage::Capture, 100);
        m.trace.stamp(Stage::TrackerSend, 200);
        // A person 8 m in front of the drone (below the centre row), one above the horizon,
        // one grazing, one inverted box.
        let world = Point3::new(3.0 + 8.0 * 2.2f64.cos(), -2.0 + 8.0 * 2.2f64.sin(), 0.0);
        let (u, v, _) = camera.project(&pose, &world).unwrap();
        let (u, v) = (u as f32, v as f32);
        let horizon_v = (camera.cy - camera.fy * 15f64.to_radians().tan()) as f32;
        for (id, b) in [
            (1, BoxPx::new(u - 10.0, v - 60.0, u + 10.0, v)),
            (2, BoxPx::new(300.0, 0.0, 320.0, 20.0)),
            (3, BoxPx::new(300.0, 0.0, 320.0, horizon_v + 4.0)),
            (4, BoxPx::new(300.0, 50.0, 280.0, 60.0)),
        ] {
            m.tracks.push(Track {
                id,
                bbox: b,
                state: TrackState::Confirmed as u32,
                ..Default::default()
            });
        }
        m
    }

    #[test]
    fn a_tracks_message_becomes_targets_with_origin_trace_and_refusals() {
        let loc = Localizer::new(1, Settings::default());
        let m = tracks();
        // Left-overs of a previous message in the loaned sample are overwritten.
        let mut out = Targets {
            rejected_horizon: 9,
            ..Default::default()
        };
        out.targets.push(Target::default());
        let p = loc.process(&m, &mut out).unwrap();
        assert_eq!(
            p,
            Processed {
                targets: 1,
                horizon: 1,
                grazing: 1,
                invalid_boxes: 1,
                ..Default::default()
            }
        );
        assert_eq!(out.origin, m.origin);
        assert_eq!(out.trace, m.trace);
        assert_eq!((out.rejected_horizon, out.rejected_grazing), (1, 1));
        assert_eq!(out.targets.len(), 1);
        let t = out.targets.as_slice()[0];
        assert_eq!(t.track_id, 1);
        assert_eq!(t.track_state, TrackState::Confirmed as u32);
        assert_eq!(t.bbox, m.tracks.as_slice()[0].bbox);
        let want = (3.0 + 8.0 * 2.2f64.cos(), -2.0 + 8.0 * 2.2f64.sin());
        // The box edge was rounded to f32: a few micrometres at 8 m.
        assert!(
            (t.x - want.0).abs() < 1e-3 && (t.y - want.1).abs() < 1e-3,
            "{t:?}"
        );
        assert!(t.cov[0] > 0.0 && t.cov[3] > 0.0);
    }

    #[test]
    fn unusable_messages_are_rejected() {
        let loc = Localizer::new(1, Settings::default());
        let mut out = Targets::default();
        let mut m = tracks();
        m.origin.drone = 2;
        assert_eq!(
            loc.process(&m, &mut out),
            Err(Rejected::WrongDrone {
                what: "tracks",
                got: 2,
                want: 1
            })
        );
        let mut m = tracks();
        m.origin.camera.fx = f64::NAN;
        assert!(matches!(
            loc.process(&m, &mut out),
            Err(Rejected::InvalidCamera { .. })
        ));
        let mut m = tracks();
        m.origin.camera.mount = 7;
        assert!(matches!(
            loc.process(&m, &mut out),
            Err(Rejected::InvalidCamera { .. })
        ));
        // A frame ingest flagged "no pose" (its pose finite, but not the drone's): refused.
        let mut m = tracks();
        m.origin.set_no_pose(true);
        assert_eq!(
            loc.process(&m, &mut out),
            Err(Rejected::NoPose {
                what: "tracks",
                drone: 1,
                seq: 42
            })
        );
        assert_eq!(
            Rejected::NoPose {
                what: "tracks",
                drone: 1,
                seq: 42
            }
            .kind(),
            "no_pose"
        );
        let mut m = tracks();
        m.origin.pose.yaw = f64::INFINITY;
        assert_eq!(
            loc.process(&m, &mut out),
            Err(Rejected::InvalidPose { what: "tracks" })
        );
        let mut m = tracks();
        // SAFETY: `FixedList` is `#[repr(C)]` with its `u32` length first.
        unsafe { *std::ptr::from_mut(&mut m.tracks).cast::<u32>() = 9999 };
        assert_eq!(
            loc.process(&m, &mut out),
            Err(Rejected::CorruptList { what: "tracks" })
        );
        let mut m = tracks();
        m.origin.pose.z = -1.0;
        let p = loc.process(&m, &mut out).unwrap();
        assert_eq!((p.targets, p.not_above_ground), (0, 3));
    }
}
