//! The detector as the service runs it ([`detector::service::Detector`]), through ONNX Runtime
//! with the `yolov8.onnx` fixture (constant boxes, see `tools/make-detector-fixtures.py`):
//! frames checked against their slot, batches full or partial, the frames given back before
//! the model runs, and each drone's boxes with its frame's header.

use std::path::PathBuf;
use std::rc::Rc;

use detector::service::{COUNTERS, Slot};
use detector::{Detector, DetectorConfig, DetectorMode, Model, Pipeline};
use ipc_types::messages::FrameError;
use ipc_types::{Counters, Detections, FrameHeader, Stage};

const W: u32 = 640;
const H: u32 = 360;
const TIMEOUT_MS: u64 = 25;
const DRONES: [u32; 4] = [10, 11, 12, 13];

type Frame = Rc<Vec<u8>>;

fn detector(c: &mut Counters) -> Detector<Frame> {
    let settings = DetectorConfig {
        model: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/yolov8.onnx"),
        intra_threads: 1,
        mode: DetectorMode::Mosaic,
        conf_threshold: 0.25,
        ..DetectorConfig::default()
    };
    let model = Model::open(&settings).expect("fixture model");
    let pipeline = Pipeline::new(model, &[(W, H); 4], &settings).expect("pipeline");
    let slots = DRONES.map(|drone| Slot {
        drone,
        size: (W, H),
    });
    Detector::new(pipeline, slots.to_vec(), TIMEOUT_MS, c)
}

fn header(drone: u32, seq: u64, width: u32) -> FrameHeader {
    let mut h = FrameHeader::default();
    h.origin.drone = drone;
    h.origin.seq = seq;
    h.width = width;
    h.height = H;
    h.stride = width * 3;
    h.trace.stamp(Stage::Capture, 1000 + seq);
    h
}

fn frame(width: u32) -> Frame {
    Rc::new(vec![128; (width * H * 3) as usize])
}

fn pixels(f: &Frame) -> &[u8] {
    f
}

fn count(c: &Counters, name: &str) -> u64 {
    c.value(name)
        .unwrap_or_else(|| panic!("{name} not registered"))
}

#[test]
fn every_counter_is_registered_at_zero_before_the_first_frame() {
    let mut c = Counters::default();
    let _ = detector(&mut c);
    for name in COUNTERS {
        assert_eq!(c.value(name), Some(0), "{name}");
    }
}

#[test]
fn a_full_batch_gives_every_drone_its_boxes_and_its_frames_back_before_publishing() {
    let mut c = Counters::default();
    let mut det = detector(&mut c);
    let frames: Vec<Frame> = DRONES.iter().map(|_| frame(W)).collect();
    for (i, &d) in DRONES.iter().enumerate() {
        assert!(
            det.step(100 + i as u64, pixels, &mut c).next().is_none(),
            "not full yet"
        );
        let f = Rc::clone(&frames[i]);
        det.offer(
            i,
            0,
            &[],
            Some((header(d, 5, W), f)),
            100 + i as u64,
            &mut c,
        );
    }
    let outputs: Vec<_> = det.step(200, pixels, &mut c).collect();
    for f in &frames {
        assert_eq!(Rc::strong_count(f), 1, "the detector still holds a frame");
    }
    let slots: Vec<usize> = outputs.iter().map(|o| o.slot).collect();
    assert_eq!(
        slots,
        vec![0, 1, 2, 3],
        "drone 2 is published too, without boxes"
    );
    // The fixture's boxes per quadrant (see tests/layouts.rs): 1, 1, 0, 2.
    let n: Vec<usize> = outputs.iter().map(|o| o.detections.len()).collect();
    assert_eq!(n, vec![1, 1, 0, 2]);
    assert_eq!(outputs[0].detections[0].score, 0.9);
    let mut m = Detections::default();
    outputs[3].fill(&mut m);
    assert_eq!(m.origin.drone, 13);
    assert_eq!(m.detections.len(), 2);
    assert_eq!(m.trace.get(Stage::Capture), Some(1005));
    assert_eq!(m.trace.get(Stage::DetectorRecv), Some(103));
    assert_eq!(
        m.trace.get(Stage::DetectorInferDone),
        Some(outputs[3].done_ns)
    );
    assert!(m.trace.get(Stage::DetectorSend) >= Some(outputs[3].done_ns));
    // The batch's stamps, in the order the stages ran: taken, preprocessed, model run,
    // decoded (the model's share measured inside the pipeline, so it ends by the decode).
    let order = [
        Stage::DetectorBatch,
        Stage::DetectorPreprocessed,
        Stage::DetectorModelDone,
        Stage::DetectorInferDone,
    ];
    let stamps: Vec<u64> = order.iter().map(|&s| m.trace.get(s).unwrap_or(0)).collect();
    assert!(stamps[0] > 0, "no batch stamp: {stamps:?}");
    assert!(stamps.windows(2).all(|w| w[0] <= w[1]), "{stamps:?}");
    assert!(
        stamps[2] > stamps[1],
        "the model run took no time: {stamps:?}"
    );
    drop(outputs);
    assert_eq!(count(&c, "frames_in"), 4);
    assert_eq!(count(&c, "batches_full"), 1);
    assert_eq!(count(&c, "batches_partial"), 0);
    assert_eq!(count(&c, "quadrants_empty"), 0);
    assert_eq!(count(&c, "frames_invalid"), 0);
    assert!(
        det.step(300, pixels, &mut c).next().is_none(),
        "one batch only"
    );
}

