//! Joining each frame's `detections` with its `embeddings` (the embedder's companion
//! topic, keyed by the same (drone, seq)), free of IPC.
//!
//! The embedder publishes a frame's embeddings after it took the frame's detections, so
//! they come later than the detections. The `deepsort` tracker therefore holds each
//! detections message until one of these, and [`EmbeddingJoin::pop_ready`] hands it out:
//! - its embeddings came (same seq): tracked with appearance, or without when the message
//!   says the embedder left every detection out;
//! - embeddings of a *later* frame came: this frame's will not (the embedder skipped it);
//! - `wait_ns` passed since the frame's capture (no embedder running, or it is slow):
//!   without. The deadline runs from the capture, not from the detections' arrival, so a
//!   frame that came late is not held as long again; a capture time not on this host's
//!   monotonic clock (zero, or later than the arrival) falls back to the arrival;
//! - more than [`EmbeddingJoin::MAX_PENDING`] frames are held: the oldest goes without.
//!
//! A frame tracked without embeddings falls back to motion and IoU (see
//! [`crate::deepsort`]) and is counted by the caller. Frames leave in the order they came.
//!
//! The other way out, [`track_embeddings`] writes each Deep SORT track's appearance (the
//! running mean of its embeddings) into the `track_embeddings` message the global tracker
//! joins with the targets.

use std::collections::VecDeque;

use ipc_types::messages::{Detections, EMBEDDING_DIM, Embeddings, TrackEmbedding, TrackEmbeddings};

use crate::deepsort::DeepSort;

/// The appearance of `deep`'s live tracks into `out.tracks` (cleared first): confirmed ones
/// first, then the others, each in age order; a track with no embedding yet has no entry;
/// those past the message's capacity are counted in `out.left_out`. Origin and trace are
/// the caller's.
pub fn track_embeddings(deep: &DeepSort, out: &mut TrackEmbeddings) {
    out.tracks.clear();
    out.left_out = 0;
    let mut v = [0.0f32; EMBEDDING_DIM];
    for confirmed in [true, false] {
        for t in deep.tracks().iter().filter(|t| t.confirmed == confirmed) {
            if !t.mean_embedding(&mut v) {
                continue;
            }
            let Some(e) = TrackEmbedding::quantise(t.id, &v) else {
                continue;
            };
            if !out.tracks.push(e) {
                out.left_out += 1;
            }
        }
    }
}

/// Why a frame left without embeddings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Missing {
    /// Its embeddings message came and says the embedder left every detection out.
    LeftOut,
    /// A later frame's embeddings came first.
    Skipped,
    /// `wait_ns` passed since its capture (or arrival).
    Timeout,
    /// Too many frames held.
    Overflow,
}

/// The frames held for their embeddings and the embeddings not yet used.
#[derive(Debug)]
pub struct EmbeddingJoin {
    wait_ns: u64,
    /// `(received at, detections)`, oldest first.
    pending: VecDeque<(u64, Box<Detections>)>,
    /// Embeddings not yet joined, oldest first.
    embeddings: VecDeque<Box<Embeddings>>,
    /// The newest seq whose embeddings came.
    newest_embedded: Option<u64>,
}

/// One frame ready to track.
#[derive(Debug)]
pub struct Ready {
    /// When its detections were received (`CLOCK_MONOTONIC` ns).
    pub received_ns: u64,
    pub detections: Box<Detections>,
    /// Its embeddings, or why there are none.
    pub embeddings: Result<Box<Embeddings>, Missing>,
}

impl EmbeddingJoin {
    /// Frames held at most.
    pub const MAX_PENDING: usize = 8;

    pub fn new(wait_ns: u64) -> Self {
        Self {
            wait_ns,
            pending: VecDeque::new(),
            embeddings: VecDeque::new(),
            newest_embedded: None,
        }
    }

