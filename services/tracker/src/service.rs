//! One drone's tracker as the service runs it, free of IPC: checks each `detections`
//! message, steps the [`Tracker`] with the frame's capture time, runs the [`Follower`] and
//! writes the `tracks` message in place. The shell in `main.rs` only receives, loans,
//! stamps the trace, sends and counts.
//!
//! Choices made here:
//! - **Frame gaps.** SORT's motion model steps one frame per call. A jump of `k` in the
//!   frame sequence number (frames dropped before they reached the tracker) is one update
//!   with a `k`-step prediction ([`Tracker::update_steps`]): the boxes are predicted where
//!   the targets are now, and the dropped frames do not count as missed observations
//!   (`max_age` and `min_hits` count received frames). `k` is capped at
//!   [`DroneTracker::max_gap_steps`] (`max_age + 1`) so a wild sequence jump costs bounded
//!   work; beyond that the tracks would have been deleted by SORT anyway.
//! - **dt.** `(capture_ns - previous capture_ns) / 1e9`. Without a previous frame, or when
//!   the capture time did not advance, `k` nominal frame periods (`fabric.rate_hz`).
//! - **Out of order.** A sequence number not above the last one is a duplicate or a late
//!   message and is rejected, unless its capture time is later than the last one: then the
//!   frame source was restarted (its numbering begins again) and the message is taken as
//!   the next frame ([`Processed::stream_restarted`]).
//! - **Bad boxes.** A non-finite or inverted box, or one outside the frame
//!   ([`checks::bbox`]), is dropped from the frame and counted (`invalid_box`,
//!   `box_outside_frame`); the frame's other detections are used (the frame still happened,
//!   so the filter steps).
//!   A corrupt list length makes the whole message untrustworthy: it is rejected.
//! - **Published tracks.** Every live track with its state: confirmed (what SORT reports),
//!   tentative, and coasting ones (`Lost`), confirmed first, then tentative, then coasting,
//!   each oldest first, so a full message keeps the most useful ones.
//! - **Following.** An operator selection (track id, 0 = back to automatic) replaces the
//!   followed track at the next frame. With [`FollowMode::First`] and no selection, the
//!   oldest confirmed track is followed, and another one is picked when the followed one is
//!   lost for good. A selected track that is lost stays lost until the operator chooses.
//!   Selections stamped before this tracker started are ignored: they name track ids of a
//!   former tracker process, which mean other objects (or nothing) in this one.
//! - **Appearance** (the `deepsort` preset). [`DroneTracker::process_with`] takes the
//!   frame's `embeddings` message (joined by [`crate::appearance::EmbeddingJoin`]);
//!   `embeddings[i]` belongs to `detections[i]` of the message, before any box is dropped.
//!   A message of another drone or frame, or a corrupt one, is not used (the frame is
//!   tracked without). Detections without an embedding are counted
//!   (`dets_no_embedding`), and the ones the motion-only fallback kept on an
//!   older track (`fallback_matches`).

pub use ipc_types::Rejected;
use ipc_types::checks;
use ipc_types::health::Counters;
use ipc_types::messages::{
    Detection, Detections, Embeddings, FollowStatus, TargetSelection, Track, TrackEmbeddings,
    TrackState, Tracks,
};

use crate::follow::{Follower, FollowerConfig};
use crate::sort::{Preset, Tracker};

/// Whom to follow when the operator selected nobody.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FollowMode {
    /// The oldest confirmed track, so guidance always has a target.
    First,
    /// Nobody.
    None,
}

impl std::str::FromStr for FollowMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "first" => Ok(FollowMode::First),
            "none" => Ok(FollowMode::None),
            _ => Err(format!("unknown follow mode {s:?} (first, none)")),
        }
    }
}

