//! `skyweave export FILE --foxglove OUT.mcap`: a recording in Foxglove's well-known schemas
//! (through the Foxglove SDK, protobuf-encoded), so a flight opens in Foxglove with nothing
//! else installed:
//!
//! | topic | schema | from |
//! | --- | --- | --- |
//! | `/drone/{d}/image` | `foxglove.RawImage` (rgb8) | each recorded frame |
//! | `/drone/{d}/tracks` | `foxglove.ImageAnnotations` | each `tracks` message: boxes and `#id` |
//! | `/drone/{d}/detections` | `foxglove.ImageAnnotations` | each `detections` message: boxes and scores |
//! | `/world/global_tracks` | `foxglove.SceneUpdate` (frame `enu`) | each `global/tracks` step: a cylinder and `#id` per object |
//! | `/world/drones` | `foxglove.SceneUpdate` (frame `enu`) | each `tracks` message: the drone's pose at capture, an arrow along its heading |
//! | `/global/count` | `skyweave.Count` (JSON, JSON Schema) | each `global/tracks` step: `count`, `tracks`, `drones` (a Plot series) |
//!
//! Annotations carry their frame's capture time, the image's own timestamp, so Foxglove's
//! Image panel draws each frame's boxes on it. Times are the recorder's monotonic clock
//! moved to wall-clock time with the offset the recorder wrote in its metadata.
//!
//! A message that does not decode is counted and skipped (named in the summary); a torn
//! recording is exported up to its tear.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use foxglove::schemas::{
    ArrowPrimitive, Color, CylinderPrimitive, ImageAnnotations, Point2, PointsAnnotation,
    Pose as FoxPose, Quaternion, RawImage, SceneEntity, SceneUpdate, TextAnnotation, TextPrimitive,
    Timestamp, Vector3, points_annotation,
};
use foxglove::{Channel, Context, PartialMetadata, RawChannel, Schema};
use ipc_types::{BoxPx, Detections, GlobalTracks, Origin, TopicId, TrackState, Tracks};

use crate::recording::{ReadError, Recording, decode_frame, decode_into};

/// `skyweave export`'s arguments.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The recording (from `skyweave record`).
    pub file: PathBuf,
    /// The Foxglove MCAP file to write (replaced if it exists).
    #[arg(long, value_name = "OUT.mcap")]
    pub foxglove: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{path}: {detail}")]
    Write { path: String, detail: String },
}

/// What an export wrote.
#[derive(Debug, Default)]
pub struct Exported {
    /// Messages written per output topic.
    pub messages: BTreeMap<String, u64>,
    /// Recorded messages that did not decode, per recorded topic (skipped).
    pub invalid: BTreeMap<String, u64>,
    /// Recorded messages on topics the export does not show.
    pub not_shown: u64,
    /// The tear that ended a torn recording, if it was one.
    pub torn: Option<String>,
}

/// The JSON Schema of `/global/count`.
const COUNT_SCHEMA: &str = r#"{"type":"object","title":"skyweave.Count","properties":{"count":{"type":"integer","description":"confirmed unique objects (the live count)"},"tracks":{"type":"integer","description":"global tracks reported"},"drones":{"type":"integer","description":"drones that contributed to the step"}}}"#;

/// The output channels, made as their topics first appear.
struct Out {
    ctx: Arc<Context>,
    images: BTreeMap<u32, Channel<RawImage>>,
    tracks: BTreeMap<u32, Channel<ImageAnnotations>>,
    detections: BTreeMap<u32, Channel<ImageAnnotations>>,
    global: Channel<SceneUpdate>,
    drones: Channel<SceneUpdate>,
    count: Arc<RawChannel>,
    offset_ns: i128,
    done: Exported,
}

impl Out {
    fn wall(&self, mono_ns: u64) -> u64 {
        (mono_ns as i128 + self.offset_ns).clamp(0, u64::MAX as i128) as u64
    }

