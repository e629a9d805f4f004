//! Appearance over the fabric into the global tracker's fusion, real processes: a real
//! `skyweave-global-tracker` with `[global] appearance` and `appearance-feed`, which
//! publishes two drones' targets where a third person stands 1.2 m from one of the two that
//! drone 0 sees, seen by drone 1 only (see its documentation). Without the tracks'
//! appearance, Algorithm 1 takes that person for a duplicate: two objects. With
//! `drone/{d}/track_embeddings` arriving beside the targets, the person looks like neither
//! of the other two and is kept: three.

use std::time::Duration;

use skyweave_tests::fabric::{config, spawn_service};
use skyweave_tests::lines::parse_line;
use skyweave_tests::proc::Namespace;

const T: Duration = Duration::from_secs(20);
const CFG: &str = "tests/configs/global-appearance.toml";

/// `(step, count)` of a `global ...` line.
fn global(line: &str) -> Option<(u64, u32)> {
    let f = parse_line(line);
    (f.kind == "global").then_some(())?;
    Some((f.num("step")?, f.num("count")?))
}

#[test]
fn the_tracks_appearance_reaches_the_fusion_and_keeps_a_third_person_apart() {
    let ns = Namespace::new();
    let cfg = config(CFG);
    let mut gt = spawn_service(&ns, "global-tracker", "skyweave-global-tracker", &cfg, &[]);
    let mut feed = spawn_service(&ns, "appearance-feed", "appearance-feed", &cfg, &[]);
    // Past start-up (every track is reported in SORT's first min_hits steps).
    let steady = |count: u32| move |l: &str| global(l).is_some_and(|(s, c)| s > 8 && c == count);
    feed.expect_line("without appearance: two objects", T, steady(2));
    for _ in 0..10 {
        let l = feed.expect_line("a global step", T, |l| global(l).is_some());
        assert_eq!(global(&l).map(|g| g.1), Some(2), "{l}");
    }
    feed.signal(libc::SIGTERM);
    feed.wait(T);

    let mut feed = spawn_service(
        &ns,
        "appearance-feed",
        "appearance-feed",
        &cfg,
        &["--embeddings"],
    );
    feed.expect_line("with appearance: three objects", T, |l| {
        global(l).is_some_and(|(_, c)| c == 3)
    });
    for _ in 0..10 {
        let l = feed.expect_line("a global step", T, |l| global(l).is_some());
        assert_eq!(global(&l).map(|g| g.1), Some(3), "{l}");
    }
    feed.signal(libc::SIGTERM);
    gt.signal(libc::SIGTERM);
    assert!(gt.wait(T).success());
}
