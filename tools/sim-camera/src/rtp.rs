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
//! # Sender reports
//! Every [`REPORT_INTERVAL_NS`] (and with the first frame) the sender sends an RTCP sender
//! report (SR + SDES CNAME, RFC 3550) to `host:port + 1` from the stream's SSRC: its RTP
//! timestamp is a frame's, [`rtp_timestamp`] of the capture time, and its NTP time that
//! same capture time on CLOCK_REALTIME (NTP's epoch, 1900; the monotonic capture time plus
//! this host's CLOCK_REALTIME - CLOCK_MONOTONIC). A receiver maps any frame's RTP timestamp
//! through it to the sender's wall clock, as with a real drone whose clock is on NTP, and on
//! this host back onto CLOCK_MONOTONIC exactly (to 1/90 000 s).
//!
//! SPS and PPS go with every key frame (`config-interval=-1`), so a receiver that starts
//! or restarts mid-stream decodes from the next key frame.

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use gstreamer as gst;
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

/// How often a sender report goes out, ns (RFC 3550's 5 s minimum is relaxed, as it allows
/// for a session this small, so that a receiver maps times within a second of starting).
pub const REPORT_INTERVAL_NS: u64 = 1_000_000_000;

/// Seconds from the NTP epoch (1900) to the Unix epoch (1970).
pub const NTP_UNIX_OFFSET_S: u64 = 2_208_988_800;

/// The SSRC of drone stream `index` (fixed, so that the reports name the stream's source).
pub fn ssrc(index: usize) -> u32 {
    0x534b_5700 + index as u32
}

/// CLOCK_REALTIME minus CLOCK_MONOTONIC on this host, ns (ingest's reading, the one the
/// receiver maps back with).
pub fn realtime_minus_monotonic() -> i128 {
    ingest::video::realtime_minus_monotonic().unwrap_or(0)
}

/// The 64-bit NTP timestamp (32.32 fixed point since 1900) of `capture_ns` on
/// CLOCK_MONOTONIC, given CLOCK_REALTIME - CLOCK_MONOTONIC.
pub fn ntp_timestamp(capture_ns: u64, real_minus_mono: i128) -> u64 {
    let ns = (i128::from(capture_ns) + real_minus_mono).max(0) as u128
        + u128::from(NTP_UNIX_OFFSET_S) * 1_000_000_000;
    let secs = ns / 1_000_000_000;
    let frac = ((ns % 1_000_000_000) << 32) / 1_000_000_000;
    ((secs << 32) | frac) as u64
}

