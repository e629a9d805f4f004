//! The `video` source: one GStreamer pipeline per drone (RTP/H.264 on UDP, RTSP, a file, or a
//! pipeline string), decoded and scaled to the camera's size into an appsink, converted to RGB
//! in the loaned frame; its frames with
//! their capture times, and the streams' faults (loss, reconnection with back-off, errors, the
//! end of a file). No IPC here: the binary publishes the frames, and passes a waker that the
//! pipelines call from their own threads when a frame or a bus message is there.
//!
//! Decoding: the H.264 decoder is chosen once by rank among the hardware ones and
//! `avdec_h264`, each tried before it is used. Scaling to the camera size happens in the
//! pipeline, in the decoder's own YUV (`videoconvert ! videoscale !
//! video/x-raw,format={I420,NV12,Y42B,Y444}`: H.264's 8-bit 4:2:0, a hardware decoder's NV12,
//! High 4:2:2 / 4:4:4). videoconvert is a passthrough for those (the decoder's buffer goes on
//! untouched) and converts only what they are not (10-bit High 4:4:4, as videotestsrc into
//! x264enc makes, or a pipeline string's raw video) into one of them; ingest then converts the appsink's mapped buffer (planes and strides from its
//! video meta, or the caps) straight into the loaned frame's RGB with `yuvutils-rs`, by the
//! matrix and range the caps' colorimetry states: the one pass over the frame.
//!
//! Time: with `time = "rtp"`, once the sender's RTCP sender reports arrive (a `udp://`
//! stream's `rtcp_port`, an RTSP session's RTCP), a frame's capture time is the sender's
//! clock at its RTP timestamp: the jitter buffer maps RTP to the report's NTP time
//! (`add-reference-timestamp-meta`, a `timestamp/x-ntp` meta on each buffer), taken as
//! CLOCK_REALTIME (NTP's epoch, 1900) and moved onto CLOCK_MONOTONIC by this host's offset
//! between the two (`dN_time_rtcp=1`). Until a report comes, or with none,
//! it is its buffer time in the pipeline (`dN_time_rtp=1`),
//! `base_time + running_time(PTS)`, on GStreamer's system clock set to CLOCK_MONOTONIC. For
//! RTP the jitter buffer derives PTS from the RTP timestamps (skew-corrected against arrival;
//! an RTSP session's RTCP sender reports go through rtspsrc's rtpbin); for a file, from the
//! file's frame times as it plays in real time. With `time = "arrival"`, or when a buffer has
//! no usable time, it is the time the frame reached the appsink minus `arrival_offset_ms`.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use gstreamer as gst;
use gstreamer::prelude::*;
use gstreamer_app as gst_app;
use gstreamer_video as gst_video;
use ipc_types::health::Counters;
use yuvutils_rs::{
    YuvBiPlanarImage, YuvConversionMode, YuvPlanarImage, YuvRange, YuvStandardMatrix,
};

use crate::settings::{RtspTransport, VideoStream, VideoTime};

/// Seconds from the NTP epoch (1900) to the Unix epoch (1970).
pub const NTP_UNIX_OFFSET_S: u64 = 2_208_988_800;

/// Where a frame's capture time came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeSource {
    /// The sender's clock, through its RTCP sender reports.
    Rtcp,
    /// The jitter buffer's (or a file's) stream time on this pipeline's clock.
    Rtp,
    /// Arrival minus `arrival_offset_ms`.
    Arrival,
}

/// CLOCK_REALTIME minus CLOCK_MONOTONIC on this host now, ns: the realtime read between
/// two monotonic reads, against their midpoint, the tightest of three tries (a thread
/// preempted between the reads would skew a single one).
pub fn realtime_minus_monotonic() -> Option<i128> {
    (0..3)
        .filter_map(|_| {
            let a = ipc_types::monotonic_ns();
            let real = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .ok()?
                .as_nanos();
            let b = ipc_types::monotonic_ns();
            Some((b - a, real as i128 - i128::from(a + (b - a) / 2)))
        })
        .min_by_key(|&(spread, _)| spread)
        .map(|(_, off)| off)
}

/// The CLOCK_MONOTONIC time of an NTP time (ns since 1900, CLOCK_REALTIME's clock), given
/// CLOCK_REALTIME - CLOCK_MONOTONIC.
pub fn monotonic_from_ntp(ntp_ns: u64, real_minus_mono: i128) -> Option<u64> {
    let unix = i128::from(ntp_ns) - i128::from(NTP_UNIX_OFFSET_S) * 1_000_000_000;
    u64::try_from(unix - real_minus_mono).ok()
}

/// The RTCP port of a `udp://` stream: `rtcp_port`, unset = the RTP port + 1, 0 = none.
pub fn rtcp_port(s: &VideoStream, rtp: u16) -> Option<u16> {
    match s.rtcp_port {
        Some(0) => None,
        Some(p) => Some(p),
        None => rtp.checked_add(1),
    }
}

/// H.264 decoders tried, hardware first; the order among those present is by rank.
pub const DECODERS: [&str; 5] = [
    "vah264dec",
    "vaapih264dec",
    "nvh264dec",
    "v4l2h264dec",
    "avdec_h264",
];

/// First wait before a stream is built again, ms; doubled up to [`BACKOFF_MAX_MS`].
pub const BACKOFF_START_MS: u64 = 250;
pub const BACKOFF_MAX_MS: u64 = 5000;
/// A buffer time further than this from now is not believed (a sender's clock, a bad
/// timestamp): the frame takes its arrival time instead (`capture_time_fallback`).
const PLAUSIBLE_NS: u64 = 10_000_000_000;

#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("GStreamer: {0}")]
    Init(String),
    #[error("no H.264 decoder ({}): install gstreamer1.0-libav", DECODERS.join(", "))]
    NoDecoder,
    #[error("drone {drone}: {uri:?}: {detail}")]
    Stream {
        drone: u32,
        uri: String,
        detail: String,
    },
    #[error("frame of {got_w}x{got_h} (stride {stride}) does not fit the {w}x{h} camera")]
    FrameSize {
        got_w: u32,
        got_h: u32,
        stride: usize,
        w: u32,
        h: u32,
    },
    #[error("frame buffer: {0}")]
    Buffer(String),
}

