//! The `[ingest]` section of the deployment file: which source, how fast.

use std::path::PathBuf;

use ipc_types::{DeploymentConfig, Section};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Where ingest's frames come from.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// The simulator (`[sim]`): every drone's rendered frames and the exact truth.
    #[default]
    Sim,
    /// A folder of images as one drone's frames (`images_dir`).
    Images,
    /// Live video per drone (`[[ingest.video]]`): RTP/H.264 on UDP, RTSP, or a file.
    Video,
}

/// How fast ingest publishes.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Pacing {
    /// At `fabric.rate_hz` in wall-clock time.
    #[default]
    Realtime,
    /// As fast as the slowest frame subscriber takes frames (offline runs, benchmarks).
    Consumers,
}

/// Where the frames come from: `[ingest]`.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct IngestConfig {
    /// Where the frames come from.
    pub source: SourceKind,
    /// How fast frames are published.
    pub pacing: Pacing,
    /// Stop after this many steps (0 = run until stopped).
    pub max_steps: u64,
    /// In consumer pacing, how long to wait for a subscriber to take a frame before the
    /// step goes on without it (counted as `consumer_timeouts`). Long: consumer pacing is
    /// for lossless offline runs, and a loaded machine may infer slowly; a subscriber
    /// that goes away ends the wait at once.
    #[schemars(range(min = 1, max = 3_600_000))]
    pub consumer_timeout_ms: u64,
    /// Folder of frames for `source = "images"` (MOTChallenge `img1/` layout or flat).
    pub images_dir: Option<PathBuf>,
    /// Optional per-frame pose CSV for the images source.
    pub images_pose_csv: Option<PathBuf>,
    /// Drone id that the images are published as.
    pub images_drone: u32,
    /// Replay from the first frame again at the end of the folder.
    pub images_loop: bool,
    /// Images source: a `drone/{d}/pose` from the autopilot (MAVLink bridge) received at
    /// most this long ago replaces the pose CSV's in a frame's origin; older or missing,
    /// the frame keeps the CSV pose and is counted as `pose_stale`, ms.
    ///
    /// Video source: a frame with no `drone/{d}/pose` within this long of its capture
    /// time (either side) is published flagged "no pose", ms.
    #[schemars(range(min = 1, max = 60_000))]
    pub pose_max_age_ms: u64,
    /// Video source: no data from a stream for this long = the stream is lost; its
    /// pipeline is rebuilt with back-off, ms.
    #[schemars(range(min = 50, max = 600_000))]
    pub stream_timeout_ms: u64,
    /// Video source: one entry per drone.
    pub video: Vec<VideoStream>,
}

/// Where a video stream's capture times come from.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum VideoTime {
    /// The stream's own clock: RTP timestamps (RTCP sender reports where the sender gives
    /// them) mapped to CLOCK_MONOTONIC; a file's frame times from its first frame.
    #[default]
    Rtp,
    /// The time the frame arrived, minus `arrival_offset_ms`.
    Arrival,
}

/// RTSP's lower transport.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum RtspTransport {
    /// Interleaved in the RTSP TCP connection.
    #[default]
    Tcp,
    /// RTP over UDP.
    Udp,
}

/// One drone's video: `[[ingest.video]]`.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct VideoStream {
    /// The `[[drone]]` id whose frames this stream carries.
    pub drone: u32,
    /// `udp://HOST:PORT` (RTP H.264), `rtsp://...`, or a file path (mp4, mkv, h264).
    #[serde(default)]
    pub uri: String,
    /// RTP payload type of a `udp://` stream.
    #[serde(default = "default_payload_type")]
    pub payload_type: u32,
    /// RTP clock rate of a `udp://` stream, Hz.
    #[serde(default = "default_clock_rate")]
    pub clock_rate: u32,
    /// RTCP port of a `udp://` stream (the sender's reports, which time its frames on the
    /// sender's clock when they come): unset = the RTP port + 1, 0 = none.
    #[serde(default)]
    pub rtcp_port: Option<u16>,
    /// RTSP's lower transport of an `rtsp://` stream.
    #[serde(default)]
    pub rtsp_transport: RtspTransport,
    /// A file starts again at its end.
    #[serde(default, rename = "loop")]
    pub loop_file: bool,
    /// Where the frames' capture times come from.
    #[serde(default)]
    pub time: VideoTime,
    /// `time = "arrival"`: how long before its arrival a frame was captured, ms.
    #[serde(default)]
    pub arrival_offset_ms: u64,
    /// Escape hatch: a gst-launch description producing the encoded or raw stream in
    /// place of the one built from `uri` (decoding, conversion and the sink are added).
    #[serde(default)]
    pub pipeline: Option<String>,
}

