//! `skyweave-tracker --drone 0` as a real process, fed frame by frame by `det-feed` (two
//! walking boxes; the feeder sends a frame once the tracks of the previous one came back,
//! and prints every `tracks` message and heartbeat it receives).

use std::time::Duration;

use skyweave_tests::fabric::{
    FABRIC, command, config, expect_answers, restart_under_feed, run_to_exit, spawn_service,
};
use skyweave_tests::lines::{collect_until_done, expect_counters, health_counter, parse_line};
use skyweave_tests::proc::{Namespace, Proc};

const T: Duration = Duration::from_secs(20);

fn tracker(ns: &Namespace, name: &str) -> Proc {
    spawn_service(
        ns,
        name,
        "skyweave-tracker",
        &config(FABRIC),
        // The paper's parameters (min_hits 7) are what these tests count on.
        &["--drone", "0", "--preset", "paper"],
    )
}

fn feeder(ns: &Namespace, args: &[&str]) -> Proc {
    let mut p = spawn_service(ns, "det-feed", "det-feed", &config(FABRIC), args);
    p.expect_ready("det-feed", T);
    p
}

/// One `tracks ...` line of the feeder.
#[derive(Debug)]
struct Line {
    seq: u64,
    origin_ok: bool,
    trace_ok: bool,
    follow: (String, u64),
    /// `(id, state letter, hits, x1)`.
    tracks: Vec<(u64, char, u32, f32)>,
}

fn parse(line: &str) -> Option<Line> {
    let f = parse_line(line);
    if f.kind != "tracks" {
        return None;
    }
    let (status, followed) = f.get("follow")?.split_once(':')?;
    let tracks = match f.get("tracks")? {
        "-" => Vec::new(),
        list => list
            .split(',')
            .map(|t| {
                let p: Vec<&str> = t.split(':').collect();
                Some((
                    p.first()?.parse().ok()?,
                    p.get(1)?.chars().next()?,
                    p.get(2)?.parse().ok()?,
                    p.get(3)?.parse().ok()?,
                ))
            })
            .collect::<Option<_>>()?,
    };
    Some(Line {
        seq: f.num("seq")?,
        origin_ok: f.get("origin_ok")? == "1",
        trace_ok: f.get("trace_ok")? == "1",
        follow: (status.to_string(), followed.parse().ok()?),
        tracks,
    })
}

/// The feeder's `tracks` lines until `done`.
fn collect(feed: &mut Proc) -> Vec<Line> {
    collect_until_done(feed, "tracks", T, parse)
}

/// Where the feeder draws box A (left, walking right) and B (right, walking left).
fn expected_x1(seq: u64, id: u64) -> f32 {
    let k = (seq % 100) as f32;
    if id == 1 {
        50.0 + 4.0 * k
    } else {
        550.0 - 4.0 * k
    }
}

#[test]
fn two_walking_boxes_keep_ids_confirm_after_min_hits_carry_origin_and_follow_the_selection() {
    let ns = Namespace::new();
    let _trk = tracker(&ns, "tracker");
    let mut feed = feeder(
        &ns,
        &[
            "--frames",
            "44",
            // Ten frames never reach the tracker: 40 px of motion, more than a box width.
            "--skip",
            "15-24",
            "--select",
            "30:2",
            "--select",
            "36:0",
            "--health",
            "tracker-0",
        ],
    );
    let lines = collect(&mut feed);

    let seqs: Vec<u64> = lines.iter().map(|l| l.seq).collect();
    let want: Vec<u64> = (1..=14).chain(25..=44).collect();
    assert_eq!(seqs, want, "one tracks message per frame sent, in order");
    for l in &lines {
        assert!(
            l.origin_ok,
            "origin (seq, capture, pose, camera) not carried: {l:?}"
        );
        assert!(l.trace_ok, "trace not carried or not stamped: {l:?}");
        // The same two identities throughout, also across the gap.
        let mut ids: Vec<u64> = l.tracks.iter().map(|t| t.0).collect();
        ids.sort();
        assert_eq!(ids, [1, 2], "{l:?}");
        for &(id, _, _, x1) in &l.tracks {
            let want = expected_x1(l.seq, id);
            assert!(
                (x1 - want).abs() < 8.0,
                "track {id} at {x1}, box at {want}: {l:?}"
            );
        }
    }
    // Tentative until seven matches (the paper's min_hits 7: born at frame 1, matched at
    // frames 2..=8), confirmed from then on, the gap included.
    for l in &lines {
        for &(id, state, hits, _) in &l.tracks {
            if l.seq < 8 {
                assert_eq!((state, hits), ('t', l.seq as u32 - 1), "track {id}: {l:?}");
            } else {
                assert_eq!(state, 'c', "track {id}: {l:?}");
                assert!(hits >= 7, "{l:?}");
            }
        }
    }
    // Headless: nothing followed until a track is confirmed, then the first confirmed one;
    // the selection switches to track 2, clearing it returns to the first confirmed one.
    for l in &lines {
        let want = match l.seq {
            ..=7 => ("idle", 0),
            8..=29 => ("following", 1),
            30..=35 => ("following", 2),
            _ => ("following", 1),
        };
        assert_eq!((l.follow.0.as_str(), l.follow.1), want, "{l:?}");
    }
    expect_counters(
        &mut feed,
        T,
        &[
            ("messages_in", 34),
            ("tracks_out", 34),
            ("frames_gap", 10),
            ("selections", 2),
            ("overflow", 0),
        ],
    );
}

