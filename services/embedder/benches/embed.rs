//! Cost of one four-drone step of the embedder (crops from the frames, the re-id model,
//! normalising) with the default deployment's 6 people and with 30 in view, for the bundled
//! int8 model and the float model it was quantized from, side by side.
//!
//!     cargo bench -p embedder --bench embed

#[path = "../tests/common/mod.rs"]
mod common;

use criterion::{Criterion, criterion_group, criterion_main};
use embedder::Embedder;

/// The models compared: (name, path in the repository).
const MODELS: [(&str, &str); 2] = [
    ("int8", "models/reid-small-64x32-int8.onnx"),
    ("float", "models/reid-small-64x32.onnx"),
];

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("embed_step");
    g.sample_size(30);
    for people in [6, 30] {
        let mut sim = common::simulator(people);
        let s = common::render(&mut sim, 30);
        let frames = s.frames();
        let crops = s.boxes();
        for (name, model) in MODELS {
            let cfg = common::model_config(std::path::Path::new(model), 256);
            let mut e = Embedder::open(&cfg, common::env()).expect("bundled re-id model");
            g.bench_function(format!("{people}_people_{crops}_crops_{name}"), |b| {
                b.iter(|| e.embed_step(&frames).expect("step"))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
