//! Property tests of every input check of `ipc_types` (`checks::*`, `SeqGaps`, the frame
//! header check) on arbitrary values: NaN and infinite poses and cameras, boxes inverted or
//! outside the frame, list lengths over capacity, stale and repeated sequence numbers,
//! headers that disagree with their payload. Each bad value is refused with its own
//! `Rejected` kind; nothing panics; good values pass.
//!
//! Deterministic: a fixed seed unless `PROPTEST_RNG_SEED` is set (see [`config`]); no
//! failure files are written.

use ipc_types::checks::{self, Rejected};
use ipc_types::messages::{Detection, Detections, FrameError, MAX_DETECTIONS, Origin, Tracks};
use ipc_types::{BoxPx, CameraInfo, FixedList, FrameHeader, Pose, SeqGaps, TargetSelection};
use proptest::prelude::*;
use proptest::test_runner::RngSeed;

/// The seed every run uses unless `PROPTEST_RNG_SEED` says otherwise.
const SEED: u64 = 0x5b7e_a7e5;

/// `cases` cases from a fixed seed (or `PROPTEST_RNG_SEED`), without failure persistence.
fn config(cases: u32) -> ProptestConfig {
    let default = ProptestConfig::default();
    ProptestConfig {
        cases,
        rng_seed: match default.rng_seed {
            RngSeed::Random => RngSeed::Fixed(SEED),
            fixed => fixed,
        },
        failure_persistence: None,
        ..default
    }
}

/// Any f64, with the special values (NaN, the infinities, signed zero, extremes) often.
fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => -1e4f64..1e4,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(-0.0f64),
        1 => Just(f64::MAX),
        1 => Just(f64::MIN_POSITIVE),
        1 => any::<f64>(),
    ]
}

fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -2000f32..2000.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(f32::MAX),
        1 => Just(-f32::MAX),
        1 => any::<f32>(),
    ]
}

fn any_pose() -> impl Strategy<Value = Pose> {
    prop::array::uniform6(any_f64()).prop_map(|[x, y, z, roll, pitch, yaw]| Pose {
        x,
        y,
        z,
        roll,
        pitch,
        yaw,
    })
}

fn any_camera() -> impl Strategy<Value = CameraInfo> {
    (
        prop::array::uniform5(any_f64()),
        prop_oneof![Just(0u32), 1u32..4096, Just(u32::MAX)],
        prop_oneof![Just(0u32), 1u32..4096, Just(u32::MAX)],
        prop_oneof![0u32..3, Just(u32::MAX)],
    )
        .prop_map(
            |([fx, fy, cx, cy, off_nadir], width, height, mount)| CameraInfo {
                fx,
                fy,
                cx,
                cy,
                width,
                height,
                off_nadir,
                mount,
                _reserved: 0,
            },
        )
}

/// Writes `len` into the length field of `list`, as a corrupt (or hostile) sender could:
/// the list is `#[repr(C)]` with its `u32` length first.
fn set_raw_len<T: Copy, const N: usize>(list: &mut FixedList<T, N>, len: u32) {
    // SAFETY: `FixedList` is `#[repr(C)]` and its first field is the `u32` length, so the
    // list's address is that field's; every `u32` value is a valid length field (reads
    // clamp it to the capacity).
    unsafe { std::ptr::write((list as *mut FixedList<T, N>).cast::<u32>(), len) }
}

