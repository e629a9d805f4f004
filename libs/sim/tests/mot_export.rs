//! MOTChallenge export: deterministic, gt = the labelled sim truth, detections as noisy as
//! the noise parameters say.

use std::collections::BTreeMap;
use std::path::Path;

use ipc_types::DeploymentConfig;
use sim::dataset::labelled;
use sim::mot_export::{DetectionNoise, export_mot};
use sim::{SimConfig, Simulator};

fn default_config() -> DeploymentConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/default.toml");
    DeploymentConfig::load(&p).unwrap()
}

/// One MOTChallenge line: frame, id, left, top, width, height, conf (x, y, z must be -1).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Row {
    frame: u64,
    id: i64,
    ltwh: [f64; 4],
    conf: f64,
}

fn read_rows(path: &Path) -> Vec<Row> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 10, "{}: {l}", path.display());
            assert_eq!(&f[7..], ["-1", "-1", "-1"], "{l}");
            let n = |i: usize| -> f64 { f[i].parse().unwrap() };
            Row {
                frame: f[0].parse().unwrap(),
                id: f[1].parse().unwrap(),
                ltwh: [n(2), n(3), n(4), n(5)],
                conf: n(6),
            }
        })
        .collect()
}

fn read_dir_files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for d in std::fs::read_dir(dir).unwrap() {
        let d = d.unwrap().path();
        for f in ["gt/gt.txt", "det/det.txt", "seqinfo.ini"] {
            let name = format!("{}/{f}", d.file_name().unwrap().to_string_lossy());
            out.insert(name, std::fs::read(d.join(f)).unwrap());
        }
    }
    out
}

#[test]
fn export_is_deterministic_and_the_noise_seed_only_changes_detections() {
    let cfg = default_config();
    let world: SimConfig = cfg.section().unwrap();
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let noise = DetectionNoise::default();
    let sa = export_mot(&cfg, &world, a.path(), 15, &noise).unwrap();
    let sb = export_mot(&cfg, &world, b.path(), 15, &noise).unwrap();
    assert_eq!(sa, sb);
    let (fa, fb) = (read_dir_files(a.path()), read_dir_files(b.path()));
    assert_eq!(fa.len(), 4 * 3);
    assert_eq!(fa, fb);

    let other = DetectionNoise { seed: 7, ..noise };
    export_mot(&cfg, &world, c.path(), 15, &other).unwrap();
    let fc = read_dir_files(c.path());
    for d in 0..4 {
        let gt = format!("drone{d}/gt/gt.txt");
        let det = format!("drone{d}/det/det.txt");
        assert_eq!(fa[&gt], fc[&gt], "{gt}");
        assert_ne!(fa[&det], fc[&det], "{det}");
    }
}

#[test]
fn gt_is_the_labelled_truth_and_detections_follow_the_noise() {
    let cfg = default_config();
    let world: SimConfig = cfg.section().unwrap();
    // Short (debug-build rendering is slow), so with more misses and false positives than
    // the default for the counts to say something.
    let steps = 45u64;
    let dir = tempfile::tempdir().unwrap();
    let noise = DetectionNoise {
        miss_rate: 0.3,
        false_per_frame: 1.0,
        duplicate_rate: 0.05,
        ..DetectionNoise::default()
    };
    let s = export_mot(&cfg, &world, dir.path(), steps, &noise).unwrap();
    assert_eq!((s.sequences, s.frames), (4, steps));
    assert_eq!(s.gt_boxes, s.true_detections + s.missed);
    assert_eq!(
        s.detections,
        s.true_detections + s.duplicates + s.false_positives
    );

    // gt.txt against an independent run of the simulator: ids are actor ids + 1.
    let mut sim = Simulator::new(&cfg).unwrap();
    let gts: Vec<Vec<Row>> = (0..4)
        .map(|i| {
            read_rows(
                &dir.path()
                    .join(format!("drone{}/gt/gt.txt", sim.drone_id(i))),
            )
        })
        .collect();
    let mut next = [0usize; 4];
    for frame in 1..=steps {
        sim.step(1.0 / cfg.fabric.rate_hz);
        for (i, rows) in gts.iter().enumerate() {
            for b in sim.truth_boxes(i).unwrap().iter().filter(|b| labelled(b)) {
                let r = rows[next[i]];
                next[i] += 1;
                assert_eq!((r.frame, r.id), (frame, b.actor_id as i64 + 1), "{r:?}");
                assert_eq!(r.conf, 1.0);
                let want = [b.bbox.x1, b.bbox.y1, b.bbox.width(), b.bbox.height()];
                for (got, want) in r.ltwh.iter().zip(want) {
                    assert!((got - want as f64).abs() < 0.006, "{r:?} vs {b:?}");
                }
            }
        }
    }
    for (i, rows) in gts.iter().enumerate() {
        assert_eq!(next[i], rows.len(), "drone index {i}: extra gt lines");
    }
    assert_eq!(gts.iter().map(Vec::len).sum::<usize>(), s.gt_boxes);

    // det.txt: MOTChallenge detections in the frame, with scores in the documented ranges.
    let mut dets = 0;
    for i in 0..4 {
        let cam = sim.camera(i);
        let rows = read_rows(
            &dir.path()
                .join(format!("drone{}/det/det.txt", sim.drone_id(i))),
        );
        for r in &rows {
            assert_eq!(r.id, -1);
            assert!((1..=steps).contains(&r.frame), "{r:?}");
            let [l, t, w, h] = r.ltwh;
            assert!(w >= 1.0 && h >= 1.0 && l >= 0.0 && t >= 0.0, "{r:?}");
            assert!(l + w <= cam.width as f64 + 0.01, "{r:?}");
            assert!(t + h <= cam.height as f64 + 0.01, "{r:?}");
            assert!((0.1..=0.99).contains(&r.conf), "{r:?}");
        }
        assert!(rows.windows(2).all(|p| p[0].frame <= p[1].frame));
        dets += rows.len();
    }
    assert_eq!(dets, s.detections);

    // Counts as the rates say: binomial misses and duplicates, Poisson false positives,
    // within five standard deviations.
    let gt = s.gt_boxes as f64;
    let frames = (4 * steps) as f64;
    let (miss, dup, fp) = (
        noise.miss_rate as f64,
        noise.duplicate_rate as f64,
        noise.false_per_frame as f64,
    );
    let within = |got: usize, mean: f64, var: f64| (got as f64 - mean).abs() < 5.0 * var.sqrt();
    assert!(s.gt_boxes > 500, "{s}");
    let detected = gt * (1.0 - miss);
    assert!(
        within(s.true_detections, detected, gt * miss * (1.0 - miss)),
        "{s}"
    );
    assert!(within(s.false_positives, frames * fp, frames * fp), "{s}");
    assert!(
        within(s.duplicates, detected * dup, detected * dup * (1.0 - dup)),
        "{s}"
    );
    let expect = detected * (1.0 + dup) + frames * fp;
    let var = gt * miss * (1.0 - miss) + detected * dup + frames * fp;
    assert!(
        within(s.detections, expect, var),
        "{} vs {expect}: {s}",
        s.detections
    );
}