/// An RTCP compound packet: a sender report (no report blocks) mapping `rtp` to `ntp`, then
/// an SDES with the stream's CNAME.
pub fn sender_report(
    ssrc: u32,
    ntp: u64,
    rtp: u32,
    packets: u32,
    octets: u32,
    cname: &str,
) -> Vec<u8> {
    let mut p = Vec::with_capacity(64);
    // SR: V=2, no padding, RC=0, PT=200, length 6 (28 bytes).
    p.extend_from_slice(&[0x80, 200, 0, 6]);
    p.extend_from_slice(&ssrc.to_be_bytes());
    p.extend_from_slice(&ntp.to_be_bytes());
    p.extend_from_slice(&rtp.to_be_bytes());
    p.extend_from_slice(&packets.to_be_bytes());
    p.extend_from_slice(&octets.to_be_bytes());
    // SDES: one chunk, CNAME item, null-terminated and padded to 32 bits.
    let name = &cname.as_bytes()[..cname.len().min(255)];
    let chunk = 4 + 2 + name.len() + 1;
    let padded = chunk.div_ceil(4) * 4;
    p.extend_from_slice(&[0x81, 202]);
    p.extend_from_slice(&((padded / 4) as u16).to_be_bytes());
    p.extend_from_slice(&ssrc.to_be_bytes());
    p.extend_from_slice(&[1, name.len() as u8]);
    p.extend_from_slice(name);
    p.resize(28 + 4 + padded, 0);
    p
}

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
    ssrc: u32,
) -> String {
    format!(
        "appsrc name=src is-live=true format=time do-timestamp=false caps={} \
         ! videoconvert ! {} \
         ! rtph264pay name=pay pt={PAYLOAD_TYPE} config-interval=-1 timestamp-offset=0 ssrc={ssrc} mtu=1400 \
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
    ssrc: u32,
    rtcp: UdpSocket,
    /// RTP packets and their payload octets sent so far (the reports' counts).
    sent: Arc<(AtomicU64, AtomicU64)>,
    last_report_ns: Option<u64>,
    pub reports: u64,
}

impl RtpSender {
    pub fn new(
        size: (u32, u32),
        rate_hz: f64,
        s: &EncoderSettings,
        destination: Destination,
        index: usize,
    ) -> Result<Self, CodecError> {
        let ssrc = ssrc(index);
        let desc = sender_description(size, rate_hz, s, &destination, ssrc);
        let to = format!("{}:{}", destination.host, u32::from(destination.port) + 1);
        let rtcp_err = |e: std::io::Error| CodecError::Rtcp {
            to: to.clone(),
            error: e.to_string(),
        };
        let rtcp = UdpSocket::bind(if destination.host.contains(':') {
            "[::]:0"
        } else {
            "0.0.0.0:0"
        })
        .map_err(rtcp_err)?;
        rtcp.connect(&to).map_err(rtcp_err)?;
        let p = AppPipeline::launch(desc.clone(), false)?;
        let sent: Arc<(AtomicU64, AtomicU64)> = Arc::default();
        let pad = p
            .pipeline
            .by_name("udp")
            .and_then(|u| u.static_pad("sink"))
            .ok_or_else(|| CodecError::Element {
                desc,
                name: "udp".into(),
            })?;
        let counts = sent.clone();
        pad.add_probe(gst::PadProbeType::BUFFER, move |_, info| {
            if let Some(b) = info.buffer() {
                counts.0.fetch_add(1, Ordering::Relaxed);
                counts
                    .1
                    .fetch_add(b.size().saturating_sub(12) as u64, Ordering::Relaxed);
            }
            gst::PadProbeReturn::Ok
        });
        Ok(Self {
            p,
            size,
            destination,
            ssrc,
            rtcp,
            sent,
            last_report_ns: None,
            reports: 0,
        })
    }

    /// Sends a sender report mapping the frame captured at `capture_ns` when
    /// [`REPORT_INTERVAL_NS`] has passed since the last (or none was sent yet).
    pub fn report(&mut self, capture_ns: u64) -> Result<bool, CodecError> {
        if self
            .last_report_ns
            .is_some_and(|t| capture_ns.saturating_sub(t) < REPORT_INTERVAL_NS)
        {
            return Ok(false);
        }
        self.last_report_ns = Some(capture_ns);
        let packet = sender_report(
            self.ssrc,
            ntp_timestamp(capture_ns, realtime_minus_monotonic()),
            rtp_timestamp(capture_ns),
            self.sent.0.load(Ordering::Relaxed) as u32,
            self.sent.1.load(Ordering::Relaxed) as u32,
            &format!("skyweave-sim-camera-{}", self.ssrc & 0xff),
        );
        match self.rtcp.send(&packet) {
            Ok(_) => {
                self.reports += 1;
                Ok(true)
            }
            // Nobody listening yet on loopback (ICMP port unreachable): not a fault.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(false),
            Err(e) => Err(CodecError::Rtcp {
                to: format!(
                    "{}:{}",
                    self.destination.host,
                    u32::from(self.destination.port) + 1
                ),
                error: e.to_string(),
            }),
        }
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

    #[test]
    fn sender_reports_map_the_rtp_time_to_the_capture_on_the_wall_clock() {
        // Monotonic 10.5 s, realtime 1 000 s ahead: NTP 70 years + 1 010.5 s.
        let ntp = ntp_timestamp(10_500_000_000, 1_000_000_000_000);
        assert_eq!(ntp >> 32, NTP_UNIX_OFFSET_S + 1010);
        assert_eq!(ntp & 0xffff_ffff, 1 << 31, "half a second");
        let p = sender_report(ssrc(2), ntp, rtp_timestamp(10_500_000_000), 7, 900, "cam");
        assert_eq!(p.len() % 4, 0);
        assert_eq!(&p[..2], &[0x80, 200]);
        assert_eq!(
            u16::from_be_bytes([p[2], p[3]]),
            6,
            "SR length in words - 1"
        );
        assert_eq!(u32::from_be_bytes(p[4..8].try_into().unwrap()), ssrc(2));
        assert_eq!(u64::from_be_bytes(p[8..16].try_into().unwrap()), ntp);
        assert_eq!(u32::from_be_bytes(p[16..20].try_into().unwrap()), 945_000);
        assert_eq!(u32::from_be_bytes(p[20..24].try_into().unwrap()), 7);
        assert_eq!(u32::from_be_bytes(p[24..28].try_into().unwrap()), 900);
        // SDES: its length field covers the chunk (SSRC, CNAME item, null, padding).
        assert_eq!(&p[28..30], &[0x81, 202]);
        let words = usize::from(u16::from_be_bytes([p[30], p[31]]));
        assert_eq!(p.len(), 32 + 4 * words);
        assert_eq!(&p[36..41], &[1, 3, b'c', b'a', b'm']);
        assert_eq!(p[41], 0, "the item list ends with a null");
    }
}