fn default_payload_type() -> u32 {
    96
}

fn default_clock_rate() -> u32 {
    90_000
}

impl Default for IngestConfig {
    fn default() -> Self {
        Self {
            source: SourceKind::Sim,
            pacing: Pacing::Realtime,
            max_steps: 0,
            consumer_timeout_ms: 60_000,
            images_dir: None,
            images_pose_csv: None,
            images_drone: 0,
            images_loop: false,
            pose_max_age_ms: 500,
            stream_timeout_ms: 2000,
            video: Vec::new(),
        }
    }
}

impl Section for IngestConfig {
    const NAME: &'static str = "ingest";

    fn validate(&self, cfg: &DeploymentConfig) -> Result<(), (String, String)> {
        if self.source == SourceKind::Images && self.images_dir.is_none() {
            return Err((
                "images_dir".into(),
                "source = \"images\" needs images_dir".into(),
            ));
        }
        if self.source == SourceKind::Images && cfg.drone(self.images_drone).is_none() {
            return Err((
                "images_drone".into(),
                format!("no [[drone]] has id {}", self.images_drone),
            ));
        }
        if self.source == SourceKind::Video {
            self.validate_video(cfg)?;
        }
        Ok(())
    }
}

impl IngestConfig {
    fn validate_video(&self, cfg: &DeploymentConfig) -> Result<(), (String, String)> {
        if self.video.is_empty() {
            return Err((
                "video".into(),
                "source = \"video\" needs at least one [[ingest.video]]".into(),
            ));
        }
        for (i, v) in self.video.iter().enumerate() {
            let key = |k: &str| format!("video[{i}].{k}");
            if cfg.drone(v.drone).is_none() {
                return Err((key("drone"), format!("no [[drone]] has id {}", v.drone)));
            }
            if self.video[..i].iter().any(|o| o.drone == v.drone) {
                return Err((key("drone"), format!("drone {} has two streams", v.drone)));
            }
            if v.uri.trim().is_empty() && v.pipeline.is_none() {
                return Err((key("uri"), "needs a uri (or a pipeline)".into()));
            }
            if !(96..=127).contains(&v.payload_type) {
                return Err((
                    key("payload_type"),
                    format!(
                        "{} is not a dynamic RTP payload type (96-127)",
                        v.payload_type
                    ),
                ));
            }
            if v.clock_rate == 0 {
                return Err((key("clock_rate"), "must be > 0".into()));
            }
            if let Some(p) = v.rtcp_port.filter(|&p| p != 0) {
                let rtp = v.uri.trim().strip_prefix("udp://").map(|a| {
                    a.trim_end_matches('/')
                        .rsplit_once(':')
                        .and_then(|(_, port)| port.parse::<u16>().ok())
                });
                match rtp {
                    None => {
                        return Err((key("rtcp_port"), "only a udp:// stream has one".into()));
                    }
                    Some(Some(rtp)) if rtp == p => {
                        return Err((key("rtcp_port"), format!("{p} is the RTP port")));
                    }
                    _ => {}
                }
            }
        }
        Ok(())
    }

    /// The loop's tick: a frame period in real time; in consumer pacing, paced by the
    /// consumers' acknowledgements, the tick only keeps the loop turning.
    pub fn tick(&self, rate_hz: f64) -> std::time::Duration {
        match self.pacing {
            Pacing::Realtime => std::time::Duration::from_secs_f64(1.0 / rate_hz),
            Pacing::Consumers => std::time::Duration::from_millis(1),
        }
    }

    pub fn consumer_timeout(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.consumer_timeout_ms)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DRONE: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    fn read(extra: &str) -> Result<IngestConfig, ipc_types::config::ConfigError> {
        DeploymentConfig::parse(&format!("{DRONE}{extra}"), "t.toml")?.section()
    }

