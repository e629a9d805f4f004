//! Decoding the standard YOLO ONNX exports: which layout an output has (from its shape and the
//! model's metadata, or as configured), boxes over the confidence threshold, class filter and
//! class-aware NMS. Boxes stay in model-input pixels here; [`crate::plan`] maps them back.

use crate::settings::OutputLayout;
use ipc_types::BoxPx;

/// A decodable output layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `[B, 4+nc, A]`: cx, cy, w, h, class scores.
    Yolov8 { classes: usize },
    /// `[B, A, 5+nc]`: cx, cy, w, h, objectness, class scores.
    Yolov5 { classes: usize },
    /// `[B, N, 6]`: x1, y1, x2, y2, score, class; NMS done inside.
    End2end,
    /// `[N, 7]`: batch id, x1, y1, x2, y2, class, score; NMS done inside.
    Yolov7End2end,
}

impl Layout {
    /// Whether the model already ran NMS.
    pub fn has_nms(&self) -> bool {
        matches!(self, Layout::End2end | Layout::Yolov7End2end)
    }
}

/// What Ultralytics (and YOLOv5) exports say about themselves in ONNX custom metadata.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ModelMeta {
    /// Number of entries of `names`.
    pub classes: Option<usize>,
    pub names: Vec<String>,
    /// `imgsz` (height, width).
    pub imgsz: Option<(u32, u32)>,
    pub stride: Option<u32>,
    /// `end2end` (Ultralytics YOLOv10/26 NMS-free exports).
    pub end2end: Option<bool>,
}

impl ModelMeta {
    /// From custom metadata values looked up by key.
    pub fn parse(get: impl Fn(&str) -> Option<String>) -> Self {
        let names = get("names").map(|s| parse_names(&s)).unwrap_or_default();
        let imgsz = get("imgsz").and_then(|s| {
            let v: Vec<u32> = s
                .trim_matches(|c| c == '[' || c == ']' || c == '(' || c == ')')
                .split(',')
                .filter_map(|t| t.trim().parse().ok())
                .collect();
            match v[..] {
                [h, w] => Some((h, w)),
                [s] => Some((s, s)),
                _ => None,
            }
        });
        Self {
            classes: (!names.is_empty()).then_some(names.len()),
            names,
            imgsz,
            stride: get("stride").and_then(|s| s.trim().parse().ok()),
            end2end: get("end2end").map(|s| s.trim().eq_ignore_ascii_case("true")),
        }
    }
}

/// Class names from a Python dict repr such as `{0: 'person', 1: "car's"}`.
fn parse_names(s: &str) -> Vec<String> {
    let mut out = Vec::new();
    let body = s.trim().trim_start_matches('{').trim_end_matches('}');
    let mut rest = body;
    while let Some(colon) = rest.find(':') {
        let after = rest[colon + 1..].trim_start();
        let Some(q) = after.chars().next().filter(|c| *c == '\'' || *c == '"') else {
            break;
        };
        let inner = &after[1..];
        let Some(end) = inner.find(q) else { break };
        out.push(inner[..end].to_string());
        rest = &inner[end + 1..];
    }
    out
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error(
        "output shape {shape:?} fits no known layout (yolov8 [B,4+nc,A], yolov5 [B,A,5+nc], end2end [B,N,6], yolov7_end2end [N,7]){hint}"
    )]
    UnknownLayout { shape: Vec<usize>, hint: String },
    #[error("output shape {shape:?} does not fit the configured layout {layout:?}")]
    NotThatLayout {
        shape: Vec<usize>,
        layout: OutputLayout,
    },
    #[error("output of {len} values does not match its shape {shape:?}")]
    Length { shape: Vec<usize>, len: usize },
}

/// Grid cells of an anchor-free head over strides 8..32 (and 8..64 for P6 models).
fn grid_cells(w: u32, h: u32, top_stride: u32) -> usize {
    let mut n = 0;
    let mut s = 8;
    while s <= top_stride {
        n += (w.div_ceil(s) * h.div_ceil(s)) as usize;
        s *= 2;
    }
    n
}