    fn stamp(&self, mono_ns: u64) -> Timestamp {
        let ns = self.wall(mono_ns);
        Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
    }

    fn counted(&mut self, topic: &str) {
        *self.done.messages.entry(topic.to_string()).or_insert(0) += 1;
    }

    fn image(&mut self, d: u32, data: &[u8]) -> Result<(), String> {
        let (h, px) = decode_frame(data).map_err(|e| e.to_string())?;
        h.validate(px.len()).map_err(|e| e.to_string())?;
        let (ts, t) = (
            self.stamp(h.origin.capture_ns),
            self.wall(h.origin.capture_ns),
        );
        let ctx = self.ctx.clone();
        let topic = format!("/drone/{d}/image");
        let ch = self
            .images
            .entry(d)
            .or_insert_with(|| ctx.channel_builder(topic.as_str()).build());
        let msg = RawImage {
            timestamp: Some(ts),
            frame_id: format!("drone{d}_camera"),
            width: h.width,
            height: h.height,
            encoding: "rgb8".into(),
            step: h.stride,
            data: px.to_vec().into(),
        };
        ch.log_with_time(&msg, t);
        self.counted(&topic);
        Ok(())
    }

    fn tracks(&mut self, d: u32, data: &[u8]) -> Result<(), String> {
        let mut m = Box::<Tracks>::default();
        decode_into(data, m.as_mut()).map_err(|e| e.to_string())?;
        let ts = self.stamp(m.origin.capture_ns);
        let mut ann = ImageAnnotations {
            timestamp: Some(ts),
            ..Default::default()
        };
        for t in m.tracks.iter() {
            let confirmed = TrackState::from_wire(t.state) == Some(TrackState::Confirmed);
            let c = color_of(t.id, if confirmed { 1.0 } else { 0.4 });
            ann.points.push(box_outline(&t.bbox, c, 2.0));
            ann.texts.push(TextAnnotation {
                timestamp: Some(ts),
                position: Some(Point2 {
                    x: t.bbox.x1 as f64,
                    y: (t.bbox.y1 as f64 - 2.0).max(0.0),
                }),
                text: format!("#{}", t.id),
                font_size: 12.0,
                text_color: Some(c),
                background_color: Some(Color {
                    r: 0.0,
                    g: 0.0,
                    b: 0.0,
                    a: 0.5,
                }),
                ..Default::default()
            });
        }
        let ctx = self.ctx.clone();
        let topic = format!("/drone/{d}/tracks");
        let t = self.wall(m.origin.capture_ns);
        let ch = self
            .tracks
            .entry(d)
            .or_insert_with(|| ctx.channel_builder(topic.as_str()).build());
        ch.log_with_time(&ann, t);
        self.counted(&topic);
        self.drone_pose(&m.origin);
        Ok(())
    }

    fn detections(&mut self, d: u32, data: &[u8]) -> Result<(), String> {
        let mut m = Box::<Detections>::default();
        decode_into(data, m.as_mut()).map_err(|e| e.to_string())?;
        let ts = self.stamp(m.origin.capture_ns);
        let mut ann = ImageAnnotations {
            timestamp: Some(ts),
            ..Default::default()
        };
        let white = Color {
            r: 1.0,
            g: 1.0,
            b: 1.0,
            a: 0.8,
        };
        for det in m.detections.iter() {
            ann.points.push(box_outline(&det.bbox, white, 1.0));
            ann.texts.push(TextAnnotation {
                timestamp: Some(ts),
                position: Some(Point2 {
                    x: det.bbox.x1 as f64,
                    y: det.bbox.y2 as f64 + 10.0,
                }),
                text: format!("{:.2}", det.score),
                font_size: 10.0,
                text_color: Some(white),
                ..Default::default()
            });
        }
        let ctx = self.ctx.clone();
        let topic = format!("/drone/{d}/detections");
        let t = self.wall(m.origin.capture_ns);
        let ch = self
            .detections
            .entry(d)
            .or_insert_with(|| ctx.channel_builder(topic.as_str()).build());
        ch.log_with_time(&ann, t);
        self.counted(&topic);
        Ok(())
    }