/// Settings of one drone's tracker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServiceSettings {
    pub drone: u32,
    pub preset: Preset,
    pub follow: FollowMode,
    /// Seconds between frames when capture times cannot tell (`1 / fabric.rate_hz`).
    pub nominal_dt_s: f64,
    /// Frame size for the follower's tolerance when a message's camera has none.
    pub frame_w: u32,
    pub frame_h: u32,
    /// `CLOCK_MONOTONIC` ns when this tracker started (older selections are ignored).
    pub started_ns: u64,
}

/// What one processed frame amounted to (for the health counters).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Processed {
    /// Frames missing between the previous frame and this one.
    pub gap: u64,
    /// Detections dropped for a non-finite or inverted box.
    pub invalid_boxes: usize,
    /// Detections dropped for a box outside the frame.
    pub outside_frame: usize,
    /// Live tracks that did not fit into the message.
    pub overflow: usize,
    /// The sequence numbers began again with a later capture time.
    pub stream_restarted: bool,
    /// The capture time did not advance although the sequence number did.
    pub capture_time_stuck: bool,
    /// Deep SORT: detections of the frame without an embedding.
    pub without_embedding: usize,
    /// Deep SORT: of those, matched by the motion-only fallback.
    pub fallback_matches: usize,
    /// An embeddings message given with the frame was not of this frame (not used).
    pub embeddings_mismatch: bool,
}

impl ServiceSettings {
    /// The settings of drone `drone`'s tracker in deployment `cfg`, started now.
    pub fn for_drone(
        cfg: &ipc_types::DeploymentConfig,
        drone: &ipc_types::config::DroneConfig,
        preset: Preset,
        follow: FollowMode,
    ) -> Self {
        let camera = cfg.camera_of(drone);
        Self {
            drone: drone.id,
            preset,
            follow,
            nominal_dt_s: 1.0 / cfg.fabric.rate_hz,
            frame_w: camera.width,
            frame_h: camera.height,
            started_ns: ipc_types::monotonic_ns(),
        }
    }
}

impl Processed {
    /// Adds this frame's figures to the health counters.
    pub fn count(&self, c: &mut Counters) {
        c.add_to("frames_gap", self.gap);
        c.add_to("overflow", self.overflow as u64);
        if self.without_embedding > 0 {
            c.add_to("dets_no_embedding", self.without_embedding as u64);
        }
        if self.fallback_matches > 0 {
            c.add_to("fallback_matches", self.fallback_matches as u64);
        }
        if self.embeddings_mismatch {
            c.problem(
                "embeddings_mismatch",
                "an embeddings message of another frame or drone, or corrupt: not used",
            );
        }
        if self.invalid_boxes > 0 {
            c.problem(
                "invalid_box",
                format_args!(
                    "{} non-finite or inverted boxes dropped",
                    self.invalid_boxes
                ),
            );
            c.add_to("invalid_box", self.invalid_boxes as u64 - 1);
        }
        if self.outside_frame > 0 {
            c.problem(
                "box_outside_frame",
                format_args!(
                    "{} detection boxes outside the frame dropped",
                    self.outside_frame
                ),
            );
            c.add_to("box_outside_frame", self.outside_frame as u64 - 1);
        }
        if self.stream_restarted {
            c.problem("stream_restarts", "frame numbers began again; new stream");
        }
        if self.capture_time_stuck {
            c.problem(
                "capture_time_stuck",
                "capture time did not advance; nominal frame period used",
            );
        }
    }
}

/// One drone's tracker, follower and input checks.
#[derive(Debug, Clone)]
pub struct DroneTracker {
    settings: ServiceSettings,
    tracker: Tracker,
    follower: Follower,
    /// The operator chose the followed track (no automatic choice until cleared).
    selected: bool,
    /// `(seq, capture_ns)` of the last frame used.
    last: Option<(u64, u64)>,
    /// The detections of the current frame that passed [`checks::bbox`] (kept between
    /// frames to reuse its allocation).
    kept: Vec<Detection>,
}

