//! One drone's camera as an RTP/H.264 sender: RGB frames in at their capture time, x264enc
//! (zerolatency), rtph264pay, udpsink to `host:port`.
//!
//! # Time base
//! The RTP timestamp of a frame is its capture time on `CLOCK_MONOTONIC` at the 90 kHz video
//! clock, modulo 2^32: `rtp = floor(capture_ns * 90_000 / 1e9) mod 2^32`, with
//! `timestamp-offset=0` on the payloader and the frame's PTS set to its capture time in a
//! segment from 0 (so its running time is the capture time). A receiver on the same host
//! maps it back exactly (to 1/90 000 s) with [`capture_ns_from_rtp`]: the latest monotonic
//! time at or before the packet's arrival with that timestamp; the 32-bit clock wraps every
//! 13.25 h, far beyond any delay on loopback.
//!
//! SPS and PPS go with every key frame (`config-interval=-1`), so a receiver that starts
//! or restarts mid-stream decodes from the next key frame.

use gstreamer::prelude::*;

use crate::codec::{
    AppPipeline, CodecError, EncoderSettings, filled_buffer, rgb_caps, x264_description,
};

/// The RTP clock of H.264 video, Hz.
pub const CLOCK_RATE: u64 = 90_000;

/// The RTP payload type of the stream (dynamic, as QGroundControl's 5600 convention uses).
pub const PAYLOAD_TYPE: u32 = 96;

/// Frames queued in front of the encoder beyond which a new frame is dropped (and counted)
/// rather than queued: a sender that cannot keep up sends the newest frames late by at most
/// this many.
pub const MAX_QUEUED: u64 = 2;

/// The RTP timestamp of a frame captured at `capture_ns` (`CLOCK_MONOTONIC`).
pub fn rtp_timestamp(capture_ns: u64) -> u32 {
    ((capture_ns as u128 * CLOCK_RATE as u128 / 1_000_000_000) % (1u128 << 32)) as u32
}

/// The capture time (`CLOCK_MONOTONIC` ns, to 1/90 000 s) of a packet with RTP timestamp
/// `rtp` that arrived at `arrival_ns`: the latest time at or before the arrival whose
/// [`rtp_timestamp`] is `rtp`.
pub fn capture_ns_from_rtp(rtp: u32, arrival_ns: u64) -> u64 {
    let arrival_ticks = arrival_ns as u128 * CLOCK_RATE as u128 / 1_000_000_000;
    let wrap = 1u128 << 32;
    let base = arrival_ticks - arrival_ticks % wrap;
    let mut ticks = base + rtp as u128;
    if ticks > arrival_ticks {
        ticks = ticks.saturating_sub(wrap);
    }
    // The first nanosecond of that tick (the timestamp floors the capture time).
    (ticks * 1_000_000_000).div_ceil(CLOCK_RATE as u128) as u64
}

/// Where one drone's stream goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Destination {
    pub host: String,
    pub port: u16,
}

/// The GStreamer pipeline of one drone's sender.
pub fn sender_description(
    (w, h): (u32, u32),
    rate_hz: f64,
    s: &EncoderSettings,
    d: &Destination,
) -> String {
    format!(
        "appsrc name=src is-live=true format=time do-timestamp=false caps={} \
         ! videoconvert ! {} \
         ! rtph264pay name=pay pt={PAYLOAD_TYPE} config-interval=-1 timestamp-offset=0 mtu=1400 \
         ! udpsink name=udp host={} port={} sync=false async=false",
        rgb_caps(w, h, rate_hz),
        x264_description(s),
        d.host,
        d.port
    )
}

/// What [`RtpSender::send`] did with a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sent {
    /// Queued for the encoder.
    Queued,
    /// Dropped: [`MAX_QUEUED`] frames were still waiting for the encoder.
    EncoderBehind,
}

/// One drone's RTP/H.264 sender.
pub struct RtpSender {
    p: AppPipeline,
    size: (u32, u32),
    pub destination: Destination,
}

impl RtpSender {
    pub fn new(
        size: (u32, u32),
        rate_hz: f64,
        s: &EncoderSettings,
        destination: Destination,
    ) -> Result<Self, CodecError> {
        let desc = sender_description(size, rate_hz, s, &destination);
        Ok(Self {
            p: AppPipeline::launch(desc, false)?,
            size,
            destination,
        })
    }

    /// Sends one frame captured at `capture_ns`: `fill` writes its RGB pixels (tightly
    /// packed) straight into the buffer the encoder takes; its error is passed back and
    /// nothing is sent.
    pub fn send<E>(
        &self,
        capture_ns: u64,
        fill: impl FnOnce(&mut [u8]) -> Result<(), E>,
    ) -> Result<Result<Sent, E>, CodecError> {
        if self.p.src.current_level_buffers() >= MAX_QUEUED {
            return Ok(Ok(Sent::EncoderBehind));
        }
        let (w, h) = self.size;
        let buffer = match filled_buffer(w as usize * h as usize * 3, capture_ns, fill)? {
            Ok(b) => b,
            Err(e) => return Ok(Err(e)),
        };
        self.p.push(buffer)?;
        Ok(Ok(Sent::Queued))
    }

    /// Errors and warnings the pipeline reported since the last call.
    pub fn problems(&self) -> Vec<String> {
        self.p.pending_problems()
    }

    /// Bytes the UDP sink sent so far.
    pub fn bytes_sent(&self) -> u64 {
        self.p
            .pipeline
            .by_name("udp")
            .and_then(|u| u.property_value("bytes-served").get::<u64>().ok())
            .unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rtp_time_maps_back_to_the_capture_time_across_a_wrap() {
        for capture in [
            0u64,
            1_000_000_007,
            47_721_858_844_444, // just past a 2^32-tick wrap (47 721.858 8 s)
            123_456_789_012_345,
        ] {
            let ts = rtp_timestamp(capture);
            for delay in [0u64, 3_000_000, 2_000_000_000] {
                let back = capture_ns_from_rtp(ts, capture + delay);
                assert!(
                    back <= capture && capture - back < 11_112,
                    "capture {capture} delay {delay}: back {back}"
                );
            }
        }
        assert_eq!(rtp_timestamp(1_000_000_000), 90_000);
    }
}
