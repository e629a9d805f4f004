//! `skyweave record`, `replay` and `export` with real processes:
//! - a recorder killed with SIGKILL mid-run leaves an MCAP file that the `mcap` crate reads
//!   back up to its last complete chunk (messages > 0, no error but the torn tail), and
//!   `skyweave replay` replays it up to the tear;
//! - a live simulated run (ingest, the real detector model, tracker, localizer, global
//!   tracker) recorded, then only its detections replayed into a fresh fabric with new
//!   tracker, localizer and global tracker processes and recorded again: the same tracks
//!   (ids, boxes, states) for every (drone, seq), the same global tracks for every step;
//! - the live recording exported for Foxglove and read back with the `mcap` crate: the
//!   channels, their schema names and encodings, and as many messages as were recorded.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use ipc_types::{Detections, GlobalTracks, TopicId, TrackState, Tracks};
use skyweave_cli::recording::{MESSAGE_ENCODING, Recording, decode_frame, decode_into};
use skyweave_tests::fabric::{FABRIC, config, run_to_exit, spawn_service};
use skyweave_tests::proc::{Namespace, Proc, bin, repo};

const T: Duration = Duration::from_secs(60);

/// `skyweave SUB --config CONFIG ARGS...` in fabric `ns`.
fn skyweave(ns: &Namespace, sub: &str, cfg: &str, args: &[&str]) -> Command {
    let mut c = ns.command(bin("skyweave"));
    c.arg(sub).arg("--config").arg(cfg).args(args);
    c
}

/// A recorder of unit `unit`, ready.
fn recorder(ns: &Namespace, cfg: &str, out: &Path, unit: &str, args: &[&str]) -> Proc {
    let mut c = skyweave(ns, "record", cfg, args);
    c.arg("--out").arg(out).args(["--name", unit]);
    let mut p = Proc::spawn(unit, c);
    p.expect_ready(unit, T);
    p
}

/// Ends `p` with SIGTERM; it must exit 0.
fn stop(p: &mut Proc) {
    p.signal(libc::SIGTERM);
    let s = p.wait(T);
    assert!(s.success(), "{} ended with {s}: {:?}", p.name, p.seen);
}

#[test]
fn a_recorder_killed_with_sigkill_leaves_a_file_that_reads_back_to_its_last_chunk() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = config(FABRIC);
    let out = dir.path().join("killed.mcap");
    let mut rec = recorder(
        &ns,
        &cfg,
        &out,
        "recorder",
        &["--frames", "all", "--flush-every", "200ms"],
    );
    let mut ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &cfg, &[]);
    ingest.expect_ready("ingest", T);
    // A few chunks closed, and more being written when the kill comes.
    std::thread::sleep(Duration::from_millis(2500));
    rec.signal(libc::SIGKILL);
    let s = rec.wait(T);
    assert!(!s.success(), "the recorder was killed: {s}");
    stop(&mut ingest);

    let bytes = std::fs::read(&out).expect("the killed recorder's file");
    // A finished file ends in a summary and footer; this one was cut off.
    assert!(
        !matches!(mcap::Summary::read(&bytes), Ok(Some(_))),
        "a killed recorder wrote no summary"
    );
    let mut stream =
        mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
            .expect("the file starts as MCAP");
    let (mut messages, mut frames, mut last_seq) = (0u64, 0u64, None);
    let mut torn = None;
    for m in stream.by_ref() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                torn = Some(e.to_string());
                break;
            }
        };
        messages += 1;
        assert_eq!(m.channel.message_encoding, MESSAGE_ENCODING);
        if m.channel.topic == TopicId::Frame(0).to_string() {
            let (h, px) = decode_frame(&m.data).expect("a recorded frame decodes");
            assert_eq!((h.width, h.height, px.len()), (64, 48, 64 * 48 * 3));
            assert!(last_seq < Some(h.origin.seq), "frames in order");
            last_seq = Some(h.origin.seq);
            frames += 1;
        }
    }
    // Nothing readable after the tear: it is the tail, not a hole.
    assert!(
        stream.take(3).all(|m| m.is_err()),
        "messages after the error {torn:?}"
    );
    assert!(
        frames >= 5,
        "{frames} frames read back of {messages} messages"
    );
    eprintln!("killed recorder: {messages} messages ({frames} frames) read back; tail: {torn:?}");

    // Replay reads it the same way: every message up to the tear.
    let replay = |file: &Path| {
        let r = run_to_exit(skyweave(
            &ns,
            "replay",
            &cfg,
            &[
                &file.display().to_string(),
                "--speed",
                "max",
                "--wait",
                "0s",
            ],
        ));
        assert_eq!(r.code, Some(0), "{}", r.stderr);
        r.stdout
    };
    let said = replay(&out);
    assert!(
        said.contains(&format!("replayed {messages} messages (0 invalid")),
        "{said}"
    );

    // Killed halfway through writing a chunk: the same file cut in the middle (inside one of
    // its dozen chunks) reads back to the chunk before, and the tear is reported, not fatal.
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write the cut file");
    let rec = Recording::open(&cut).expect("the cut file opens");
    let tail = rec.for_each(|_| true);
    assert!(tail.torn.is_some(), "a tear at the end");
    assert!(
        tail.messages > 0 && tail.messages < messages,
        "{} of {messages} messages before the tear",
        tail.messages
    );
    let said = replay(&cut);
    assert!(
        said.contains(&format!("replayed {} messages (0 invalid", tail.messages))
            && said.contains("ends in a torn chunk"),
        "{said}"
    );
}

