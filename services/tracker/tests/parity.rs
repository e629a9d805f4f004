//! Box-for-box parity with the reference SORT (abewley/sort `sort.py`, run by
//! `tools/reference/run_sort.py`; outputs in `tests/data/sort-reference/`).
//!
//! Set `SKYWEAVE_PARITY_DETS=<dir>` and `SKYWEAVE_PARITY_REF=<dir>` to also check every
//! `<dir>/<seq>/det/det.txt` against `<ref>/<seq>.txt` (e.g. all 11 MOT15 sequences).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use algorithms::mot::MotFile;
use tracker::{Preset, Tracker};

const TOL: f64 = 0.01 + 1e-6;

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data")
}

#[derive(Debug, Clone, Copy)]
struct Row {
    id: i64,
    b: [f64; 4],
}

fn parse_out(text: &str) -> HashMap<u32, Vec<Row>> {
    let mut m: HashMap<u32, Vec<Row>> = HashMap::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let f: Vec<f64> = line.split(',').map(|x| x.trim().parse().unwrap()).collect();
        m.entry(f[0] as u32).or_default().push(Row {
            id: f[1] as i64,
            b: [f[2], f[3], f[4], f[5]],
        });
    }
    m
}

/// Compares two outputs: same boxes in every frame (within TOL) and the same partition of
/// boxes into identities (a bijection between reference and our ids over the sequence).
fn compare(seq: &str, ours: &str, reference: &str) -> usize {
    let a = parse_out(ours);
    let r = parse_out(reference);
    let mut frames: Vec<u32> = a.keys().chain(r.keys()).copied().collect();
    frames.sort_unstable();
    frames.dedup();
    let mut ref_to_ours: HashMap<i64, i64> = HashMap::new();
    let mut ours_to_ref: HashMap<i64, i64> = HashMap::new();
    let mut boxes = 0;
    for f in frames {
        let empty = Vec::new();
        let ra = a.get(&f).unwrap_or(&empty);
        let rr = r.get(&f).unwrap_or(&empty);
        assert_eq!(
            ra.len(),
            rr.len(),
            "{seq} frame {f}: {} boxes, reference {}",
            ra.len(),
            rr.len()
        );
        let mut used = vec![false; ra.len()];
        for x in rr {
            let k = ra
                .iter()
                .enumerate()
                .position(|(k, y)| !used[k] && (0..4).all(|c| (x.b[c] - y.b[c]).abs() <= TOL))
                .unwrap_or_else(|| {
                    panic!("{seq} frame {f}: reference box {x:?} not in ours {ra:?}")
                });
            used[k] = true;
            let ours_id = ra[k].id;
            let prev = *ref_to_ours.entry(x.id).or_insert(ours_id);
            assert_eq!(
                prev, ours_id,
                "{seq} frame {f}: reference id {} split",
                x.id
            );
            let prev = *ours_to_ref.entry(ours_id).or_insert(x.id);
            assert_eq!(
                prev, x.id,
                "{seq} frame {f}: our id {ours_id} merges two reference ids"
            );
            boxes += 1;
        }
    }
    boxes
}

fn run_sort(det: &Path) -> String {
    let file = MotFile::read(det).unwrap();
    assert!(file.bad_lines.is_empty());
    let mut t = Tracker::from_preset(Preset::Sort);
    let mut out = Vec::new();
    tracker::file_mode::track_file(&file, &mut t, 1.0, &mut out).unwrap();
    String::from_utf8(out).unwrap()
}

#[test]
fn sort_matches_reference_on_committed_mot15_sequences() {
    let d = data_dir();
    let seqs = ["TUD-Campus", "TUD-Stadtmitte", "KITTI-17", "ETH-Sunnyday"];
    for seq in seqs {
        let ours = run_sort(&d.join("mot15").join(seq).join("det.txt"));
        let reference =
            std::fs::read_to_string(d.join("sort-reference").join(format!("{seq}.txt"))).unwrap();
        let n = compare(seq, &ours, &reference);
        assert!(n > 100, "{seq}: only {n} boxes compared");
    }
}

#[test]
fn sort_matches_reference_on_extra_sequences_when_given() {
    let (Ok(dets), Ok(refs)) = (
        std::env::var("SKYWEAVE_PARITY_DETS"),
        std::env::var("SKYWEAVE_PARITY_REF"),
    ) else {
        return;
    };
    let mut checked = 0;
    for e in std::fs::read_dir(&dets).unwrap() {
        let seq_dir = e.unwrap().path();
        let seq = seq_dir.file_name().unwrap().to_string_lossy().to_string();
        let reference = Path::new(&refs).join(format!("{seq}.txt"));
        if !reference.exists() {
            continue;
        }
        let ours = run_sort(&seq_dir.join("det/det.txt"));
        let n = compare(&seq, &ours, &std::fs::read_to_string(reference).unwrap());
        eprintln!("{seq}: {n} boxes identical to the reference");
        checked += 1;
    }
    assert!(checked > 0);
}
