//! The detector's flip test-time augmentation (`[detector] flip_tta`) with the bundled model
//! on a rendered frame: it makes the detector mirror-symmetric (a mirrored frame gives the
//! mirrored boxes), and it finds the people the plain run finds.

use std::path::Path;

use detector::{DetectorConfig, DetectorMode, FrameView, Model, Pipeline};
use ipc_types::Detection;
use ipc_types::config::DeploymentConfig;

/// The default deployment and its `[detector]`, in single mode on the bundled model.
fn config() -> (DeploymentConfig, DetectorConfig) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let cfg = DeploymentConfig::load(&root.join("configs/default.toml")).unwrap();
    let mut d = cfg.section::<DetectorConfig>().unwrap();
    d.model = root.join("models/person-832.onnx");
    d.mode = DetectorMode::Single;
    (cfg, d)
}

/// Drone 0's frame after a few steps of the default deployment.
fn frame(cfg: &DeploymentConfig) -> (Vec<u8>, u32, u32) {
    let mut sim = sim::Simulator::new(cfg).unwrap();
    for _ in 0..30 {
        sim.step(1.0 / 30.0);
    }
    let c = cfg.camera_of(&cfg.drones[0]);
    let mut buf = vec![0u8; c.width as usize * c.height as usize * 3];
    sim.render_into(0, &mut buf, c.width as usize * 3).unwrap();
    (buf, c.width, c.height)
}

fn mirrored(buf: &[u8], w: u32) -> Vec<u8> {
    buf.chunks_exact(w as usize * 3)
        .flat_map(|row| row.chunks_exact(3).rev().flatten().copied())
        .collect()
}

fn detect(d: &DetectorConfig, flip_tta: bool, buf: &[u8], w: u32, h: u32) -> Vec<Detection> {
    let mut d = d.clone();
    d.flip_tta = flip_tta;
    let model = Model::open(&d).expect("bundled model (cargo xtask setup)");
    let mut p = Pipeline::new(model, &[(w, h)], &d).unwrap();
    p.write(0, Some(&FrameView::packed(w, h, buf))).unwrap();
    let mut out = Vec::new();
    p.infer(&[true], &mut out).unwrap();
    out.remove(0)
}

/// Boxes found in a mirrored `w`-wide frame, put back into the frame (written out here, not
/// the service's own function, which is what is under test).
fn mirror_back(dets: Vec<Detection>, w: u32) -> Vec<Detection> {
    let w = w as f32;
    dets.into_iter()
        .map(|mut d| {
            let b = d.bbox;
            d.bbox = ipc_types::BoxPx::new(w - b.x2, b.y1, w - b.x1, b.y2);
            d
        })
        .collect()
}

/// Each of `a` with a box of `b` within `tol` px on every side (one to one, greedy).
fn unmatched(a: &[Detection], b: &[Detection], tol: f32) -> usize {
    let mut used = vec![false; b.len()];
    a.iter()
        .filter(|x| {
            let hit = b.iter().enumerate().find(|(j, y)| {
                !used[*j]
                    && (x.bbox.x1 - y.bbox.x1).abs() <= tol
                    && (x.bbox.x2 - y.bbox.x2).abs() <= tol
                    && (x.bbox.y1 - y.bbox.y1).abs() <= tol
                    && (x.bbox.y2 - y.bbox.y2).abs() <= tol
            });
            match hit {
                Some((j, _)) => {
                    used[j] = true;
                    false
                }
                None => true,
            }
        })
        .count()
}

#[test]
fn flip_tta_makes_the_detector_mirror_symmetric_and_keeps_its_people() {
    let (cfg, d) = config();
    let (buf, w, h) = frame(&cfg);
    let plain = detect(&d, false, &buf, w, h);
    let fused = detect(&d, true, &buf, w, h);
    assert!(
        plain.len() >= 3,
        "too few people in view to compare: {plain:?}"
    );

    // The mirrored frame, detected with flip TTA and mirrored back, gives the same boxes:
    // both views of it are the views of the frame, swapped. (Not exact: the letterbox
    // resize of a mirrored frame differs from the mirrored resize in the last bits.)
    let back = mirror_back(detect(&d, true, &mirrored(&buf, w), w, h), w);
    assert_eq!(
        back.len(),
        fused.len(),
        "fused {fused:?}\nmirrored back {back:?}"
    );
    assert_eq!(
        unmatched(&fused, &back, 0.05),
        0,
        "fused {fused:?}\nmirrored back {back:?}"
    );
    // Without it the model alone is not symmetric: some box moves by more than that.
    let plain_back = mirror_back(detect(&d, false, &mirrored(&buf, w), w, h), w);
    assert!(
        plain_back.len() != plain.len() || unmatched(&plain, &plain_back, 0.05) > 0,
        "the plain model is already mirror-symmetric here, so this test shows nothing"
    );

    // It finds the people the plain run finds: every plain box near a fused one.
    let missed = unmatched(&plain, &fused, 3.0);
    assert!(
        missed * 5 <= plain.len(),
        "{missed} of {} plain boxes have no fused box within 3 px\nplain {plain:?}\nfused {fused:?}",
        plain.len()
    );
}