/// A track as compared: id, box (x1, y1, x2, y2), state.
type TrackKey = (u64, [f32; 4], u32);
/// A global track as compared: id, x, y, state.
type GlobalKey = (u64, f64, f64, u32);

/// One recording, decoded: per-drone tracks by (drone, seq), global tracks by step time.
#[derive(Default)]
struct Read {
    tracks: BTreeMap<(u32, u64), Vec<TrackKey>>,
    global: BTreeMap<u64, (u32, Vec<GlobalKey>)>,
    global_counts: Vec<u32>,
    detections: u64,
    frames: u64,
    confirmed: u64,
}

fn read(path: &Path) -> Read {
    let rec = Recording::open(path).expect("a recording");
    let mut out = Read::default();
    let mut tracks = Box::<Tracks>::default();
    let mut global = Box::<GlobalTracks>::default();
    let mut det = Box::<Detections>::default();
    let tail = rec.for_each(|m| {
        match TopicId::parse(&m.channel.topic) {
            Some(TopicId::Tracks(d)) => {
                decode_into(&m.data, tracks.as_mut()).expect("tracks decode");
                let v: Vec<_> = tracks
                    .tracks
                    .iter()
                    .map(|t| (t.id, [t.bbox.x1, t.bbox.y1, t.bbox.x2, t.bbox.y2], t.state))
                    .collect();
                out.confirmed += v
                    .iter()
                    .filter(|t| TrackState::from_wire(t.2) == Some(TrackState::Confirmed))
                    .count() as u64;
                let old = out.tracks.insert((d, tracks.origin.seq), v);
                assert!(
                    old.is_none(),
                    "tracks of drone {d} seq {} twice",
                    tracks.origin.seq
                );
            }
            Some(TopicId::GlobalTracks) => {
                decode_into(&m.data, global.as_mut()).expect("global tracks decode");
                let v = global
                    .tracks
                    .iter()
                    .map(|g| (g.global_id, g.x, g.y, g.state))
                    .collect();
                out.global.insert(global.time_ns, (global.count, v));
                out.global_counts.push(global.count);
            }
            Some(TopicId::Detections(_)) => {
                decode_into(&m.data, det.as_mut()).expect("detections decode");
                out.detections += 1;
            }
            Some(TopicId::Frame(_)) => {
                decode_frame(&m.data).expect("frame decodes");
                out.frames += 1;
            }
            _ => {}
        }
        true
    });
    assert!(tail.torn.is_none(), "{}: {:?}", path.display(), tail.torn);
    out
}

