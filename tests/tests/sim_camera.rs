//! `skyweave-sim-camera` as a process: two simulated drones' RTP/H.264 streams on loopback.
//! Drone 0's is received by a GStreamer pipeline in the test (udpsrc, jitter buffer,
//! depayloader, avdec_h264) and gives frames of the camera's size, one for each frame sent;
//! drone 1's is read as raw RTP: payload type 96, one timestamp a frame, and the timestamps
//! are the frames' capture times on CLOCK_MONOTONIC at 90 kHz (each before its packet's
//! arrival and close to it). Drone 1's pose arrives on `drone/1/pose` and its guidance
//! commands on `drone/1/command` are applied (a stand-in guidance, `command-feed`).

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use gstreamer as gst;
use gstreamer::prelude::*;
use gstreamer_app as gst_app;
use ipc_types::monotonic_ns;
use skyweave_tests::fabric::spawn_service;
use skyweave_tests::proc::Namespace;

const T: Duration = Duration::from_secs(60);
const STEPS: u64 = 45;
const SIZE: (u32, u32) = (320, 180);

fn config(dir: &std::path::Path) -> String {
    let text = format!(
        "[fabric]\nrate_hz = 30.0\n\n[camera]\nwidth = {}\nheight = {}\n\n\
         [sim]\nseed = 7\nactors = 3\n\n\
         [[drone]]\nid = 0\nstart = [10.0, 10.0, 15.0]\nyaw_deg = -135.0\n\n\
         [[drone]]\nid = 1\nstart = [-10.0, 10.0, 15.0]\nyaw_deg = -45.0\n",
        SIZE.0, SIZE.1
    );
    let path = dir.join("sim-camera.toml");
    std::fs::write(&path, text).expect("write the config");
    path.display().to_string()
}

/// A free UDP port on loopback (bound and released).
fn free_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind");
    s.local_addr().expect("address").port()
}

/// What the GStreamer receiver took: frames with their sizes.
#[derive(Default)]
struct Received {
    sizes: Vec<(i32, i32, usize)>,
}

fn receiver(port: u16, got: Arc<Mutex<Received>>) -> gst::Pipeline {
    gst::init().expect("GStreamer");
    let desc = format!(
        "udpsrc address=127.0.0.1 port={port} caps=\"application/x-rtp,media=video,encoding-name=H264,\
         payload=96,clock-rate=90000\" ! rtpjitterbuffer latency=50 ! rtph264depay ! h264parse \
         ! avdec_h264 ! videoconvert ! video/x-raw,format=RGB ! appsink name=sink sync=false"
    );
    let p = gst::parse::launch(&desc)
        .expect("receiver pipeline")
        .downcast::<gst::Pipeline>()
        .expect("a pipeline");
    let sink = p
        .by_name("sink")
        .and_then(|e| e.downcast::<gst_app::AppSink>().ok())
        .expect("appsink");
    sink.set_callbacks(
        gst_app::AppSinkCallbacks::builder()
            .new_sample(move |s| {
                let sample = s.pull_sample().map_err(|_| gst::FlowError::Eos)?;
                let caps = sample
                    .caps()
                    .and_then(|c| c.structure(0).map(|s| s.to_owned()));
                let (w, h) = caps
                    .map(|c| {
                        (
                            c.get::<i32>("width").unwrap_or(0),
                            c.get::<i32>("height").unwrap_or(0),
                        )
                    })
                    .unwrap_or((0, 0));
                let bytes = sample.buffer().map(|b| b.size()).unwrap_or(0);
                got.lock().expect("lock").sizes.push((w, h, bytes));
                Ok(gst::FlowSuccess::Ok)
            })
            .build(),
    );
    p.set_state(gst::State::Playing).expect("receiver plays");
    p
}

/// One RTP packet's header fields and its arrival.
struct Packet {
    pt: u8,
    marker: bool,
    ts: u32,
    arrival_ns: u64,
}

/// Reads packets until `stop` is set (or `T` passed).
fn read_packets(sock: UdpSocket, stop: Arc<AtomicBool>) -> Vec<Packet> {
    let until = Instant::now() + T;
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let mut buf = vec![0u8; 65536];
    let mut out = Vec::new();
    while Instant::now() < until && !stop.load(Ordering::Relaxed) {
        let Ok(n) = sock.recv(&mut buf) else {
            continue;
        };
        let arrival_ns = monotonic_ns();
        if n < 12 {
            continue;
        }
        out.push(Packet {
            pt: buf[1] & 0x7f,
            marker: buf[1] & 0x80 != 0,
            ts: u32::from_be_bytes([buf[4], buf[5], buf[6], buf[7]]),
            arrival_ns,
        });
    }
    out
}

/// The latest monotonic time at or before `arrival_ns` whose 90 kHz count mod 2^32 is `ts`.
fn capture_of(ts: u32, arrival_ns: u64) -> u64 {
    let ticks = arrival_ns as u128 * 90_000 / 1_000_000_000;
    let wrap = 1u128 << 32;
    let mut t = ticks - ticks % wrap + ts as u128;
    if t > ticks {
        t -= wrap;
    }
    (t * 1_000_000_000 / 90_000) as u64
}