#[test]
fn foreign_or_missized_frames_are_invalid_and_a_late_batch_goes_out_partial() {
    let mut c = Counters::default();
    let mut det = detector(&mut c);
    let ms = 1_000_000;
    // Slot 0 gets drone 12's frame, slot 1 a frame of the wrong size: neither is held.
    det.offer(0, 0, &[], Some((header(12, 1, W), frame(W))), ms, &mut c);
    det.offer(
        1,
        0,
        &[],
        Some((header(11, 1, 320), frame(320))),
        ms,
        &mut c,
    );
    assert_eq!(count(&c, "frames_invalid"), 2);
    // What the receiver refused and skipped is counted as it said.
    let bad = FrameError::StrideTooShort {
        width: W,
        stride: 3,
    };
    det.offer(2, 3, &[bad], None, ms, &mut c);
    assert_eq!(count(&c, "frames_invalid"), 3);
    assert_eq!(count(&c, "frames_stale"), 3);
    // Slot 0's frame, then a newer one: the older is stale.
    let older = frame(W);
    det.offer(
        0,
        0,
        &[],
        Some((header(10, 2, W), Rc::clone(&older))),
        2 * ms,
        &mut c,
    );
    det.offer(
        0,
        0,
        &[],
        Some((header(10, 3, W), frame(W))),
        3 * ms,
        &mut c,
    );
    assert_eq!(
        Rc::strong_count(&older),
        1,
        "the replaced frame is given back"
    );
    assert_eq!(count(&c, "frames_stale"), 4);
    det.offer(
        3,
        0,
        &[],
        Some((header(13, 3, W), frame(W))),
        3 * ms,
        &mut c,
    );
    assert_eq!(count(&c, "frames_in"), 3);
    // The timeout counts from the batch's first frame (slot 0's older one).
    let due = 2 * ms + TIMEOUT_MS * ms;
    assert!(
        det.step(due - 1, pixels, &mut c).next().is_none(),
        "before the timeout"
    );
    let outputs: Vec<(usize, u64)> = det
        .step(due, pixels, &mut c)
        .map(|o| (o.slot, o.header.origin.seq))
        .collect();
    assert_eq!(outputs, vec![(0, 3), (3, 3)]);
    assert_eq!(count(&c, "batches_partial"), 1);
    assert_eq!(count(&c, "batches_full"), 0);
    assert_eq!(count(&c, "quadrants_empty"), 2);
}

#[test]
fn a_frame_given_up_is_stale_and_never_inferred() {
    let mut c = Counters::default();
    let mut det = detector(&mut c);
    let f = frame(W);
    det.offer(
        1,
        0,
        &[],
        Some((header(11, 1, W), Rc::clone(&f))),
        0,
        &mut c,
    );
    det.give_up(1, &mut c);
    det.give_up(1, &mut c);
    assert_eq!(Rc::strong_count(&f), 1);
    assert_eq!(count(&c, "frames_stale"), 1, "only a held frame is stale");
    let late = TIMEOUT_MS * 1_000_000 * 10;
    assert!(
        det.step(late, pixels, &mut c).next().is_none(),
        "no batch without a frame"
    );
    assert_eq!(count(&c, "batches_partial"), 0);
}
