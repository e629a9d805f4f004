//! `skyweave-global-tracker` as a real process in a running fabric: `global-feed` publishes
//! four drones' tracks (six people; drone d sees people d..d+2, so person 0 is seen by
//! drone 0 alone), four real `skyweave-localizer`s turn them into targets, the global
//! tracker fuses them, and `global-feed` prints every `global/tracks` message. Drone 0's
//! localizer is SIGKILLed: drone 0 drops out of the fusion, the count falls to the five
//! people the others see; restarted, drone 0 is back and the count recovers to six.

use std::time::Duration;

use skyweave_tests::fabric::{GLOBAL, command, config, run_to_exit, spawn_service};
use skyweave_tests::lines::parse_line;
use skyweave_tests::proc::{Namespace, Proc};

const T: Duration = Duration::from_secs(20);

fn localizer(ns: &Namespace, drone: u32) -> Proc {
    let d = drone.to_string();
    let name = format!("localizer-{drone}");
    spawn_service(
        ns,
        &name,
        "skyweave-localizer",
        &config(GLOBAL),
        &["--drone", &d],
    )
}

/// `(step, count, drones mask, contributors)` of a `global ...` line.
fn global(line: &str) -> Option<(u64, u32, u32, String)> {
    let f = parse_line(line);
    if f.kind != "global" {
        return None;
    }
    let mask = u32::from_str_radix(f.get("drones")?.trim_start_matches("0b"), 2).ok()?;
    Some((
        f.num("step")?,
        f.num("count")?,
        mask,
        f.get("contributors")?.to_string(),
    ))
}

#[test]
fn the_global_count_falls_when_a_drone_s_localizer_dies_and_recovers_when_it_is_back() {
    let ns = Namespace::new();
    let cfg = config(GLOBAL);
    let mut gt = spawn_service(&ns, "global-tracker", "skyweave-global-tracker", &cfg, &[]);
    let mut locs: Vec<Proc> = (0..4).map(|d| localizer(&ns, d)).collect();
    let mut feed = spawn_service(&ns, "global-feed", "global-feed", &cfg, &[]);
    // Past start-up (SORT reports every track in its first min_hits steps, and drones join
    // one by one), with the drone-0 tracks present or gone as asked.
    let is = |count: u32, mask: u32, drone0: bool| {
        move |l: &str| {
            global(l).is_some_and(|(s, c, m, who)| {
                s > 10 && c == count && m == mask && who.contains("0:1") == drone0
            })
        }
    };
    let l = feed.expect_line(
        "with all four drones and six people",
        T,
        is(6, 0b1111, true),
    );
    let (_, _, _, contributors) = global(&l).unwrap_or_default();
    // Person 0 comes from drone 0's track 1 alone; drone 3's people are 3, 4, 5.
    for c in ["0:1", "3:4", "3:5", "3:6"] {
        assert!(contributors.split(',').any(|x| x == c), "{c} in {l}");
    }

    locs[0].signal(libc::SIGKILL);
    locs[0].wait(T);
    // Person 0's track is deleted after max_age steps without drone 0.
    let l = feed.expect_line("without drone 0: five people", T, is(5, 0b1110, false));
    let (_, _, _, contributors) = global(&l).unwrap_or_default();
    assert!(!contributors.contains("0:"), "{l}");

    locs[0] = localizer(&ns, 0);
    feed.expect_line("drone 0 back, six people again", T, is(6, 0b1111, true));

    gt.signal(libc::SIGTERM);
    assert!(
        gt.wait(T).success(),
        "global tracker did not end cleanly on SIGTERM"
    );
    feed.signal(libc::SIGTERM);
    for l in &mut locs {
        l.signal(libc::SIGTERM);
    }
}

#[test]
fn a_bad_config_exits_2_with_one_line() {
    let ns = Namespace::new();
    let c = command(
        &ns,
        "skyweave-global-tracker",
        "/nonexistent/skyweave.toml",
        &[],
    );
    let out = run_to_exit(c);
    assert_eq!(out.code, Some(2));
    let err = &out.stderr;
    assert!(err.contains("/nonexistent/skyweave.toml"), "{err}");
}