/// One simulated drone at 10 Hz through the real model (configs/default.toml's sections,
/// flip TTA off), so the global tracker's steps are one drone's frames: what it does with
/// them depends on the messages alone, not on when they arrive.
fn live_config(dir: &Path) -> String {
    let base = std::fs::read_to_string(repo().join("configs/default.toml")).expect("default.toml");
    let head = base.split("[[drone]]").next().expect("sections");
    let head = head
        .replace("rate_hz = 30.0", "rate_hz = 10.0")
        .replace("flip_tta = true", "flip_tta = false")
        .replace("intra_threads = 2", "intra_threads = 1")
        // The replay paces itself to the tracker and the localizer; the global tracker and
        // the recorder behind them must not drop a step while the two cores are busy.
        .replace("message_buffer = 4", "message_buffer = 32");
    assert!(head.contains("rate_hz = 10.0") && head.contains("flip_tta = false"));
    assert!(head.contains("message_buffer = 32"));
    let text = format!(
        "{head}\n[[drone]]\nid = 0\nstart = [15.0, 15.0, 15.0]\nyaw_deg = -135.0\n\
         path = {{ kind = \"orbit\", center = [0.0, 0.0], radius = 21.2, speed = 1.5, look_at_center = true }}\n"
    );
    let p = dir.join("live.toml");
    std::fs::write(&p, text).expect("write config");
    p.display().to_string()
}

/// The tracking services of the one drone, ready.
fn trackers(ns: &Namespace, cfg: &str) -> Vec<Proc> {
    [
        ("tracker-0", "skyweave-tracker", &["--drone", "0"][..]),
        ("localizer-0", "skyweave-localizer", &["--drone", "0"][..]),
        ("global-tracker", "skyweave-global-tracker", &[][..]),
    ]
    .into_iter()
    .map(|(unit, program, args)| {
        let mut p = spawn_service(ns, unit, program, cfg, args);
        p.expect_ready(unit, T);
        p
    })
    .collect()
}

