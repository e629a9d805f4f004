//! H.264 in process, on GStreamer's appsrc/appsink: an encoder (RGB frames -> x264enc,
//! zerolatency -> access units), a decoder (access units -> avdec_h264 -> RGB, what a
//! receiving ingest does), and the two in a row ([`Roundtrip`]: the evaluation's "the frame
//! after H.264 at this bitrate").
//!
//! Each call pushes one buffer and pulls its result: x264enc with `tune=zerolatency` and one
//! thread, and avdec_h264 with one thread, hold no frame back, so frame `n` out belongs to
//! frame `n` in.

use std::time::Duration;

use gstreamer as gst;
use gstreamer::prelude::*;
use gstreamer_app as gst_app;

/// How long a pushed frame may take to come out of a pipeline before it is an error.
pub const PULL_TIMEOUT: Duration = Duration::from_secs(10);

#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("GStreamer could not start: {0}")]
    Init(String),
    #[error("pipeline `{desc}`: {error} (is the GStreamer plugin installed? `cargo xtask setup`)")]
    Parse { desc: String, error: String },
    #[error("pipeline `{desc}`: element `{name}` missing or of the wrong kind")]
    Element { desc: String, name: String },
    #[error("pipeline `{desc}`: cannot start: {error}")]
    State { desc: String, error: String },
    #[error("frame of {got} bytes, expected {want} ({w}x{h} RGB)")]
    FrameSize {
        got: usize,
        want: usize,
        w: u32,
        h: u32,
    },
    #[error("pushing a buffer: {0}")]
    Push(String),
    #[error("RTCP socket to {to}: {error}")]
    Rtcp { to: String, error: String },
    #[error("no output within {PULL_TIMEOUT:?}{0}")]
    Timeout(String),
    #[error("decoded frame of {got} bytes, expected {want} for {w}x{h} RGB")]
    Decoded {
        got: usize,
        want: usize,
        w: u32,
        h: u32,
    },
    #[error("{0}")]
    Buffer(String),
}

/// Initialises GStreamer once (later calls are free).
pub fn init() -> Result<(), CodecError> {
    gst::init().map_err(|e| CodecError::Init(e.to_string()))
}

/// The settings of x264enc that every sender here uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderSettings {
    /// Target bitrate, kbit/s.
    pub bitrate_kbps: u32,
    /// A key frame (with SPS/PPS) at least every this many frames: what a receiver that
    /// joins or restarts mid-stream waits at most.
    pub key_int: u32,
    /// x264's speed preset (`ultrafast`, `superfast`, ... `medium`).
    pub speed_preset: &'static str,
}

impl Default for EncoderSettings {
    fn default() -> Self {
        Self {
            bitrate_kbps: 2000,
            key_int: 30,
            speed_preset: "ultrafast",
        }
    }
}

/// The x264enc element of every pipeline here: zerolatency (no B-frames, no lookahead),
/// one thread, constant bitrate `bitrate_kbps`, byte-stream access units.
pub fn x264_description(s: &EncoderSettings) -> String {
    format!(
        "x264enc tune=zerolatency speed-preset={} bitrate={} key-int-max={} threads=1 \
         ! video/x-h264,stream-format=byte-stream,alignment=au,profile=constrained-baseline",
        s.speed_preset, s.bitrate_kbps, s.key_int
    )
}

/// Caps of RGB frames of `w` x `h` at `rate_hz` (as a fraction in millihertz).
pub fn rgb_caps(w: u32, h: u32, rate_hz: f64) -> String {
    let milli = (rate_hz * 1000.0).round().max(1.0) as i64;
    format!("video/x-raw,format=RGB,width={w},height={h},framerate={milli}/1000")
}

/// A started pipeline of `desc` with its appsrc `src` and appsink `sink`.
pub(crate) struct AppPipeline {
    pub desc: String,
    pub pipeline: gst::Pipeline,
    pub src: gst_app::AppSrc,
    pub sink: Option<gst_app::AppSink>,
}

