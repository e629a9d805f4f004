//! The values py-motmetrics' own `test_motchallenge_files` asserts for its TUD fixtures
//! (loaded with `mm.io.loadtxt`, i.e. every row, `compare_to_groundtruth(..., 'iou',
//! distth=0.5)`).

use std::path::Path;

use algorithms::mot::MotFile;
use skyweave_eval::mot::{MotCounts, evaluate};

fn seq(name: &str) -> MotCounts {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data/motmetrics")
        .join(name);
    let gt = MotFile::read(&d.join("gt.txt")).unwrap();
    let hyp = MotFile::read(&d.join("test.txt")).unwrap();
    assert!(gt.bad_lines.is_empty() && hyp.bad_lines.is_empty());
    evaluate(&gt, &hyp, 0.5)
}

#[allow(clippy::too_many_arguments)]
fn check(
    c: &MotCounts,
    idf1: f64,
    idp: f64,
    idr: f64,
    recall: f64,
    precision: f64,
    gt: u64,
    mt_pt_ml: (u64, u64, u64),
    fp: u64,
    fn_: u64,
    idsw: u64,
    frag: u64,
    mota: f64,
    motp: f64,
) {
    let m = c.metrics();
    let close = |a: f64, b: f64, what: &str| assert!((a - b).abs() < 1e-4, "{what}: {a} vs {b}");
    close(m.idf1, idf1, "IDF1");
    close(m.idp, idp, "IDP");
    close(m.idr, idr, "IDR");
    close(m.recall, recall, "recall");
    close(m.precision, precision, "precision");
    assert_eq!(c.unique_objects, gt);
    assert_eq!(
        (c.mostly_tracked, c.partially_tracked, c.mostly_lost),
        mt_pt_ml
    );
    assert_eq!(c.false_positives, fp);
    assert_eq!(c.misses, fn_);
    assert_eq!(c.switches, idsw);
    assert_eq!(c.fragmentations, frag);
    close(m.mota, mota, "MOTA");
    close(m.motp, motp, "MOTP");
}

#[test]
fn tud_campus() {
    let c = seq("TUD-Campus");
    check(
        &c,
        0.557659,
        0.729730,
        0.451253,
        0.582173,
        0.941441,
        8,
        (1, 6, 1),
        13,
        150,
        7,
        7,
        0.526462,
        0.277201,
    );
}

#[test]
fn tud_stadtmitte() {
    let c = seq("TUD-Stadtmitte");
    check(
        &c,
        0.644619,
        0.819760,
        0.531142,
        0.608997,
        0.939920,
        10,
        (5, 4, 1),
        45,
        452,
        7,
        6,
        0.564014,
        0.345904,
    );
}

#[test]
fn overall() {
    let mut c = seq("TUD-Campus");
    c.add(&seq("TUD-Stadtmitte"));
    check(
        &c,
        0.624296,
        0.799176,
        0.512211,
        0.602640,
        0.940268,
        18,
        (6, 10, 2),
        58,
        602,
        14,
        13,
        0.555116,
        0.330177,
    );
    // MOTChallenge devkit prints MOTP 65.4 (IoU percent) and MOTAL 56.9 for TUD-Stadtmitte.
    let s = seq("TUD-Stadtmitte").metrics();
    assert!((s.motp_iou_percent - 65.4).abs() < 0.05);
    assert!((s.motal * 100.0 - 56.9).abs() < 0.05);
}
