//! The image-folder source.

use ingest::images::{ImageFolder, ImagesError};

fn write_png(path: &std::path::Path, w: u32, h: u32, seed: u8) {
    let px: Vec<u8> = (0..w * h * 3)
        .map(|k| (k as u8).wrapping_mul(seed))
        .collect();
    image::save_buffer(path, &px, w, h, image::ExtendedColorType::Rgb8).unwrap();
}

#[test]
fn reads_a_mot_folder_in_name_order_with_poses() {
    let dir = tempfile::tempdir().unwrap();
    let img1 = dir.path().join("img1");
    std::fs::create_dir(&img1).unwrap();
    // written out of order: the source sorts by name
    for (name, seed) in [("000003.png", 3), ("000001.png", 1), ("000002.png", 2)] {
        write_png(&img1.join(name), 8, 4, seed);
    }
    std::fs::write(img1.join("notes.txt"), "not a frame").unwrap();
    let csv = dir.path().join("poses.csv");
    std::fs::write(
        &csv,
        "frame,x,y,z,roll,pitch,yaw\n\
         1,1.0,2.0,30.0,0.0,0.0,0.5\n\
         2,oops,2.0,30.0,0,0,0\n\
         3,3.0,4.0\n\
         \n\
         3,5.0,6.0,31.0,0.01,0.02,1.5\n",
    )
    .unwrap();
    let f = ImageFolder::open(dir.path(), Some(&csv)).unwrap();
    assert_eq!(f.len(), 3);
    assert_eq!(f.frame_size(), (8, 4));
    assert!(f.path(0).unwrap().ends_with("000001.png"));

    let probs = f.csv_problems();
    assert_eq!(probs.iter().map(|p| p.line).collect::<Vec<_>>(), vec![3, 4]);
    assert!(
        probs[0].to_string().contains("poses.csv:3:"),
        "{}",
        probs[0]
    );
    assert!(probs[1].problem.contains("columns"), "{}", probs[1]);

    let stride = 8 * 3 + 5;
    let mut out = vec![0u8; stride * 4];
    let pose = f.load_into(0, &mut out, stride).unwrap();
    assert_eq!((pose.x, pose.y, pose.z, pose.yaw), (1.0, 2.0, 30.0, 0.5));
    let want: Vec<u8> = (0..8u32 * 4 * 3).map(|k| k as u8).collect();
    for j in 0..4 {
        assert_eq!(
            &out[j * stride..j * stride + 24],
            &want[j * 24..(j + 1) * 24]
        );
    }
    // frame 2's line was malformed: default pose
    assert_eq!(
        f.load_into(1, &mut out, stride).unwrap(),
        ipc_types::Pose::default()
    );
    let p3 = f.load_into(2, &mut out, stride).unwrap();
    assert_eq!((p3.x, p3.pitch), (5.0, 0.02));
    assert!(matches!(
        f.load_into(3, &mut out, stride),
        Err(ImagesError::OutOfRange { index: 3, len: 3 })
    ));
    assert!(matches!(
        f.load_into(0, &mut out[..10], stride),
        Err(ImagesError::BufferTooSmall { .. })
    ));
}

#[test]
fn flat_folder_and_wrong_sized_frame() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("a.png"), 6, 6, 1);
    write_png(&dir.path().join("b.png"), 5, 6, 1);
    let f = ImageFolder::open(dir.path(), None).unwrap();
    assert_eq!(f.len(), 2);
    let mut out = vec![0u8; 6 * 6 * 3];
    assert_eq!(
        f.load_into(0, &mut out, 18).unwrap(),
        ipc_types::Pose::default()
    );
    let e = f.load_into(1, &mut out, 18).unwrap_err();
    assert!(matches!(e, ImagesError::WrongSize { .. }));
    assert!(e.to_string().contains("b.png"), "{e}");
}

#[test]
fn empty_folder_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let e = ImageFolder::open(dir.path(), None).unwrap_err();
    assert!(
        e.to_string().contains(&dir.path().display().to_string()),
        "{e}"
    );
}