#[test]
fn replayed_detections_give_new_trackers_the_live_run_s_tracks_and_export_opens_in_foxglove() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = live_config(dir.path());
    let live = dir.path().join("live.mcap");

    // The live run, recorded from before its first frame to after its last.
    let ns = Namespace::new();
    let mut rec = recorder(&ns, &cfg, &live, "recorder", &["--frames", "every:3"]);
    let mut services = trackers(&ns, &cfg);
    let mut detector = spawn_service(&ns, "detector", "skyweave-detector", &cfg, &[]);
    detector.expect_ready("detector", T);
    let mut ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &cfg, &[]);
    ingest.expect_ready("ingest", T);
    std::thread::sleep(Duration::from_secs(8));
    stop(&mut ingest);
    // What is still in the pipeline comes out.
    std::thread::sleep(Duration::from_millis(700));
    stop(&mut rec);
    stop(&mut detector);
    services.iter_mut().for_each(stop);
    drop(ns);
    let a = read(&live);
    assert!(
        a.tracks.len() >= 20,
        "{} tracks messages live",
        a.tracks.len()
    );
    assert!(a.confirmed >= 20, "{} confirmed tracks live", a.confirmed);
    assert!(
        a.global_counts.iter().any(|&c| c > 0),
        "a global count: {:?}",
        a.global_counts
    );
    assert_eq!(
        a.detections as usize,
        a.tracks.len(),
        "every detections message tracked"
    );
    assert!(a.frames > 0);
    eprintln!(
        "live: {} detections, {} tracks messages ({} confirmed tracks), {} frames, {} global steps (count up to {:?})",
        a.detections,
        a.tracks.len(),
        a.confirmed,
        a.frames,
        a.global.len(),
        a.global_counts.iter().max()
    );

    // Only the detections, into a fresh fabric with new trackers, as fast as they take them.
    let ns = Namespace::new();
    let again = dir.path().join("again.mcap");
    let mut services = trackers(&ns, &cfg);
    let mut rec = recorder(
        &ns,
        &cfg,
        &again,
        "recorder",
        &["--topics", "drone/*/tracks,global/tracks"],
    );
    let r = run_to_exit(skyweave(
        &ns,
        "replay",
        &cfg,
        &[
            &live.display().to_string(),
            "--topics",
            "drone/*/detections",
            "--speed",
            "max",
        ],
    ));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(
        r.stdout
            .contains(&format!("replayed {} messages (0 invalid", a.detections)),
        "{}",
        r.stdout
    );
    eprintln!("{}", r.stdout);
    std::thread::sleep(Duration::from_millis(700));
    stop(&mut rec);
    services.iter_mut().for_each(stop);
    let b = read(&again);
    assert_eq!(b.detections, 0, "only tracks were recorded again");
    assert_eq!(
        a.tracks.keys().collect::<Vec<_>>(),
        b.tracks.keys().collect::<Vec<_>>(),
        "the same frames tracked"
    );
    for (k, live_tracks) in &a.tracks {
        assert_eq!(live_tracks, &b.tracks[k], "tracks of (drone, seq) {k:?}");
    }
    let first_differing = a
        .global
        .iter()
        .zip(&b.global)
        .find(|(x, y)| x != y)
        .map(|(x, y)| format!("live {x:?} / replayed {y:?}"));
    assert!(
        a.global == b.global,
        "the same global tracks at every step: {} live steps, {} replayed; first differing: {first_differing:?}",
        a.global.len(),
        b.global.len()
    );

    // The live recording for Foxglove.
    let fox = dir.path().join("foxglove.mcap");
    let r = run_to_exit({
        let mut c = Command::new(bin("skyweave"));
        c.arg("export").arg(&live).arg("--foxglove").arg(&fox);
        c
    });
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let bytes = std::fs::read(&fox).expect("the export");
    let summary = mcap::Summary::read(&bytes)
        .expect("a finished MCAP")
        .expect("with a summary");
    let channels: BTreeMap<String, (String, String)> = summary
        .channels
        .values()
        .map(|c| {
            let schema = c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            (c.topic.clone(), (schema, c.message_encoding.clone()))
        })
        .collect();
    let want = [
        ("/drone/0/image", "foxglove.RawImage", "protobuf"),
        ("/drone/0/tracks", "foxglove.ImageAnnotations", "protobuf"),
        (
            "/drone/0/detections",
            "foxglove.ImageAnnotations",
            "protobuf",
        ),
        ("/world/global_tracks", "foxglove.SceneUpdate", "protobuf"),
        ("/world/drones", "foxglove.SceneUpdate", "protobuf"),
        ("/global/count", "skyweave.Count", "json"),
    ];
    for (topic, schema, enc) in want {
        assert_eq!(
            channels.get(topic),
            Some(&(schema.to_string(), enc.to_string())),
            "{topic} in {channels:?}"
        );
    }
    assert_eq!(channels.len(), want.len(), "{channels:?}");
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut plotted = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("the export reads") {
        let m = m.expect("every message of the export reads");
        *counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
        if m.channel.topic == "/global/count" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("count JSON");
            plotted.push(v["count"].as_u64().expect("count") as u32);
        }
    }
    let n = |t: &str| counts.get(t).copied().unwrap_or(0);
    assert_eq!(n("/drone/0/image"), a.frames);
    assert_eq!(n("/drone/0/tracks"), a.tracks.len() as u64);
    assert_eq!(n("/drone/0/detections"), a.detections);
    assert_eq!(n("/world/drones"), a.tracks.len() as u64);
    assert_eq!(n("/world/global_tracks"), a.global_counts.len() as u64);
    assert_eq!(
        plotted, a.global_counts,
        "the count series is the recorded count"
    );
}