/// The layout of an output of `shape` (as the model produced it, batch included), for an input
/// of `input` (width, height). `requested` other than `Auto` is checked against the shape.
pub fn detect_layout(
    shape: &[usize],
    meta: &ModelMeta,
    input: (u32, u32),
    requested: OutputLayout,
) -> Result<Layout, DecodeError> {
    let unknown = |hint: &str| DecodeError::UnknownLayout {
        shape: shape.to_vec(),
        hint: hint.to_string(),
    };
    let not_that = || DecodeError::NotThatLayout {
        shape: shape.to_vec(),
        layout: requested,
    };
    match requested {
        OutputLayout::Yolov8 => {
            return match shape {
                [_, c, _] if *c >= 5 => Ok(Layout::Yolov8 { classes: c - 4 }),
                _ => Err(not_that()),
            };
        }
        OutputLayout::Yolov5 => {
            return match shape {
                [_, _, c] if *c >= 6 => Ok(Layout::Yolov5 { classes: c - 5 }),
                _ => Err(not_that()),
            };
        }
        OutputLayout::End2end => {
            return match shape {
                [_, _, 6] => Ok(Layout::End2end),
                _ => Err(not_that()),
            };
        }
        OutputLayout::Yolov7End2end => {
            return match shape {
                [_, 7] => Ok(Layout::Yolov7End2end),
                _ => Err(not_that()),
            };
        }
        OutputLayout::Auto => {}
    }
    match *shape {
        [_, 7] => Ok(Layout::Yolov7End2end),
        [_, a, b] => {
            if a < b {
                // Channels first, many anchors: YOLOv8/v11.
                if a < 5 {
                    return Err(unknown(""));
                }
                return Ok(Layout::Yolov8 { classes: a - 4 });
            }
            if b < 6 || a == b {
                return Err(unknown(""));
            }
            if b == 6 {
                // A one-class YOLOv5 export and an end-to-end one look alike; the row count
                // tells them apart (three anchors per grid cell), then the metadata.
                let (w, h) = input;
                let anchor_rows = [32, 64].iter().any(|&s| a == 3 * grid_cells(w, h, s));
                if meta.end2end == Some(true) {
                    return Ok(Layout::End2end);
                }
                return Ok(if anchor_rows {
                    Layout::Yolov5 { classes: 1 }
                } else {
                    Layout::End2end
                });
            }
            if let Some(nc) = meta.classes
                && b != 5 + nc
            {
                return Err(unknown(&format!(
                    "; the metadata names {nc} classes, so a YOLOv5 output would have {} columns (set detector.layout if the model is right)",
                    5 + nc
                )));
            }
            Ok(Layout::Yolov5 { classes: b - 5 })
        }
        _ => Err(unknown("")),
    }
}

/// One decoded box in model-input pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub bbox: BoxPx,
    pub score: f32,
    pub class_id: u32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DecodeParams {
    pub conf_threshold: f32,
    pub iou_threshold: f32,
    /// Class ids kept (empty = all).
    pub classes: Vec<u32>,
    /// Most boxes that go into NMS per image (the highest scores).
    pub max_candidates: usize,
}

impl Default for DecodeParams {
    fn default() -> Self {
        Self {
            conf_threshold: 0.25,
            iou_threshold: 0.45,
            classes: Vec::new(),
            max_candidates: 30_000,
        }
    }
}

/// Reusable decoder: scratch buffers survive between calls.
#[derive(Debug, Default)]
pub struct Decoder {
    best: Vec<f32>,
    best_class: Vec<u32>,
}

impl DecodeParams {
    /// Whether a box of `score` and `class` passes the threshold and the class filter.
    fn keeps(&self, score: f32, class: u32) -> bool {
        score.is_finite()
            && score >= self.conf_threshold
            && (self.classes.is_empty() || self.classes.contains(&class))
    }
}

/// An output whose shape does not fit the layout it is decoded as.
fn shape_error(shape: &[usize]) -> DecodeError {
    DecodeError::NotThatLayout {
        shape: shape.to_vec(),
        layout: OutputLayout::Auto,
    }
}

