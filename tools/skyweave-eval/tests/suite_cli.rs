//! `skyweave-eval suite` as a command: a small suite (3 scenes x 60 steps) runs end to end
//! through the chain on true boxes and on the bundled detector's, and writes its JSON and
//! its plot; run again, it reads the detector's boxes back and writes the same JSON byte for
//! byte. A bad suite file is refused with exit 2, naming the file and the key.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn suite(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skyweave-eval"))
        .current_dir(repo())
        .arg("suite")
        .args(args)
        .output()
        .unwrap()
}

fn small_suite(base: &Path) -> String {
    format!(
        r#"[suite]
name = "small"
seed = 3
scenes = 3
steps = 60
base = "{}"

[draw]
height_m = [12.0, 18.0]
off_nadir_deg = [45.0, 60.0]
formations = ["corners", "circle"]
drones = [2, 3]
people = [2, 4]
movements = ["random_walk", "groups"]
speed_mps = [0.8, 1.4]
trees = [0, 4]
grounds = ["park", "field"]
cameras = ["640x360"]
sun_elevation_deg = [40.0, 70.0]
area_half_m = [8.0, 10.0]
"#,
        base.display()
    )
}

#[test]
fn a_small_suite_runs_end_to_end_and_again_from_its_kept_boxes() {
    let d = tempfile::tempdir().unwrap();
    let file = d.path().join("small.toml");
    let base = repo().join("configs/default.toml").canonicalize().unwrap();
    std::fs::write(&file, small_suite(&base)).unwrap();
    let (out, cache) = (d.path().join("out"), d.path().join("cache"));
    let args = [
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--cache",
        cache.to_str().unwrap(),
    ];
    let first = suite(&args);
    let stderr = String::from_utf8_lossy(&first.stderr);
    assert!(first.status.success(), "{stderr}");
    assert_eq!(stderr.matches("(detector ran)").count(), 3, "{stderr}");
    let stdout = String::from_utf8_lossy(&first.stdout);
    for name in [
        "small-00",
        "small-01",
        "small-02",
        "all of small (3 scenes)",
    ] {
        assert!(stdout.contains(name), "{name}: {stdout}");
    }
    let json = std::fs::read_to_string(out.join("suite.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let scenes = v["scenes"].as_array().unwrap();
    assert_eq!(scenes.len(), 3);
    assert_eq!(v["all"]["scenes"], 3);
    for s in scenes {
        let f = &s["figures"];
        assert!(f["detection_all"]["positives"].as_u64().unwrap() > 0, "{f}");
        for input in ["truth", "detector"] {
            let share = f[input]["count_share"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&share), "{f}");
            assert!(f[input]["loc_targets"].as_u64().unwrap() > 0, "{f}");
        }
        let n = s["scene"]["drones"].as_array().unwrap().len();
        assert!((2..=3).contains(&n), "{s}");
    }
    // The plot: the suite's caption size, both bars' colours.
    let img = image::open(out.join("suite.png")).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (480, 420));
    for c in [[255u8, 127, 14], [214, 39, 40]] {
        assert!(img.pixels().any(|p| p.0 == c), "{c:?}");
    }
    // Again: the detector's boxes are read back and every figure is the same.
    let out2 = d.path().join("out2");
    let mut again = args.to_vec();
    again[2] = out2.to_str().unwrap();
    let second = suite(&again);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(second.status.success(), "{stderr}");
    assert_eq!(stderr.matches("(boxes read back)").count(), 3, "{stderr}");
    let json2 = std::fs::read_to_string(out2.join("suite.json")).unwrap();
    assert_eq!(
        json.replace(out.to_str().unwrap(), ""),
        json2.replace(out2.to_str().unwrap(), "")
    );
}

#[test]
fn a_bad_suite_file_is_refused_with_exit_2_naming_the_file_and_the_key() {
    let d = tempfile::tempdir().unwrap();
    let base = repo().join("configs/default.toml").canonicalize().unwrap();
    let good = small_suite(&base);
    let cases = [
        (
            "unknown.toml",
            good.replace("trees = [0, 4]", "trees = [0, 4]\nshrubs = 2"),
            "shrubs",
        ),
        (
            "empty.toml",
            good.replace(r#"grounds = ["park", "field"]"#, "grounds = []"),
            "draw.grounds",
        ),
        (
            "inverted.toml",
            good.replace("people = [2, 4]", "people = [4, 2]"),
            "draw.people",
        ),
        (
            "kind.toml",
            good.replace(r#""random_walk", "groups""#, r#""random_walk", "marching""#),
            "movements",
        ),
        (
            "base.toml",
            good.replace(base.to_str().unwrap(), "/nonexistent/base.toml"),
            "suite.base",
        ),
    ];
    for (name, text, key) in cases {
        let file = d.path().join(name);
        std::fs::write(&file, text).unwrap();
        let out = suite(&[
            file.to_str().unwrap(),
            "--out",
            d.path().join("o").to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {stderr}");
        assert!(
            stderr.contains(name) && stderr.contains(key),
            "{name}: {stderr}"
        );
    }
    assert!(
        !d.path().join("o").exists(),
        "nothing is written for a refused file"
    );
}