/// Every frame of a recording: (drone, seq, capture time, ingest's send stamp).
fn frames_of(path: &Path) -> Vec<(u32, u64, u64, u64)> {
    let rec = Recording::open(path).expect("a recording");
    let mut out = Vec::new();
    let tail = rec.for_each(|m| {
        if let Some(TopicId::Frame(d)) = TopicId::parse(&m.channel.topic) {
            let (h, _) = decode_frame(&m.data).expect("a recorded frame decodes");
            let sent = h.trace.get(ipc_types::Stage::IngestSend).unwrap_or(0);
            out.push((d, h.origin.seq, h.origin.capture_ns, sent));
        }
        true
    });
    assert!(tail.torn.is_none(), "{path:?}: {:?}", tail.torn);
    out
}

#[test]
fn frames_replayed_live_and_looped_are_restamped_and_numbered_on() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = config(FABRIC);
    let src = dir.path().join("frames.mcap");
    let topics = ["--frames", "all", "--topics", "drone/*/frame"];
    {
        // Every topic, frames too: the simulator's truth beside them.
        let ns = Namespace::new();
        let mut rec = recorder(&ns, &cfg, &src, "recorder", &["--frames", "all"]);
        let mut ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &cfg, &[]);
        ingest.expect_ready("ingest", T);
        std::thread::sleep(Duration::from_millis(1500));
        stop(&mut ingest);
        stop(&mut rec);
    }
    let recorded = frames_of(&src);
    assert!(recorded.len() >= 10, "{} frames recorded", recorded.len());
    let gaps: std::collections::HashSet<u64> =
        recorded.iter().map(|f| f.3.saturating_sub(f.2)).collect();

    // Twice, live, into a fabric of its own where a second recorder takes them.
    let ns = Namespace::new();
    let out = dir.path().join("replayed.mcap");
    let mut rec = recorder(&ns, &cfg, &out, "recorder2", &topics);
    let src_s = src.display().to_string();
    let before = ipc_types::monotonic_ns();
    let r = run_to_exit(skyweave(
        &ns,
        "replay",
        &cfg,
        &[
            &src_s,
            "--live",
            "--loops",
            "2",
            "--topics",
            "drone/*/frame",
        ],
    ));
    let after = ipc_types::monotonic_ns();
    assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("2 passes"), "{}", r.stdout);
    stop(&mut rec);
    let replayed = frames_of(&out);
    // The recorder's buffer of one may drop a frame under load; most of both passes arrive.
    assert!(
        replayed.len() * 4 >= recorded.len() * 2 * 3,
        "{} of 2 x {} frames",
        replayed.len(),
        recorded.len()
    );
    let mut last: BTreeMap<u32, u64> = BTreeMap::new();
    let max_recorded = recorded.iter().map(|f| f.1).max().unwrap_or(0);
    let mut second_pass = 0;
    for &(d, seq, capture, sent) in &replayed {
        if let Some(prev) = last.insert(d, seq) {
            assert!(seq > prev, "drone {d}: seq {seq} after {prev}");
        }
        second_pass += usize::from(seq > max_recorded);
        assert!(
            (before..=after).contains(&capture),
            "drone {d} seq {seq}: capture {capture} outside the replay's run {before}..{after}"
        );
        assert!(
            gaps.contains(&sent.saturating_sub(capture)),
            "drone {d} seq {seq}: capture -> send {} ns is no recorded frame's",
            sent.saturating_sub(capture)
        );
    }
    assert!(second_pass > 0, "no frame of the second pass: {replayed:?}");

    // --live and --loops are for frames: a recording's other topics are refused, named.
    for flag in [&["--live"][..], &["--loops", "2"]] {
        let r = run_to_exit(skyweave(
            &ns,
            "replay",
            &cfg,
            &[&[src_s.as_str()][..], flag].concat(),
        ));
        assert_ne!(r.code, Some(0), "{flag:?}: {}", r.stdout);
        assert!(
            r.stderr.contains("replay frames only") && r.stderr.contains("is no frame topic"),
            "{flag:?}: {}",
            r.stderr
        );
    }
}