proptest! {
    #![proptest_config(config(256))]

    /// A pose is refused as `invalid_pose` exactly when one of its numbers is not finite.
    #[test]
    fn a_pose_with_a_nan_or_infinity_is_refused(p in any_pose()) {
        let all_finite = [p.x, p.y, p.z, p.roll, p.pitch, p.yaw].iter().all(|v| v.is_finite());
        match checks::pose("tracks", &p) {
            Ok(()) => prop_assert!(all_finite, "{p:?} passed"),
            Err(e) => {
                prop_assert!(!all_finite, "{p:?} refused: {e}");
                prop_assert_eq!(e.kind(), "invalid_pose");
                prop_assert_eq!(e, Rejected::InvalidPose { what: "tracks" });
            }
        }
    }

    /// A camera passes only with positive finite focal lengths, a finite principal point
    /// and angle, a frame size and a known mount; otherwise `invalid_camera`.
    #[test]
    fn a_camera_with_bad_intrinsics_is_refused(c in any_camera()) {
        let usable = c.fx.is_finite() && c.fx > 0.0 && c.fy.is_finite() && c.fy > 0.0
            && c.cx.is_finite() && c.cy.is_finite() && c.off_nadir.is_finite()
            && c.width > 0 && c.height > 0 && c.mount < 2;
        match checks::camera("targets", &c) {
            Ok(()) => prop_assert!(usable, "{c:?} passed"),
            Err(e) => {
                prop_assert!(!usable, "{c:?} refused: {e}");
                prop_assert_eq!(e.kind(), "invalid_camera");
            }
        }
    }

    /// Any box in any frame: refused as `invalid_box` when not finite or inverted, as
    /// `box_outside_frame` when it cannot be in the frame; a passed box overlaps the frame.
    #[test]
    fn any_box_is_checked_without_panic(
        c in prop::array::uniform4(any_f32()),
        w in prop_oneof![Just(0u32), 1u32..4096],
        h in prop_oneof![Just(0u32), 1u32..4096],
    ) {
        let b = BoxPx::new(c[0], c[1], c[2], c[3]);
        let upright = b.is_finite() && b.x2 > b.x1 && b.y2 > b.y1;
        match checks::bbox("detections", &b, w, h) {
            Ok(()) => {
                prop_assert!(upright, "{b:?} passed");
                if w > 0 && h > 0 {
                    let clipped = b.clipped(0.0, 0.0, w as f32, h as f32);
                    prop_assert!(clipped.area() > 0.0, "{b:?} passed outside {w}x{h}");
                }
            }
            Err(Rejected::InvalidBox { bbox, .. }) => {
                prop_assert!(!upright, "{b:?} refused as invalid");
                prop_assert!(bbox == b || !b.is_finite());
            }
            Err(e @ Rejected::BoxOutsideFrame { .. }) => {
                prop_assert!(upright && w > 0 && h > 0, "{b:?} refused: {e}");
                prop_assert_eq!(e.kind(), "box_outside_frame");
            }
            Err(e) => prop_assert!(false, "unexpected refusal {e:?}"),
        }
    }

    /// A box wholly inside the frame passes; the same box moved wholly past any edge is
    /// `box_outside_frame`.
    #[test]
    fn a_box_inside_passes_and_moved_out_of_the_frame_is_refused(
        w in 16u32..2000, h in 16u32..2000,
        fx in 0.0f32..0.9, fy in 0.0f32..0.9, fw in 0.01f32..0.1, fh in 0.01f32..0.1,
        edge in 0usize..4, beyond in 0.0f32..3.0,
    ) {
        let (wf, hf) = (w as f32, h as f32);
        let b = BoxPx::new(fx * wf, fy * hf, (fx + fw) * wf, (fy + fh) * hf);
        prop_assert_eq!(checks::bbox("detections", &b, w, h), Ok(()));
        let (dx, dy) = match edge {
            0 => (wf * (1.0 + beyond), 0.0),
            1 => (-wf * (1.0 + beyond), 0.0),
            2 => (0.0, hf * (1.0 + beyond)),
            _ => (0.0, -hf * (1.0 + beyond)),
        };
        let out = BoxPx::new(b.x1 + dx, b.y1 + dy, b.x2 + dx, b.y2 + dy);
        let e = checks::bbox("detections", &out, w, h);
        prop_assert!(
            matches!(e, Err(Rejected::BoxOutsideFrame { width, height, .. }) if width == w && height == h),
            "{out:?} in {w}x{h}: {e:?}"
        );
    }

    /// A list whose length field claims more than its capacity is `corrupt_list`; reading
    /// it never goes past the capacity. A length within capacity passes.
    #[test]
    fn a_list_length_over_capacity_is_refused(len in any::<u32>()) {
        let mut m = Box::<Detections>::default();
        set_raw_len(&mut m.detections, len);
        let over = len as usize > MAX_DETECTIONS;
        prop_assert_eq!(m.detections.is_corrupt(), over);
        prop_assert_eq!(m.detections.len(), (len as usize).min(MAX_DETECTIONS));
        prop_assert_eq!(m.detections.iter().count(), m.detections.len());
        match checks::list("detections", m.detections.is_corrupt()) {
            Ok(()) => prop_assert!(!over),
            Err(e) => {
                prop_assert!(over);
                prop_assert_eq!(e, Rejected::CorruptList { what: "detections" });
            }
        }
        // Pushing onto a corrupt list neither panics nor writes past the end.
        let pushed = m.detections.push(Detection::default());
        prop_assert_eq!(pushed, (len as usize) < MAX_DETECTIONS);
    }

    /// A message on drone `want`'s topic from drone `got` is `wrong_drone` unless they are
    /// the same; a selection likewise is `select_wrong_drone`.
    #[test]
    fn another_drones_message_is_refused(got in any::<u32>(), want in 0u32..16) {
        let o = Origin { drone: got, ..Origin::default() };
        let sel = TargetSelection { drone: got, ..TargetSelection::default() };
        if got == want {
            prop_assert_eq!(checks::drone("tracks", &o, want), Ok(()));
            prop_assert_eq!(checks::selection(&sel, want), Ok(()));
        } else {
            prop_assert_eq!(
                checks::drone("tracks", &o, want),
                Err(Rejected::WrongDrone { what: "tracks", got, want })
            );
            prop_assert_eq!(checks::selection(&sel, want).map_err(|e| e.kind()), Err("select_wrong_drone"));
        }
    }

    /// Any sequence of sequence numbers (repeats, steps back, jumps to `u64::MAX`): gaps
    /// count only numbers skipped going forward, a repeat or a step back counts nothing.
    #[test]
    fn seq_gaps_count_only_numbers_skipped_forward(
        seqs in prop::collection::vec(
            prop_oneof![0u64..64, Just(u64::MAX), Just(u64::MAX - 1), any::<u64>()], 1..40)
    ) {
        let mut g = SeqGaps::default();
        let mut last: Option<u64> = None;
        for &s in &seqs {
            let missed = g.observe(s);
            let want = match last {
                Some(l) if s > l => s - l - 1,
                _ => 0,
            };
            prop_assert_eq!(missed, want, "after {:?}, {}", last, s);
            last = Some(s);
        }
    }

    /// Any header against any payload length: the check never panics, passes only a header
    /// that describes exactly the payload (known format, a non-empty frame, a stride of at
    /// least a row, `stride * height` and `payload_len` both the payload's length).
    #[test]
    fn any_frame_header_is_checked_without_panic(
        width in prop_oneof![Just(0u32), 1u32..5000, Just(u32::MAX)],
        height in prop_oneof![Just(0u32), 1u32..5000, Just(u32::MAX)],
        stride in prop_oneof![Just(0u32), 1u32..20000, Just(u32::MAX)],
        pixel_format in prop_oneof![Just(1u32), any::<u32>()],
        payload_len in prop_oneof![0u64..100_000_000, any::<u64>()],
        actual in 0usize..100_000_000,
    ) {
        let h = FrameHeader { width, height, stride, pixel_format, payload_len, ..FrameHeader::default() };
        match h.validate(actual) {
            Ok(_) => {
                prop_assert_eq!(pixel_format, 1);
                prop_assert!(width > 0 && height > 0);
                prop_assert!(stride as u64 >= width as u64 * 3);
                prop_assert_eq!(stride as u64 * height as u64, actual as u64);
                prop_assert_eq!(payload_len, actual as u64);
            }
            Err(FrameError::UnknownPixelFormat(f)) => prop_assert!(f != 1),
            Err(FrameError::Empty { .. }) => prop_assert!(width == 0 || height == 0),
            Err(FrameError::StrideTooShort { .. }) => prop_assert!((stride as u64) < width as u64 * 3),
            Err(FrameError::SizeMismatch { needed, actual: got, .. }) => {
                prop_assert_eq!(got, actual as u64);
                prop_assert!(needed != actual as u64 || payload_len != actual as u64);
            }
        }
    }

    /// A header made for its payload passes; changing one field so that it disagrees with
    /// the payload is refused with that disagreement's kind.
    #[test]
    fn a_header_that_disagrees_with_its_payload_is_refused(
        w in 1u32..2000, h in 1u32..2000, pad in 0u32..64, field in 0usize..5, by in 1u32..1000,
    ) {
        let mut good = FrameHeader::default();
        good.set_rgb8(Origin::default(), w, h);
        good.stride += pad;
        let len = good.stride as usize * h as usize;
        good.payload_len = len as u64;
        prop_assert!(good.validate(len).is_ok());
        let mut bad = good;
        let mut payload = len;
        let want = match field {
            0 => {
                bad.payload_len += by as u64;
                "size"
            }
            1 => {
                bad.height += by;
                "size"
            }
            2 => {
                bad.width = bad.stride / 3 + by;
                "stride"
            }
            3 => {
                bad.pixel_format = 1 + by;
                "format"
            }
            _ => {
                // The payload is shorter than the header says (a truncated frame).
                payload = len.saturating_sub(by as usize);
                "size"
            }
        };
        let got = match bad.validate(payload) {
            Ok(_) => "passed",
            Err(FrameError::SizeMismatch { .. }) => "size",
            Err(FrameError::StrideTooShort { .. }) => "stride",
            Err(FrameError::UnknownPixelFormat(_)) => "format",
            Err(FrameError::Empty { .. }) => "empty",
        };
        prop_assert_eq!(got, want, "{:?} with a payload of {}", bad, payload);
    }
}

/// The tracks list too: the same clamp and the same refusal.
#[test]
fn a_tracks_list_over_capacity_is_refused() {
    let mut m = Box::<Tracks>::default();
    set_raw_len(&mut m.tracks, u32::MAX);
    assert!(m.tracks.is_corrupt());
    assert_eq!(m.tracks.as_slice().len(), ipc_types::messages::MAX_TRACKS);
    assert_eq!(
        checks::list("tracks", m.tracks.is_corrupt()).map_err(|e| e.kind()),
        Err("corrupt_list")
    );
}