#[test]
fn no_noise_gives_the_truth_back_and_heavy_noise_loses_more() {
    let cfg = default_config();
    let world: SimConfig = cfg.section().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let clean = DetectionNoise {
        jitter: 0.0,
        miss_rate: 0.0,
        false_per_frame: 0.0,
        duplicate_rate: 0.0,
        ..DetectionNoise::default()
    };
    let s = export_mot(&cfg, &world, dir.path(), 10, &clean).unwrap();
    assert_eq!((s.detections, s.missed), (s.gt_boxes, 0));
    let gt = read_rows(&dir.path().join("drone0/gt/gt.txt"));
    let det = read_rows(&dir.path().join("drone0/det/det.txt"));
    assert_eq!(gt.len(), det.len());
    for (g, d) in gt.iter().zip(&det) {
        assert_eq!((g.frame, g.ltwh), (d.frame, d.ltwh));
        assert!((0.6..=0.99).contains(&d.conf));
    }

    let light = export_mot(&cfg, &world, dir.path(), 20, &DetectionNoise::light()).unwrap();
    let heavy = export_mot(&cfg, &world, dir.path(), 20, &DetectionNoise::heavy()).unwrap();
    assert_eq!(light.gt_boxes, heavy.gt_boxes);
    assert!(heavy.missed > 2 * light.missed.max(1), "{light} / {heavy}");
    assert!(
        heavy.false_positives > 5 * light.false_positives.max(1),
        "{light} / {heavy}"
    );

    let bad = DetectionNoise {
        jitter: f32::NAN,
        ..DetectionNoise::default()
    };
    assert!(export_mot(&cfg, &world, dir.path(), 1, &bad).is_err());
}

/// A detector's boxes go to det.txt as they come (per drone and frame, with their scores),
/// gt.txt is the same sim truth as the noise export's, and a failing detector is reported
/// with the frame it failed on.
#[test]
fn detected_export_writes_the_detector_boxes_beside_the_same_truth() {
    use sim::mot_export::export_mot_detected;
    let mut cfg = default_config();
    cfg.drones.truncate(2);
    let world: SimConfig = cfg.section().unwrap();
    let (noisy, detected) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    export_mot(&cfg, &world, noisy.path(), 12, &DetectionNoise::default()).unwrap();
    let mut calls = 0u64;
    // A "detector" that reports each drone's labelled truth boxes, shrunk by a pixel, and
    // scores them by drone index, so the det.txt lines can be told apart.
    let s = export_mot_detected(&cfg, &world, detected.path(), 12, |sim: &mut Simulator| {
        calls += 1;
        (0..sim.drone_count())
            .map(|i| {
                Ok(sim
                    .truth_boxes(i)
                    .map_err(|e| e.to_string())?
                    .iter()
                    .filter(|b| labelled(b))
                    .map(|b| {
                        let mut d = b.bbox;
                        d.x1 += 1.0;
                        (d, 0.5 + i as f32 / 10.0)
                    })
                    .collect())
            })
            .collect()
    })
    .unwrap();
    assert_eq!(calls, 12, "one detector call per step");
    assert_eq!(s.gt_boxes, s.detections, "{s}");
    for (i, d) in cfg.drones.iter().enumerate() {
        let seq = format!("drone{}", d.id);
        let gt = read_rows(&detected.path().join(&seq).join("gt/gt.txt"));
        assert_eq!(gt, read_rows(&noisy.path().join(&seq).join("gt/gt.txt")));
        let det = read_rows(&detected.path().join(&seq).join("det/det.txt"));
        assert_eq!(det.len(), gt.len());
        for (g, r) in gt.iter().zip(&det) {
            assert_eq!((r.frame, r.id), (g.frame, -1));
            assert!((r.ltwh[0] - g.ltwh[0] - 1.0).abs() < 0.011, "{r:?} {g:?}");
            assert!((r.conf - (0.5 + i as f64 / 10.0)).abs() < 1e-3, "{r:?}");
        }
    }
    let failing = tempfile::tempdir().unwrap();
    let mut n = 0;
    let err = export_mot_detected(&cfg, &world, failing.path(), 12, |_| {
        n += 1;
        if n == 5 {
            Err("model gone".into())
        } else {
            Ok(vec![Vec::new(); 2])
        }
    })
    .unwrap_err();
    assert_eq!(err.to_string(), "frame 5: detector: model gone");
}
