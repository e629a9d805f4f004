//! One four-drone step through the bundled model (`models/person-832.onnx`), per detector
//! mode, side by side: preprocess the four 640x360 frames, infer, decode and map back.
//! - `mosaic`: one 832x832 inference of the 2x2 mosaic (the paper's way, the default);
//! - `mosaic_flip_tta`: the mosaic with `flip_tta` (it also runs mirrored; boxes fused);
//! - `batch`: one letterboxed 832x832 image per drone (the model's batch axis is fixed at
//!   1, so four runs);
//! - `inference_only_832`: the `run` of one 832x832 input alone.
//!
//! Needs ONNX Runtime (`cargo xtask setup`; `cargo xtask bench` sets `ORT_DYLIB_PATH`).
//! `cargo xtask bench step` or `cargo bench -p detector --bench step`.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use detector::{DetectorConfig, DetectorMode, FrameView, Model, Pipeline};

fn model_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/person-832.onnx")
}

/// Four frames of the plain pattern the preprocessing bench uses: inference time does not
/// depend on what the pixels show, only decoding does a little (few boxes here).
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

fn pipeline(mode: DetectorMode, flip_tta: bool) -> Pipeline {
    let cfg = DetectorConfig {
        model: model_path(),
        mode,
        flip_tta,
        intra_threads: 2,
        ..DetectorConfig::default()
    };
    let model = Model::open(&cfg).unwrap_or_else(|e| {
        panic!("{e} (run `cargo xtask setup`, or `cargo xtask bench`, which sets ORT_DYLIB_PATH)")
    });
    Pipeline::new(model, &[(640, 360); 4], &cfg).unwrap_or_else(|e| panic!("{e}"))
}

fn step(c: &mut Criterion) {
    let px = frames();
    let views: Vec<FrameView> = px.iter().map(|f| FrameView::packed(640, 360, f)).collect();
    let present = [true; 4];
    let mut g = c.benchmark_group("detector_step_4x640x360");
    g.sample_size(20);
    for (name, mode, flip) in [
        ("mosaic", DetectorMode::Mosaic, false),
        ("mosaic_flip_tta", DetectorMode::Mosaic, true),
        ("batch", DetectorMode::Batch, false),
    ] {
        let mut p = pipeline(mode, flip);
        let mut out = Vec::new();
        g.bench_function(name, |b| {
            b.iter(|| {
                for (i, v) in views.iter().enumerate() {
                    p.write(i, Some(v)).unwrap();
                }
                p.infer(&present, &mut out).unwrap();
                black_box(out.len())
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("detector_inference");
    g.sample_size(20);
    let cfg = DetectorConfig {
        model: model_path(),
        intra_threads: 2,
        ..DetectorConfig::default()
    };
    let mut m = Model::open(&cfg).unwrap_or_else(|e| panic!("{e}"));
    let input = vec![0.45f32; 3 * 832 * 832];
    g.bench_function("inference_only_832", |b| {
        b.iter(|| black_box(m.run(&input, 1, |s, _| s.len()).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
