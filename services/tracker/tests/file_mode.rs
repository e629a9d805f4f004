//! `skyweave-tracker --mot` on a file with a malformed line: reported with file and line
//! number, skipped, and the run goes on.

use std::process::Command;

#[test]
fn malformed_line_is_reported_and_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let det = dir.path().join("det.txt");
    let out = dir.path().join("tracks.txt");
    let mut text = String::new();
    for f in 1..=5 {
        text.push_str(&format!("{f},-1,{},50,40,100,0.9,-1,-1,-1\n", 100 + f));
        if f == 2 {
            text.push_str("2,-1,oops,50,40,100,0.9,-1,-1,-1\n"); // line 3
        }
    }
    std::fs::write(&det, text).unwrap();
    let r = Command::new(env!("CARGO_BIN_EXE_skyweave-tracker"))
        .args([
            "--mot",
            det.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--preset",
            "sort",
        ])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(stderr.contains("line=3"), "{stderr}");
    assert!(stderr.contains("det.txt"), "{stderr}");
    assert!(stderr.contains("malformed"), "{stderr}");
    let tracks = std::fs::read_to_string(&out).unwrap();
    let lines: Vec<&str> = tracks.lines().collect();
    // One person, every frame reported (first min_hits frames, then a confirmed streak).
    assert_eq!(lines.len(), 5, "{tracks}");
    assert!(lines.iter().all(|l| l.split(',').nth(1) == Some("1")));
    assert!(lines[0].starts_with("1,1,101.00,50.00,40.00,100.00,1,-1,-1,-1"));
}

#[test]
fn missing_input_exits_2_with_the_file_named() {
    let dir = tempfile::tempdir().unwrap();
    let r = Command::new(env!("CARGO_BIN_EXE_skyweave-tracker"))
        .args(["--mot", "/nonexistent/det.txt", "--out"])
        .arg(dir.path().join("o.txt"))
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("/nonexistent/det.txt"));
}