    fn drone_pose(&mut self, o: &Origin) {
        let ts = self.stamp(o.capture_ns);
        let p = &o.pose;
        let entity = SceneEntity {
            timestamp: Some(ts),
            frame_id: "enu".into(),
            id: format!("drone{}", o.drone),
            arrows: vec![ArrowPrimitive {
                pose: Some(FoxPose {
                    position: Some(Vector3 {
                        x: p.x,
                        y: p.y,
                        z: p.z,
                    }),
                    orientation: Some(yaw_quaternion(p.yaw)),
                }),
                shaft_length: 1.5,
                shaft_diameter: 0.3,
                head_length: 0.8,
                head_diameter: 0.7,
                color: Some(color_of(o.drone as u64 + 1000, 1.0)),
            }],
            texts: vec![TextPrimitive {
                pose: Some(FoxPose {
                    position: Some(Vector3 {
                        x: p.x,
                        y: p.y,
                        z: p.z + 1.5,
                    }),
                    orientation: Some(yaw_quaternion(0.0)),
                }),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(color_of(o.drone as u64 + 1000, 1.0)),
                text: format!("drone {}", o.drone),
            }],
            ..Default::default()
        };
        self.drones.log_with_time(
            &SceneUpdate {
                deletions: vec![],
                entities: vec![entity],
            },
            self.wall(o.capture_ns),
        );
        self.counted("/world/drones");
    }

    fn global(&mut self, data: &[u8]) -> Result<(), String> {
        let mut m = Box::<GlobalTracks>::default();
        decode_into(data, m.as_mut()).map_err(|e| e.to_string())?;
        let ts = self.stamp(m.time_ns);
        // Each step replaces the scene: objects gone since the last step disappear.
        let deletions = vec![foxglove::schemas::SceneEntityDeletion {
            timestamp: Some(ts),
            r#type: foxglove::schemas::scene_entity_deletion::Type::All as i32,
            id: String::new(),
        }];
        let entities = m
            .tracks
            .iter()
            .map(|g| {
                let c = color_of(g.global_id, 0.9);
                let at = |z: f64| FoxPose {
                    position: Some(Vector3 { x: g.x, y: g.y, z }),
                    orientation: Some(yaw_quaternion(0.0)),
                };
                SceneEntity {
                    timestamp: Some(ts),
                    frame_id: "enu".into(),
                    id: format!("global{}", g.global_id),
                    cylinders: vec![CylinderPrimitive {
                        pose: Some(at(0.9)),
                        size: Some(Vector3 {
                            x: 0.6,
                            y: 0.6,
                            z: 1.8,
                        }),
                        bottom_scale: 1.0,
                        top_scale: 1.0,
                        color: Some(c),
                    }],
                    texts: vec![TextPrimitive {
                        pose: Some(at(2.2)),
                        billboard: true,
                        font_size: 14.0,
                        scale_invariant: true,
                        color: Some(c),
                        text: format!("#{}", g.global_id),
                    }],
                    ..Default::default()
                }
            })
            .collect();
        self.global.log_with_time(
            &SceneUpdate {
                deletions,
                entities,
            },
            self.wall(m.time_ns),
        );
        self.counted("/world/global_tracks");
        let json = format!(
            r#"{{"count":{},"tracks":{},"drones":{}}}"#,
            m.count,
            m.tracks.len(),
            m.drones_mask.count_ones()
        );
        self.count.log_with_meta(
            json.as_bytes(),
            PartialMetadata {
                log_time: Some(self.wall(m.time_ns)),
            },
        );
        self.counted("/global/count");
        Ok(())
    }
}

