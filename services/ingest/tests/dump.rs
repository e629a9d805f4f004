mod common;

/// Writes a few frames to $INGEST_DUMP (a folder) for a look; skipped without it.
#[test]
fn dump_frames_for_inspection() {
    let Ok(dir) = std::env::var("INGEST_DUMP") else {
        return;
    };
    let cfg = common::four_drones(7, 25.0);
    let mut sim = ingest::Simulator::new(&cfg).unwrap();
    for _ in 0..30 {
        sim.step(1.0 / 30.0);
    }
    for i in 0..sim.drone_count() {
        let (mut buf, w, h) = common::frame(&sim, i);
        sim.render_into(i, &mut buf, w * 3).unwrap();
        image::save_buffer(
            format!("{dir}/drone{i}.png"),
            &buf,
            w as u32,
            h as u32,
            image::ExtendedColorType::Rgb8,
        )
        .unwrap();
    }
}
