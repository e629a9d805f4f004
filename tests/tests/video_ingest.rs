//! The `video` source of `skyweave-ingest` as a process, fed by real GStreamer senders on
//! loopback: an MP4 made here (size, count, order, the stream's times), RTP on UDP whose
//! sender is killed and restarted (the gap counted, the detector's detections resume), an
//! RTSP server (gst-rtsp-server) over TCP and UDP, and four drones where three streams are
//! broken (a truncated file, garbage on the UDP port, an RTSP URI nobody serves) while the
//! fourth runs on. Frames are read by the `frame-listen` helper, detections by `det-listen`.

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use gstreamer as gst;
use gstreamer::prelude::*;
use gstreamer_app as gst_app;
use gstreamer_rtsp_server as rtsp;
use gstreamer_rtsp_server::prelude::*;
use skyweave_tests::fabric::spawn_service;
use skyweave_tests::lines::{health_counter, parse_line};
use skyweave_tests::proc::{Namespace, Proc, bin};

const T: Duration = Duration::from_secs(30);
const FIXTURE: &str = "services/detector/tests/fixtures/yolov8.onnx";
/// The camera every test deployment gives its drones (the senders send 320x240).
const CAM: (u32, u32) = (160, 120);

/// A deployment of `drones` (id, the lines of its `[[ingest.video]]` after `drone =`), with
/// the fixture detector model.
fn write_config(dir: &Path, ingest: &str, drones: &[(u32, String)]) -> String {
    let mut s = format!(
        "[fabric]\nrate_hz = 15.0\nhealth_interval_ms = 100\n\n[camera]\nwidth = {}\n\
         height = {}\n\n[detector]\nmodel = \"{FIXTURE}\"\nintra_threads = 1\n\n\
         [ingest]\nsource = \"video\"\n{ingest}\n",
        CAM.0, CAM.1
    );
    for (id, lines) in drones {
        s.push_str(&format!("[[ingest.video]]\ndrone = {id}\n{lines}\n"));
    }
    for (id, _) in drones {
        s.push_str(&format!(
            "[[drone]]\nid = {id}\nstart = [{}.0, 0.0, 20.0]\n",
            *id as f64 * 10.0
        ));
    }
    let p = dir.join("video.toml");
    std::fs::write(&p, s).expect("write config");
    p.display().to_string()
}

/// `skyweave-ingest` with its stderr (the log) into `log`, so its messages can be read.
fn ingest(ns: &Namespace, config: &str, log: &Path) -> Proc {
    let mut c = ns.command("sh".into());
    c.arg("-c")
        .arg("exec \"$0\" --config \"$1\" 2>\"$2\"")
        .arg(bin("skyweave-ingest"))
        .arg(config)
        .arg(log);
    let mut p = Proc::spawn("ingest", c);
    p.expect_ready("ingest", T);
    p
}

fn frame_listen(ns: &Namespace, config: &str) -> Proc {
    let mut p = spawn_service(ns, "frame-listen", "frame-listen", config, &[]);
    p.expect_ready("frame-listen", T);
    p
}

/// A `frame ...` line of frame-listen.
#[derive(Debug, Clone)]
struct Frame {
    drone: u32,
    seq: u64,
    w: u32,
    h: u32,
    cap: u64,
    no_pose: bool,
    mean: f64,
    trace_ok: bool,
}

fn parse_frame(l: &str) -> Option<Frame> {
    let f = parse_line(l);
    if f.kind != "frame" {
        return None;
    }
    Some(Frame {
        drone: f.word(0)?.parse().ok()?,
        seq: f.num("seq")?,
        w: f.num("w")?,
        h: f.num("h")?,
        cap: f.num("cap")?,
        no_pose: f.num::<u8>("no_pose")? == 1,
        mean: f.num("mean")?,
        trace_ok: f.get("trace")? == "ok",
    })
}