impl AppPipeline {
    pub fn launch(desc: String, with_sink: bool) -> Result<Self, CodecError> {
        init()?;
        let element = gst::parse::launch(&desc).map_err(|e| CodecError::Parse {
            desc: desc.clone(),
            error: e.to_string(),
        })?;
        let missing = |name: &str| CodecError::Element {
            desc: desc.clone(),
            name: name.into(),
        };
        let pipeline = element
            .downcast::<gst::Pipeline>()
            .map_err(|_| missing("pipeline"))?;
        let src = pipeline
            .by_name("src")
            .and_then(|e| e.downcast::<gst_app::AppSrc>().ok())
            .ok_or_else(|| missing("src"))?;
        let sink = if with_sink {
            Some(
                pipeline
                    .by_name("sink")
                    .and_then(|e| e.downcast::<gst_app::AppSink>().ok())
                    .ok_or_else(|| missing("sink"))?,
            )
        } else {
            None
        };
        pipeline
            .set_state(gst::State::Playing)
            .map_err(|e| CodecError::State {
                desc: desc.clone(),
                error: format!("{e}{}", bus_errors(&pipeline)),
            })?;
        Ok(Self {
            desc,
            pipeline,
            src,
            sink,
        })
    }

    pub fn push(&self, buffer: gst::Buffer) -> Result<(), CodecError> {
        self.src
            .push_buffer(buffer)
            .map(|_| ())
            .map_err(|e| CodecError::Push(format!("{e:?}{}", bus_errors(&self.pipeline))))
    }

    pub fn pull(&self) -> Result<gst::Sample, CodecError> {
        let sink = self.sink.as_ref().ok_or_else(|| CodecError::Element {
            desc: self.desc.clone(),
            name: "sink".into(),
        })?;
        sink.try_pull_sample(gst::ClockTime::from_nseconds(PULL_TIMEOUT.as_nanos() as u64))
            .ok_or_else(|| CodecError::Timeout(bus_errors(&self.pipeline)))
    }

    /// Pushes a copy of `data` at `pts_ns` and pulls what comes out for it.
    pub fn through(&self, data: &[u8], pts_ns: u64) -> Result<gst::Sample, CodecError> {
        let buffer = filled_buffer(data.len(), pts_ns, |b| {
            b.copy_from_slice(data);
            Ok::<_, CodecError>(())
        })??;
        self.push(buffer)?;
        self.pull()
    }

    /// The error and warning messages waiting on the bus, as one line (empty if none).
    pub fn pending_problems(&self) -> Vec<String> {
        let Some(bus) = self.pipeline.bus() else {
            return Vec::new();
        };
        let mut out = Vec::new();
        while let Some(m) = bus.pop_filtered(&[gst::MessageType::Error, gst::MessageType::Warning])
        {
            out.push(describe(&m));
        }
        out
    }
}

impl Drop for AppPipeline {
    fn drop(&mut self) {
        let _ = self.src.end_of_stream();
        let _ = self.pipeline.set_state(gst::State::Null);
    }
}

fn describe(m: &gst::Message) -> String {
    use gst::MessageView;
    let from = m
        .src()
        .map(|s| s.path_string().to_string())
        .unwrap_or_default();
    match m.view() {
        MessageView::Error(e) => format!("error from {from}: {} ({:?})", e.error(), e.debug()),
        MessageView::Warning(w) => format!("warning from {from}: {} ({:?})", w.error(), w.debug()),
        _ => format!("{:?} from {from}", m.type_()),
    }
}

/// Errors on `pipeline`'s bus as `": e1; e2"`, or empty.
fn bus_errors(pipeline: &gst::Pipeline) -> String {
    let Some(bus) = pipeline.bus() else {
        return String::new();
    };
    let mut parts = Vec::new();
    while let Some(m) = bus.pop_filtered(&[gst::MessageType::Error]) {
        parts.push(describe(&m));
    }
    if parts.is_empty() {
        String::new()
    } else {
        format!(": {}", parts.join("; "))
    }
}