/// Starts GStreamer and sets its system clock to CLOCK_MONOTONIC (the fabric's clock).
pub fn init() -> Result<(), VideoError> {
    gst::init().map_err(|e| VideoError::Init(e.to_string()))?;
    let clock = gst::SystemClock::obtain();
    clock.set_property("clock-type", gst::ClockType::Monotonic);
    Ok(())
}

/// The H.264 decoder to use: among [`DECODERS`] present, the highest rank that opens
/// (a hardware decoder without its device fails to reach READY and is passed over).
pub fn pick_decoder() -> Result<&'static str, VideoError> {
    let mut present: Vec<(gst::Rank, &'static str)> = DECODERS
        .iter()
        .filter_map(|&n| gst::ElementFactory::find(n).map(|f| (f.rank(), n)))
        .collect();
    // Highest rank first; the list's order (hardware first) among equals.
    present.sort_by_key(|&(rank, _)| std::cmp::Reverse(rank));
    for (_, name) in present {
        let Ok(e) = gst::ElementFactory::make(name).build() else {
            continue;
        };
        let ok = e.set_state(gst::State::Ready).is_ok();
        let _ = e.set_state(gst::State::Null);
        if ok {
            return Ok(name);
        }
        tracing::info!("H.264 decoder {name} present but does not open; trying the next");
    }
    Err(VideoError::NoDecoder)
}

/// What a stream's `uri` names.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// RTP H.264 arriving on this UDP address.
    Udp(SocketAddr),
    Rtsp(String),
    File(std::path::PathBuf),
    /// The `pipeline =` escape hatch.
    Pipeline(String),
}

impl Source {
    pub fn of(s: &VideoStream) -> Result<Self, String> {
        if let Some(p) = &s.pipeline {
            return Ok(Source::Pipeline(p.clone()));
        }
        let uri = s.uri.trim();
        if let Some(addr) = uri.strip_prefix("udp://") {
            let addr = addr.trim_end_matches('/');
            return addr
                .parse()
                .map(Source::Udp)
                .map_err(|e| format!("not udp://HOST:PORT with a numeric host ({e})"));
        }
        if uri.starts_with("rtsp://") || uri.starts_with("rtsps://") {
            return Ok(Source::Rtsp(uri.to_string()));
        }
        if let Some((scheme, _)) = uri.split_once("://")
            && scheme != "file"
        {
            return Err(format!(
                "unknown scheme {scheme}:// (udp://, rtsp://, a file, or pipeline =)"
            ));
        }
        Ok(Source::File(uri.trim_start_matches("file://").into()))
    }

    pub fn is_file(&self) -> bool {
        matches!(self, Source::File(_))
    }
}

/// Quotes a value for a gst-launch description.
fn quoted(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// The gst-launch description of a stream: its source up to encoded H.264, `decoder`, then
/// scaling to `w` x `h` in the decoder's 8-bit YUV (I420, NV12, Y42B, Y444) into the appsink
/// `sink`.
pub fn describe(s: &VideoStream, source: &Source, decoder: &str, (w, h): (u32, u32)) -> String {
    let tail = format!(
        "videoconvert ! videoscale ! \
         video/x-raw,format=(string){{I420,NV12,Y42B,Y444}},width={w},height={h} ! \
         appsink name=sink"
    );
    let decode = format!("h264parse ! {decoder} name=decoder ! {tail}");
    match source {
        Source::Udp(addr) => {
            // The sender's reports into the jitter buffer, which then stamps each buffer
            // with the NTP time of its RTP timestamp.
            let rtcp = rtcp_port(s, addr.port()).map_or(String::new(), |p| {
                format!(
                    " udpsrc name=rtcp address={} port={p} caps=application/x-rtcp ! jb.sink_rtcp",
                    addr.ip()
                )
            });
            format!(
                "udpsrc name=src address={} port={} caps=\"application/x-rtp,media=video,\
                 encoding-name=H264,payload={},clock-rate={}\" ! rtpjitterbuffer name=jb \
                 latency=50 add-reference-timestamp-meta=true ! rtph264depay ! {decode}{rtcp}",
                addr.ip(),
                addr.port(),
                s.payload_type,
                s.clock_rate
            )
        }
        Source::Rtsp(uri) => format!(
            "rtspsrc name=src location={} latency=50 protocols={} \
             add-reference-timestamp-meta=true ! rtph264depay ! {decode}",
            quoted(uri),
            match s.rtsp_transport {
                RtspTransport::Tcp => "tcp",
                RtspTransport::Udp => "udp",
            }
        ),
        Source::File(path) => {
            let ext = path
                .extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase);
            let loc = quoted(&path.to_string_lossy());
            match ext.as_deref() {
                Some("mp4" | "mov" | "m4v" | "3gp") => {
                    format!("filesrc location={loc} ! qtdemux name=demux demux.video_0 ! {decode}")
                }
                Some("mkv" | "webm") => format!(
                    "filesrc location={loc} ! matroskademux name=demux demux.video_0 ! {decode}"
                ),
                _ => format!("filesrc location={loc} ! {decode}"),
            }
        }
        // Anything decodable: decodebin picks the decoder.
        Source::Pipeline(p) => format!("{p} ! decodebin name=decoder ! {tail}"),
    }
}

/// Where a stream is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Built and playing, no frame yet since `since`.
    Starting { since: u64 },
    /// Frames are coming.
    Running,
    /// Torn down after a fault; built again at `until`.
    Waiting { until: u64 },
    /// A file's end (or a file that cannot be read): nothing more comes.
    Ended,
}

/// Counted from the pipeline's own threads.
#[derive(Debug, Default)]
struct Shared {
    rtp_invalid: AtomicU64,
}

/// Calls the binary's waker (from GStreamer's threads).
pub type Waker = Arc<dyn Fn() + Send + Sync>;

/// A decoded frame from a stream's appsink, with its capture time.
pub struct Decoded {
    sample: gst::Sample,
    pub capture_ns: u64,
    /// Where `capture_ns` came from.
    pub time: TimeSource,
}