impl Decoder {
    /// Decodes an output (`shape`, row-major `data`) of a run over `images` images into
    /// `out[i]`, the boxes of image `i` after threshold, class filter and NMS (best first).
    pub fn decode(
        &mut self,
        layout: Layout,
        shape: &[usize],
        data: &[f32],
        images: usize,
        p: &DecodeParams,
        out: &mut Vec<Vec<Candidate>>,
    ) -> Result<(), DecodeError> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(DecodeError::Length {
                shape: shape.to_vec(),
                len: data.len(),
            });
        }
        out.resize_with(images, Vec::new);
        out.iter_mut().for_each(|v| v.clear());
        match layout {
            Layout::Yolov8 { classes } => self.yolov8(classes, shape, data, p, out)?,
            Layout::Yolov5 { classes } => yolov5(classes, shape, data, p, out)?,
            Layout::End2end => end2end(shape, data, p, out)?,
            Layout::Yolov7End2end => yolov7_end2end(shape, data, p, out)?,
        }
        for o in out.iter_mut() {
            suppress(o, p);
        }
        Ok(())
    }

    /// `[B, 4+nc, A]`, class-major: the best class of every anchor in one sweep per class
    /// row, then the anchors that pass.
    fn yolov8(
        &mut self,
        classes: usize,
        shape: &[usize],
        data: &[f32],
        p: &DecodeParams,
        out: &mut [Vec<Candidate>],
    ) -> Result<(), DecodeError> {
        let &[b, c, a] = shape else {
            return Err(shape_error(shape));
        };
        if c != 4 + classes {
            return Err(shape_error(shape));
        }
        let images = out.len();
        for (img, o) in out.iter_mut().enumerate().take(b.min(images)) {
            let t = &data[img * c * a..(img + 1) * c * a];
            self.best_classes(t, a, classes);
            for j in 0..a {
                let (s, k) = (self.best[j], self.best_class[j]);
                if p.keeps(s, k) {
                    o.push(Candidate {
                        bbox: from_cxcywh(t[j], t[a + j], t[2 * a + j], t[3 * a + j]),
                        score: s,
                        class_id: k,
                    });
                }
            }
        }
        Ok(())
    }

    /// The best class score and class of each of the `a` anchors of one image's YOLOv8
    /// output `t` into `self.best` / `self.best_class`.
    fn best_classes(&mut self, t: &[f32], a: usize, classes: usize) {
        self.best.clear();
        self.best.extend_from_slice(&t[4 * a..5 * a]);
        self.best_class.clear();
        self.best_class.resize(a, 0);
        for k in 1..classes {
            let row = &t[(4 + k) * a..(5 + k) * a];
            for ((best, bc), &s) in self
                .best
                .iter_mut()
                .zip(self.best_class.iter_mut())
                .zip(row)
            {
                if s > *best {
                    *best = s;
                    *bc = k as u32;
                }
            }
        }
    }
}

/// `[B, A, 5+nc]`: objectness times the best class score.
fn yolov5(
    classes: usize,
    shape: &[usize],
    data: &[f32],
    p: &DecodeParams,
    out: &mut [Vec<Candidate>],
) -> Result<(), DecodeError> {
    let &[b, a, c] = shape else {
        return Err(shape_error(shape));
    };
    if c != 5 + classes {
        return Err(shape_error(shape));
    }
    let images = out.len();
    for (img, o) in out.iter_mut().enumerate().take(b.min(images)) {
        let t = &data[img * a * c..(img + 1) * a * c];
        for row in t.chunks_exact(c) {
            let obj = row[4];
            // NaN objectness is skipped too.
            if obj.is_nan() || obj < p.conf_threshold {
                continue;
            }
            let (k, cls) = row[5..]
                .iter()
                .enumerate()
                .fold((0, f32::MIN), |m, (k, &s)| if s > m.1 { (k, s) } else { m });
            let s = obj * cls;
            if p.keeps(s, k as u32) {
                o.push(Candidate {
                    bbox: from_cxcywh(row[0], row[1], row[2], row[3]),
                    score: s,
                    class_id: k as u32,
                });
            }
        }
    }
    Ok(())
}