/// A buffer of `bytes` at presentation time `pts_ns`, filled by `fill`.
pub(crate) fn filled_buffer<E>(
    bytes: usize,
    pts_ns: u64,
    fill: impl FnOnce(&mut [u8]) -> Result<(), E>,
) -> Result<Result<gst::Buffer, E>, CodecError> {
    let mut buffer =
        gst::Buffer::with_size(bytes).map_err(|e| CodecError::Buffer(e.to_string()))?;
    {
        let b = buffer
            .get_mut()
            .ok_or_else(|| CodecError::Buffer("new buffer not writable".into()))?;
        b.set_pts(gst::ClockTime::from_nseconds(pts_ns));
        let mut map = b
            .map_writable()
            .map_err(|e| CodecError::Buffer(e.to_string()))?;
        if let Err(e) = fill(map.as_mut_slice()) {
            return Ok(Err(e));
        }
    }
    Ok(Ok(buffer))
}

/// Copies a decoded RGB sample into tightly packed `out` (`w * 3` bytes a row), from rows
/// of GStreamer's default stride (rounded up to 4 bytes).
fn copy_rgb(sample: &gst::Sample, w: u32, h: u32, out: &mut [u8]) -> Result<(), CodecError> {
    let row = w as usize * 3;
    let stride = (row + 3) & !3;
    let buffer = sample
        .buffer()
        .ok_or_else(|| CodecError::Buffer("sample without a buffer".into()))?;
    let map = buffer
        .map_readable()
        .map_err(|e| CodecError::Buffer(e.to_string()))?;
    let src = map.as_slice();
    let want = stride * h as usize;
    if src.len() < want || out.len() != row * h as usize {
        return Err(CodecError::Decoded {
            got: src.len(),
            want,
            w,
            h,
        });
    }
    for (dst, s) in out.chunks_exact_mut(row).zip(src.chunks(stride)) {
        dst.copy_from_slice(&s[..row]);
    }
    Ok(())
}

fn check_size(len: usize, w: u32, h: u32) -> Result<(), CodecError> {
    let want = w as usize * h as usize * 3;
    if len == want {
        Ok(())
    } else {
        Err(CodecError::FrameSize {
            got: len,
            want,
            w,
            h,
        })
    }
}

/// RGB frames in, H.264 access units out.
pub struct H264Encoder {
    p: AppPipeline,
    size: (u32, u32),
    frame_ns: u64,
    n: u64,
}

impl H264Encoder {
    pub fn new(w: u32, h: u32, rate_hz: f64, s: &EncoderSettings) -> Result<Self, CodecError> {
        let desc = format!(
            "appsrc name=src format=time caps={} ! videoconvert ! {} ! appsink name=sink sync=false",
            rgb_caps(w, h, rate_hz),
            x264_description(s)
        );
        Ok(Self {
            p: AppPipeline::launch(desc, true)?,
            size: (w, h),
            frame_ns: (1e9 / rate_hz) as u64,
            n: 0,
        })
    }

    /// Encodes one tightly packed RGB frame; the access unit's bytes.
    pub fn encode(&mut self, rgb: &[u8]) -> Result<Vec<u8>, CodecError> {
        let (w, h) = self.size;
        check_size(rgb.len(), w, h)?;
        let pts = self.n * self.frame_ns;
        self.n += 1;
        let sample = self.p.through(rgb, pts)?;
        let buffer = sample
            .buffer()
            .ok_or_else(|| CodecError::Buffer("sample without a buffer".into()))?;
        let map = buffer
            .map_readable()
            .map_err(|e| CodecError::Buffer(e.to_string()))?;
        Ok(map.as_slice().to_vec())
    }
}

/// H.264 access units in, RGB frames out: h264parse, avdec_h264 (software, one thread),
/// videoconvert to RGB.
pub struct H264Decoder {
    p: AppPipeline,
    size: (u32, u32),
    n: u64,
}

impl H264Decoder {
    pub fn new(w: u32, h: u32) -> Result<Self, CodecError> {
        let desc = format!(
            "appsrc name=src format=time caps=video/x-h264,stream-format=byte-stream,alignment=au \
             ! h264parse ! avdec_h264 max-threads=1 ! videoconvert \
             ! video/x-raw,format=RGB,width={w},height={h} ! appsink name=sink sync=false"
        );
        Ok(Self {
            p: AppPipeline::launch(desc, true)?,
            size: (w, h),
            n: 0,
        })
    }