impl Decoded {
    /// Converts the decoded YUV (I420, NV12, Y42B or Y444) into `px` (RGB, tightly packed `w * 3` bytes a
    /// row), straight from the appsink's mapped buffer into the shared-memory frame: the one
    /// pass over the frame, the colour conversion.
    pub fn write_into(&self, px: &mut [u8], (w, h): (u32, u32)) -> Result<(), VideoError> {
        let caps = self
            .sample
            .caps()
            .ok_or_else(|| VideoError::Buffer("sample without caps".into()))?;
        let info = gst_video::VideoInfo::from_caps(caps)
            .map_err(|e| VideoError::Buffer(format!("caps {caps}: {e}")))?;
        let buffer = self
            .sample
            .buffer()
            .ok_or_else(|| VideoError::Buffer("sample without a buffer".into()))?;
        // The planes' layout: the buffer's video meta where the decoder set one, else the caps'.
        let (offsets, strides): (Vec<usize>, Vec<i32>) = match buffer.meta::<gst_video::VideoMeta>()
        {
            Some(m) => (m.offset().to_vec(), m.stride().to_vec()),
            None => (info.offset().to_vec(), info.stride().to_vec()),
        };
        let map = buffer
            .map_readable()
            .map_err(|e| VideoError::Buffer(e.to_string()))?;
        let yuv = Yuv {
            format: info.format(),
            size: (info.width(), info.height()),
            offsets: &offsets,
            strides: &strides,
            colorimetry: info.colorimetry(),
        };
        yuv.to_rgb(map.as_slice(), px, (w, h))
    }
}

/// A decoded YUV frame's layout in a mapped buffer: its format, size, planes and colorimetry.
struct Yuv<'a> {
    format: gst_video::VideoFormat,
    size: (u32, u32),
    offsets: &'a [usize],
    strides: &'a [i32],
    colorimetry: gst_video::VideoColorimetry,
}

impl Yuv<'_> {
    /// Converts `data` into `px` (RGB, `w * 3` bytes a row) by the colorimetry's matrix and
    /// range, after checking the size and that every plane lies inside `data`.
    fn to_rgb(&self, data: &[u8], px: &mut [u8], (w, h): (u32, u32)) -> Result<(), VideoError> {
        use gst_video::VideoFormat;
        // Planes, and the chroma's width and height.
        let (planes, (cw, ch)) = match self.format {
            VideoFormat::I420 => (3, (w.div_ceil(2), h.div_ceil(2))),
            VideoFormat::Nv12 => (2, (w.div_ceil(2), h.div_ceil(2))),
            VideoFormat::Y42b => (3, (w.div_ceil(2), h)),
            VideoFormat::Y444 => (3, (w, h)),
            f => {
                return Err(VideoError::Buffer(format!(
                    "format {f:?}: only I420, NV12, Y42B and Y444 are converted"
                )));
            }
        };
        let (cw, ch) = (cw as usize, ch as usize);
        let stride = |i: usize| {
            self.strides
                .get(i)
                .and_then(|&s| usize::try_from(s).ok())
                .unwrap_or(0)
        };
        let row = w as usize * 3;
        // Bytes a row of each plane needs: luma, then chroma (planar: U, V; NV12: UV pairs).
        let need_row = |i: usize| match (i, planes) {
            (0, _) => w as usize,
            (_, 2) => 2 * cw,
            _ => cw,
        };
        if self.size != (w, h)
            || self.offsets.len() < planes
            || (0..planes).any(|i| stride(i) < need_row(i))
            || px.len() < row * h as usize
        {
            return Err(VideoError::FrameSize {
                got_w: self.size.0,
                got_h: self.size.1,
                stride: stride(0),
                w,
                h,
            });
        }
        let plane = |i: usize| -> Result<&[u8], VideoError> {
            let rows = if i == 0 { h as usize } else { ch };
            // Whole rows, the last one's padding too: yuvutils-rs walks a plane by whole
            // strides and would leave out a last row short of one (GStreamer's frame sizes
            // always include it).
            let need = self.offsets[i] + stride(i) * rows;
            data.get(self.offsets[i]..need).ok_or_else(|| {
                VideoError::Buffer(format!(
                    "{} bytes, {need} needed for plane {i} of {w}x{h}",
                    data.len()
                ))
            })
        };
        let range = match self.colorimetry.range() {
            gst_video::VideoColorRange::Range0_255 => YuvRange::Full,
            _ => YuvRange::Limited,
        };
        let matrix = match self.colorimetry.matrix() {
            gst_video::VideoColorMatrix::Bt709 => YuvStandardMatrix::Bt709,
            gst_video::VideoColorMatrix::Bt2020 => YuvStandardMatrix::Bt2020,
            gst_video::VideoColorMatrix::Smpte240m => YuvStandardMatrix::Smpte240,
            gst_video::VideoColorMatrix::Bt601 => YuvStandardMatrix::Bt601,
            // Unstated: GStreamer's default, BT.601 up to SD, BT.709 above.
            _ if h > 576 => YuvStandardMatrix::Bt709,
            _ => YuvStandardMatrix::Bt601,
        };
        let out = &mut px[..row * h as usize];
        let res = if planes == 3 {
            let img = YuvPlanarImage {
                y_plane: plane(0)?,
                y_stride: stride(0) as u32,
                u_plane: plane(1)?,
                u_stride: stride(1) as u32,
                v_plane: plane(2)?,
                v_stride: stride(2) as u32,
                width: w,
                height: h,
            };
            let convert = match self.format {
                VideoFormat::Y444 => yuvutils_rs::yuv444_to_rgb,
                VideoFormat::Y42b => yuvutils_rs::yuv422_to_rgb,
                _ => yuvutils_rs::yuv420_to_rgb,
            };
            convert(&img, out, row as u32, range, matrix)
        } else {
            let img = YuvBiPlanarImage {
                y_plane: plane(0)?,
                y_stride: stride(0) as u32,
                uv_plane: plane(1)?,
                uv_stride: stride(1) as u32,
                width: w,
                height: h,
            };
            yuvutils_rs::yuv_nv12_to_rgb(
                &img,
                out,
                row as u32,
                range,
                matrix,
                YuvConversionMode::default(),
            )
        };
        res.map_err(|e| VideoError::Buffer(format!("{:?} {w}x{h} to RGB: {e}", self.format)))
    }
}

