//! Reading detection ground truth and predictions for [`crate::detect`].
//!
//! * **YOLO**: a folder of `.txt` files, one per image (the image is the file stem);
//!   labels are lines `class cx cy w h`, predictions `class cx cy w h score`, coordinates
//!   normalised to the image size. Blank lines are ignored.
//! * **COCO**: ground truth is a COCO JSON (`images` with `id`, `file_name`, `width`,
//!   `height`; `annotations` with `image_id`, `category_id`, `bbox [x, y, w, h]` in pixels;
//!   `categories`); predictions are a COCO results list
//!   `[{image_id, category_id, bbox, score}]` and need COCO ground truth (for the image ids).
//!
//! Either kind of ground truth goes with either kind of prediction: boxes are kept
//! normalised (COCO ones divided by their image's size), images are named by the stem of
//! their file name, and a COCO category is the class at its index among the ascending
//! category ids (so the `person` category 1 of skyweave's export is YOLO class 0).
//!
//! A malformed line or entry is reported (file, line or entry) and skipped, not fatal.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use ipc_types::geometry::BoxPx;
use serde_json::Value;

use crate::detect::{GtBox, PredBox};

/// A line or entry that was skipped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Malformed {
    pub file: PathBuf,
    /// `line N` of a text file, or the JSON entry (`annotations[3]`).
    pub at: String,
    pub reason: String,
}

impl fmt::Display for Malformed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}: {}", self.file.display(), self.at, self.reason)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DetFileError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not JSON: {detail}")]
    Json { path: PathBuf, detail: String },
    #[error("{path}: {detail}")]
    Format { path: PathBuf, detail: String },
}

/// One COCO image.
#[derive(Debug, Clone, PartialEq)]
struct CocoImage {
    name: String,
    width: f64,
    height: f64,
}

/// What the COCO ground truth knows that COCO results need.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CocoIndex {
    images: HashMap<i64, CocoImage>,
    /// Category id -> class.
    classes: HashMap<i64, u32>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct GroundTruth {
    pub boxes: Vec<GtBox>,
    /// Images known (label files, or COCO images), boxes or not.
    pub images: usize,
    /// Class names where the source has them (COCO categories).
    pub class_names: BTreeMap<u32, String>,
    pub malformed: Vec<Malformed>,
    coco: Option<CocoIndex>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Predictions {
    pub boxes: Vec<PredBox>,
    pub malformed: Vec<Malformed>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DetFileError + '_ {
    move |source| DetFileError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn is_json(path: &Path) -> bool {
    path.is_file()
        && path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
}

fn stem(name: &str) -> String {
    Path::new(name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| name.to_string())
}

/// The `.txt` files of a YOLO folder, sorted.
fn txt_files(dir: &Path) -> Result<Vec<PathBuf>, DetFileError> {
    if !dir.is_dir() {
        return Err(DetFileError::Format {
            path: dir.to_path_buf(),
            detail: "neither a folder of YOLO .txt files nor a COCO .json file".into(),
        });
    }
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "txt"))
        .collect();
    out.sort();
    Ok(out)
}

/// One YOLO line: `class cx cy w h` plus `score` when `scored`.
fn yolo_line(line: &str, scored: bool) -> Result<(u32, BoxPx, f32), String> {
    let f: Vec<&str> = line.split_whitespace().collect();
    let want = if scored { 6 } else { 5 };
    if f.len() != want {
        return Err(format!(
            "{} fields, expected {want} (`class cx cy w h{}`)",
            f.len(),
            if scored { " score" } else { "" }
        ));
    }
    let class: u32 = f[0]
        .parse()
        .map_err(|_| format!("class {:?} is not a non-negative integer", f[0]))?;
    let mut v = [0f32; 5];
    for (k, s) in f[1..].iter().enumerate() {
        v[k] = s
            .parse::<f32>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("field {} ({s:?}) is not a finite number", k + 2))?;
    }
    let [cx, cy, w, h, score] = v;
    if w <= 0.0 || h <= 0.0 {
        return Err(format!("box of {w} x {h} is empty"));
    }
    let b = BoxPx::new(cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0);
    Ok((class, b, score))
}