impl DroneTracker {
    pub fn new(settings: ServiceSettings) -> Self {
        let tracker = Tracker::from_preset(settings.preset);
        let follower = Follower::new(FollowerConfig {
            max_age: tracker.config().max_age.max(1),
            ..FollowerConfig::default()
        });
        Self {
            settings,
            tracker,
            follower,
            selected: false,
            last: None,
            kept: Vec::with_capacity(ipc_types::messages::MAX_DETECTIONS),
        }
    }

    pub fn settings(&self) -> &ServiceSettings {
        &self.settings
    }

    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    pub fn follower(&self) -> &Follower {
        &self.follower
    }

    /// Most frames one update predicts ahead.
    pub fn max_gap_steps(&self) -> u32 {
        self.tracker.config().max_age.saturating_add(1)
    }

    /// Applies an operator selection (track id 0 = clear, back to automatic).
    pub fn select(&mut self, sel: &TargetSelection) -> Result<(), Rejected> {
        checks::selection(sel, self.settings.drone)?;
        if sel.time_ns < self.settings.started_ns {
            return Err(Rejected::SelectStale {
                track_id: sel.track_id,
            });
        }
        if sel.track_id == 0 {
            self.selected = false;
            self.follower.clear();
        } else {
            self.selected = true;
            self.follower.follow(sel.track_id);
        }
        Ok(())
    }

    /// The appearance of the tracks after the last frame into `out` (origin and trace from
    /// that frame's `tracks` message `of`), for `drone/{d}/track_embeddings`; false (and `out`
    /// untouched) for a preset without appearance (all but `deepsort`).
    pub fn write_track_embeddings(&self, of: &Tracks, out: &mut TrackEmbeddings) -> bool {
        let Some(deep) = self.tracker.deep_sort() else {
            return false;
        };
        out.origin = of.origin;
        out.trace = of.trace;
        crate::appearance::track_embeddings(deep, out);
        true
    }

    /// Checks `det`, steps the tracker and the follower, and writes the `tracks` message
    /// into `out` (origin and trace copied from `det`; the caller stamps its stages).
    /// On `Err` nothing changed and `out` must not be sent.
    pub fn process(&mut self, det: &Detections, out: &mut Tracks) -> Result<Processed, Rejected> {
        self.process_with(det, None, out)
    }

    /// [`DroneTracker::process`] with the frame's appearance embeddings (used by the
    /// `deepsort` preset, ignored by the others).
    pub fn process_with(
        &mut self,
        det: &Detections,
        embeddings: Option<&Embeddings>,
        out: &mut Tracks,
    ) -> Result<Processed, Rejected> {
        let origin = &det.origin;
        checks::drone("detections", origin, self.settings.drone)?;
        checks::list("detections", det.detections.is_corrupt())?;
        let mut p = Processed::default();
        let (steps, dt_s) = match self.last {
            None => (1, self.settings.nominal_dt_s),
            Some((seq, capture)) => {
                let steps = if origin.seq > seq {
                    let k = origin.seq - seq;
                    p.gap = k - 1;
                    k.min(self.max_gap_steps() as u64) as u32
                } else if origin.capture_ns > capture {
                    p.stream_restarted = true;
                    1
                } else if origin.seq == seq {
                    return Err(Rejected::Duplicate { seq: origin.seq });
                } else {
                    return Err(Rejected::OutOfOrder {
                        seq: origin.seq,
                        last: seq,
                    });
                };
                let dt = if origin.capture_ns > capture {
                    (origin.capture_ns - capture) as f64 / 1e9
                } else {
                    p.capture_time_stuck = true;
                    steps as f64 * self.settings.nominal_dt_s
                };
                (steps, dt)
            }
        };
        self.last = Some((origin.seq, origin.capture_ns));

        let (w, h) = if origin.camera.width > 0 && origin.camera.height > 0 {
            (origin.camera.width, origin.camera.height)
        } else {
            (self.settings.frame_w, self.settings.frame_h)
        };
        let embeddings = embeddings.filter(|e| {
            let ok = e.origin.drone == origin.drone
                && e.origin.seq == origin.seq
                && e.origin.capture_ns == origin.capture_ns
                && !e.embeddings.is_corrupt();
            p.embeddings_mismatch = !ok;
            ok
        });
        self.kept.clear();
        let mut embs: Vec<Option<&[f32]>> = Vec::new();
        for (i, d) in det.detections.iter().enumerate() {
            match checks::bbox("detections", &d.bbox, w, h) {
                Ok(()) => {
                    self.kept.push(*d);
                    embs.push(embeddings.and_then(|e| e.of(i)).map(|e| &e.v[..]));
                }
                Err(Rejected::BoxOutsideFrame { .. }) => p.outside_frame += 1,
                Err(_) => p.invalid_boxes += 1,
            }
        }
        self.tracker
            .update_with_embeddings(&self.kept, &embs, steps, dt_s);
        let stats = self.tracker.deep_stats();
        p.without_embedding = stats.without_embedding;
        p.fallback_matches = stats.fallback_matches;
        let live = self.tracker.live();

        if self.settings.follow == FollowMode::First
            && !self.selected
            && matches!(
                self.follower.status(),
                FollowStatus::Idle | FollowStatus::Lost
            )
            && let Some(t) = live.iter().find(|t| is(t, TrackState::Confirmed))
        {
            self.follower.follow(t.id);
        }
        let follow = self.follower.update(live, w as f32, h as f32);

        out.origin = *origin;
        out.trace = det.trace;
        out.follow = follow;
        p.overflow += self.tracker.live_into(out);
        Ok(p)
    }
}