/// One drone's stream.
pub struct Stream {
    pub cfg: VideoStream,
    pub source: Result<Source, String>,
    pub size: (u32, u32),
    pub decoder: &'static str,
    pub state: State,
    pipeline: Option<(gst::Pipeline, gst_app::AppSink)>,
    shared: Arc<Shared>,
    rtp_invalid_seen: u64,
    last_frame_ns: u64,
    /// When the stream was lost (its last frame), until the next frame comes.
    lost_at: Option<u64>,
    backoff_ms: u64,
    /// A file's end came on the bus; its last frames may still be in the appsink.
    ending: bool,
    /// The last error logged (a repeat while backing off is only counted).
    last_error: Option<String>,
    /// How far this pipeline's stream times run after arrival at most (see `capture`), ns.
    ahead_ns: u64,
    pub frames: u64,
    /// Per-drone counters, named once: frames, up, and the decoder and time source.
    names: StreamNames,
}

struct StreamNames {
    frames: &'static str,
    up: &'static str,
    time_rtp: &'static str,
    time_rtcp: &'static str,
    /// The time source health states now.
    time_now: Option<TimeSource>,
}

/// A name made once per stream for the process's life (a few per drone).
fn leak(s: String) -> &'static str {
    Box::leak(s.into_boxed_str())
}

impl Stream {
    pub fn uri(&self) -> &str {
        self.cfg.pipeline.as_deref().unwrap_or(&self.cfg.uri)
    }

    fn fault(&self, what: impl std::fmt::Display) -> VideoError {
        VideoError::Stream {
            drone: self.cfg.drone,
            uri: self.uri().to_string(),
            detail: what.to_string(),
        }
    }

    /// Builds and plays the pipeline; a failure is counted (`stream_open_failed`), logged
    /// naming the drone and URI, and retried after the back-off unless the stream can never
    /// work (a URI that is not one, a pipeline string that does not parse).
    fn start(&mut self, now: u64, wake: &Waker, c: &mut Counters) {
        let source = match &self.source {
            Ok(s) => s.clone(),
            Err(e) => {
                let e = self.fault(e);
                tracing::error!("{e}: this stream is not started");
                c.add_to("stream_open_failed", 1);
                self.state = State::Ended;
                return;
            }
        };
        if let Source::File(p) = &source
            && !Path::new(p).is_file()
        {
            let e = self.fault("no such file");
            tracing::error!("{e}");
            c.add_to("stream_open_failed", 1);
            self.state = State::Ended;
            return;
        }
        let desc = describe(&self.cfg, &source, self.decoder, self.size);
        tracing::debug!(drone = self.cfg.drone, "pipeline: {desc}");
        match self.build(&desc, &source, wake) {
            Ok(p) => {
                if let Err(e) = p.0.set_state(gst::State::Playing) {
                    let e = self.fault(format!("cannot play: {e}"));
                    tracing::error!("{e}");
                    let _ = p.0.set_state(gst::State::Null);
                    c.add_to("stream_open_failed", 1);
                    self.wait(now, c);
                    return;
                }
                self.pipeline = Some(p);
                self.ending = false;
                self.ahead_ns = 0;
                self.state = State::Starting { since: now };
            }
            Err(e) => {
                tracing::error!("{e}: this stream is not started");
                c.add_to("stream_open_failed", 1);
                self.state = State::Ended;
            }
        }
    }

    fn build(
        &self,
        desc: &str,
        source: &Source,
        wake: &Waker,
    ) -> Result<(gst::Pipeline, gst_app::AppSink), VideoError> {
        let element = gst::parse::launch(desc).map_err(|e| self.fault(e))?;
        let pipeline = element
            .downcast::<gst::Pipeline>()
            .map_err(|_| self.fault("not a pipeline"))?;
        pipeline.use_clock(Some(&gst::SystemClock::obtain()));
        let sink = pipeline
            .by_name("sink")
            .and_then(|e| e.downcast::<gst_app::AppSink>().ok())
            .ok_or_else(|| self.fault("no appsink"))?;
        let file = source.is_file();
        // A file is read at its own pace, losing nothing; live streams keep the newest.
        sink.set_sync(file);
        sink.set_max_buffers(if file { 4 } else { 2 });
        sink.set_drop(!file);
        let w = wake.clone();
        sink.set_callbacks(
            gst_app::AppSinkCallbacks::builder()
                .new_sample(move |_| {
                    w();
                    Ok(gst::FlowSuccess::Ok)
                })
                .build(),
        );
        if let Some(bus) = pipeline.bus() {
            let w = wake.clone();
            bus.set_sync_handler(move |_, msg| match msg.view() {
                gst::MessageView::Error(_)
                | gst::MessageView::Warning(_)
                | gst::MessageView::Eos(_) => {
                    w();
                    gst::BusSyncReply::Pass
                }
                _ => gst::BusSyncReply::Drop,
            });
        }
        if let (Source::Udp(_), Some(src)) = (source, pipeline.by_name("src")) {
            self.check_rtp(&src)?;
        }
        Ok((pipeline, sink))
    }

    /// Counts and drops what arrives on the UDP port that is not RTP of the configured
    /// payload type (`rtp_invalid`), before the depayloader sees it.
    fn check_rtp(&self, src: &gst::Element) -> Result<(), VideoError> {
        let pad = src
            .static_pad("src")
            .ok_or_else(|| self.fault("udpsrc without a src pad"))?;
        let shared = self.shared.clone();
        let pt = self.cfg.payload_type;
        pad.add_probe(gst::PadProbeType::BUFFER, move |_, info| {
            let ok = info.buffer().is_some_and(|b| rtp_ok(b, pt));
            if ok {
                gst::PadProbeReturn::Ok
            } else {
                shared.rtp_invalid.fetch_add(1, Ordering::Relaxed);
                gst::PadProbeReturn::Drop
            }
        });
        Ok(())
    }

    /// Tears the pipeline down and waits out the back-off before building it again.
    fn wait(&mut self, now: u64, c: &mut Counters) {
        self.stop();
        self.state = State::Waiting {
            until: now + self.backoff_ms * 1_000_000,
        };
        self.backoff_ms = (self.backoff_ms * 2).min(BACKOFF_MAX_MS);
        c.set_to(self.names.up, 0);
    }

