//! Cost of one four-drone step of the embedder (crops from the frames, the bundled re-id
//! model, normalising) with the default deployment's 6 people and with 30 in view.
//!
//!     cargo bench -p embedder --bench embed

#[path = "../tests/common/mod.rs"]
mod common;

use criterion::{Criterion, criterion_group, criterion_main};
use embedder::Embedder;

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("embed_step");
    g.sample_size(30);
    for people in [6, 30] {
        let mut e =
            Embedder::open(&common::config(256), common::env()).expect("bundled re-id model");
        let mut sim = common::simulator(people);
        let s = common::render(&mut sim, 30);
        let frames = s.frames();
        let crops = s.boxes();
        g.bench_function(format!("{people}_people_{crops}_crops"), |b| {
            b.iter(|| e.embed_step(&frames).expect("step"))
        });
    }
    g.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
