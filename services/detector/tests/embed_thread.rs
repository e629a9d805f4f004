//! The embedder's thread ([`detector::embed::EmbedThread`]) with the bundled re-id model:
//! steps handed over faster than it embeds them come back in hand-over order, each once,
//! the latest always embedded and the ones replaced in its queue of one left out whole.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use detector::embed::{EmbedThread, FrameMeta, Ready};
use embedder::{EmbedderConfig, FrameRef, StepFrame};
use ipc_types::{BoxPx, Detection, Origin, Trace};

const W: u32 = 640;
const H: u32 = 360;

fn config() -> EmbedderConfig {
    EmbedderConfig {
        enabled: true,
        model: PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../models/reid-small-64x32-int8.onnx"),
        ..EmbedderConfig::default()
    }
}

/// A frame with a few grey levels, and `n` boxes on it.
fn frame_and_boxes(n: usize) -> (Vec<u8>, Vec<Detection>) {
    let px: Vec<u8> = (0..(W * H * 3) as usize).map(|i| (i % 251) as u8).collect();
    let dets = (0..n)
        .map(|i| {
            let x = 10.0 + (i % 20) as f32 * 30.0;
            let y = 10.0 + (i / 20) as f32 * 80.0;
            Detection {
                bbox: BoxPx::new(x, y, x + 20.0, y + 60.0),
                score: 0.9,
                class_id: 0,
            }
        })
        .collect();
    (px, dets)
}

/// A step of four drones, each the same frame with the same boxes.
fn four_frames<'a>(px: &'a [u8], dets: &'a [Detection]) -> Vec<StepFrame<'a>> {
    (0..4)
        .map(|_| StepFrame {
            frame: FrameRef {
                width: W,
                height: H,
                stride: W as usize * 3,
                pixels: px,
            },
            detections: dets,
        })
        .collect()
}

fn meta(seq: u64, detections: usize) -> Vec<FrameMeta> {
    (0..4)
        .map(|slot| FrameMeta {
            slot,
            origin: Origin {
                drone: slot as u32,
                seq,
                ..Origin::default()
            },
            trace: Trace::default(),
            detections,
        })
        .collect()
}

fn seq_of(r: &Ready) -> u64 {
    match r {
        Ready::Embedded { frames, .. }
        | Ready::LeftOut { frames }
        | Ready::Failed { frames, .. } => frames[0].origin.seq,
    }
}

#[test]
fn steps_faster_than_the_model_come_back_in_order_the_latest_embedded() {
    let env = detector::model::environment().expect("ONNX Runtime (cargo xtask setup)");
    let mut t = EmbedThread::start(&config(), env).expect("bundled re-id model");
    // 4 frames x 20 boxes: a step of 80 crops takes the model far longer than cutting them.
    let (px, dets) = frame_and_boxes(20);
    let frames = four_frames(&px, &dets);
    const STEPS: u64 = 12;
    for seq in 0..STEPS {
        t.submit(&frames, meta(seq, dets.len()), seq)
            .expect("submit");
    }
    let mut back = Vec::new();
    let end = Instant::now() + Duration::from_secs(60);
    while t.in_flight() > 0 && Instant::now() < end {
        back.extend(t.ready());
        std::thread::sleep(Duration::from_millis(5));
    }
    let seqs: Vec<u64> = back.iter().map(seq_of).collect();
    assert_eq!(
        seqs,
        (0..STEPS).collect::<Vec<_>>(),
        "every step once, in order"
    );
    let embedded: Vec<&Ready> = back
        .iter()
        .filter(|r| matches!(r, Ready::Embedded { .. }))
        .collect();
    // The thread runs one step while one waits, and a newer one replaces the waiting one
    // (left out whole, returned in its place). How many are left out depends on how fast
    // this (debug) thread cuts a step's crops against the model's run: 3 to 9 of 12 in six
    // runs here, quiet and with two busy loops beside; 3 of 6 embedded once in a loaded
    // `cargo xtask test`. So the split is printed, not asserted; asserted: every step back
    // once and in order (above), each either embedded or left out, the latest embedded.
    let left_out = (back.iter())
        .filter(|r| matches!(r, Ready::LeftOut { .. }))
        .count();
    eprintln!(
        "{} of {STEPS} steps embedded, {left_out} left out whole",
        embedded.len()
    );
    assert_eq!(
        embedded.len() + left_out,
        STEPS as usize,
        "{} embedded, {left_out} left out of {STEPS}: some failed",
        embedded.len()
    );
    assert!(
        matches!(back.last(), Some(Ready::Embedded { .. })),
        "{back:?}"
    );
    for r in &embedded {
        let Ready::Embedded {
            embeddings, report, ..
        } = r
        else {
            unreachable!()
        };
        assert_eq!(report.crops, 80);
        assert_eq!(embeddings.len(), 4);
        assert!(embeddings.iter().all(|e| e.left_out == 0
            && e.embeddings.iter().all(|v| {
                v.is_some_and(|v| (v.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-3)
            })));
    }
}

#[test]
fn inline_placement_embeds_every_step_at_submit() {
    let env = detector::model::environment().expect("ONNX Runtime (cargo xtask setup)");
    let cfg = EmbedderConfig {
        placement: embedder::Placement::Inline,
        ..config()
    };
    let mut t = EmbedThread::start(&cfg, env).expect("bundled re-id model");
    let (px, dets) = frame_and_boxes(5);
    let frames = four_frames(&px, &dets);
    for seq in 0..3 {
        t.submit(&frames, meta(seq, dets.len()), seq)
            .expect("submit");
        // Done when submit returns: nothing waits, nothing is left out.
        let back = t.ready();
        assert_eq!(back.len(), 1, "{back:?}");
        assert_eq!(seq_of(&back[0]), seq);
        let Ready::Embedded {
            embeddings, report, ..
        } = &back[0]
        else {
            panic!("{:?}", back[0]);
        };
        assert_eq!(report.crops, 20);
        assert!(
            embeddings
                .iter()
                .all(|e| e.left_out == 0 && e.embeddings.iter().all(|v| v.is_some()))
        );
        assert_eq!(t.in_flight(), 0);
    }
}
