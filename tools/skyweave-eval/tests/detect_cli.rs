//! `skyweave-eval detect` as a command: the hand-worked case of `detect::tests` from YOLO
//! folders, with a malformed line reported (file and line) and skipped.

use std::process::Command;

#[test]
fn detect_prints_counts_both_aps_and_reports_malformed_lines() {
    let d = tempfile::tempdir().unwrap();
    let (labels, preds) = (d.path().join("labels"), d.path().join("preds"));
    std::fs::create_dir_all(&labels).unwrap();
    std::fs::create_dir_all(&preds).unwrap();
    std::fs::write(
        labels.join("a.txt"),
        "0 0.25 0.25 0.2 0.2\n0 0.75 0.75 0.2 0.2\n",
    )
    .unwrap();
    std::fs::write(labels.join("b.txt"), "0 0.5 0.5 0.2 0.4\n").unwrap();
    std::fs::write(
        preds.join("a.txt"),
        "0 0.25 0.25 0.2 0.2 0.9\n0 0.26 0.25 0.2 0.2 0.8\n",
    )
    .unwrap();
    std::fs::write(
        preds.join("b.txt"),
        "0 0.5 0.5 0.2 0.4 0.7\n0 0.5 0.5 0.2\n0 0.1 0.9 0.1 0.1 0.2\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_skyweave-eval"))
        .arg("detect")
        .arg(&labels)
        .arg(&preds)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    // 3 GT, TP 2, FP 1, FN 1 at conf 0.25; AP 5/9 (all-point) and 56/101 (COCO 101).
    let all = stdout
        .lines()
        .find(|l| l.starts_with("all "))
        .unwrap_or_else(|| panic!("{stdout}"));
    let f: Vec<&str> = all.split_whitespace().collect();
    assert_eq!(
        f,
        [
            "all", "3", "2", "1", "1", "66.67", "66.67", "66.67", "55.56", "55.45"
        ],
        "{stdout}"
    );
    assert!(
        stdout.contains("all-point interpolation (PASCAL VOC 2010+)"),
        "{stdout}"
    );
    assert!(stdout.contains("COCO 101-point interpolation"), "{stdout}");
    assert!(
        stderr.contains("b.txt: line 2: 4 fields, expected 6"),
        "{stderr}"
    );
}
