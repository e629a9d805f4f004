//! Software H.264 decode (h264parse, avdec_h264 on one thread, videoconvert to RGB: what a
//! receiving ingest does) per frame of the simulator's 640x360 camera and of the same scene
//! at 1920x1080, x264enc zerolatency at the sim camera's default 2000 kbit/s and at 8000
//! kbit/s for 1080p. Frames: 60 simulated steps of drone 0 of configs/default.toml (a key
//! frame every 30), decoded in order, cyclically.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ipc_types::DeploymentConfig;
use sim::Simulator;
use sim_camera::codec::{EncoderSettings, H264Decoder, H264Encoder};

const FRAMES: usize = 60;

fn encoded(w: u32, h: u32, kbps: u32) -> Vec<Vec<u8>> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/default.toml");
    let mut cfg = DeploymentConfig::load(std::path::Path::new(path)).expect("default config");
    cfg.camera.width = w;
    cfg.camera.height = h;
    let mut sim = Simulator::new(&cfg).expect("simulator");
    let settings = EncoderSettings {
        bitrate_kbps: kbps,
        ..EncoderSettings::default()
    };
    let mut enc = H264Encoder::new(w, h, 30.0, &settings).expect("x264enc");
    let mut frame = vec![0u8; w as usize * h as usize * 3];
    (0..FRAMES)
        .map(|_| {
            sim.step(1.0 / 30.0);
            sim.render_into(0, &mut frame, w as usize * 3)
                .expect("render");
            enc.encode(&frame).expect("encode")
        })
        .collect()
}

fn decode(c: &mut Criterion) {
    let mut g = c.benchmark_group("h264_decode");
    g.throughput(Throughput::Elements(1));
    for (w, h, kbps) in [
        (640u32, 360u32, 2000u32),
        (1920, 1080, 2000),
        (1920, 1080, 8000),
    ] {
        let aus = encoded(w, h, kbps);
        let mut dec = H264Decoder::new(w, h).expect("avdec_h264");
        let mut out = vec![0u8; w as usize * h as usize * 3];
        let mut k = 0usize;
        g.bench_function(format!("{w}x{h}_{kbps}kbps"), |b| {
            b.iter(|| {
                dec.decode(&aus[k % FRAMES], &mut out).expect("decode");
                k += 1;
            })
        });
    }
    g.finish();
}

criterion_group!(benches, decode);
criterion_main!(benches);