    fn stop(&mut self) {
        if let Some((p, _)) = self.pipeline.take() {
            let _ = p.set_state(gst::State::Null);
        }
    }

    /// The capture time of `sample`, as configured and available.
    fn capture(&mut self, sample: &gst::Sample, now: u64, c: &mut Counters) -> (u64, TimeSource) {
        let arrival = now.saturating_sub(self.cfg.arrival_offset_ms * 1_000_000);
        if self.cfg.time == VideoTime::Arrival {
            return (arrival, TimeSource::Arrival);
        }
        // The sender's clock, once its reports came: the jitter buffer's NTP meta.
        let ntp = sample.buffer().and_then(|b| {
            b.iter_meta::<gst::ReferenceTimestampMeta>()
                .find(|m| {
                    m.reference()
                        .structure(0)
                        .is_some_and(|s| s.name() == "timestamp/x-ntp")
                })
                .map(|m| m.timestamp().nseconds())
        });
        if let Some(t) = ntp
            .zip(realtime_minus_monotonic())
            .and_then(|(ntp, off)| monotonic_from_ntp(ntp, off))
        {
            if t.abs_diff(now) < PLAUSIBLE_NS {
                self.set_time_source(TimeSource::Rtcp, c);
                if t > now {
                    // A sender's clock ahead of this host's: never after the arrival.
                    c.add_to("capture_time_clamped", 1);
                    return (now, TimeSource::Rtcp);
                }
                return (t, TimeSource::Rtcp);
            }
            c.add_to("capture_time_rtcp_bad", 1);
        }
        self.set_time_source(TimeSource::Rtp, c);
        let stream = (|| {
            let (p, _) = self.pipeline.as_ref()?;
            let pts = sample.buffer()?.pts()?;
            let seg = sample.segment()?.downcast_ref::<gst::ClockTime>()?;
            let running = seg.to_running_time(pts)?;
            Some((p.base_time()? + running).nseconds())
        })();
        match stream {
            Some(t) if t.abs_diff(now) < PLAUSIBLE_NS => {
                // The jitter buffer anchors the RTP clock on its first packet's arrival, which
                // may have come late (a key frame): a frame timed after its own arrival shows
                // by how much, and every later time of this pipeline is moved back by the
                // most seen, keeping the stream's spacing (`capture_time_clamped` counts it).
                let t = t.saturating_sub(self.ahead_ns);
                if t > now {
                    self.ahead_ns += t - now;
                    c.add_to("capture_time_clamped", 1);
                    return (now, TimeSource::Rtp);
                }
                (t, TimeSource::Rtp)
            }
            _ => {
                c.add_to("capture_time_fallback", 1);
                (arrival, TimeSource::Arrival)
            }
        }
    }

    /// States per drone whether the sender's reports (`dN_time_rtcp`) or the stream's own
    /// mapping (`dN_time_rtp`) time its frames now.
    fn set_time_source(&mut self, t: TimeSource, c: &mut Counters) {
        if self.names.time_now == Some(t) {
            return;
        }
        self.names.time_now = Some(t);
        let rtcp = u64::from(t == TimeSource::Rtcp);
        c.set_to(self.names.time_rtcp, rtcp);
        c.set_to(self.names.time_rtp, 1 - rtcp);
    }
}

/// Whether `b` is an RTP packet of payload type `pt` (a well-formed header, its padding and
/// extension within the packet).
fn rtp_ok(b: &gst::BufferRef, pt: u32) -> bool {
    let Ok(map) = b.map_readable() else {
        return false;
    };
    let d = map.as_slice();
    if d.len() < 12 || d[0] >> 6 != 2 || u32::from(d[1] & 0x7f) != pt {
        return false;
    }
    let csrc = usize::from(d[0] & 0x0f);
    let mut header = 12 + 4 * csrc;
    if d[0] & 0x10 != 0 {
        let Some(ext) = d.get(header + 2..header + 4) else {
            return false;
        };
        header += 4 + 4 * usize::from(u16::from_be_bytes([ext[0], ext[1]]));
    }
    let padding = if d[0] & 0x20 != 0 {
        d.last().map_or(0, |&p| usize::from(p))
    } else {
        0
    };
    header + padding < d.len()
}

/// Every drone's stream, and what they did.
pub struct VideoSource {
    pub streams: Vec<Stream>,
    wake: Waker,
    timeout_ns: u64,
}

/// Health counters of the video source, registered at 0 in this order.
pub const COUNTERS: [&str; 15] = [
    "video_frames",
    "streams_up",
    "streams_lost",
    "stream_reconnects",
    "stream_gaps",
    "stream_gap_ms",
    "stream_errors",
    "stream_warnings",
    "stream_open_failed",
    "rtp_invalid",
    "frames_unwritable",
    "file_loops",
    "capture_time_fallback",
    "capture_time_clamped",
    "capture_time_rtcp_bad",
];

impl VideoSource {
    /// One stream per `[[ingest.video]]`, each at its camera size (`sizes`, by index),
    /// started at once: a stream that cannot start is counted and logged, the others run.
    pub fn start(
        streams: &[VideoStream],
        sizes: &[(u32, u32)],
        stream_timeout_ms: u64,
        wake: Waker,
        now: u64,
        c: &mut Counters,
    ) -> Result<Self, VideoError> {
        c.register_all(&COUNTERS);
        let decoder = pick_decoder()?;
        tracing::info!("H.264 decoder: {decoder}");
        let mut out = Self {
            streams: Vec::with_capacity(streams.len()),
            wake,
            timeout_ns: stream_timeout_ms * 1_000_000,
        };
        for (s, &size) in streams.iter().zip(sizes) {
            let d = s.drone;
            let source = Source::of(s);
            let dec = match source {
                Ok(Source::Pipeline(_)) => "decodebin",
                _ => decoder,
            };
            // Which decoder ran and where the capture times come from, per drone.
            c.set_to(leak(format!("d{d}_dec_{dec}")), 1);
            let names = StreamNames {
                frames: leak(format!("d{d}_frames")),
                up: leak(format!("d{d}_up")),
                time_rtp: leak(format!("d{d}_time_rtp")),
                time_rtcp: leak(format!("d{d}_time_rtcp")),
                time_now: None,
            };
            match s.time {
                // The stream's own mapping until the sender's reports time a frame.
                VideoTime::Rtp => {
                    c.set_to(names.time_rtp, 1);
                    c.set_to(names.time_rtcp, 0);
                }
                VideoTime::Arrival => c.set_to(leak(format!("d{d}_time_arrival")), 1),
            }
            c.register(names.frames);
            c.register(names.up);
            let mut stream = Stream {
                cfg: s.clone(),
                source,
                size,
                decoder: dec,
                state: State::Ended,
                pipeline: None,
                shared: Arc::default(),
                rtp_invalid_seen: 0,
                last_frame_ns: now,
                lost_at: None,
                backoff_ms: BACKOFF_START_MS,
                ending: false,
                last_error: None,
                ahead_ns: 0,
                frames: 0,
                names,
            };
            tracing::info!(
                drone = d,
                uri = stream.uri(),
                decoder = dec,
                time = ?s.time,
                "video stream"
            );
            stream.start(now, &out.wake, c);
            out.streams.push(stream);
        }
        Ok(out)
    }