/// `[B, N, 6]`: x1, y1, x2, y2, score, class rows per image.
fn end2end(
    shape: &[usize],
    data: &[f32],
    p: &DecodeParams,
    out: &mut [Vec<Candidate>],
) -> Result<(), DecodeError> {
    let &[b, _, 6] = shape else {
        return Err(shape_error(shape));
    };
    let per = data.len() / b.max(1);
    let images = out.len();
    for (img, o) in out.iter_mut().enumerate().take(b.min(images)) {
        for row in data[img * per..(img + 1) * per].chunks_exact(6) {
            if let Some(k) = class_of(row[5])
                && p.keeps(row[4], k)
            {
                o.push(Candidate {
                    bbox: BoxPx::new(row[0], row[1], row[2], row[3]),
                    score: row[4],
                    class_id: k,
                });
            }
        }
    }
    Ok(())
}

/// `[N, 7]`: batch id, x1, y1, x2, y2, class, score rows of the whole run.
fn yolov7_end2end(
    shape: &[usize],
    data: &[f32],
    p: &DecodeParams,
    out: &mut [Vec<Candidate>],
) -> Result<(), DecodeError> {
    let &[_, 7] = shape else {
        return Err(shape_error(shape));
    };
    for row in data.chunks_exact(7) {
        let (Some(img), Some(k)) = (class_of(row[0]), class_of(row[5])) else {
            continue;
        };
        if (img as usize) < out.len() && p.keeps(row[6], k) {
            out[img as usize].push(Candidate {
                bbox: BoxPx::new(row[1], row[2], row[3], row[4]),
                score: row[6],
                class_id: k,
            });
        }
    }
    Ok(())
}

/// One image's boxes: valid ones only, best first, at most `max_candidates`, then NMS.
fn suppress(o: &mut Vec<Candidate>, p: &DecodeParams) {
    o.retain(|c| c.bbox.is_valid());
    sort_by_score(o);
    o.truncate(p.max_candidates);
    // End-to-end exports ran NMS already; running it again changes nothing they kept
    // apart at their own threshold, and keeps a looser export honest.
    nms(o, p.iou_threshold);
}

/// A class id or batch index written as a float.
fn class_of(v: f32) -> Option<u32> {
    (0.0..1e6).contains(&v).then(|| v.round() as u32)
}

fn from_cxcywh(cx: f32, cy: f32, w: f32, h: f32) -> BoxPx {
    BoxPx::new(cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h)
}

fn sort_by_score(v: &mut [Candidate]) {
    v.sort_by(|a, b| b.score.total_cmp(&a.score));
}

