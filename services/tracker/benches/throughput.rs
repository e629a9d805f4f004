//! Throughput of the `sort` preset (frames per second of `Tracker::update`, parsing
//! excluded) over the MOT15 public detections of the eleven training sequences in
//! `tests/data/mot15` (`<seq>/det.txt`), or another copy named by `SKYWEAVE_MOT15`
//! (`<seq>/det/det.txt` as MOTChallenge ships it). Run beside
//! `tools/reference/bench_reference.py` (from the repository root):
//!
//!     cargo bench -p tracker --bench throughput
//!     python tools/reference/bench_reference.py --sort-py sort.py tests/data/mot15

use std::path::{Path, PathBuf};
use std::time::Instant;

use algorithms::mot::MotFile;
use ipc_types::messages::Detection;
use tracker::{Preset, Tracker};

fn det_files() -> Vec<(String, PathBuf)> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let given = std::env::var_os("SKYWEAVE_MOT15").map(PathBuf::from);
    let fixtures = repo.join("tests/data/mot15");
    let roots = given
        .map(|g| vec![(g.clone(), "det/det.txt"), (g, "det.txt")])
        .unwrap_or_else(|| vec![(fixtures, "det.txt")]);
    for (root, rel) in roots {
        let Ok(rd) = std::fs::read_dir(&root) else {
            continue;
        };
        let mut v: Vec<(String, PathBuf)> = rd
            .filter_map(|e| e.ok())
            .map(|e| {
                (
                    e.file_name().to_string_lossy().into_owned(),
                    e.path().join(rel),
                )
            })
            .filter(|(_, p)| p.is_file())
            .collect();
        if !v.is_empty() {
            v.sort();
            return v;
        }
    }
    Vec::new()
}

fn main() {
    // `cargo bench` passes `--bench`; ignore arguments.
    let files = det_files();
    assert!(!files.is_empty(), "no MOT15 det.txt found");
    let seqs: Vec<(String, Vec<Vec<Detection>>)> = files
        .iter()
        .map(|(name, p)| {
            let f = MotFile::read(p).expect("readable det file");
            let frames = (1..=f.last_frame()).map(|k| f.detections(k)).collect();
            (name.clone(), frames)
        })
        .collect();
    let frames: usize = seqs.iter().map(|s| s.1.len()).sum();
    let reps = std::env::var("SKYWEAVE_BENCH_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    for preset in [Preset::Sort, Preset::Paper, Preset::Byte] {
        let mut best = f64::INFINITY;
        let mut reported = 0usize;
        for _ in 0..reps {
            let start = Instant::now();
            reported = 0;
            for (_, seq) in &seqs {
                let mut t = Tracker::from_preset(preset);
                for dets in seq {
                    reported += std::hint::black_box(t.update(dets, 1.0 / 30.0)).len();
                }
            }
            best = best.min(start.elapsed().as_secs_f64());
        }
        println!(
            "{:<6} {} sequences, {frames} frames, {reported} boxes: best of {reps} {:.4} s = {:.0} frames/s",
            preset.name(),
            seqs.len(),
            best,
            frames as f64 / best
        );
    }
}
