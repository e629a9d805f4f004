//! The tracker's presets scored on MOT15 TUD-Campus with its ground truth: the `sort`
//! preset reproduces the reference SORT's published MOTA of 62.7.

use std::path::Path;

use algorithms::mot::MotFile;
use skyweave_eval::mot::evaluate;
use tracker::file_mode::track_file;
use tracker::{Preset, Tracker};

fn score(preset: Preset, seq: &str) -> skyweave_eval::mot::MotCounts {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data/mot15")
        .join(seq);
    let det = MotFile::read(&d.join("det.txt")).unwrap();
    let gt = MotFile::read(&d.join("gt.txt")).unwrap();
    let mut out = Vec::new();
    track_file(&det, &mut Tracker::from_preset(preset), 1.0, &mut out).unwrap();
    let hyp = MotFile::parse(out.as_slice()).unwrap();
    evaluate(&gt, &hyp, 0.5)
}

#[test]
fn sort_scores_the_published_mota_on_tud_campus() {
    let c = score(Preset::Sort, "TUD-Campus");
    let m = c.metrics();
    assert!((m.mota * 100.0 - 62.7).abs() < 0.05, "MOTA {}", m.mota);
    assert_eq!((c.false_positives, c.misses, c.switches), (15, 113, 6));
}

#[test]
fn paper_and_byte_presets_switch_identities_less_than_sort() {
    for seq in ["TUD-Campus", "TUD-Stadtmitte"] {
        let sort = score(Preset::Sort, seq);
        let paper = score(Preset::Paper, seq);
        let byte = score(Preset::Byte, seq);
        assert!(paper.switches < sort.switches, "{seq}");
        assert!(paper.metrics().idf1 > sort.metrics().idf1, "{seq}");
        assert!(byte.metrics().idf1 > sort.metrics().idf1, "{seq}");
    }
}
