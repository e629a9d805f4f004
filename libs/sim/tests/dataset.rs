//! Dataset export: consistent YOLO labels and COCO JSON.

mod common;

use sim::dataset::{DatasetLayout, MIN_VISIBLE_FRACTION, export_dataset};

fn read_labels(path: &std::path::Path) -> Vec<[f64; 5]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split(' ').map(|x| x.parse().unwrap()).collect();
            assert_eq!(v.len(), 5, "{l}");
            [v[0], v[1], v[2], v[3], v[4]]
        })
        .collect()
}

#[test]
fn export_writes_matching_yolo_and_coco() {
    let mut cfg = common::four_drones(5, 12.0);
    cfg.fabric.rate_hz = 10.0;
    let dir = tempfile::tempdir().unwrap();
    let s = export_dataset(
        &cfg,
        &cfg.section().unwrap(),
        dir.path(),
        6,
        3,
        DatasetLayout::Mosaic,
    )
    .unwrap();
    assert_eq!(s.single_images, 2 * 4);
    assert_eq!(s.mosaic_images, 2);
    assert!(s.boxes > 0, "{s}");

    let coco: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("single/annotations.json")).unwrap(),
    )
    .unwrap();
    let images = coco["images"].as_array().unwrap();
    let anns = coco["annotations"].as_array().unwrap();
    assert_eq!(images.len(), 8);
    assert_eq!(anns.len(), s.boxes);
    assert_eq!(coco["categories"][0]["name"], "person");
    let mut total = 0;
    for img in images {
        let file = img["file_name"].as_str().unwrap();
        let (w, h) = (
            img["width"].as_f64().unwrap(),
            img["height"].as_f64().unwrap(),
        );
        assert_eq!((w, h), (640.0, 360.0));
        let png = image::open(dir.path().join("single").join(file)).unwrap();
        assert_eq!((png.width(), png.height()), (640, 360));
        let stem = std::path::Path::new(file)
            .file_stem()
            .unwrap()
            .to_str()
            .unwrap();
        let labels = read_labels(&dir.path().join(format!("single/labels/{stem}.txt")));
        let mine: Vec<&serde_json::Value> =
            anns.iter().filter(|a| a["image_id"] == img["id"]).collect();
        assert_eq!(labels.len(), mine.len(), "{file}");
        for (l, a) in labels.iter().zip(&mine) {
            let b: Vec<f64> = a["bbox"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            assert_eq!(l[0], 0.0);
            assert!((l[1] - (b[0] + b[2] / 2.0) / w).abs() < 1e-5);
            assert!((l[2] - (b[1] + b[3] / 2.0) / h).abs() < 1e-5);
            assert!((l[3] - b[2] / w).abs() < 1e-5 && (l[4] - b[3] / h).abs() < 1e-5);
            assert!(l[1..].iter().all(|v| (0.0..=1.0).contains(v)));
            assert!(a["visible_fraction"].as_f64().unwrap() >= MIN_VISIBLE_FRACTION as f64);
        }
        total += labels.len();
    }
    assert_eq!(total, s.boxes);

    // the mosaic holds the same boxes, shifted into the drone's quadrant
    let mcoco: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("mosaic/annotations.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(mcoco["annotations"].as_array().unwrap().len(), s.boxes);
    let m0 = &mcoco["images"][0];
    assert_eq!(
        (m0["width"].as_u64(), m0["height"].as_u64()),
        (Some(1280), Some(720))
    );
    let mosaic = image::open(
        dir.path()
            .join("mosaic")
            .join(m0["file_name"].as_str().unwrap()),
    )
    .unwrap()
    .into_rgb8();
    // quadrant 3 (bottom-right) is drone 3's frame of the same step
    let d3 = image::open(
        dir.path()
            .join("single")
            .join(images[3]["file_name"].as_str().unwrap()),
    )
    .unwrap()
    .into_rgb8();
    for (x, y) in [(0, 0), (100, 50), (639, 359)] {
        assert_eq!(mosaic.get_pixel(640 + x, 360 + y), d3.get_pixel(x, y));
    }
    let single_d1: Vec<Vec<f64>> = anns
        .iter()
        .filter(|a| a["image_id"] == images[1]["id"])
        .map(|a| {
            a["bbox"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect();
    let mosaic_g0: Vec<Vec<f64>> = mcoco["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["image_id"] == m0["id"])
        .map(|a| {
            a["bbox"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect();
    for b in &single_d1 {
        assert!(
            mosaic_g0
                .iter()
                .any(|m| m[0] == b[0] + 640.0 && m[1] == b[1] && m[2] == b[2])
        );
    }
}

/// The grid layout as the detector's `mode = "grid"` plans it: three 640x360 drones stacked
/// in one 640x1080 image, each frame in its row with its boxes shifted by the row.
#[test]
fn grid_export_stacks_three_drones_as_the_detector_lays_them_out() {
    let mut cfg = common::four_drones(5, 12.0);
    cfg.fabric.rate_hz = 10.0;
    cfg.drones.truncate(3);
    let dir = tempfile::tempdir().unwrap();
    let s = export_dataset(
        &cfg,
        &cfg.section().unwrap(),
        dir.path(),
        3,
        3,
        DatasetLayout::Grid,
    )
    .unwrap();
    assert_eq!((s.single_images, s.mosaic_images), (3, 1));
    assert!(!dir.path().join("mosaic").exists());
    let read = |p: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.path().join(p)).unwrap()).unwrap()
    };
    let (single, grid) = (
        read("single/annotations.json"),
        read("grid/annotations.json"),
    );
    let g0 = &grid["images"][0];
    assert_eq!(
        (g0["width"].as_u64(), g0["height"].as_u64()),
        (Some(640), Some(1080))
    );
    let open = |split: &str, v: &serde_json::Value| {
        image::open(
            dir.path()
                .join(split)
                .join(v["file_name"].as_str().unwrap()),
        )
        .unwrap()
        .into_rgb8()
    };
    let img = open("grid", g0);
    let bbox = |a: &serde_json::Value| -> Vec<f64> {
        let v = a["bbox"].as_array().unwrap();
        v.iter().map(|x| x.as_f64().unwrap()).collect()
    };
    let (sa, ga) = (
        single["annotations"].as_array().unwrap(),
        grid["annotations"].as_array().unwrap(),
    );
    assert_eq!(ga.len(), s.boxes);
    for d in 0..3u32 {
        let si = &single["images"][d as usize];
        let frame = open("single", si);
        for (x, y) in [(0, 0), (321, 100), (639, 359)] {
            assert_eq!(
                img.get_pixel(x, 360 * d + y),
                frame.get_pixel(x, y),
                "drone {d}"
            );
        }
        for a in sa.iter().filter(|a| a["image_id"] == si["id"]) {
            let b = bbox(a);
            let shifted = [b[0], b[1] + 360.0 * d as f64, b[2], b[3]];
            assert!(
                ga.iter().any(|g| bbox(g) == shifted),
                "drone {d}: {b:?} not in its row"
            );
        }
    }
}