fn counter(line: &str, name: &str) -> u64 {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(name)?.strip_prefix('=')?.parse().ok())
        .unwrap_or_else(|| panic!("no {name} in {line:?}"))
}

#[test]
fn the_sim_cameras_rtp_gives_frames_of_the_right_size_and_count_with_poses() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = config(dir.path());
    let ns = Namespace::new();
    // Each drone's RTCP goes to its port + 1: neither port is the other's + 1.
    let (port0, raw) = loop {
        let (p, raw) = (free_port(), UdpSocket::bind("127.0.0.1:0").expect("bind"));
        let q = raw.local_addr().expect("address").port();
        if q.abs_diff(p) > 1 {
            break (p, raw);
        }
    };
    let port1 = raw.local_addr().expect("address").port();

    let got = Arc::new(Mutex::new(Received::default()));
    let pipeline = receiver(port0, got.clone());
    let stop = Arc::new(AtomicBool::new(false));
    let reader = {
        let stop = stop.clone();
        std::thread::spawn(move || read_packets(raw, stop))
    };

    // A stand-in guidance for drone 1: hold commands on drone/1/command; it prints every
    // drone/1/pose it receives.
    let mut guidance = spawn_service(
        &ns,
        "command-feed",
        "command-feed",
        &cfg,
        &[
            "--drone",
            "1",
            "--command",
            "0,0,0,0,hold",
            "--period-ms",
            "50",
        ],
    );
    guidance.expect_ready("command-feed", T);
    let ports = format!("{port0},{port1}");
    let steps = STEPS.to_string();
    let mut cam = spawn_service(
        &ns,
        "sim-camera",
        "skyweave-sim-camera",
        &cfg,
        &[
            "--ports",
            &ports,
            "--max-steps",
            &steps,
            "--bitrate-kbps",
            "800",
        ],
    );
    cam.expect_ready("sim-camera", T);
    let pose = guidance.expect_line("a pose of drone 1", T, |l| l.starts_with("pose "));
    let field = |k: &str| -> f64 {
        skyweave_tests::lines::parse_line(&pose)
            .num(k)
            .unwrap_or_else(|| panic!("no {k} in {pose}"))
    };
    assert_eq!((field("drone"), field("valid")), (1.0, 3.0), "{pose}");
    assert!(
        (field("x") + 10.0).abs() < 1.0 && (field("z") - 15.0).abs() < 1.0,
        "drone 1 starts at (-10, 10, 15): {pose}"
    );
    let done = cam.expect_line("with the run's totals", T, |l| {
        l.starts_with("sim-camera done: ")
    });
    assert!(cam.wait(T).success(), "sim-camera ended badly");
    let sent = counter(&done, "frames_sent");
    assert_eq!(counter(&done, "steps"), STEPS, "{done}");
    assert_eq!(counter(&done, "poses_sent"), 2 * STEPS, "{done}");
    assert!(sent >= STEPS, "most frames sent: {done}");
    assert!(
        counter(&done, "commands_applied") > 0,
        "guidance flies the drone: {done}"
    );

    // Drone 0 through GStreamer: every frame it sent, decoded at the camera's size.
    let frame_bytes = (SIZE.0 as usize * 3).next_multiple_of(4) * SIZE.1 as usize;
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut prev = usize::MAX;
    loop {
        let n = got.lock().expect("lock").sizes.len();
        // Settled: nothing new for 500 ms after the sender ended.
        if n == prev || Instant::now() > deadline {
            break;
        }
        prev = n;
        std::thread::sleep(Duration::from_millis(500));
    }
    let _ = pipeline.set_state(gst::State::Null);
    let decoded = std::mem::take(&mut got.lock().expect("lock").sizes);
    assert!(
        decoded
            .iter()
            .all(|&(w, h, b)| (w, h) == (SIZE.0 as i32, SIZE.1 as i32) && b == frame_bytes),
        "sizes: {:?}",
        &decoded[..decoded.len().min(5)]
    );

    // Drone 1 as raw RTP: one timestamp a frame, each the capture time.
    stop.store(true, Ordering::Relaxed);
    let packets = reader.join().expect("reader");
    assert!(packets.iter().all(|p| p.pt == 96), "payload type 96 only");
    let mut stamps: Vec<u32> = packets.iter().map(|p| p.ts).collect();
    stamps.dedup();
    let frames1 = stamps.len();
    assert_eq!(
        packets.iter().filter(|p| p.marker).count(),
        frames1,
        "one marker (end of frame) per timestamp"
    );
    for p in &packets {
        let capture = capture_of(p.ts, p.arrival_ns);
        let delay = p.arrival_ns - capture;
        assert!(
            delay < 2_000_000_000,
            "packet of ts {} arrived {delay} ns after its capture time",
            p.ts
        );
    }
    let min_delay = packets
        .iter()
        .map(|p| p.arrival_ns - capture_of(p.ts, p.arrival_ns))
        .min()
        .expect("packets");
    eprintln!(
        "sent {sent} frames; drone 0: {} decoded; drone 1: {frames1} frames in {} packets, \
         shortest capture-to-arrival {:.2} ms",
        decoded.len(),
        packets.len(),
        min_delay as f64 / 1e6
    );
    assert_eq!(
        decoded.len() + frames1,
        sent as usize,
        "every frame sent arrived once: {done}"
    );
}
