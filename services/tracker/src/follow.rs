//! The paper's target re-acquisition (Daramouskas et al. 2023, sec. 3.3): "while tracking,
//! we save the image coordinates of the bounding box, and if it is lost, we use the
//! closest() method, which will try to identify and follow the track that is closest to
//! the lost one and no more than 10 percent off on each axis. If the original track and a
//! track similar to it are not found for the maximum-age frames, we consider the track
//! lost. If closest() located a track and did not miss it for max-age frames, we switch to
//! that track at the conclusion of max-age frames and consider it an identity switch."
//!
//! Rules as built here, per [`Follower::update`] (one call after each tracker step, with
//! the tracker's live tracks, [`crate::Tracker::live`]):
//! - A track is *seen* when it was matched this frame (`frames_since_update == 0`). The
//!   followed track is seen again the frame it is re-matched after an occlusion, before
//!   SORT's reporting rule would show it again (`min_hits` matches later).
//! - When the followed track is seen: the status is `Following`, its box is saved, and any
//!   candidate is forgotten (re-acquired by the original track, no switch).
//! - Otherwise `frames_missing` grows by one and the status is `Reacquiring`. Without a
//!   candidate, `closest()` looks among the seen tracks for the one whose box centre is
//!   nearest the saved box's centre and within the tolerance (see [`within_tolerance`]).
//!   A candidate is kept while it is seen in every update (the tracker's identity carries
//!   it, even if it walks out of the tolerance window); one update without it drops it and
//!   `closest()` searches again, its count starting over ("did not miss it").
//! - When a candidate has been seen in `max_age` consecutive updates while the original
//!   stayed missing, the follower switches to it (`switches += 1`, status `Following`).
//!   Since the candidate can only be counted while the original is missing, this happens
//!   at the earliest at the conclusion of `max_age` missing frames.
//! - When `frames_missing >= max_age` and there is no candidate, the status is `Lost`
//!   (terminal until [`Follower::follow`] or [`Follower::clear`]). A candidate still being
//!   counted at that moment keeps the follower in `Reacquiring` until it either completes
//!   its `max_age` frames (switch) or is missed (lost).

use ipc_types::geometry::BoxPx;
use ipc_types::messages::{FollowState, FollowStatus, Track};

/// Re-acquisition parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerConfig {
    /// The paper's max-age: frames to wait for the original before giving up or switching.
    pub max_age: u32,
    /// "No more than 10 percent off on each axis": fraction of the frame width (x) and
    /// height (y) the candidate's box centre may be from the saved box centre.
    pub tolerance: f32,
}

impl Default for FollowerConfig {
    /// The paper's values: max_age 60, 10 percent.
    fn default() -> Self {
        Self {
            max_age: 60,
            tolerance: 0.1,
        }
    }
}

/// "No more than 10 percent off on each axis", made precise: the box centres differ by at
/// most `tolerance * frame_w` in x and `tolerance * frame_h` in y.
///
/// Why the frame and not the box size: the paper saves "the image coordinates of the
/// bounding box" and speaks of the axes, i.e. image axes; guidance keeps the followed
/// target near the image centre, so a frame-relative window is the same size wherever the
/// target is, while a box-relative one (10 % of a 20 px wide far-away person is 2 px)
/// would make re-acquisition of small targets practically impossible after a few frames of
/// occlusion. A neighbour that is 10 % of the frame away is, at the paper's moderate
/// densities, rarely mistaken for the target.
pub fn within_tolerance(a: &BoxPx, b: &BoxPx, frame_w: f32, frame_h: f32, tolerance: f32) -> bool {
    let (ax, ay) = a.centre();
    let (bx, by) = b.centre();
    (ax - bx).abs() <= tolerance * frame_w && (ay - by).abs() <= tolerance * frame_h
}

/// Follows one track through occlusions, per the paper's closest() rule.
#[derive(Debug, Clone)]
pub struct Follower {
    config: FollowerConfig,
    status: FollowStatus,
    followed: u64,
    candidate: u64,
    candidate_frames: u32,
    frames_missing: u32,
    last_box: Option<BoxPx>,
    switches: u32,
}

impl Follower {
    pub fn new(config: FollowerConfig) -> Self {
        Self {
            config,
            status: FollowStatus::Idle,
            followed: 0,
            candidate: 0,
            candidate_frames: 0,
            frames_missing: 0,
            last_box: None,
            switches: 0,
        }
    }