/// Reads every line of every `.txt` under `dir`.
fn read_yolo(
    dir: &Path,
    scored: bool,
    mut each: impl FnMut(&str, u32, BoxPx, f32),
) -> Result<(usize, Vec<Malformed>), DetFileError> {
    let files = txt_files(dir)?;
    let mut bad = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).map_err(io(file))?;
        let image = stem(&file.to_string_lossy());
        for (n, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            match yolo_line(line, scored) {
                Ok((c, b, s)) => each(&image, c, b, s),
                Err(reason) => bad.push(Malformed {
                    file: file.clone(),
                    at: format!("line {}", n + 1),
                    reason,
                }),
            }
        }
    }
    Ok((files.len(), bad))
}

fn read_json(path: &Path) -> Result<Value, DetFileError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| DetFileError::Json {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })
}

/// A COCO `[x, y, w, h]` pixel box, normalised by the image size.
fn coco_box(v: &Value, img: &CocoImage) -> Result<BoxPx, String> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 4)
        .ok_or("bbox is not [x, y, w, h]")?;
    let mut f = [0f64; 4];
    for (k, x) in a.iter().enumerate() {
        f[k] = x
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or("bbox holds a non-number")?;
    }
    let [x, y, w, h] = f;
    if w <= 0.0 || h <= 0.0 {
        return Err(format!("bbox of {w} x {h} is empty"));
    }
    let (sx, sy) = (img.width, img.height);
    Ok(BoxPx::new(
        (x / sx) as f32,
        (y / sy) as f32,
        ((x + w) / sx) as f32,
        ((y + h) / sy) as f32,
    ))
}

/// `image_id`, `category_id` and the normalised box of a COCO annotation or result.
fn coco_entry(e: &Value, idx: &CocoIndex) -> Result<(String, u32, BoxPx), String> {
    let image_id = e
        .get("image_id")
        .and_then(Value::as_i64)
        .ok_or("no integer image_id")?;
    let img = idx
        .images
        .get(&image_id)
        .ok_or_else(|| format!("image_id {image_id} is not among the ground truth's images"))?;
    let cat = e
        .get("category_id")
        .and_then(Value::as_i64)
        .ok_or("no integer category_id")?;
    let class = *idx
        .classes
        .get(&cat)
        .ok_or_else(|| format!("category_id {cat} is not among the categories"))?;
    let b = coco_box(e.get("bbox").unwrap_or(&Value::Null), img)?;
    Ok((img.name.clone(), class, b))
}

fn read_coco_gt(path: &Path) -> Result<GroundTruth, DetFileError> {
    let doc = read_json(path)?;
    let format = |detail: &str| DetFileError::Format {
        path: path.to_path_buf(),
        detail: detail.into(),
    };
    let images = doc
        .get("images")
        .and_then(Value::as_array)
        .ok_or_else(|| format("no `images` list: not COCO ground truth"))?;
    let anns = doc
        .get("annotations")
        .and_then(Value::as_array)
        .ok_or_else(|| format("no `annotations` list: not COCO ground truth"))?;
    let mut gt = GroundTruth::default();
    let bad = |at: String, reason: String| Malformed {
        file: path.to_path_buf(),
        at,
        reason,
    };
    let mut idx = CocoIndex::default();
    for (k, im) in images.iter().enumerate() {
        let id = im.get("id").and_then(Value::as_i64);
        let name = im.get("file_name").and_then(Value::as_str);
        let w = im.get("width").and_then(Value::as_f64).filter(|&w| w > 0.0);
        let h = im
            .get("height")
            .and_then(Value::as_f64)
            .filter(|&h| h > 0.0);
        match (id, name, w, h) {
            (Some(id), Some(name), Some(width), Some(height)) => {
                idx.images.insert(
                    id,
                    CocoImage {
                        name: stem(name),
                        width,
                        height,
                    },
                );
            }
            _ => gt.malformed.push(bad(
                format!("images[{k}]"),
                "needs integer id, file_name and positive width and height".into(),
            )),
        }
    }
    // Categories from the list, else from the annotations; classes in ascending id order.
    let mut cats: BTreeMap<i64, Option<String>> = BTreeMap::new();
    match doc.get("categories").and_then(Value::as_array) {
        Some(list) => {
            for (k, c) in list.iter().enumerate() {
                match c.get("id").and_then(Value::as_i64) {
                    Some(id) => {
                        let name = c.get("name").and_then(Value::as_str).map(str::to_owned);
                        cats.insert(id, name);
                    }
                    None => gt
                        .malformed
                        .push(bad(format!("categories[{k}]"), "no integer id".into())),
                }
            }
        }
        None => {
            for a in anns {
                if let Some(id) = a.get("category_id").and_then(Value::as_i64) {
                    cats.insert(id, None);
                }
            }
        }
    }
    for (class, (id, name)) in cats.into_iter().enumerate() {
        idx.classes.insert(id, class as u32);
        if let Some(n) = name {
            gt.class_names.insert(class as u32, n);
        }
    }
    for (k, a) in anns.iter().enumerate() {
        match coco_entry(a, &idx) {
            Ok((image, class, bbox)) => gt.boxes.push(GtBox { image, class, bbox }),
            Err(reason) => gt.malformed.push(bad(format!("annotations[{k}]"), reason)),
        }
    }
    gt.images = idx.images.len();
    gt.coco = Some(idx);
    Ok(gt)
}

