//! Frames whose header disagrees with their payload, sent through real iceoryx2 shared
//! memory: the receiver refuses each with its [`FrameError`] and keeps taking the good ones.
//! (One test in its own binary: it sets the fabric namespace of this process.)

use ipc_types::config::FabricConfig;
use ipc_types::messages::FrameError;
use ipc_types::ports::{Fabric, NAMESPACE_ENV};
use ipc_types::{Origin, topic};
use proptest::prelude::*;
use proptest::test_runner::{RngSeed, TestCaseError, TestRunner};

const W: u32 = 64;
const H: u32 = 48;

/// Which field of a frame's header the sender gets wrong.
#[derive(Debug, Clone, Copy)]
enum Lie {
    None,
    /// `payload_len` larger or smaller than the slice sent.
    PayloadLen(i64),
    /// More rows than the payload holds.
    Height(u32),
    /// A stride shorter than a row.
    Stride(u32),
    PixelFormat(u32),
    /// A zero-sized frame.
    Empty,
}

fn lie() -> impl Strategy<Value = Lie> {
    prop_oneof![
        3 => Just(Lie::None),
        1 => prop_oneof![-9000i64..-1, 1i64..9000].prop_map(Lie::PayloadLen),
        1 => (1u32..100).prop_map(Lie::Height),
        1 => (1u32..(W * 3)).prop_map(Lie::Stride),
        1 => (2u32..u32::MAX).prop_map(Lie::PixelFormat),
        1 => Just(Lie::Empty),
    ]
}

fn kind(e: &FrameError) -> &'static str {
    match e {
        FrameError::SizeMismatch { .. } => "size",
        FrameError::StrideTooShort { .. } => "stride",
        FrameError::UnknownPixelFormat(_) => "format",
        FrameError::Empty { .. } => "empty",
    }
}

#[test]
fn frames_with_lying_headers_are_refused_and_the_good_ones_taken() {
    let ns = format!("fh{}", std::process::id());
    // SAFETY: set before any other thread of this test binary reads the environment (this
    // binary has this one test; iceoryx2 reads its namespace when the fabric is created).
    unsafe { std::env::set_var(NAMESPACE_ENV, &ns) };
    let cfg = FabricConfig::default();
    let fabric = Fabric::new("frame-header-test", &cfg).expect("fabric");
    let len = (W * H * 3) as usize;
    let tx = fabric
        .frame_sender(topic::frame(0), len + 16_384)
        .expect("frame sender");
    let rx = fabric
        .frame_receiver(topic::frame(0))
        .expect("frame receiver");

    // Sequence numbers across cases (the runner's closure is `Fn`).
    let next = std::cell::Cell::new(0u64);
    let config = ProptestConfig {
        cases: 64,
        rng_seed: match ProptestConfig::default().rng_seed {
            RngSeed::Random => RngSeed::Fixed(0x00f4_a3e5),
            fixed => fixed,
        },
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    let mut runner = TestRunner::new(config);
    runner
        .run(&lie(), |lie| {
            let seq = next.get() + 1;
            next.set(seq);
            let sent = tx
                .publish(len, |h, px| {
                    h.set_rgb8(
                        Origin {
                            seq,
                            ..Origin::default()
                        },
                        W,
                        H,
                    );
                    px[0] = seq as u8;
                    match lie {
                        Lie::None => {}
                        Lie::PayloadLen(d) => {
                            h.payload_len = (len as i64 + d) as u64;
                        }
                        Lie::Height(d) => h.height += d,
                        Lie::Stride(s) => h.stride = s,
                        Lie::PixelFormat(f) => h.pixel_format = f,
                        Lie::Empty => h.width = 0,
                    }
                })
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(sent, 1, "the receiver is connected");
            let got = rx
                .latest()
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            let kinds: Vec<&str> = got.invalid.iter().map(kind).collect();
            let want = match lie {
                Lie::None => None,
                Lie::PayloadLen(_) | Lie::Height(_) => Some("size"),
                Lie::Stride(_) => Some("stride"),
                Lie::PixelFormat(_) => Some("format"),
                Lie::Empty => Some("empty"),
            };
            match want {
                None => {
                    prop_assert!(kinds.is_empty(), "{kinds:?}");
                    let f = got.frame.as_ref().expect("the good frame");
                    prop_assert_eq!(f.user_header().origin.seq, seq);
                    prop_assert_eq!(f.payload()[0], seq as u8);
                }
                Some(k) => {
                    prop_assert_eq!(kinds, vec![k], "{:?}", lie);
                    prop_assert!(got.frame.is_none(), "a refused frame was handed on");
                }
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
    drop((tx, rx, fabric));
    remove_fabric_files(&format!("sw{ns}_"));
}

/// Removes what iceoryx2 keeps of a fabric once its last process is gone (its global
/// management segment in /dev/shm, node files under /tmp/iceoryx2).
fn remove_fabric_files(prefix: &str) {
    fn walk(dir: &std::path::Path, prefix: &str) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, prefix);
            } else if e.file_name().to_string_lossy().starts_with(prefix) {
                let _ = std::fs::remove_file(p);
            }
        }
    }
    walk(std::path::Path::new("/dev/shm"), prefix);
    walk(std::path::Path::new("/tmp/iceoryx2"), prefix);
}