    /// Decodes one access unit into `out` (`w * h * 3` bytes).
    pub fn decode(&mut self, au: &[u8], out: &mut [u8]) -> Result<(), CodecError> {
        let (w, h) = self.size;
        check_size(out.len(), w, h)?;
        let sample = self.p.through(au, self.n * 33_333_333)?;
        self.n += 1;
        copy_rgb(&sample, w, h, out)
    }
}

/// A frame through H.264 and back, in one pipeline: what a receiver sees of the frame.
pub struct Roundtrip {
    p: AppPipeline,
    size: (u32, u32),
    frame_ns: u64,
    n: u64,
}

impl Roundtrip {
    pub fn new(w: u32, h: u32, rate_hz: f64, s: &EncoderSettings) -> Result<Self, CodecError> {
        let desc = format!(
            "appsrc name=src format=time caps={} ! videoconvert ! {} ! h264parse \
             ! avdec_h264 max-threads=1 ! videoconvert ! video/x-raw,format=RGB \
             ! appsink name=sink sync=false",
            rgb_caps(w, h, rate_hz),
            x264_description(s)
        );
        Ok(Self {
            p: AppPipeline::launch(desc, true)?,
            size: (w, h),
            frame_ns: (1e9 / rate_hz) as u64,
            n: 0,
        })
    }

    /// Replaces the tightly packed RGB frame `rgb` by itself after H.264.
    pub fn process(&mut self, rgb: &mut [u8]) -> Result<(), CodecError> {
        let (w, h) = self.size;
        check_size(rgb.len(), w, h)?;
        let pts = self.n * self.frame_ns;
        self.n += 1;
        let sample = self.p.through(rgb, pts)?;
        copy_rgb(&sample, w, h, rgb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: u32, h: u32, t: u32) -> Vec<u8> {
        let mut v = vec![0u8; w as usize * h as usize * 3];
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize * 3;
                v[i] = ((x + t) % 256) as u8;
                v[i + 1] = (y % 256) as u8;
                v[i + 2] = 128;
            }
        }
        v
    }

    fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (*x as i32 - *y as i32).abs() as f64)
            .sum::<f64>()
            / a.len() as f64
    }

    #[test]
    fn encoded_frames_decode_to_near_copies_one_for_one() {
        let (w, h) = (160, 96);
        let s = EncoderSettings {
            bitrate_kbps: 4000,
            ..EncoderSettings::default()
        };
        let mut enc = H264Encoder::new(w, h, 30.0, &s).expect("encoder");
        let mut dec = H264Decoder::new(w, h).expect("decoder");
        let mut out = vec![0u8; w as usize * h as usize * 3];
        for t in 0..5 {
            let frame = gradient(w, h, t * 7);
            let au = enc.encode(&frame).expect("encode");
            assert!(!au.is_empty() && au.len() < frame.len() / 4, "{}", au.len());
            dec.decode(&au, &mut out).expect("decode");
            let d = mean_abs_diff(&frame, &out);
            assert!(d < 6.0, "frame {t}: mean |difference| {d}");
        }
        // A wrong-sized frame is refused, named.
        let e = enc.encode(&[0u8; 10]).unwrap_err();
        assert!(e.to_string().contains("160x96"), "{e}");
    }

    #[test]
    fn a_roundtrip_at_a_lower_bitrate_loses_more() {
        let (w, h) = (160, 96);
        let noisy: Vec<u8> = (0..w as usize * h as usize * 3)
            .map(|i| ((i * 7919) % 251) as u8)
            .collect();
        let mut diffs = Vec::new();
        for kbps in [8000, 100] {
            let s = EncoderSettings {
                bitrate_kbps: kbps,
                ..EncoderSettings::default()
            };
            let mut rt = Roundtrip::new(w, h, 30.0, &s).expect("roundtrip");
            let mut f = noisy.clone();
            for _ in 0..3 {
                f.copy_from_slice(&noisy);
                rt.process(&mut f).expect("process");
            }
            diffs.push(mean_abs_diff(&noisy, &f));
        }
        assert!(diffs[1] > diffs[0], "{diffs:?}");
    }
}