    /// Start following track `id` (0 = [`Follower::clear`]). Its box is saved at the next
    /// update where it is seen; the switch count is kept.
    pub fn follow(&mut self, id: u64) {
        if id == 0 {
            self.clear();
            return;
        }
        self.status = FollowStatus::Following;
        self.followed = id;
        self.candidate = 0;
        self.candidate_frames = 0;
        self.frames_missing = 0;
        self.last_box = None;
    }

    /// Follow nothing.
    pub fn clear(&mut self) {
        self.status = FollowStatus::Idle;
        self.followed = 0;
        self.candidate = 0;
        self.candidate_frames = 0;
        self.frames_missing = 0;
        self.last_box = None;
    }

    pub fn status(&self) -> FollowStatus {
        self.status
    }

    /// The followed track id, 0 when idle.
    pub fn followed_id(&self) -> u64 {
        self.followed
    }

    /// One step after the tracker's update, with the tracks it reported and the frame size
    /// in pixels. Returns the state for the `tracks` message.
    pub fn update(&mut self, tracks: &[Track], frame_w: f32, frame_h: f32) -> FollowState {
        let seen = |id: u64| {
            tracks
                .iter()
                .find(|t| t.id == id && t.frames_since_update == 0)
        };
        match self.status {
            FollowStatus::Idle | FollowStatus::Lost => {}
            FollowStatus::Following | FollowStatus::Reacquiring => {
                if let Some(t) = seen(self.followed) {
                    self.status = FollowStatus::Following;
                    self.frames_missing = 0;
                    self.last_box = Some(t.bbox);
                    self.candidate = 0;
                    self.candidate_frames = 0;
                } else {
                    self.status = FollowStatus::Reacquiring;
                    self.frames_missing = self.frames_missing.saturating_add(1);
                    self.step_candidate(tracks, frame_w, frame_h, &seen);
                    if self.candidate != 0 && self.candidate_frames >= self.config.max_age {
                        self.followed = self.candidate;
                        self.switches += 1;
                        self.status = FollowStatus::Following;
                        self.frames_missing = 0;
                        self.last_box = seen(self.candidate).map(|t| t.bbox).or(self.last_box);
                        self.candidate = 0;
                        self.candidate_frames = 0;
                    } else if self.candidate == 0 && self.frames_missing >= self.config.max_age {
                        self.status = FollowStatus::Lost;
                    }
                }
            }
        }
        self.state()
    }

    fn step_candidate<'a>(
        &mut self,
        tracks: &'a [Track],
        frame_w: f32,
        frame_h: f32,
        seen: &dyn Fn(u64) -> Option<&'a Track>,
    ) {
        if self.candidate != 0 {
            if seen(self.candidate).is_some() {
                self.candidate_frames += 1;
                return;
            }
            self.candidate = 0;
            self.candidate_frames = 0;
        }
        let Some(last) = self.last_box else {
            return;
        };
        if let Some(t) = closest(
            tracks,
            &last,
            self.followed,
            frame_w,
            frame_h,
            self.config.tolerance,
        ) {
            self.candidate = t.id;
            self.candidate_frames = 1;
        }
    }

    /// The state as the `tracks` message carries it.
    pub fn state(&self) -> FollowState {
        FollowState {
            status: self.status as u32,
            frames_missing: self.frames_missing,
            followed_id: self.followed,
            candidate_id: self.candidate,
            last_box: self.last_box.unwrap_or_default(),
            switches: self.switches,
            _reserved: 0,
        }
    }
}

/// The paper's closest(): among tracks seen this frame other than `exclude`, the one whose
/// box centre is nearest `last` (Euclidean, in frame-normalised units) and within the
/// tolerance on each axis. Ties go to the lower id.
pub fn closest<'a>(
    tracks: &'a [Track],
    last: &BoxPx,
    exclude: u64,
    frame_w: f32,
    frame_h: f32,
    tolerance: f32,
) -> Option<&'a Track> {
    let (lx, ly) = last.centre();
    let w = frame_w.max(1.0);
    let h = frame_h.max(1.0);
    tracks
        .iter()
        .filter(|t| t.id != exclude && t.frames_since_update == 0)
        .filter(|t| within_tolerance(&t.bbox, last, frame_w, frame_h, tolerance))
        .map(|t| {
            let (cx, cy) = t.bbox.centre();
            let d = ((cx - lx) / w).powi(2) + ((cy - ly) / h).powi(2);
            (d, t)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.id.cmp(&b.1.id)))
        .map(|(_, t)| t)
}
