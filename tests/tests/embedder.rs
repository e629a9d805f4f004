//! The embedder in a real fabric: `skyweave-ingest`'s simulated frames of four drones, the
//! detector process with `[embedder] enabled` (its boxes from the `yolov8.onnx` fixture
//! model: constant boxes, 1 + 1 + 0 + 2 per step, see tools/make-detector-fixtures.py) and
//! the bundled re-id model; `emb-listen` reads `drone/{d}/embeddings`. One unit embedding per
//! detection, in the detections' message keyed by the same seq; with a cap of 3 crops a step,
//! the fourth box is counted as left out, on its frame's message and in the detector's health.
//! A step the embedder's thread left out whole (its queue of one, latest wins: every
//! detection left out, no crops) may come between on a loaded machine; it is checked as such.
//! (Same-person crops nearer than different-person ones: services/embedder/tests/sim_crops.rs,
//! which knows the simulator's identities.)

use std::path::Path;
use std::time::{Duration, Instant};

use skyweave_tests::fabric::spawn_service;
use skyweave_tests::lines::{expect_health, health_counter, parse_line};
use skyweave_tests::proc::{Namespace, Proc};

const T: Duration = Duration::from_secs(60);
const FIXTURE: &str = "services/detector/tests/fixtures/yolov8.onnx";
/// The fixture's boxes per drone (detector_service.rs has them).
const BOXES: [u32; 4] = [1, 1, 0, 2];

fn write_config(dir: &Path, cap: usize) -> String {
    let mut s = format!(
        "[fabric]\nrate_hz = 10.0\nhealth_interval_ms = 200\n\n[camera]\nwidth = 128\nheight = 72\n\n\
         [sim]\nactors = 2\ntrees = 0\n\n[detector]\nmodel = \"{FIXTURE}\"\nintra_threads = 1\n\
         conf_threshold = 0.25\nbatch_timeout_ms = 80\n\n[embedder]\nenabled = true\n\
         model = \"models/reid-small-64x32-int8.onnx\"\nmax_crops_per_step = {cap}\n\n"
    );
    for (i, yaw) in [-135.0, -45.0, 45.0, 135.0].iter().enumerate() {
        let (x, y) = [(10.0, 10.0), (-10.0, 10.0), (-10.0, -10.0), (10.0, -10.0)][i];
        s.push_str(&format!(
            "[[drone]]\nid = {i}\nstart = [{x}, {y}, 15.0]\nyaw_deg = {yaw}\n"
        ));
    }
    let p = dir.join(format!("cap{cap}.toml"));
    std::fs::write(&p, s).expect("write config");
    p.display().to_string()
}

#[derive(Debug)]
struct Emb {
    drone: u32,
    seq: u64,
    n: u32,
    left: u32,
    present: u32,
    /// Crops of the whole step (0: the step was left out whole, the embedder's thread busy).
    crops: u32,
    ok: bool,
}

impl Emb {
    /// A step the embedder's thread left out whole (a newer one replaced it in its queue of
    /// one): every detection left out, no crops.
    fn left_out_whole(&self) -> bool {
        self.crops == 0 && self.present == 0 && self.left == self.n
    }
}

fn parse_emb(l: &str) -> Option<Emb> {
    let f = parse_line(l);
    if f.kind != "emb" {
        return None;
    }
    Some(Emb {
        drone: f.word(0)?.parse().ok()?,
        seq: f.num("seq")?,
        n: f.num("n")?,
        left: f.num("left")?,
        present: f.num("present")?,
        crops: f.num("crops")?,
        ok: ["unit", "zeros", "trace"]
            .iter()
            .all(|k| f.get(k) == Some("ok")),
    })
}

/// The fabric with a cap of `cap`; the embeddings until every drone has `per_drone` of
/// embedded steps (steps left out whole on a loaded machine come with them), and the
/// processes (still running).
fn run(cap: usize, per_drone: usize) -> (Vec<Emb>, Proc, Running) {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = write_config(dir.path(), cap);
    let ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &cfg, &[]);
    let mut det = spawn_service(&ns, "detector", "skyweave-detector", &cfg, &[]);
    det.expect_ready("detector", T);
    let mut listen = spawn_service(&ns, "listen", "emb-listen", &cfg, &[]);
    let end = Instant::now() + T;
    let mut out: Vec<Emb> = Vec::new();
    while Instant::now() < end
        && !(0..4).all(|d| {
            let embedded = out.iter().filter(|e| e.drone == d && !e.left_out_whole());
            embedded.count() >= per_drone
        })
    {
        let l = listen.expect_line("an emb line", T, |_| true);
        if let Some(e) = parse_emb(&l) {
            out.push(e);
        }
    }
    (out, listen, (ingest, det, dir, ns))
}

/// The ingest and detector processes, the config's directory and the namespace, kept until
/// the test ends.
type Running = (Proc, Proc, tempfile::TempDir, Namespace);

#[test]
fn every_detection_gets_one_unit_embedding_keyed_by_its_frame() {
    let (embs, _listen, _running) = run(128, 3);
    for d in 0..4u32 {
        let mine: Vec<&Emb> = embs.iter().filter(|e| e.drone == d).collect();
        assert!(mine.len() >= 3, "drone {d}: {mine:?}");
        for e in &mine {
            assert!(e.ok, "{e:?}");
            assert_eq!(e.n, BOXES[d as usize], "{e:?}");
            if !e.left_out_whole() {
                assert_eq!((e.present, e.left), (e.n, 0), "{e:?}");
            }
        }
        // Keyed by the frame: one message per seq, in order.
        assert!(mine.windows(2).all(|w| w[0].seq < w[1].seq), "{mine:?}");
    }
}

#[test]
fn a_cap_of_three_crops_leaves_the_fourth_box_out_and_counts_it() {
    let (embs, mut listen, _running) = run(3, 3);
    for e in &embs {
        assert!(e.ok, "{e:?}");
        assert_eq!(e.n, BOXES[e.drone as usize], "{e:?}");
        assert_eq!(e.present + e.left, e.n, "{e:?}");
        if e.left_out_whole() {
            continue;
        }
        // In turns across the drones: every drone's first box is among a step's first three
        // crops; only drone 3's second box can be the fourth.
        let most_left = u32::from(e.drone == 3);
        assert!(e.left <= most_left, "{e:?}");
    }
    // A full step (all four drones) leaves it out.
    assert!(
        embs.iter()
            .any(|e| e.drone == 3 && e.left == 1 && !e.left_out_whole()),
        "{embs:?}"
    );
    let h = expect_health(&mut listen, "the detector's embedder counters", T, |l| {
        health_counter(l, "crops_left_out").is_some_and(|n| n >= 1)
    });
    let crops = health_counter(&h, "embed_crops");
    assert!(crops.is_some_and(|c| (1..=3).contains(&c)), "{h}");
}