/// Waits for `n` frames of `drone` (other lines are kept in `seen`).
fn frames_of(p: &mut Proc, drone: u32, n: usize, timeout: Duration) -> Vec<Frame> {
    let mut out = Vec::new();
    let deadline = Instant::now() + timeout;
    while out.len() < n {
        let left = deadline.saturating_duration_since(Instant::now());
        let l = p.expect_line(&format!("{n} frames of drone {drone}"), left, |l| {
            parse_frame(l).is_some_and(|f| f.drone == drone)
        });
        out.extend(parse_frame(&l));
    }
    out
}

/// Waits for a heartbeat of ingest (as frame-listen prints it) that `pred` accepts.
fn health_where(p: &mut Proc, what: &str, pred: impl Fn(&str) -> bool) -> String {
    p.expect_line(what, T, |l| l.starts_with("health ") && pred(l))
}

fn counter(l: &str, name: &str) -> u64 {
    health_counter(l, name).unwrap_or_else(|| panic!("no {name} in {l}"))
}

fn free_udp_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind");
    s.local_addr().expect("addr").port()
}

/// A live RTP/H.264 sender of 320x240 at 15 Hz to `port` on loopback (gst-launch-1.0).
fn rtp_sender(port: u16) -> Proc {
    let mut c = Command::new("gst-launch-1.0");
    c.args(["-q", "videotestsrc", "is-live=true", "pattern=ball", "!"])
        .args(["video/x-raw,width=320,height=240,framerate=15/1", "!"])
        .args(["x264enc", "tune=zerolatency", "speed-preset=ultrafast"])
        .args(["key-int-max=8", "bitrate=300", "!"])
        .args(["rtph264pay", "config-interval=-1", "pt=96", "!"])
        .args(["udpsink", "host=127.0.0.1", &format!("port={port}")]);
    Proc::spawn("rtp-sender", c)
}

/// Writes an MP4 of `n` grey 320x240 frames at 30 Hz, frame `i` of level `level(i)`
/// (x264enc, mp4mux), through GStreamer in this process.
fn make_mp4(path: &Path, n: u64, level: impl Fn(u64) -> u8) {
    gst::init().expect("gst init");
    let desc = format!(
        "appsrc name=src format=time caps=video/x-raw,format=GRAY8,width=320,height=240,framerate=30/1 \
         ! videoconvert ! x264enc speed-preset=ultrafast key-int-max=10 pass=quant quantizer=8 \
         ! h264parse ! mp4mux \
         ! filesink location=\"{}\"",
        path.display()
    );
    let pipeline = gst::parse::launch(&desc)
        .expect("mp4 pipeline")
        .downcast::<gst::Pipeline>()
        .expect("a pipeline");
    let src = pipeline
        .by_name("src")
        .and_then(|e| e.downcast::<gst_app::AppSrc>().ok())
        .expect("appsrc");
    pipeline.set_state(gst::State::Playing).expect("play");
    let frame = gst::ClockTime::from_nseconds(1_000_000_000 / 30);
    for i in 0..n {
        let mut b = gst::Buffer::from_slice(vec![level(i); 320 * 240]);
        {
            let b = b.get_mut().expect("new buffer");
            b.set_pts(frame * i);
            b.set_duration(frame);
        }
        src.push_buffer(b).expect("push");
    }
    src.end_of_stream().expect("eos");
    let bus = pipeline.bus().expect("bus");
    let msg = bus
        .timed_pop_filtered(
            gst::ClockTime::from_seconds(60),
            &[gst::MessageType::Eos, gst::MessageType::Error],
        )
        .expect("the mp4 written within 60 s");
    assert!(matches!(msg.view(), gst::MessageView::Eos(_)), "{msg:?}");
    pipeline.set_state(gst::State::Null).expect("stop");
}