/// Reads ground truth: a YOLO label folder or a COCO JSON file.
pub fn read_ground_truth(path: &Path) -> Result<GroundTruth, DetFileError> {
    if is_json(path) {
        return read_coco_gt(path);
    }
    let mut gt = GroundTruth::default();
    let (images, malformed) = read_yolo(path, false, |image, class, bbox, _| {
        gt.boxes.push(GtBox {
            image: image.to_string(),
            class,
            bbox,
        })
    })?;
    gt.images = images;
    gt.malformed = malformed;
    Ok(gt)
}

/// Reads predictions: a YOLO folder (with scores) or a COCO results list, which needs `gt`
/// to be COCO.
pub fn read_predictions(path: &Path, gt: &GroundTruth) -> Result<Predictions, DetFileError> {
    let mut out = Predictions::default();
    if !is_json(path) {
        let (_, malformed) = read_yolo(path, true, |image, class, bbox, score| {
            out.boxes.push(PredBox {
                image: image.to_string(),
                class,
                bbox,
                score,
            })
        })?;
        out.malformed = malformed;
        return Ok(out);
    }
    let format = |detail: &str| DetFileError::Format {
        path: path.to_path_buf(),
        detail: detail.into(),
    };
    let idx = gt.coco.as_ref().ok_or_else(|| {
        format("COCO results name images by id: the ground truth must be COCO JSON too")
    })?;
    let doc = read_json(path)?;
    // A results list, or a COCO document whose annotations carry scores.
    let list = doc
        .as_array()
        .or_else(|| doc.get("annotations").and_then(Value::as_array))
        .ok_or_else(|| {
            format("not a COCO results list `[{image_id, category_id, bbox, score}]`")
        })?;
    for (k, e) in list.iter().enumerate() {
        let at = format!("[{k}]");
        let score = e
            .get("score")
            .and_then(Value::as_f64)
            .filter(|s| s.is_finite());
        let r = coco_entry(e, idx).and_then(|(image, class, bbox)| {
            let score = score.ok_or("no numeric score")?;
            Ok(PredBox {
                image,
                class,
                bbox,
                score: score as f32,
            })
        });
        match r {
            Ok(p) => out.boxes.push(p),
            Err(reason) => out.malformed.push(Malformed {
                file: path.to_path_buf(),
                at,
                reason,
            }),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: BoxPx, b: BoxPx) -> bool {
        [a.x1 - b.x1, a.y1 - b.y1, a.x2 - b.x2, a.y2 - b.y2]
            .iter()
            .all(|d| d.abs() < 1e-6)
    }

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn yolo_folders_with_malformed_lines_reported_and_skipped() {
        let d = tempfile::tempdir().unwrap();
        let labels = d.path().join("labels");
        let preds = d.path().join("preds");
        std::fs::create_dir_all(&labels).unwrap();
        std::fs::create_dir_all(&preds).unwrap();
        write(&labels, "a.txt", "0 0.5 0.5 0.2 0.4\n\n1 0.5 0.5 0.2\n");
        write(&labels, "b.txt", "");
        write(&labels, "notes.md", "0 0 0 0 0\n");
        write(
            &preds,
            "a.txt",
            "0 0.5 0.5 0.2 0.4 0.9\nx 0.5 0.5 0.2 0.4 0.9\n",
        );
        write(
            &preds,
            "b.txt",
            "0 0.5 0.5 0.0 0.4 0.9\n0 0.5 0.5 0.1 0.1 nan\n",
        );
        let gt = read_ground_truth(&labels).unwrap();
        assert_eq!(gt.images, 2);
        assert_eq!(gt.boxes.len(), 1);
        assert_eq!(gt.boxes[0].image, "a");
        assert!(close(gt.boxes[0].bbox, BoxPx::new(0.4, 0.3, 0.6, 0.7)));
        assert_eq!(gt.malformed.len(), 1);
        let m = gt.malformed[0].to_string();
        assert!(
            m.ends_with("a.txt: line 3: 4 fields, expected 5 (`class cx cy w h`)"),
            "{m}"
        );
        let p = read_predictions(&preds, &gt).unwrap();
        assert_eq!(p.boxes.len(), 1);
        assert_eq!(p.boxes[0].score, 0.9);
        let at: Vec<String> = p
            .malformed
            .iter()
            .map(|m| format!("{}:{}", m.file.file_name().unwrap().to_string_lossy(), m.at))
            .collect();
        assert_eq!(at, ["a.txt:line 2", "b.txt:line 1", "b.txt:line 2"]);
    }

    #[test]
    fn coco_ground_truth_and_results_normalised_by_image_size() {
        let d = tempfile::tempdir().unwrap();
        let gt_path = write(
            d.path(),
            "gt.json",
            r#"{"images": [{"id": 7, "file_name": "images/s000001_d00.png", "width": 640, "height": 360},
                           {"id": 8, "file_name": "x.png"}],
                "annotations": [{"id": 1, "image_id": 7, "category_id": 1, "bbox": [64, 36, 32, 72]},
                                {"id": 2, "image_id": 9, "category_id": 1, "bbox": [0, 0, 1, 1]}],
                "categories": [{"id": 1, "name": "person"}]}"#,
        );
        let res_path = write(
            d.path(),
            "res.json",
            r#"[{"image_id": 7, "category_id": 1, "bbox": [64, 36, 32, 72], "score": 0.75},
                {"image_id": 7, "category_id": 3, "bbox": [64, 36, 32, 72], "score": 0.5},
                {"image_id": 7, "category_id": 1, "bbox": [64, 36, 32, 72]}]"#,
        );
        let gt = read_ground_truth(&gt_path).unwrap();
        assert_eq!(gt.images, 1);
        assert_eq!(gt.class_names.get(&0).map(String::as_str), Some("person"));
        assert_eq!(gt.boxes.len(), 1);
        assert_eq!(
            (gt.boxes[0].image.as_str(), gt.boxes[0].class),
            ("s000001_d00", 0)
        );
        assert!(close(gt.boxes[0].bbox, BoxPx::new(0.1, 0.1, 0.15, 0.3)));
        let at: Vec<&str> = gt.malformed.iter().map(|m| m.at.as_str()).collect();
        assert_eq!(at, ["images[1]", "annotations[1]"]);
        let p = read_predictions(&res_path, &gt).unwrap();
        assert_eq!(p.boxes.len(), 1);
        assert_eq!(p.boxes[0].bbox, gt.boxes[0].bbox);
        assert_eq!(p.boxes[0].score, 0.75);
        let at: Vec<&str> = p.malformed.iter().map(|m| m.at.as_str()).collect();
        assert_eq!(at, ["[1]", "[2]"]);
        // YOLO predictions against COCO ground truth: matched by the image's file stem.
        let preds = d.path().join("preds");
        std::fs::create_dir_all(&preds).unwrap();
        write(&preds, "s000001_d00.txt", "0 0.125 0.2 0.05 0.2 0.6\n");
        let y = read_predictions(&preds, &gt).unwrap();
        assert_eq!(y.boxes[0].image, "s000001_d00");
        assert!(y.boxes[0].bbox.iou(&gt.boxes[0].bbox) > 0.999);
        // COCO results need COCO ground truth.
        let yolo_gt = read_ground_truth(&preds).unwrap();
        assert!(read_predictions(&res_path, &yolo_gt).is_err());
    }
}
