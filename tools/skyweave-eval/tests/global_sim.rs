//! The global tracker over a simulated scenario, in process
//! (`configs/scenarios/global-cross-truth.toml`: four corner drones, six actors crossing
//! the centre, eight trees). Fed the actors' true positions, the paper's method
//! (Algorithm 1 + SORT in world coordinates) must count right in every step and keep
//! every identity: the paper's "cross path without localization error" result.
//! Fed the truth boxes through the per-drone tracker and the localizer, the same
//! scenario must still track every actor (each paired within 1 m) in most steps.

use std::path::Path;

use ipc_types::DeploymentConfig;
use skyweave_eval::global::{GlobalRunOptions, InputMode, run_sim};

fn scenario() -> DeploymentConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs/scenarios/global-cross-truth.toml");
    DeploymentConfig::load(&p).unwrap()
}

fn options(mode: InputMode) -> GlobalRunOptions {
    GlobalRunOptions {
        steps: 150,
        dt_s: 0.1,
        mode,
        min_visible: 0.3,
        match_m: 1.0,
        tracker: tracker::Preset::Paper,
    }
}

#[test]
fn exact_positions_give_the_right_count_in_every_step_and_no_identity_switch() {
    let cfg = scenario();
    let runs = run_sim(
        &cfg,
        &options(InputMode::Truth),
        &[("paper".into(), cfg.section().unwrap())],
        None,
    )
    .unwrap();
    let r = &runs[0];
    assert_eq!(r.frames.len(), 150);
    // The scene is not trivial: cameras miss actors (occlusion, the area under a drone).
    let all: u32 = r.frames.iter().map(|f| f.all_cameras).sum();
    let seen: u32 = r.frames.iter().map(|f| f.detections).sum();
    assert!(seen < all, "{seen} of {all}");
    assert_eq!(r.count_share(), 1.0);
    assert_eq!(r.mot.switches, 0);
    assert_eq!((r.mot.false_positives, r.mot.misses), (0, 0));
    assert_eq!(r.metrics().idf1, 1.0);
}

#[test]
fn localized_truth_boxes_are_tracked_within_a_metre() {
    let cfg = scenario();
    let runs = run_sim(
        &cfg,
        &options(InputMode::Boxes),
        &[("paper".into(), cfg.section().unwrap())],
        None,
    )
    .unwrap();
    let m = runs[0].metrics();
    assert!(m.mota > 0.9, "MOTA {}", m.mota);
    assert!(runs[0].count_share() > 0.8, "{}", runs[0].count_share());
}

/// Multi-view evidence (`[global] multi_view_evidence`) holds back one camera's still
/// object inside other cameras' footprints; the actors of this scene, some hidden from all
/// cameras but one by its trees for a while, walk: none of them may be held back. Fed the
/// exact positions, the count stays right in every step; fed the localized truth boxes, it
/// counts as well as without the option.
#[test]
fn multi_view_evidence_holds_back_no_real_person() {
    let cfg = scenario();
    let plain: global_tracker::GlobalConfig = cfg.section().unwrap();
    let evid = global_tracker::GlobalConfig {
        multi_view_evidence: true,
        ..plain
    };
    let variants = [("paper".to_string(), plain), ("evidence".to_string(), evid)];
    let truth = run_sim(&cfg, &options(InputMode::Truth), &variants, None).unwrap();
    assert_eq!(truth[1].count_share(), 1.0);
    assert_eq!(truth[1].mot.false_positives + truth[1].mot.misses, 0);
    let boxes = run_sim(&cfg, &options(InputMode::Boxes), &variants, None).unwrap();
    assert!(
        boxes[1].count_share() >= boxes[0].count_share(),
        "{} < {}",
        boxes[1].count_share(),
        boxes[0].count_share()
    );
    assert!(boxes[1].mot.misses <= boxes[0].mot.misses);
}