/// An RTSP server on loopback serving a live 320x240 H.264 camera at `/cam`; ends when
/// dropped.
struct RtspServer {
    port: u16,
    main_loop: gst::glib::MainLoop,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl RtspServer {
    fn start() -> Self {
        gst::init().expect("gst init");
        let ctx = gst::glib::MainContext::new();
        let main_loop = gst::glib::MainLoop::new(Some(&ctx), false);
        let server = rtsp::RTSPServer::new();
        server.set_address("127.0.0.1");
        server.set_service("0");
        let factory = rtsp::RTSPMediaFactory::new();
        factory.set_launch(
            "( videotestsrc is-live=true pattern=ball ! video/x-raw,width=320,height=240,\
             framerate=15/1 ! x264enc tune=zerolatency speed-preset=ultrafast key-int-max=8 \
             bitrate=300 ! rtph264pay name=pay0 pt=96 config-interval=-1 )",
        );
        factory.set_shared(true);
        server
            .mount_points()
            .expect("mount points")
            .add_factory("/cam", factory);
        let source = server.attach(Some(&ctx)).expect("attach the RTSP server");
        let port = u16::try_from(server.bound_port()).expect("a bound port");
        let ml = main_loop.clone();
        let thread = std::thread::spawn(move || {
            let _server = server;
            let _source = source;
            ctx.with_thread_default(|| ml.run())
                .expect("the RTSP server's main context");
        });
        Self {
            port,
            main_loop,
            thread: Some(thread),
        }
    }
}

impl Drop for RtspServer {
    fn drop(&mut self) {
        self.main_loop.quit();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn log_text(log: &Path) -> String {
    std::fs::read_to_string(log).unwrap_or_default()
}

#[test]
fn an_mp4_made_by_gstreamer_arrives_whole_in_order_at_the_camera_size_then_ingest_ends() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mp4 = dir.path().join("flight.mp4");
    let level = |i: u64| (20 + 7 * i) as u8;
    make_mp4(&mp4, 30, level);
    let config = write_config(
        dir.path(),
        "pose_max_age_ms = 200",
        &[(0, format!("uri = \"{}\"", mp4.display()))],
    );
    let ns = Namespace::new();
    let mut listen = frame_listen(&ns, &config);
    let log = dir.path().join("ingest.log");
    let mut ing = ingest(&ns, &config, &log);
    let frames = frames_of(&mut listen, 0, 30, T);
    assert_eq!(ing.wait(T).code(), Some(0), "{}", log_text(&log));
    let seqs: Vec<u64> = frames.iter().map(|f| f.seq).collect();
    assert_eq!(seqs, (1..=30).collect::<Vec<_>>());
    for f in &frames {
        assert_eq!((f.w, f.h), CAM, "{f:?}");
        assert!(f.trace_ok, "{f:?}");
        // No autopilot publishes a pose here: every frame is flagged, none placed.
        assert!(f.no_pose, "{f:?}");
    }
    // The file's order: frame i was grey level 20 + 7 i; after H.264 and the colour
    // conversions each frame is brighter than the one before it, by about that step.
    let means: Vec<f64> = frames.iter().map(|f| f.mean).collect();
    for w in means.windows(2) {
        assert!(
            (3.0..12.0).contains(&(w[1] - w[0])),
            "means in order: {means:?}"
        );
    }
    assert!(means[0] < 40.0 && means[29] > 200.0, "{means:?}");
    // Capture times are the file's frame times (1/30 s apart), not when decoding finished.
    for w in frames.windows(2) {
        let dt = w[1].cap as i64 - w[0].cap as i64;
        assert!(
            (dt - 33_333_333).abs() < 1_000_000,
            "{dt} ns between frames"
        );
    }
    let l = health_where(&mut listen, "the decoder named", |l| {
        health_counter(l, "d0_dec_avdec_h264") == Some(1)
    });
    assert_eq!(health_counter(&l, "d0_time_rtp"), Some(1), "{l}");
    let text = log_text(&log);
    assert!(text.contains("end of file after 30 frames"), "{text}");
    assert!(text.contains("H.264 decoder: avdec_h264"), "{text}");
}

#[test]
fn rtp_on_udp_survives_a_sender_killed_and_restarted_and_detections_resume() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_udp_port();
    let config = write_config(
        dir.path(),
        "stream_timeout_ms = 800",
        &[(0, format!("uri = \"udp://127.0.0.1:{port}\""))],
    );
    let ns = Namespace::new();
    let mut dets = spawn_service(&ns, "det-listen", "det-listen", &config, &[]);
    dets.expect_ready("det-listen", T);
    let mut det = spawn_service(&ns, "detector", "skyweave-detector", &config, &[]);
    det.expect_ready("detector", T);
    let mut listen = frame_listen(&ns, &config);
    let log = dir.path().join("ingest.log");
    let _ing = ingest(&ns, &config, &log);
    let sender = rtp_sender(port);
    let first = frames_of(&mut listen, 0, 10, T);
    assert!(first.iter().all(|f| (f.w, f.h) == CAM && f.trace_ok));
    let det_seq = |l: &str| {
        let f = parse_line(l);
        (f.kind == "det" && f.word(0) == Some("0"))
            .then(|| f.num::<u64>("seq"))
            .flatten()
    };
    let l = dets.expect_line("detections of drone 0", T, |l| det_seq(l).is_some());
    let before = det_seq(&l).unwrap_or(0);