    #[test]
    fn defaults_ranges_and_the_images_source_checks() {
        let d = read("").expect("defaults");
        assert_eq!((d.source, d.pacing), (SourceKind::Sim, Pacing::Realtime));
        let e = read("[ingest]\nsource = \"images\"\n").unwrap_err();
        assert_eq!(e.key, "ingest.images_dir", "{e}");
        let e = read("[ingest]\nsource = \"images\"\nimages_dir = \"x\"\nimages_drone = 3\n")
            .unwrap_err();
        assert_eq!(e.key, "ingest.images_drone", "{e}");
        let e = read("[ingest]\npose_max_age_ms = 0\n").unwrap_err();
        assert_eq!(e.key, "ingest.pose_max_age_ms", "{e}");
        let e = read("[ingest]\nsorce = \"sim\"\n").unwrap_err();
        assert!(e.to_string().starts_with("t.toml:5:"), "{e}");
    }

    #[test]
    fn the_video_source_reads_the_agreed_keys_and_checks_them() {
        let v = read(
            "[ingest]\nsource = \"video\"\npose_max_age_ms = 200\nstream_timeout_ms = 2000\n\
             [[ingest.video]]\ndrone = 0\nuri = \"udp://127.0.0.1:5600\"\npayload_type = 97\n\
             clock_rate = 90000\nrtsp_transport = \"udp\"\nloop = true\ntime = \"arrival\"\n\
             arrival_offset_ms = 40\npipeline = \"videotestsrc\"\n",
        )
        .expect("the agreed keys");
        assert_eq!(
            (v.source, v.pose_max_age_ms, v.stream_timeout_ms),
            (SourceKind::Video, 200, 2000)
        );
        let s = &v.video[0];
        assert_eq!(
            (s.drone, s.uri.as_str(), s.payload_type),
            (0, "udp://127.0.0.1:5600", 97)
        );
        assert_eq!(
            (s.rtsp_transport, s.loop_file, s.time),
            (RtspTransport::Udp, true, VideoTime::Arrival)
        );
        assert_eq!(
            (s.arrival_offset_ms, s.pipeline.as_deref()),
            (40, Some("videotestsrc"))
        );
        let e = read("[ingest]\nsource = \"video\"\n").unwrap_err();
        assert_eq!(e.key, "ingest.video", "{e}");
        let e =
            read("[ingest]\nsource = \"video\"\n[[ingest.video]]\ndrone = 4\nuri = \"a.mp4\"\n")
                .unwrap_err();
        assert_eq!(e.key, "ingest.video[0].drone", "{e}");
        let e = read("[ingest]\nsource = \"video\"\n[[ingest.video]]\ndrone = 0\nuri = \"a.mp4\"\npayload_type = 7\n")
            .unwrap_err();
        assert_eq!(e.key, "ingest.video[0].payload_type", "{e}");
        assert_eq!(s.rtcp_port, None, "unset: the RTP port + 1");
        let video = |extra: &str| {
            read(&format!(
                "[ingest]\nsource = \"video\"\n[[ingest.video]]\ndrone = 0\n{extra}\n"
            ))
        };
        let v = video("uri = \"udp://127.0.0.1:5600\"\nrtcp_port = 6000").expect("rtcp_port");
        assert_eq!(v.video[0].rtcp_port, Some(6000));
        let v = video("uri = \"udp://127.0.0.1:5600\"\nrtcp_port = 0").expect("no RTCP");
        assert_eq!(v.video[0].rtcp_port, Some(0));
        let e = video("uri = \"udp://127.0.0.1:5600\"\nrtcp_port = 5600").unwrap_err();
        assert_eq!(e.key, "ingest.video[0].rtcp_port", "{e}");
        assert!(e.to_string().contains("RTP port"), "{e}");
        let e = video("uri = \"a.mp4\"\nrtcp_port = 5601").unwrap_err();
        assert_eq!(e.key, "ingest.video[0].rtcp_port", "{e}");
        let e = video("uri = \"udp://127.0.0.1:5600\"\nrtcp_port = 70000").unwrap_err();
        assert!(e.to_string().contains("rtcp_port"), "{e}");
        let e = read("[ingest]\nsource = \"video\"\n[[ingest.video]]\ndrone = 0\nuri = \"a.mp4\"\nport = 5\n")
            .unwrap_err();
        assert!(e.to_string().contains("port"), "{e}");
    }
}