    /// How often [`VideoSource::service`] must run to notice a lost stream in time.
    pub fn tick(&self) -> std::time::Duration {
        std::time::Duration::from_nanos((self.timeout_ns / 4).clamp(10_000_000, 250_000_000))
    }

    /// Whether every stream has ended (files without `loop`, or streams that cannot start).
    pub fn all_ended(&self) -> bool {
        self.streams.iter().all(|s| s.state == State::Ended)
    }

    /// The streams' bus messages (errors, warnings, a file's end), lost streams, and
    /// rebuilding after the back-off.
    pub fn service(&mut self, now: u64, c: &mut Counters) {
        for s in &mut self.streams {
            let bus = s.pipeline.as_ref().and_then(|(p, _)| p.bus());
            while let Some(msg) = bus.as_ref().and_then(|b| b.pop()) {
                Self::on_message(s, &msg, now, c);
            }
            let invalid = s.shared.rtp_invalid.load(Ordering::Relaxed);
            if invalid > s.rtp_invalid_seen {
                let e = s.fault(format!(
                    "{} packets that are not RTP payload type {} dropped",
                    invalid - s.rtp_invalid_seen,
                    s.cfg.payload_type
                ));
                c.add_to("rtp_invalid", invalid - s.rtp_invalid_seen);
                if s.rtp_invalid_seen == 0 {
                    tracing::warn!("{e} (further ones are counted as rtp_invalid)");
                }
                s.rtp_invalid_seen = invalid;
            }
            if s.ending && s.pipeline.as_ref().is_some_and(|(_, sink)| sink.is_eos()) {
                s.ending = false;
                Self::file_ended(s, c);
            }
            // A file has no timeouts: it ends with its end, or an error.
            let live = !s.source.as_ref().is_ok_and(Source::is_file);
            match s.state {
                State::Running if live && now.saturating_sub(s.last_frame_ns) > self.timeout_ns => {
                    tracing::warn!(
                        "{}: no frame for {} ms: stream lost, reconnecting",
                        s.fault("lost"),
                        (now - s.last_frame_ns) / 1_000_000
                    );
                    c.add_to("streams_lost", 1);
                    s.lost_at = Some(s.last_frame_ns);
                    s.wait(now, c);
                }
                State::Starting { since }
                    if live && now.saturating_sub(since) > self.timeout_ns =>
                {
                    tracing::debug!(drone = s.cfg.drone, "no frame yet: building again");
                    s.wait(now, c);
                }
                State::Waiting { until } if now >= until => {
                    c.add_to("stream_reconnects", 1);
                    s.start(now, &self.wake, c);
                }
                _ => {}
            }
        }
        let up = self
            .streams
            .iter()
            .filter(|s| s.state == State::Running)
            .count();
        c.set_to("streams_up", up as u64);
    }

    /// A file's end: from the start again with `loop`, else the stream is over.
    fn file_ended(s: &mut Stream, c: &mut Counters) {
        if s.cfg.loop_file {
            let r = s.pipeline.as_ref().map(|(p, _)| {
                p.seek_simple(
                    gst::SeekFlags::FLUSH | gst::SeekFlags::KEY_UNIT,
                    gst::ClockTime::ZERO,
                )
            });
            match r {
                Some(Ok(())) => {
                    c.add_to("file_loops", 1);
                    return;
                }
                Some(Err(e)) => {
                    c.add_to("stream_errors", 1);
                    tracing::error!("{}", s.fault(format!("cannot loop: {e}")));
                }
                None => {}
            }
        } else {
            tracing::info!(
                "{}",
                s.fault(format!("end of file after {} frames", s.frames))
            );
        }
        s.stop();
        s.state = State::Ended;
        c.set_to(s.names.up, 0);
    }

    fn on_message(s: &mut Stream, msg: &gst::Message, now: u64, c: &mut Counters) {
        match msg.view() {
            gst::MessageView::Error(e) => {
                let from = msg.src().map(|o| o.name().to_string()).unwrap_or_default();
                // The debug text's last line says why (e.g. "Failed to connect.").
                let why = e
                    .debug()
                    .and_then(|d| d.lines().last().map(str::to_string))
                    .map(|d| format!(" ({d})"))
                    .unwrap_or_default();
                let err = s.fault(format!("{from}: {}{why}", e.error()));
                c.add_to("stream_errors", 1);
                let text = err.to_string();
                let repeat = s.last_error.as_deref() == Some(text.as_str());
                s.last_error = Some(text);
                if s.source.as_ref().is_ok_and(Source::is_file) {
                    tracing::error!("{err}; the file is not read further");
                    s.stop();
                    s.state = State::Ended;
                    c.set_to(s.names.up, 0);
                } else {
                    if repeat {
                        tracing::debug!("{err}; building it again in {} ms", s.backoff_ms);
                    } else {
                        tracing::error!(
                            "{err}; building it again in {} ms, backing off to {} s \
                             (the same error again is counted in stream_errors, not logged)",
                            s.backoff_ms,
                            BACKOFF_MAX_MS / 1000
                        );
                    }
                    if s.state == State::Running {
                        c.add_to("streams_lost", 1);
                        s.lost_at = Some(s.last_frame_ns);
                    }
                    s.wait(now, c);
                }
            }
            gst::MessageView::Warning(w) => {
                c.add_to("stream_warnings", 1);
                tracing::warn!("{}", s.fault(w.error()));
            }
            gst::MessageView::Eos(_) => {
                if s.source.as_ref().is_ok_and(Source::is_file) {
                    // Its last frames may still wait in the appsink: ended once they are taken.
                    s.ending = true;
                } else {
                    tracing::warn!("{}", s.fault("the sender ended the stream: reconnecting"));
                    c.add_to("streams_lost", 1);
                    s.lost_at = Some(s.last_frame_ns);
                    s.wait(now, c);
                }
            }
            _ => {}
        }
    }

