//! `skyweave-tracker --drone 0 --preset deepsort` as a real process, fed by `det-feed` (two
//! walking boxes) with no embedder running: every frame waits `--embeddings-wait-ms` for
//! its embeddings, then is tracked by motion and IoU alone, and is still answered, in
//! order, with the same two identities, confirmed after Deep SORT's n_init (3); the frames
//! and detections without embeddings are counted in health.

use std::time::Duration;

use skyweave_tests::fabric::{FABRIC, config, spawn_service};
use skyweave_tests::lines::{collect_until_done, expect_counters, parse_line};
use skyweave_tests::proc::Namespace;

const T: Duration = Duration::from_secs(30);

/// `(id, state letter, hits)` of one track.
type TrackRow = (u64, char, u32);

/// `(seq, tracks)` of one `tracks ...` line.
fn parse(line: &str) -> Option<(u64, Vec<TrackRow>)> {
    let f = parse_line(line);
    if f.kind != "tracks" {
        return None;
    }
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
                ))
            })
            .collect::<Option<_>>()?,
    };
    Some((f.num("seq")?, tracks))
}

#[test]
fn deepsort_without_an_embedder_tracks_by_motion_and_counts_it() {
    let ns = Namespace::new();
    let _trk = spawn_service(
        &ns,
        "tracker",
        "skyweave-tracker",
        &config(FABRIC),
        &[
            "--drone",
            "0",
            "--preset",
            "deepsort",
            "--embeddings-wait-ms",
            "30",
        ],
    );
    let mut feed = spawn_service(
        &ns,
        "det-feed",
        "det-feed",
        &config(FABRIC),
        &["--frames", "20", "--health", "tracker-0"],
    );
    feed.expect_ready("det-feed", T);
    let lines = collect_until_done(&mut feed, "tracks", T, parse);
    let seqs: Vec<u64> = lines.iter().map(|l| l.0).collect();
    assert_eq!(seqs, (1..=20).collect::<Vec<_>>());
    for (seq, tracks) in &lines {
        let mut ids: Vec<u64> = tracks.iter().map(|t| t.0).collect();
        ids.sort();
        assert_eq!(ids, [1, 2], "frame {seq}: {tracks:?}");
        for &(id, state, hits) in tracks {
            // Deep SORT counts the birth as a hit: hits = seq; confirmed at 3.
            assert_eq!(hits as u64, *seq, "track {id} frame {seq}");
            let want = if *seq < 3 { 't' } else { 'c' };
            assert_eq!(state, want, "track {id} frame {seq}");
        }
    }
    expect_counters(
        &mut feed,
        T,
        &[
            ("messages_in", 20),
            ("tracks_out", 20),
            ("frames_with_embeddings", 0),
            ("frames_no_embeddings", 20),
            ("embeddings_timeout", 20),
            ("embeddings_skipped", 0),
            ("embeddings_left_out", 0),
            ("dets_no_embedding", 40),
        ],
    );
}
