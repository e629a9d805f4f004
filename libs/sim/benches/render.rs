//! Render cost of the simulator: one 640x360 drone frame, and a four-drone step
//! (world step + 4 frames + truth), on the default-like four-drone scene.

use criterion::{Criterion, criterion_group, criterion_main};
use ipc_types::{DeploymentConfig, SimTruth};

fn config() -> DeploymentConfig {
    let text = r#"
[[drone]]
id = 0
start = [-15.0, 0.0, 20.0]
path = { kind = "orbit", center = [0.0, 0.0], radius = 15.0, speed = 3.0 }
[[drone]]
id = 1
start = [0.0, -15.0, 20.0]
yaw_deg = 90.0
[[drone]]
id = 2
start = [15.0, 0.0, 20.0]
yaw_deg = 180.0
path = { kind = "orbit", center = [0.0, 0.0], radius = 15.0, speed = 2.0, clockwise = true }
[[drone]]
id = 3
start = [0.0, 15.0, 25.0]
yaw_deg = -90.0
"#;
    DeploymentConfig::parse(text, "bench.toml").expect("bench config")
}

fn bench(c: &mut Criterion) {
    let cfg = config();
    let mut sim = sim::Simulator::new(&cfg).expect("simulator");
    let cam = sim.camera(0);
    let stride = cam.width as usize * 3;
    let mut frames = vec![vec![0u8; stride * cam.height as usize]; 4];
    c.bench_function("render one 640x360 drone frame", |b| {
        b.iter(|| {
            sim.step(1.0 / 30.0);
            sim.render_into(0, &mut frames[0], stride).expect("render");
        })
    });
    let mut truth = Box::<SimTruth>::default();
    c.bench_function("four-drone step (step + 4 frames + truth)", |b| {
        b.iter(|| {
            sim.step(1.0 / 30.0);
            for (i, f) in frames.iter_mut().enumerate() {
                sim.render_into(i, f, stride).expect("render");
            }
            sim.fill_truth(&mut truth);
        })
    });
}

fn bench_ground_only(c: &mut Criterion) {
    let cfg = config();
    let settings = sim::SimConfig {
        actors: 0,
        trees: 0,
        ..cfg.section().expect("[sim]")
    };
    let mut sim = sim::Simulator::with_settings(&cfg, &settings).expect("simulator");
    let cam = sim.camera(0);
    let stride = cam.width as usize * 3;
    let mut frame = vec![0u8; stride * cam.height as usize];
    c.bench_function("render one frame, ground only", |b| {
        b.iter(|| {
            sim.step(1.0 / 30.0);
            sim.render_into(0, &mut frame, stride).expect("render");
        })
    });
}

fn bench_two_threads(c: &mut Criterion) {
    let cfg = config();
    let mut sim = sim::Simulator::new(&cfg).expect("simulator");
    sim.set_render_threads(2);
    let cam = sim.camera(0);
    let stride = cam.width as usize * 3;
    let mut frames = vec![vec![0u8; stride * cam.height as usize]; 4];
    let mut truth = Box::<SimTruth>::default();
    c.bench_function("four-drone step, 2 render threads", |b| {
        b.iter(|| {
            sim.step(1.0 / 30.0);
            for (i, f) in frames.iter_mut().enumerate() {
                sim.render_into(i, f, stride).expect("render");
            }
            sim.fill_truth(&mut truth);
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(4));
    targets = bench, bench_ground_only, bench_two_threads
}
criterion_main!(benches);
