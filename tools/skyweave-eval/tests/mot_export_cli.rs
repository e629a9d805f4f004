//! `skyweave-eval mot-export` as a command (the one MOT exporter; `skyweave-ingest
//! --export-mot` was the other): with `--detections noise` it writes what
//! `sim::mot_export::export_mot` writes for the same config, seed and noise, byte for
//! byte; the noise options reach the noise; and they are refused without
//! `--detections noise`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ipc_types::DeploymentConfig;
use sim::mot_export::{DetectionNoise, export_mot};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn mot_export(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skyweave-eval"))
        .current_dir(repo())
        .arg("mot-export")
        .args(args)
        .output()
        .unwrap()
}

/// Every file under `dir`, by path relative to it.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_path_buf();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

#[test]
fn noise_export_is_the_librarys_with_the_options_given() {
    let d = tempfile::tempdir().unwrap();
    let (cli, lib) = (d.path().join("cli"), d.path().join("lib"));
    let out = mot_export(&[
        "--config",
        "configs/default.toml",
        "--steps",
        "12",
        "--seed",
        "5",
        "--detections",
        "noise",
        "--noise",
        "heavy",
        "--noise-seed",
        "3",
        "--jitter",
        "0.07",
        "--out",
        cli.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("4 sequences of 12 frames"), "{stdout}");

    let cfg = DeploymentConfig::load(&repo().join("configs/default.toml")).unwrap();
    let world = sim::SimConfig {
        seed: 5,
        ..cfg.section().unwrap()
    };
    let noise = DetectionNoise {
        seed: 3,
        jitter: 0.07,
        ..DetectionNoise::heavy()
    };
    export_mot(&cfg, &world, &lib, 12, &noise).unwrap();
    let (a, b) = (files(&cli), files(&lib));
    assert_eq!(a.len(), 12, "{:?}", a.keys());
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(v == &b[k], "{} differs from the library's", k.display());
    }
}

#[test]
fn overrides_reach_the_noise_and_need_noise_detections() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("none");
    // Every truth box missed and no false positives: empty det.txt, full gt.txt.
    let out = mot_export(&[
        "--steps",
        "6",
        "--detections",
        "noise",
        "--miss-rate",
        "1",
        "--fp-per-frame",
        "0",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = files(&dir);
    let gt: usize = got
        .iter()
        .filter(|(k, _)| k.ends_with("gt/gt.txt"))
        .map(|(_, v)| v.len())
        .sum();
    assert!(
        gt > 0,
        "no truth boxes in 6 steps of the default deployment"
    );
    for (k, v) in got.iter().filter(|(k, _)| k.ends_with("det/det.txt")) {
        assert!(
            v.is_empty(),
            "{}: {}",
            k.display(),
            String::from_utf8_lossy(v)
        );
    }

    // A noise option with the detector's detections is refused before anything runs.
    let refused = d.path().join("refused");
    let out = mot_export(&["--noise", "light", "--out", refused.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("--detections noise"), "{stderr}");
    assert!(!refused.exists());
}