    /// Frames held now.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    pub fn push_detections(&mut self, now_ns: u64, d: &Detections) {
        self.pending.push_back((now_ns, Box::new(*d)));
    }

    pub fn push_embeddings(&mut self, e: &Embeddings) {
        let seq = e.origin.seq;
        self.newest_embedded = Some(self.newest_embedded.map_or(seq, |n| n.max(seq)));
        self.embeddings.push_back(Box::new(*e));
        while self.embeddings.len() > 2 * Self::MAX_PENDING {
            self.embeddings.pop_front();
        }
    }

    /// The oldest held frame, if it can go now.
    pub fn pop_ready(&mut self, now_ns: u64) -> Option<Ready> {
        let (received_ns, head_seq, head_capture) = {
            let (t, d) = self.pending.front()?;
            (*t, d.origin.seq, d.origin.capture_ns)
        };
        let since = match head_capture {
            c if c > 0 && c <= received_ns => c,
            _ => received_ns,
        };
        let found = self
            .embeddings
            .iter()
            .position(|e| e.origin.seq == head_seq && e.origin.capture_ns == head_capture);
        let embeddings = if let Some(i) = found {
            // Embeddings of older frames are of no use any more.
            let e = self.embeddings.remove(i)?;
            self.embeddings.retain(|x| x.origin.seq > head_seq);
            match e.detections > 0 && e.left_out >= e.detections {
                true => Err(Missing::LeftOut),
                false => Ok(e),
            }
        } else if self.newest_embedded.is_some_and(|n| n > head_seq) {
            Err(Missing::Skipped)
        } else if now_ns.saturating_sub(since) >= self.wait_ns {
            Err(Missing::Timeout)
        } else if self.pending.len() > Self::MAX_PENDING {
            Err(Missing::Overflow)
        } else {
            return None;
        };
        let (_, detections) = self.pending.pop_front()?;
        Some(Ready {
            received_ns,
            detections,
            embeddings,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(seq: u64) -> Detections {
        let mut d = Detections::default();
        d.origin.seq = seq;
        d.origin.capture_ns = 1000 + seq;
        d
    }

    fn emb(seq: u64) -> Embeddings {
        let mut e = Embeddings::default();
        e.origin.seq = seq;
        e.origin.capture_ns = 1000 + seq;
        e
    }

    #[test]
    fn a_frame_waits_for_its_embeddings() {
        let mut j = EmbeddingJoin::new(100);
        j.push_detections(0, &det(1));
        assert!(j.pop_ready(10).is_none());
        j.push_embeddings(&emb(1));
        let r = j.pop_ready(20).unwrap();
        assert_eq!(r.detections.origin.seq, 1);
        assert_eq!(r.embeddings.unwrap().origin.seq, 1);
        assert!(j.pop_ready(20).is_none());
    }

    #[test]
    fn embeddings_that_came_first_are_kept() {
        let mut j = EmbeddingJoin::new(100);
        j.push_embeddings(&emb(1));
        j.push_detections(0, &det(1));
        assert!(j.pop_ready(0).unwrap().embeddings.is_ok());
    }

    #[test]
    fn a_skipped_frame_goes_without_when_a_later_one_is_embedded() {
        let mut j = EmbeddingJoin::new(100);
        j.push_detections(0, &det(1));
        j.push_detections(1, &det(2));
        j.push_embeddings(&emb(2));
        let a = j.pop_ready(2).unwrap();
        assert_eq!(
            (a.detections.origin.seq, a.embeddings.err()),
            (1, Some(Missing::Skipped))
        );
        let b = j.pop_ready(2).unwrap();
        assert_eq!(b.detections.origin.seq, 2);
        assert!(b.embeddings.is_ok());
    }

    #[test]
    fn without_an_embedder_frames_go_after_the_wait() {
        let mut j = EmbeddingJoin::new(100);
        j.push_detections(0, &det(1));
        assert!(j.pop_ready(99).is_none());
        assert_eq!(
            j.pop_ready(100).unwrap().embeddings.err(),
            Some(Missing::Timeout)
        );
        for s in 0..=EmbeddingJoin::MAX_PENDING as u64 {
            j.push_detections(200, &det(10 + s));
        }
        assert_eq!(
            j.pop_ready(201).unwrap().embeddings.err(),
            Some(Missing::Overflow)
        );
        assert!(j.pop_ready(201).is_none());
    }

    #[test]
    fn the_wait_runs_from_the_capture_not_from_the_arrival() {
        let mut j = EmbeddingJoin::new(100);
        let mut d = det(1);
        d.origin.capture_ns = 1_000;
        // Arrived 60 after its capture: 40 left to wait, not 100.
        j.push_detections(1_060, &d);
        assert!(j.pop_ready(1_099).is_none());
        assert_eq!(
            j.pop_ready(1_100).unwrap().embeddings.err(),
            Some(Missing::Timeout)
        );
        // Arrived after its deadline already: goes at once.
        d.origin.seq = 2;
        j.push_detections(1_200, &d);
        assert_eq!(
            j.pop_ready(1_200).unwrap().embeddings.err(),
            Some(Missing::Timeout)
        );
        // A capture time from no clock of this host (later than the arrival): from the
        // arrival.
        d.origin.seq = 3;
        d.origin.capture_ns = 9_000;
        j.push_detections(2_000, &d);
        assert!(j.pop_ready(2_099).is_none());
        assert!(j.pop_ready(2_100).is_some());
    }

    #[test]
    fn a_frame_the_embedder_left_out_whole_goes_without_at_once() {
        let mut j = EmbeddingJoin::new(100);
        j.push_detections(0, &det(1));
        let mut e = emb(1);
        (e.detections, e.left_out) = (3, 3);
        j.push_embeddings(&e);
        assert_eq!(
            j.pop_ready(1).unwrap().embeddings.err(),
            Some(Missing::LeftOut)
        );
        // Some left out, not all: with the embeddings it has.
        j.push_detections(1, &det(2));
        let mut e = emb(2);
        (e.detections, e.left_out) = (3, 1);
        j.push_embeddings(&e);
        assert!(j.pop_ready(2).unwrap().embeddings.is_ok());
    }
}