/// Class-aware non-maximum suppression of `v` (sorted best first): a box is dropped when a
/// better-scored box of the same class overlaps it by more than `iou`.
pub fn nms(v: &mut Vec<Candidate>, iou: f32) {
    let mut kept: Vec<Candidate> = Vec::with_capacity(v.len().min(1024));
    for c in v.iter() {
        if kept
            .iter()
            .all(|k| k.class_id != c.class_id || k.bbox.iou(&c.bbox) <= iou)
        {
            kept.push(*c);
        }
    }
    *v = kept;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta() -> ModelMeta {
        ModelMeta::default()
    }

    #[test]
    fn layouts_are_told_apart_by_shape() {
        let m = meta();
        let auto = OutputLayout::Auto;
        let sz = (832, 832);
        assert_eq!(
            detect_layout(&[1, 5, 14196], &m, sz, auto),
            Ok(Layout::Yolov8 { classes: 1 })
        );
        assert_eq!(
            detect_layout(&[1, 84, 8400], &m, (640, 640), auto),
            Ok(Layout::Yolov8 { classes: 80 })
        );
        assert_eq!(
            detect_layout(&[1, 25200, 85], &m, (640, 640), auto),
            Ok(Layout::Yolov5 { classes: 80 })
        );
        // One-class YOLOv5 at 832: 3 x (104² + 52² + 26²) rows of 6.
        assert_eq!(
            detect_layout(&[1, 42588, 6], &m, sz, auto),
            Ok(Layout::Yolov5 { classes: 1 })
        );
        assert_eq!(
            detect_layout(&[1, 300, 6], &m, sz, auto),
            Ok(Layout::End2end)
        );
        assert_eq!(
            detect_layout(&[12, 7], &m, sz, auto),
            Ok(Layout::Yolov7End2end)
        );
        assert!(detect_layout(&[1, 2, 3, 4], &m, sz, auto).is_err());
        assert!(detect_layout(&[1, 3, 4], &m, sz, auto).is_err());
        assert!(detect_layout(&[1, 100, 5], &m, sz, auto).is_err());
    }

    #[test]
    fn metadata_breaks_ties_and_configured_layouts_are_checked() {
        let e2e = ModelMeta {
            end2end: Some(true),
            ..meta()
        };
        assert_eq!(
            detect_layout(&[1, 42588, 6], &e2e, (832, 832), OutputLayout::Auto),
            Ok(Layout::End2end)
        );
        let two = ModelMeta {
            classes: Some(2),
            ..meta()
        };
        assert!(detect_layout(&[1, 25200, 85], &two, (640, 640), OutputLayout::Auto).is_err());
        assert_eq!(
            detect_layout(&[1, 25200, 85], &two, (640, 640), OutputLayout::Yolov5),
            Ok(Layout::Yolov5 { classes: 80 })
        );
        assert!(
            detect_layout(
                &[1, 300, 6],
                &meta(),
                (832, 832),
                OutputLayout::Yolov7End2end
            )
            .is_err()
        );
    }

    #[test]
    fn ultralytics_metadata_is_read() {
        let m = ModelMeta::parse(|k| match k {
            "names" => Some("{0: 'person', 1: \"o'neil\"}".into()),
            "imgsz" => Some("[832, 640]".into()),
            "stride" => Some("32".into()),
            _ => None,
        });
        assert_eq!(m.names, vec!["person", "o'neil"]);
        assert_eq!(m.classes, Some(2));
        assert_eq!(m.imgsz, Some((832, 640)));
        assert_eq!(m.stride, Some(32));
        assert_eq!(m.end2end, None);
    }

    #[test]
    fn yolov8_decoding_thresholds_filters_and_suppresses() {
        // 2 classes, 4 anchors, channel-major.
        let a = 4;
        let mut t = vec![0.0f32; 6 * a];
        let set = |t: &mut Vec<f32>, j: usize, v: [f32; 6]| {
            for (c, x) in v.iter().enumerate() {
                t[c * a + j] = *x;
            }
        };
        set(&mut t, 0, [50.0, 50.0, 20.0, 40.0, 0.9, 0.1]);
        set(&mut t, 1, [51.0, 50.0, 20.0, 40.0, 0.8, 0.0]); // NMS'd by anchor 0
        set(&mut t, 2, [51.0, 50.0, 20.0, 40.0, 0.1, 0.7]); // other class: kept
        set(&mut t, 3, [10.0, 10.0, 4.0, 4.0, 0.2, 0.1]); // under threshold
        let mut d = Decoder::default();
        let mut out = Vec::new();
        let p = DecodeParams::default();
        d.decode(
            Layout::Yolov8 { classes: 2 },
            &[1, 6, a],
            &t,
            1,
            &p,
            &mut out,
        )
        .unwrap();
        assert_eq!(out[0].len(), 2, "{:?}", out[0]);
        assert_eq!(out[0][0].bbox, BoxPx::new(40.0, 30.0, 60.0, 70.0));
        assert_eq!((out[0][0].class_id, out[0][1].class_id), (0, 1));
        let only1 = DecodeParams {
            classes: vec![1],
            ..p
        };
        d.decode(
            Layout::Yolov8 { classes: 2 },
            &[1, 6, a],
            &t,
            1,
            &only1,
            &mut out,
        )
        .unwrap();
        assert_eq!(out[0].len(), 1);
        assert_eq!(out[0][0].score, 0.7);
        assert!(
            d.decode(
                Layout::Yolov8 { classes: 2 },
                &[1, 6, a],
                &t[1..],
                1,
                &only1,
                &mut out
            )
            .is_err()
        );
    }

    #[test]
    fn nms_is_class_aware() {
        let c = |x: f32, s: f32, k: u32| Candidate {
            bbox: BoxPx::new(x, 0.0, x + 10.0, 10.0),
            score: s,
            class_id: k,
        };
        let mut v = vec![
            c(0.0, 0.9, 0),
            c(1.0, 0.8, 0),
            c(1.0, 0.7, 1),
            c(20.0, 0.6, 0),
        ];
        nms(&mut v, 0.45);
        let xs: Vec<_> = v.iter().map(|c| (c.bbox.x1, c.class_id)).collect();
        assert_eq!(xs, vec![(0.0, 0), (1.0, 1), (20.0, 0)]);
    }
}