#[test]
fn a_tracker_killed_mid_stream_is_restarted_and_publishes_again_within_a_second() {
    let ns = Namespace::new();
    let first = tracker(&ns, "tracker-a");
    // Endless; a frame every 50 ms while nobody answers.
    let mut feed = feeder(&ns, &["--reply-timeout-ms", "50"]);
    let back = restart_under_feed(&mut feed, first, "tracks", T, || tracker(&ns, "tracker-b"));
    let took = back.took;
    eprintln!("the restarted tracker published after {took:?}");
    assert!(
        took < Duration::from_secs(1),
        "the restarted tracker took {took:?} to publish"
    );
    // A fresh tracker: its tracks start over.
    let l = parse(&back.answer).expect("tracks line");
    assert!(l.origin_ok && l.trace_ok, "{l:?}");
    assert!(
        l.tracks.iter().all(|t| t.2 == 0),
        "not a fresh tracker: {l:?}"
    );
    // Both keep running: the stream goes on and tracks get confirmed again.
    for l in expect_answers(&mut feed, "tracks", 10, l.seq, T) {
        parse(&l).expect("tracks line");
    }
    feed.expect_line("confirmed tracks from the restarted tracker", T, |l| {
        parse(l).is_some_and(|l| l.tracks.iter().any(|t| t.1 == 'c'))
    });
}

#[test]
fn bad_detections_are_counted_and_skipped_and_the_next_good_message_is_processed() {
    let ns = Namespace::new();
    let _trk = tracker(&ns, "tracker");
    let mut feed = feeder(
        &ns,
        &[
            "--frames",
            "12",
            // Before frame 4 a message with a corrupt list length; frames 5 and 6 carry a
            // NaN and an inverted box besides the good ones; before frame 7 another drone's
            // message, before 8 frame 7 again, before 9 frame 7 once more (now late).
            "--bad",
            "4:corrupt",
            "--bad",
            "5:nan",
            "--bad",
            "6:inverted",
            "--bad",
            "7:drone",
            "--bad",
            "8:dup",
            "--bad",
            "9:old",
            "--health",
            "tracker-0",
        ],
    );
    let lines = collect(&mut feed);
    let seqs: Vec<u64> = lines.iter().map(|l| l.seq).collect();
    assert_eq!(
        seqs,
        (1..=12).collect::<Vec<_>>(),
        "every good frame answered once, none of the bad messages"
    );
    for l in &lines {
        assert!(l.origin_ok && l.trace_ok, "{l:?}");
        let mut ids: Vec<u64> = l.tracks.iter().map(|t| t.0).collect();
        ids.sort();
        assert_eq!(ids, [1, 2], "a bad box became a track: {l:?}");
        assert!(l.tracks.iter().all(|t| t.3.is_finite()), "{l:?}");
    }
    let health = expect_counters(
        &mut feed,
        T,
        &[
            ("messages_in", 16),
            ("tracks_out", 12),
            ("corrupt_list", 1),
            ("invalid_box", 2),
            ("wrong_drone", 1),
            ("duplicate_seq", 1),
            ("out_of_order", 1),
            ("frames_gap", 0),
        ],
    );
    // Still the same process, still beating.
    let pid = health_counter(&health, "pid");
    let beat = health_counter(&health, "beat");
    feed.expect_line("a later heartbeat of the same tracker", T, |l| {
        health_counter(l, "pid") == pid && health_counter(l, "beat") > beat
    });
}

#[test]
fn a_tracker_for_a_drone_missing_from_the_config_exits_2_naming_file_and_flag() {
    let ns = Namespace::new();
    let out = run_to_exit(command(
        &ns,
        "skyweave-tracker",
        &config(FABRIC),
        &["--drone", "9"],
    ));
    assert_eq!(out.code, Some(2), "{}", out.stderr);
    let line = out.error_line();
    assert!(
        line.contains("fabric.toml") && line.contains("--drone") && line.contains("id = 9"),
        "{line}"
    );
}

#[test]
fn sigterm_ends_the_tracker_with_exit_0() {
    let ns = Namespace::new();
    let mut trk = tracker(&ns, "tracker");
    let mut feed = feeder(&ns, &["--frames", "3"]);
    feed.expect_line("done", T, |l| l == "done");
    trk.signal(libc::SIGTERM);
    assert_eq!(trk.wait(T).code(), Some(0));
}
