//! The tracker presets against simulator truth: one drone of `configs/default.toml`,
//! 150 steps (5 s), detections from `sim::mot_export` with the default noise (jitter
//! 5 %, miss 10 %, 0.2 false positives per frame), tracked and scored as
//! `tools/sim-mot-table.sh` does.
//!
//! The floors guard against regressions in the exporter, the trackers or the metrics; they
//! sit well below what was measured and are not tuned values. The paper preset scores low
//! on MOTA by design: with min_hits 7 and independent per-frame drop-outs a track is
//! reported only after 7 consecutive detections (0.9^7 = 48 % of frames).

use std::path::Path;

use algorithms::mot::MotFile;
use ipc_types::DeploymentConfig;
use sim::SimConfig;
use sim::mot_export::{DetectionNoise, export_mot};
use skyweave_eval::mot::{MotCounts, evaluate};
use tracker::file_mode::track_file;
use tracker::{Preset, Tracker};

fn run(preset: Preset, seq: &Path) -> MotCounts {
    let det = MotFile::read(&seq.join("det/det.txt")).unwrap();
    let gt = MotFile::read(&seq.join("gt/gt.txt")).unwrap();
    assert!(det.bad_lines.is_empty() && gt.bad_lines.is_empty());
    let mut out = Vec::new();
    track_file(
        &det,
        &mut Tracker::from_preset(preset),
        1.0 / 30.0,
        &mut out,
    )
    .unwrap();
    let hyp = MotFile::parse(out.as_slice()).unwrap();
    evaluate(&gt, &hyp, 0.5)
}

#[test]
fn presets_reach_a_mota_floor_against_sim_truth() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/default.toml");
    let mut cfg = DeploymentConfig::load(&p).unwrap();
    cfg.drones.truncate(1);
    let world: SimConfig = cfg.section().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = export_mot(&cfg, &world, dir.path(), 150, &DetectionNoise::default()).unwrap();
    assert!(s.gt_boxes > 300, "{s}");
    let seq = dir.path().join("drone0");
    let mut scores = Vec::new();
    for preset in [Preset::Sort, Preset::Paper, Preset::Byte] {
        let c = run(preset, &seq);
        let m = c.metrics();
        eprintln!(
            "{:<5} MOTA {:.3} IDF1 {:.3} IDSW {} FP {} FN {} MOTP(IoU%) {:.1}",
            preset.name(),
            m.mota,
            m.idf1,
            c.switches,
            c.false_positives,
            c.misses,
            m.motp_iou_percent
        );
        scores.push((preset, c));
    }
    let get = |p: Preset| scores.iter().find(|(q, _)| *q == p).unwrap().1;
    let (sort, paper, byte) = (get(Preset::Sort), get(Preset::Paper), get(Preset::Byte));
    // Measured (2026-12, this seed): MOTA sort 0.680, paper 0.441, byte 0.706; IDF1 sort
    // 0.619, paper 0.578, byte 0.800; MOTP about 86 % IoU. Floors, not targets.
    assert!(sort.metrics().mota > 0.55, "sort {:?}", sort.metrics());
    assert!(paper.metrics().mota > 0.30, "paper {:?}", paper.metrics());
    assert!(byte.metrics().mota > 0.55, "byte {:?}", byte.metrics());
    assert!(byte.metrics().idf1 > 0.65, "byte {:?}", byte.metrics());
    for (p, c) in &scores {
        assert!(
            c.metrics().motp_iou_percent > 75.0,
            "{p:?} {:?}",
            c.metrics()
        );
        assert!(c.false_positives < 30, "{p:?} {c:?}");
    }
}

/// The presets on the bundled detector's boxes of rendered frames (`skyweave-eval
/// mot-export`, the `[detector]` of the default config run as the service runs it) against
/// sim truth, four drones summed. Measured (60 steps): stride-8 model MOTA sort 0.867,
/// byte 0.920; stride-4 model (2026-12-15) 0.816 / 0.862, IDF1 0.905 / 0.930; its fine-tuned
/// successor with the default config's flip TTA 0.937 / 0.936, IDF1 0.956 / 0.967; stage 3
/// 0.950 / 0.952, IDF1 0.964 / 0.976. Floors well below that, not targets; longer runs: `DETS=detector tools/sim-mot-table.sh`.
#[test]
fn presets_track_the_bundled_detectors_boxes_against_sim_truth() {
    use sim::mot_export::export_mot_detected;
    use skyweave_eval::detector_boxes::DetectorBoxes;
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/default.toml");
    let cfg = DeploymentConfig::load(&p).unwrap();
    let mut d = cfg.section::<detector::DetectorConfig>().unwrap();
    d.model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/person-832.onnx");
    let mut boxes = DetectorBoxes::new(&cfg, &d).expect("bundled detector (cargo xtask setup)");
    let world: SimConfig = cfg.section().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s =
        export_mot_detected(&cfg, &world, dir.path(), 60, |sim| boxes.detect_boxes(sim)).unwrap();
    assert_eq!(s.sequences, cfg.drones.len());
    assert!(s.gt_boxes > 800 && s.detections > 600, "{s}");
    for preset in [Preset::Sort, Preset::Byte] {
        let mut sum = MotCounts::default();
        for d in &cfg.drones {
            sum.add(&run(preset, &dir.path().join(format!("drone{}", d.id))));
        }
        let m = sum.metrics();
        eprintln!(
            "{:<5} MOTA {:.3} IDF1 {:.3} IDSW {} FP {} FN {} of {}",
            preset.name(),
            m.mota,
            m.idf1,
            sum.switches,
            sum.false_positives,
            sum.misses,
            sum.objects
        );
        assert!(m.mota > 0.55 && m.idf1 > 0.55, "{preset:?} {m:?}");
        assert!(m.motp_iou_percent > 65.0, "{preset:?} {m:?}");
    }
}
