//! End to end through shared memory with the bundled detector: `skyweave-ingest` runs the
//! default deployment (four drones, fixed seed 42) for 50 steps in consumer pacing,
//! `skyweave-detector` runs `models/person-832.onnx` on the 2x2 mosaics, and `det-recorder`
//! joins every drone's detections with the sim truth (the boxes ingest's dataset export
//! labels). The recall against that truth must reach 0.9 (issue 3, Tests).

use std::time::Duration;

use skyweave_eval::det_files::{read_ground_truth, read_predictions};
use skyweave_eval::detect::{DetectOptions, evaluate};
use skyweave_tests::fabric::{DEFAULT, spawn_service};
use skyweave_tests::proc::{Namespace, repo};

const MODEL: &str = "models/person-832.onnx";
const STEPS: u64 = 50;
const DRONES: u64 = 4;
const MIN_RECALL: f64 = 0.9;
/// Ready lines (model load and warm-up).
const T: Duration = Duration::from_secs(120);
/// The whole run: 50 steps of four 640x360 frames through one 832 inference each.
const RUN: Duration = Duration::from_secs(600);

/// configs/default.toml with ingest in consumer pacing for `STEPS` steps, a batch timeout
/// long enough that every step's four frames make one full batch, and message buffers deep
/// enough that the recorder may fall behind by a whole run without losing a message:
/// consumer pacing waits for the frames' consumer (the detector), not for the recorder,
/// and on a loaded machine a buffer of 4 lost detections (seen in CI: 197 of 200 frames).
fn write_config(dir: &std::path::Path) -> String {
    let text = std::fs::read_to_string(repo().join(DEFAULT)).expect("default");
    let pacing = "pacing = \"realtime\"";
    let timeout = "batch_timeout_ms = 50 ";
    let buffer = "message_buffer = 4\n";
    let budget = "shm_budget_mib = 64 ";
    assert!(
        text.contains(pacing)
            && text.contains(timeout)
            && text.contains(buffer)
            && text.contains(budget),
        "default.toml changed"
    );
    let text = text
        .replace(
            pacing,
            &format!("pacing = \"consumers\"\nmax_steps = {STEPS}"),
        )
        .replace(timeout, "batch_timeout_ms = 5000 ")
        .replace(buffer, &format!("message_buffer = {}\n", STEPS + 4))
        // The budget bounds every topic of the deployment at that depth (about 143 MiB);
        // this run opens only the frames, detections and truth.
        .replace(budget, "shm_budget_mib = 256 ");
    assert!(text.contains(&format!("model = \"{MODEL}\"")));
    let p = dir.join("detector-recall.toml");
    std::fs::write(&p, text).expect("write config");
    p.display().to_string()
}

#[test]
fn bundled_detector_finds_the_simulated_actors_with_recall_at_least_0_9() {
    assert!(
        repo().join(MODEL).is_file(),
        "{MODEL} is missing: it is trained and exported by tools/train-detector (models/README.md)"
    );
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = write_config(dir.path());
    let out = dir.path().join("rec");
    let frames = (STEPS * DRONES).to_string();
    let mut rec = spawn_service(
        &ns,
        "det-recorder",
        "det-recorder",
        &cfg,
        &[
            "--out",
            out.to_str().unwrap(),
            "--frames",
            &frames,
            // A lost message fails the test within a minute instead of hanging it.
            "--idle-exit-s",
            "60",
        ],
    );
    rec.expect_ready("det-recorder", T);
    let mut det = spawn_service(&ns, "skyweave-detector", "skyweave-detector", &cfg, &[]);
    det.expect_ready("detector", T);
    let _ingest = spawn_service(&ns, "skyweave-ingest", "skyweave-ingest", &cfg, &[]);
    let done = rec.expect_line("done", RUN, |l| l.starts_with("done "));
    assert_eq!(done, format!("done {frames}"));
    assert!(rec.wait(T).success());

    let gt = read_ground_truth(&out.join("labels")).expect("labels");
    let preds = read_predictions(&out.join("predictions"), &gt).expect("predictions");
    assert!(
        gt.malformed.is_empty() && preds.malformed.is_empty(),
        "{:?} {:?}",
        gt.malformed,
        preds.malformed
    );
    assert_eq!(gt.images as u64, STEPS * DRONES);
    assert!(
        gt.boxes.len() as u64 >= STEPS * DRONES,
        "{} truth boxes in {} frames: too few actors in view to measure recall",
        gt.boxes.len(),
        gt.images
    );
    let r = evaluate(&gt.boxes, &preds.boxes, &DetectOptions::default());
    let m = r.all;
    eprintln!(
        "detector recall: {} frames, GT {}, TP {}, FP {}, FN {}, recall {:.4}, precision {:.4}, \
         F1 {:.4}, AP@0.5 all-point {:.4}, COCO-101 {:.4}",
        gt.images,
        m.positives,
        m.tp,
        m.fp,
        m.fn_,
        m.recall,
        m.precision,
        m.f1,
        m.ap_all_point.unwrap_or(0.0),
        m.ap_coco101.unwrap_or(0.0)
    );
    assert!(
        m.recall >= MIN_RECALL,
        "recall {:.4} < {MIN_RECALL} ({} of {} truth boxes found; {m:?})",
        m.recall,
        m.tp,
        m.positives
    );
}
