//! Preprocessing of four 640x360 frames into the 832x832 input, fused (each frame resized
//! straight into its quadrant of the tensor) against stitch-then-resize (the full 1280x720
//! mosaic first), side by side; and decode + NMS + mapping of a YOLOv8 one-class output at 832.
//!
//! `cargo bench -p detector --bench preprocess`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use detector::DetectorMode;
use detector::decode::{DecodeParams, Decoder, Layout};
use detector::plan::PAD_VALUE;
use detector::preprocess::{Preprocessor, StitchThenResize};
use detector::{FrameView, InputPlan};

fn frames() -> Vec<Vec<u8>> {
    (0..4u32)
        .map(|q| {
            (0..640 * 360u32)
                .flat_map(|i| {
                    let (x, y) = (i % 640, i / 640);
                    [(x ^ y) as u8, (x / 3 + q * 40) as u8, (y * 7) as u8]
                })
                .collect()
        })
        .collect()
}

fn preprocess(c: &mut Criterion) {
    let plan = InputPlan::new(DetectorMode::Mosaic, &[(640, 360); 4], 832, 832).unwrap();
    let px = frames();
    let views: Vec<FrameView> = px.iter().map(|f| FrameView::packed(640, 360, f)).collect();
    let mut g = c.benchmark_group("preprocess_4x640x360_to_832");
    let mut fused = Preprocessor::new(plan.clone());
    g.bench_function("fused_quadrant_resize", |b| {
        b.iter(|| {
            for (i, v) in views.iter().enumerate() {
                fused.write(i, Some(v)).unwrap();
            }
            black_box(fused.tensor()[0])
        })
    });
    let mut stitch = StitchThenResize::default();
    let mut out = vec![PAD_VALUE; 3 * 832 * 832];
    g.bench_function("stitch_then_resize", |b| {
        b.iter(|| {
            stitch.run(&plan, &views, &mut out).unwrap();
            black_box(out[0])
        })
    });
    g.finish();
}

/// A one-class YOLOv8 output at 832 (14196 anchors): `hits` clusters of 8 overlapping boxes
/// over the threshold, the rest low scores.
fn yolov8_output(hits: usize) -> Vec<f32> {
    let a = 14196;
    let mut t = vec![0.0f32; 5 * a];
    for j in 0..a {
        t[4 * a + j] = (j % 97) as f32 / 1000.0; // under 0.25
    }
    for h in 0..hits {
        let (cx, cy) = (
            20.0 + (h % 20) as f32 * 40.0,
            200.0 + (h / 20) as f32 * 40.0,
        );
        for k in 0..8 {
            let j = (h * 8 + k) * 13 % a;
            t[j] = cx + k as f32 * 0.5;
            t[a + j] = cy;
            t[2 * a + j] = 12.0;
            t[3 * a + j] = 30.0;
            t[4 * a + j] = 0.9 - k as f32 * 0.05;
        }
    }
    t
}

fn decode(c: &mut Criterion) {
    let plan = InputPlan::new(DetectorMode::Mosaic, &[(640, 360); 4], 832, 832).unwrap();
    let mut g = c.benchmark_group("decode_nms_map_yolov8_832");
    for hits in [10usize, 100] {
        let t = yolov8_output(hits);
        let mut d = Decoder::default();
        let mut out = Vec::new();
        let p = DecodeParams::default();
        g.bench_function(format!("{hits}_objects_x8_boxes"), |b| {
            b.iter(|| {
                d.decode(
                    Layout::Yolov8 { classes: 1 },
                    &[1, 5, 14196],
                    &t,
                    1,
                    &p,
                    &mut out,
                )
                .unwrap();
                let mapped = out[0]
                    .iter()
                    .filter_map(|c| plan.map_box(0, &c.bbox))
                    .count();
                black_box(mapped)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, preprocess, decode);
criterion_main!(benches);