/// A box as a closed outline.
fn box_outline(b: &BoxPx, c: Color, thickness: f64) -> PointsAnnotation {
    let (x1, y1, x2, y2) = (b.x1 as f64, b.y1 as f64, b.x2 as f64, b.y2 as f64);
    PointsAnnotation {
        r#type: points_annotation::Type::LineLoop as i32,
        points: [(x1, y1), (x2, y1), (x2, y2), (x1, y2)]
            .into_iter()
            .map(|(x, y)| Point2 { x, y })
            .collect(),
        outline_color: Some(c),
        thickness,
        ..Default::default()
    }
}

/// A steady colour per id (golden-ratio hues).
fn color_of(id: u64, a: f64) -> Color {
    let h = (id as f64 * 0.618_033_988_75).fract() * 6.0;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    Color { r, g, b, a }
}

/// Rotation by `yaw` about +z (ENU, counter-clockwise from east).
fn yaw_quaternion(yaw: f64) -> Quaternion {
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: (yaw / 2.0).sin(),
        w: (yaw / 2.0).cos(),
    }
}

/// Exports `file` to `out`.
pub fn export(file: &Path, out: &Path) -> Result<Exported, ExportError> {
    let rec = Recording::open(file)?;
    let write_err = |detail: String| ExportError::Write {
        path: out.display().to_string(),
        detail,
    };
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| write_err(e.to_string()))?;
    }
    let f = File::create(out).map_err(|e| write_err(e.to_string()))?;
    let ctx = Context::new();
    let handle = ctx
        .mcap_writer()
        .create(BufWriter::new(f))
        .map_err(|e| write_err(e.to_string()))?;
    let count = ctx
        .channel_builder("/global/count")
        .message_encoding("json")
        .schema(Schema::new(
            "skyweave.Count",
            "jsonschema",
            COUNT_SCHEMA.as_bytes(),
        ))
        .build_raw()
        .map_err(|e| write_err(e.to_string()))?;
    let mut o = Out {
        global: ctx.channel_builder("/world/global_tracks").build(),
        drones: ctx.channel_builder("/world/drones").build(),
        count,
        images: BTreeMap::new(),
        tracks: BTreeMap::new(),
        detections: BTreeMap::new(),
        offset_ns: rec.info().unix_offset_ns,
        ctx: ctx.clone(),
        done: Exported::default(),
    };
    let tail = rec.for_each(|m| {
        let r = match TopicId::parse(&m.channel.topic) {
            Some(TopicId::Frame(d)) => o.image(d, &m.data),
            Some(TopicId::Tracks(d)) => o.tracks(d, &m.data),
            Some(TopicId::Detections(d)) => o.detections(d, &m.data),
            Some(TopicId::GlobalTracks) => o.global(&m.data),
            _ => {
                o.done.not_shown += 1;
                Ok(())
            }
        };
        if let Err(e) = r {
            let n = o.done.invalid.entry(m.channel.topic.clone()).or_insert(0);
            if *n == 0 {
                tracing::warn!(
                    "{}: message {} on {} does not decode, skipped (and any more like it): {e}",
                    file.display(),
                    m.sequence,
                    m.channel.topic
                );
            }
            *n += 1;
        }
        true
    });
    o.done.torn = tail.torn;
    handle.close().map_err(|e| write_err(e.to_string()))?;
    Ok(o.done)
}

/// `skyweave export`: exports and prints what was written.
pub fn run(args: ExportArgs) -> Result<(), ExportError> {
    let done = export(&args.file, &args.foxglove)?;
    println!(
        "wrote {} for Foxglove from {}:",
        args.foxglove.display(),
        args.file.display()
    );
    for (topic, n) in &done.messages {
        println!("  {topic}: {n} messages");
    }
    for (topic, n) in &done.invalid {
        println!("  {topic}: {n} messages skipped (do not decode)");
    }
    if let Some(t) = &done.torn {
        println!("  the recording ends in a torn chunk: {t}");
    }
    Ok(())
}