    sender.signal(libc::SIGKILL);
    drop(sender);
    let killed = Instant::now();
    let lost = health_where(&mut listen, "the stream lost", |l| {
        health_counter(l, "streams_lost") == Some(1)
    });
    let noticed = killed.elapsed();
    assert_eq!(counter(&lost, "d0_up"), 0, "{lost}");
    assert_eq!(counter(&lost, "stream_gaps"), 0, "{lost}");
    // stream_timeout_ms = 800: noticed after it, and well before twice the timeout plus the
    // heartbeat and the listener's print interval.
    assert!(noticed >= Duration::from_millis(700), "{noticed:?}");
    assert!(noticed < Duration::from_millis(3000), "{noticed:?}");
    let frames_then = counter(&lost, "d0_frames");

    let _sender = rtp_sender(port);
    let back = health_where(&mut listen, "the stream back", |l| {
        health_counter(l, "stream_gaps") == Some(1) && health_counter(l, "d0_up") == Some(1)
    });
    eprintln!(
        "sender killed: loss seen by the listener after {noticed:?}; gap {} ms, {} reconnects",
        counter(&back, "stream_gap_ms"),
        counter(&back, "stream_reconnects")
    );
    assert!(counter(&back, "stream_gap_ms") >= 800, "{back}");
    assert!(counter(&back, "stream_reconnects") >= 1, "{back}");
    assert!(counter(&back, "d0_frames") > frames_then, "{back}");
    // The restart is one process all along: same ingest pid, seq numbers go on.
    let after = frames_of(&mut listen, 0, 5, T);
    assert!(after[0].seq > first[9].seq, "{after:?}");
    dets.expect_line("detections after the restart", T, |l| {
        det_seq(l).is_some_and(|s| s > before + 5 && s > after[0].seq)
    });
    let text = log_text(&log);
    assert!(
        text.contains(&format!("drone 0: \"udp://127.0.0.1:{port}\": lost")),
        "{text}"
    );
}

#[test]
fn an_rtsp_server_on_loopback_is_read_over_tcp_and_udp_and_timed_by_its_sender_reports() {
    let server = RtspServer::start();
    let dir = tempfile::tempdir().expect("tempdir");
    let uri = format!("rtsp://127.0.0.1:{}/cam", server.port);
    let config = write_config(
        dir.path(),
        "",
        &[
            (0, format!("uri = \"{uri}\"\nrtsp_transport = \"tcp\"")),
            (1, format!("uri = \"{uri}\"\nrtsp_transport = \"udp\"")),
        ],
    );
    let ns = Namespace::new();
    let mut listen = frame_listen(&ns, &config);
    let log = dir.path().join("ingest.log");
    let _ing = ingest(&ns, &config, &log);
    for d in [0, 1] {
        let f = frames_of(&mut listen, d, 10, T);
        assert!(f.iter().all(|f| (f.w, f.h) == CAM && f.trace_ok), "{f:?}");
        assert!(
            f.windows(2)
                .all(|w| w[1].seq == w[0].seq + 1 && w[1].cap > w[0].cap)
        );
    }
    let l = health_where(&mut listen, "both streams up", |l| {
        health_counter(l, "d0_up") == Some(1) && health_counter(l, "d1_up") == Some(1)
    });
    assert_eq!(counter(&l, "streams_up"), 2, "{l}");
    assert_eq!(counter(&l, "stream_errors"), 0, "{}", log_text(&log));
    // gst-rtsp-server sends RTCP sender reports (its wall clock as NTP, every few seconds):
    // once they come, both sessions' frames are timed by them.
    let l = health_where(&mut listen, "both streams timed by RTCP", |l| {
        health_counter(l, "d0_time_rtcp") == Some(1) && health_counter(l, "d1_time_rtcp") == Some(1)
    });
    assert_eq!(
        (counter(&l, "d0_time_rtp"), counter(&l, "d1_time_rtp")),
        (0, 0),
        "{l}"
    );
}

#[test]
fn a_truncated_file_garbage_on_udp_and_an_unreachable_rtsp_uri_are_counted_and_a_good_stream_runs_on()
 {
    let dir = tempfile::tempdir().expect("tempdir");
    let whole = dir.path().join("whole.mp4");
    make_mp4(&whole, 60, |i| (i * 4) as u8);
    let bytes = std::fs::read(&whole).expect("read mp4");
    let cut: PathBuf = dir.path().join("cut.mp4");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write the cut file");
    let (good, garbage) = (free_udp_port(), free_udp_port());
    // Nobody listens there: bound and closed again.
    let closed = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a port")
        .port();
    let rtsp_uri = format!("rtsp://127.0.0.1:{closed}/nobody");
    let config = write_config(
        dir.path(),
        "stream_timeout_ms = 1000",
        &[
            (0, format!("uri = \"udp://127.0.0.1:{good}\"")),
            (1, format!("uri = \"{}\"", cut.display())),
            (2, format!("uri = \"udp://127.0.0.1:{garbage}\"")),
            (3, format!("uri = \"{rtsp_uri}\"")),
        ],
    );
    let ns = Namespace::new();
    let mut listen = frame_listen(&ns, &config);
    let log = dir.path().join("ingest.log");
    let _ing = ingest(&ns, &config, &log);
    let _sender = rtp_sender(good);
    frames_of(&mut listen, 0, 5, T);
    // Garbage (not RTP) on drone 2's port, until ingest has counted some.
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    let deadline = Instant::now() + T;
    let counted = loop {
        for _ in 0..20 {
            let mut junk = [0u8; 200];
            for b in junk.iter_mut() {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                *b = x as u8;
            }
            // Never RTP version 2: the first two bits are 0.
            junk[0] &= 0x3f;
            sock.send_to(&junk, ("127.0.0.1", garbage)).expect("send");
        }
        let l = listen.expect_line("a heartbeat", T, |l| l.starts_with("health "));
        if health_counter(&l, "rtp_invalid").is_some_and(|n| n > 0)
            && health_counter(&l, "stream_errors").is_some_and(|n| n >= 2)
        {
            break l;
        }
        assert!(Instant::now() < deadline, "not counted: {l}");
    };
    assert_eq!(counter(&counted, "d2_frames"), 0, "{counted}");
    assert_eq!(counter(&counted, "d3_frames"), 0, "{counted}");
    // The good stream runs on after all that.
    let then = counter(&counted, "d0_frames");
    let later = health_where(&mut listen, "drone 0 still streaming", |l| {
        health_counter(l, "d0_frames").is_some_and(|n| n >= then + 10)
            && health_counter(l, "d0_up") == Some(1)
    });
    // The unreachable server is tried again, with back-off.
    let later = if counter(&later, "stream_reconnects") == 0 {
        health_where(&mut listen, "a reconnect", |l| {
            health_counter(l, "stream_reconnects").is_some_and(|n| n >= 1)
        })
    } else {
        later
    };
    assert_eq!(counter(&later, "d1_up"), 0, "{later}");
    let text = log_text(&log);
    assert!(
        text.contains(&format!("drone 3: \"{rtsp_uri}\"")),
        "the RTSP error names drone and URI: {text}"
    );
    assert!(
        text.contains(&format!("drone 1: \"{}\"", cut.display())),
        "the file error names drone and file: {text}"
    );
    assert!(
        text.contains(&format!("drone 2: \"udp://127.0.0.1:{garbage}\"")),
        "{text}"
    );
}

/// A free UDP port on loopback whose next port is free too (RTP, RTCP): bound together
/// and released.
fn free_udp_pair() -> u16 {
    loop {
        let a = UdpSocket::bind("127.0.0.1:0").expect("bind");
        let p = a.local_addr().expect("addr").port();
        if p < u16::MAX && UdpSocket::bind(("127.0.0.1", p + 1)).is_ok() {
            return p;
        }
    }
}

/// The sim camera's RTCP sender reports (to the RTP port + 1, ingest's default
/// `rtcp_port`) time drone 0's frames: health says `d0_time_rtcp=1`, and every frame's
/// capture time is within 1 ms of the capture time the sender printed for it. The RTCP
/// mapping is exact to one 90 kHz tick (11 us) plus the two processes' readings of
/// CLOCK_REALTIME - CLOCK_MONOTONIC (each the tightest of three back-to-back reads, a few
/// us), which differ only if the wall clock is stepped during the test; no delay of the
/// machine enters it, so a loaded machine cannot make it flake. The jitter buffer's own
/// mapping, which this replaces, is late by the first packet's capture-to-arrival delay
/// (render, encode, send: milliseconds here).
#[test]
fn rtcp_sender_reports_give_the_frames_the_senders_capture_times() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ns = Namespace::new();
    let port = free_udp_pair();
    let config = write_config(
        dir.path(),
        "stream_timeout_ms = 2000",
        &[(0, format!("uri = \"udp://127.0.0.1:{port}\""))],
    );
    let log = dir.path().join("ingest.log");
    let mut listen = frame_listen(&ns, &config);
    let _ingest = ingest(&ns, &config, &log);
    let ports = port.to_string();
    let mut cam = spawn_service(
        &ns,
        "sim-camera",
        "skyweave-sim-camera",
        &config,
        &[
            "--ports",
            &ports,
            "--max-steps",
            "120",
            "--bitrate-kbps",
            "300",
            "--print-captures",
        ],
    );
    cam.expect_ready("sim-camera", T);
    let l = health_where(&mut listen, "frames timed by the sender's reports", |l| {
        health_counter(l, "d0_time_rtcp") == Some(1)
    });
    assert_eq!(counter(&l, "d0_time_rtp"), 0, "{l}");
    let frames = frames_of(&mut listen, 0, 30, T);
    let done = cam.expect_line("with the run's totals", T, |l| {
        l.starts_with("sim-camera done: ")
    });
    assert!(cam.wait(T).success(), "sim-camera ended badly");
    let reports = done
        .split_whitespace()
        .find_map(|w| w.strip_prefix("reports_sent=")?.parse::<u64>().ok());
    assert!(reports.is_some_and(|n| n >= 2), "{done}");
    let truth: Vec<u64> = cam
        .seen
        .iter()
        .filter_map(|l| l.strip_prefix("capture drone=0 ns=")?.parse().ok())
        .collect();
    assert!(truth.len() >= 100, "the sender's captures: {}", truth.len());
    let mut worst = 0;
    for f in &frames {
        let err = truth
            .iter()
            .map(|&t| t.abs_diff(f.cap))
            .min()
            .expect("captures");
        assert!(
            err < 1_000_000,
            "frame {} timed {} ns off the nearest capture the sender printed",
            f.seq,
            err
        );
        worst = worst.max(err);
    }
    assert!(
        frames.windows(2).all(|w| w[0].cap < w[1].cap),
        "capture times increase"
    );
    eprintln!(
        "{} frames timed by RTCP: at most {:.3} ms from the sender's capture times",
        frames.len(),
        worst as f64 / 1e6
    );
}