fn is(t: &Track, state: TrackState) -> bool {
    TrackState::from_wire(t.state) == Some(state)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::geometry::BoxPx;
    use ipc_types::messages::Detection;

    fn settings() -> ServiceSettings {
        ServiceSettings {
            drone: 1,
            preset: Preset::Paper,
            follow: FollowMode::First,
            nominal_dt_s: 0.1,
            frame_w: 640,
            frame_h: 360,
            started_ns: 1_000,
        }
    }

    /// Frame `seq` with box A walking right and box B walking left, 4 px per frame.
    fn frame(seq: u64) -> Detections {
        let mut m = Detections::default();
        m.origin.drone = 1;
        m.origin.seq = seq;
        m.origin.capture_ns = 1_000_000_000 + seq * 100_000_000;
        let k = seq as f32;
        for bbox in [
            BoxPx::new(50.0 + 4.0 * k, 50.0, 90.0 + 4.0 * k, 150.0),
            BoxPx::new(550.0 - 4.0 * k, 200.0, 590.0 - 4.0 * k, 300.0),
        ] {
            m.detections.push(Detection {
                bbox,
                score: 0.9,
                class_id: 0,
            });
        }
        m
    }

    fn ids(out: &Tracks) -> Vec<(u64, Option<TrackState>)> {
        let mut v: Vec<_> = out
            .tracks
            .iter()
            .map(|t| (t.id, TrackState::from_wire(t.state)))
            .collect();
        v.sort_by_key(|x| x.0);
        v
    }

    #[test]
    fn confirms_after_min_hits_and_follows_the_first_confirmed() {
        let mut t = DroneTracker::new(settings());
        let mut out = Tracks::default();
        for seq in 1..=7 {
            t.process(&frame(seq), &mut out).unwrap();
            assert!(
                ids(&out).iter().all(|x| x.1 == Some(TrackState::Tentative)),
                "{seq}"
            );
            assert_eq!(out.follow.status, FollowStatus::Idle as u32);
        }
        t.process(&frame(8), &mut out).unwrap();
        assert_eq!(
            ids(&out),
            vec![
                (1, Some(TrackState::Confirmed)),
                (2, Some(TrackState::Confirmed))
            ]
        );
        assert_eq!(out.follow.status, FollowStatus::Following as u32);
        assert_eq!(out.follow.followed_id, 1);
        assert_eq!(out.origin.seq, 8);
    }

    #[test]
    fn a_gap_is_a_longer_prediction_and_keeps_identities() {
        let mut t = DroneTracker::new(settings());
        let mut out = Tracks::default();
        for seq in 1..=15 {
            t.process(&frame(seq), &mut out).unwrap();
        }
        // Ten frames dropped: the boxes moved 44 px, more than their width.
        let p = t.process(&frame(26), &mut out).unwrap();
        assert_eq!(p.gap, 10);
        assert_eq!(
            ids(&out),
            vec![
                (1, Some(TrackState::Confirmed)),
                (2, Some(TrackState::Confirmed))
            ]
        );
        // Velocity is still pixels per second: 4 px per 0.1 s.
        let a = out.tracks.iter().find(|t| t.id == 1).unwrap();
        assert!((a.vx - 40.0).abs() < 4.0, "{}", a.vx);
    }

    #[test]
    fn one_step_prediction_would_lose_identities_over_that_gap() {
        // The same gap fed as if it were one frame: the library starts new tracks.
        let mut t = Tracker::from_preset(Preset::Paper);
        for seq in 1..=15 {
            t.update(frame(seq).detections.as_slice(), 0.1);
        }
        t.update(frame(26).detections.as_slice(), 1.1);
        assert!(t.live().iter().any(|x| x.id > 2));
    }

    #[test]
    fn bad_messages_are_rejected_without_changing_state() {
        let mut t = DroneTracker::new(settings());
        let mut out = Tracks::default();
        t.process(&frame(1), &mut out).unwrap();
        t.process(&frame(2), &mut out).unwrap();
        let mut other = frame(3);
        other.origin.drone = 0;
        assert_eq!(
            t.process(&other, &mut out),
            Err(Rejected::WrongDrone {
                what: "detections",
                got: 0,
                want: 1
            })
        );
        assert_eq!(
            t.process(&frame(2), &mut out),
            Err(Rejected::Duplicate { seq: 2 })
        );
        assert_eq!(
            t.process(&frame(1), &mut out),
            Err(Rejected::OutOfOrder { seq: 1, last: 2 })
        );
        let mut corrupt = frame(3);
        // SAFETY: `FixedList` is `#[repr(C)]` with its `u32` length first.
        unsafe { *std::ptr::from_mut(&mut corrupt.detections).cast::<u32>() = 9999 };
        assert!(corrupt.detections.is_corrupt());
        assert_eq!(
            t.process(&corrupt, &mut out),
            Err(Rejected::CorruptList { what: "detections" })
        );
        // The next good frame follows on without a gap.
        let mut nan = frame(3);
        nan.detections.push(Detection {
            bbox: BoxPx::new(f32::NAN, 0.0, 10.0, 10.0),
            score: 0.9,
            class_id: 0,
        });
        nan.detections.push(Detection {
            bbox: BoxPx::new(30.0, 0.0, 10.0, 10.0),
            score: 0.9,
            class_id: 0,
        });
        let p = t.process(&nan, &mut out).unwrap();
        assert_eq!(p.gap, 0);
        assert_eq!(p.invalid_boxes, 2);
        assert_eq!(out.tracks.len(), 2);
        assert!(out.tracks.iter().all(|t| t.bbox.is_valid()));
    }

    #[test]
    fn a_restarted_source_is_a_new_stream_not_a_duplicate() {
        let mut t = DroneTracker::new(settings());
        let mut out = Tracks::default();
        for seq in 1..=5 {
            t.process(&frame(seq), &mut out).unwrap();
        }
        let mut again = frame(6);
        again.origin.seq = 1;
        let p = t.process(&again, &mut out).unwrap();
        assert!(p.stream_restarted);
        assert_eq!(ids(&out).len(), 2);
    }

    #[test]
    fn selection_switches_and_clear_returns_to_automatic() {
        let mut t = DroneTracker::new(settings());
        let mut out = Tracks::default();
        for seq in 1..=9 {
            t.process(&frame(seq), &mut out).unwrap();
        }
        assert_eq!(out.follow.followed_id, 1);
        let sel = |id| TargetSelection {
            drone: 1,
            _reserved: 0,
            track_id: id,
            time_ns: 5_000,
        };
        t.select(&sel(2)).unwrap();
        t.process(&frame(10), &mut out).unwrap();
        assert_eq!(out.follow.followed_id, 2);
        assert_eq!(out.follow.status, FollowStatus::Following as u32);
        t.select(&sel(0)).unwrap();
        t.process(&frame(11), &mut out).unwrap();
        assert_eq!(out.follow.followed_id, 1);
        // Stale and foreign selections are refused.
        let mut stale = sel(2);
        stale.time_ns = 10;
        assert!(matches!(
            t.select(&stale),
            Err(Rejected::SelectStale { .. })
        ));
        let mut foreign = sel(2);
        foreign.drone = 3;
        assert!(matches!(
            t.select(&foreign),
            Err(Rejected::SelectWrongDrone { .. })
        ));
        t.process(&frame(12), &mut out).unwrap();
        assert_eq!(out.follow.followed_id, 1);
    }

    #[test]
    fn deepsort_follows_and_switches_selection_as_the_other_presets() {
        let mut t = DroneTracker::new(ServiceSettings {
            preset: Preset::DeepSort,
            ..settings()
        });
        assert_eq!(t.follower().state().status, FollowStatus::Idle as u32);
        let mut out = Tracks::default();
        let mut emb = Embeddings::default();
        for seq in 1..=6 {
            let f = frame(seq);
            emb.origin = f.origin;
            emb.detections = 2;
            emb.embeddings.clear();
            for k in 0..2 {
                let mut e = ipc_types::messages::Embedding::default();
                e.v[k] = 1.0;
                emb.embeddings.push(e);
            }
            let p = t.process_with(&f, Some(&emb), &mut out).unwrap();
            assert_eq!(p.without_embedding, 0);
            assert!(!p.embeddings_mismatch);
            // Confirmed at n_init 3, then the first confirmed track is followed.
            let want = if seq < 3 { 0 } else { 1 };
            assert_eq!(out.follow.followed_id, want, "frame {seq}");
        }
        // Each track's appearance (its embeddings' mean) goes out keyed by the frame.
        let mut app = ipc_types::messages::TrackEmbeddings::default();
        assert!(t.write_track_embeddings(&out, &mut app));
        assert_eq!(
            (app.origin, app.left_out, app.tracks.len()),
            (out.origin, 0, 2)
        );
        for (k, e) in app.tracks.iter().enumerate() {
            assert_eq!(e.track_id, k as u64 + 1);
            assert_eq!((e.q[k], e.q[1 - k]), (127, 0));
        }
        let sort = DroneTracker::new(settings());
        assert!(!sort.write_track_embeddings(&out, &mut app));
        let sel = TargetSelection {
            drone: 1,
            _reserved: 0,
            track_id: 2,
            time_ns: 5_000,
        };
        t.select(&sel).unwrap();
        // Embeddings of another frame are not used: counted, tracked by motion.
        let p = t.process_with(&frame(7), Some(&emb), &mut out).unwrap();
        assert!(p.embeddings_mismatch);
        assert_eq!(p.without_embedding, 2);
        assert_eq!(out.follow.followed_id, 2);
        assert_eq!(out.follow.status, FollowStatus::Following as u32);
    }

    #[test]
    fn follow_none_follows_nobody_until_selected() {
        let mut t = DroneTracker::new(ServiceSettings {
            follow: FollowMode::None,
            ..settings()
        });
        let mut out = Tracks::default();
        for seq in 1..=10 {
            t.process(&frame(seq), &mut out).unwrap();
        }
        assert_eq!(out.follow.status, FollowStatus::Idle as u32);
        assert_eq!(out.follow.followed_id, 0);
    }
}