    /// The next decoded frame of stream `i`, if one is waiting.
    pub fn next(&mut self, i: usize, now: u64, c: &mut Counters) -> Option<Decoded> {
        let s = self.streams.get_mut(i)?;
        let sample = s
            .pipeline
            .as_ref()?
            .1
            .try_pull_sample(gst::ClockTime::ZERO)?;
        if let Some(lost) = s.lost_at.take() {
            let gap = now.saturating_sub(lost) / 1_000_000;
            c.add_to("stream_gaps", 1);
            c.set_to("stream_gap_ms", gap);
            tracing::info!("{}", s.fault(format!("stream back after a {gap} ms gap")));
        }
        if s.state != State::Running {
            s.state = State::Running;
            s.backoff_ms = BACKOFF_START_MS;
            s.last_error = None;
            c.set_to(s.names.up, 1);
        }
        s.last_frame_ns = now;
        s.frames += 1;
        c.add_to(s.names.frames, 1);
        c.add_to("video_frames", 1);
        let (capture_ns, time) = s.capture(&sample, now, c);
        Some(Decoded {
            sample,
            capture_ns,
            time,
        })
    }
}

impl Drop for VideoSource {
    fn drop(&mut self) {
        for s in &mut self.streams {
            s.stop();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::str::FromStr;

    fn stream(uri: &str) -> VideoStream {
        VideoStream {
            drone: 1,
            uri: uri.into(),
            payload_type: 96,
            clock_rate: 90_000,
            rtcp_port: None,
            rtsp_transport: RtspTransport::Tcp,
            loop_file: false,
            time: VideoTime::Rtp,
            arrival_offset_ms: 0,
            pipeline: None,
        }
    }

    #[test]
    fn uris_name_their_source() {
        let s = |u| Source::of(&stream(u));
        assert_eq!(
            s("udp://0.0.0.0:5600"),
            Ok(Source::Udp("0.0.0.0:5600".parse().unwrap()))
        );
        assert!(s("udp://localhost").is_err());
        assert_eq!(
            s("rtsp://10.0.0.2:8554/cam"),
            Ok(Source::Rtsp("rtsp://10.0.0.2:8554/cam".into()))
        );
        assert_eq!(s("/data/f.mp4"), Ok(Source::File("/data/f.mp4".into())));
        assert_eq!(
            s("file:///data/f.mkv"),
            Ok(Source::File("/data/f.mkv".into()))
        );
        assert!(
            s("http://x/y")
                .unwrap_err()
                .contains("unknown scheme http://")
        );
        let mut p = stream("");
        p.pipeline = Some("videotestsrc".into());
        assert_eq!(Source::of(&p), Ok(Source::Pipeline("videotestsrc".into())));
    }

    /// RGB of 8-bit YUV by the matrix (`kr`, `kb`) and range, from their definitions.
    fn rgb_of((y, u, v): (u8, u8, u8), (kr, kb): (f64, f64), full: bool) -> [f64; 3] {
        let (y, u, v) = (f64::from(y), f64::from(u) - 128.0, f64::from(v) - 128.0);
        let (yn, pb, pr) = if full {
            (y / 255.0, u / 255.0, v / 255.0)
        } else {
            ((y - 16.0) / 219.0, u / 224.0, v / 224.0)
        };
        let r = yn + 2.0 * (1.0 - kr) * pr;
        let b = yn + 2.0 * (1.0 - kb) * pb;
        let g = (yn - kr * r - kb * b) / (1.0 - kr - kb);
        [r, g, b].map(|c| (c * 255.0).clamp(0.0, 255.0))
    }

    /// A hand-made I420 buffer, 6x4 with padded rows (stride 8 luma, 4 chroma) and a gap
    /// before each plane, through `write_into` as a sample with those caps.
    fn convert_i420(yuv: (u8, u8, u8), colorimetry: &str) -> Vec<u8> {
        init().unwrap();
        let (w, h) = (6u32, 4u32);
        let (ys, cs) = (8usize, 4usize);
        let offsets = [16usize, 16 + ys * 4 + 8, 16 + ys * 4 + 8 + cs * 2 + 8];
        let mut data = vec![0u8; offsets[2] + cs * 2 + 4];
        for (i, (stride, rows, value)) in [(ys, 4, yuv.0), (cs, 2, yuv.1), (cs, 2, yuv.2)]
            .into_iter()
            .enumerate()
        {
            let width = if i == 0 { 6 } else { 3 };
            for r in 0..rows {
                let at = offsets[i] + r * stride;
                data[at..at + width].fill(value);
            }
        }
        let mut buffer = gst::Buffer::from_mut_slice(data);
        gst_video::VideoMeta::add_full(
            buffer.get_mut().unwrap(),
            gst_video::VideoFrameFlags::empty(),
            gst_video::VideoFormat::I420,
            w,
            h,
            &offsets,
            &[ys as i32, cs as i32, cs as i32],
        )
        .unwrap();
        let caps: gst::Caps =
            format!("video/x-raw,format=I420,width={w},height={h},colorimetry={colorimetry}")
                .parse()
                .unwrap();
        let sample = gst::Sample::builder().buffer(&buffer).caps(&caps).build();
        let frame = Decoded {
            sample,
            capture_ns: 0,
            time: TimeSource::Arrival,
        };
        let mut px = vec![0u8; (w * h * 3) as usize];
        frame.write_into(&mut px, (w, h)).unwrap();
        px
    }

    #[test]
    fn i420_converts_to_the_rgb_its_matrix_gives() {
        let cases = [
            // (Y, U, V), caps colorimetry, (Kr, Kb), full range
            ((110, 90, 190), "bt601", (0.299, 0.114), false),
            ((110, 90, 190), "bt709", (0.2126, 0.0722), false),
            ((81, 90, 240), "bt601", (0.299, 0.114), false),
            ((120, 100, 160), "1:4:0:0", (0.299, 0.114), true),
        ];
        for (yuv, colorimetry, k, full) in cases {
            let want = rgb_of(yuv, k, full);
            let px = convert_i420(yuv, colorimetry);
            for (i, p) in px.chunks_exact(3).enumerate() {
                for c in 0..3 {
                    assert!(
                        (f64::from(p[c]) - want[c]).abs() <= 2.0,
                        "{yuv:?} {colorimetry}: pixel {i} is {p:?}, the matrix gives {want:?}"
                    );
                }
            }
        }
        // The matrices differ by more than the tolerance here, so the caps' one is used.
        let (a, b) = (
            rgb_of((110, 90, 190), (0.299, 0.114), false),
            rgb_of((110, 90, 190), (0.2126, 0.0722), false),
        );
        assert!(
            (a[0] - b[0]).abs() > 8.0 && (a[1] - b[1]).abs() > 8.0,
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn a_frame_of_the_wrong_size_or_format_is_refused() {
        init().unwrap();
        let y = [0u8; 64];
        let yuv = Yuv {
            format: gst_video::VideoFormat::I420,
            size: (6, 4),
            offsets: &[0, 24, 30],
            strides: &[6, 3, 3],
            colorimetry: gst_video::VideoColorimetry::from_str("bt601").unwrap(),
        };
        let mut px = vec![0u8; 6 * 4 * 3];
        assert!(yuv.to_rgb(&y, &mut px, (6, 4)).is_ok());
        assert!(matches!(
            yuv.to_rgb(&y, &mut px, (8, 4)),
            Err(VideoError::FrameSize { .. })
        ));
        assert!(matches!(
            yuv.to_rgb(&y[..35], &mut px, (6, 4)),
            Err(VideoError::Buffer(_))
        ));
        let rgb = Yuv {
            format: gst_video::VideoFormat::Rgb,
            ..yuv
        };
        assert!(matches!(
            rgb.to_rgb(&y, &mut px, (6, 4)),
            Err(VideoError::Buffer(_))
        ));
    }

    #[test]
    fn descriptions_carry_the_stream_settings() {
        let mut s = stream("udp://127.0.0.1:5602");
        s.payload_type = 100;
        let src = Source::of(&s).unwrap();
        let d = describe(&s, &src, "avdec_h264", (640, 360));
        assert!(d.contains("port=5602") && d.contains("payload=100"), "{d}");
        assert!(d.contains("avdec_h264 name=decoder"), "{d}");
        assert!(
            d.contains(
                "videoconvert ! videoscale ! \
                 video/x-raw,format=(string){I420,NV12,Y42B,Y444},width=640,height=360 ! \
                 appsink name=sink"
            ) && !d.contains("RGB"),
            "{d}"
        );
        assert!(
            d.ends_with(
                "udpsrc name=rtcp address=127.0.0.1 port=5603 caps=application/x-rtcp ! jb.sink_rtcp"
            ),
            "RTCP on the RTP port + 1 by default: {d}"
        );
        s.rtcp_port = Some(7000);
        let d = describe(&s, &src, "avdec_h264", (640, 360));
        assert!(d.contains("port=7000 caps=application/x-rtcp"), "{d}");
        s.rtcp_port = Some(0);
        let d = describe(&s, &src, "avdec_h264", (640, 360));
        assert!(
            !d.contains("rtcp") && d.ends_with("appsink name=sink"),
            "rtcp_port = 0: none: {d}"
        );
        let mut r = stream("rtsp://h/x");
        r.rtsp_transport = RtspTransport::Udp;
        let d = describe(&r, &Source::of(&r).unwrap(), "avdec_h264", (64, 48));
        assert!(d.contains("protocols=udp"), "{d}");
        let f = stream("/a b/\"c\".mp4");
        let d = describe(&f, &Source::of(&f).unwrap(), "avdec_h264", (64, 48));
        assert!(d.contains(r#"location="/a b/\"c\".mp4" ! qtdemux"#), "{d}");
    }

    #[test]
    fn ntp_times_map_onto_the_monotonic_clock() {
        let s = 1_000_000_000u64;
        // NTP 1970-01-01 + 100 s, realtime 90 s ahead of monotonic: monotonic 10 s.
        let ntp = (NTP_UNIX_OFFSET_S + 100) * s;
        assert_eq!(monotonic_from_ntp(ntp, 90 * s as i128), Some(10 * s));
        assert_eq!(
            monotonic_from_ntp(ntp, 101 * s as i128),
            None,
            "before boot"
        );
        let now = 5 * s;
        let off = realtime_minus_monotonic().expect("after 1970");
        let back = monotonic_from_ntp((off + i128::from(now)) as u64 + NTP_UNIX_OFFSET_S * s, off);
        assert_eq!(back, Some(now));
    }

    #[test]
    fn rtp_headers_are_checked() {
        let packet = |bytes: &[u8]| gst::Buffer::from_slice(bytes.to_vec());
        gst::init().unwrap();
        let mut ok = vec![0x80, 96, 0, 1, 0, 0, 0, 0, 0, 0, 0, 1];
        ok.extend_from_slice(&[0x65, 1, 2, 3]);
        assert!(rtp_ok(&packet(&ok), 96));
        assert!(!rtp_ok(&packet(&ok), 97), "another payload type");
        assert!(!rtp_ok(&packet(&ok[..11]), 96), "shorter than a header");
        let mut v1 = ok.clone();
        v1[0] = 0x40;
        assert!(!rtp_ok(&packet(&v1), 96), "version 1");
        let mut csrc = ok.clone();
        csrc[0] = 0x8f;
        assert!(!rtp_ok(&packet(&csrc), 96), "15 CSRCs in 16 bytes");
        let mut pad = ok.clone();
        pad[0] = 0xa0;
        *pad.last_mut().unwrap() = 200;
        assert!(!rtp_ok(&packet(&pad), 96), "padding longer than the packet");
        assert!(!rtp_ok(&packet(b"garbage garbage garbage"), 96));
    }
}
