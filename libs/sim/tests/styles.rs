//! Ground styles: each renders a textured picture of its own. With `INGEST_DUMP=<dir>`
//! the frames are also written there as PNG, for a look.

mod common;

use sim::{GroundStyle, SimConfig, Simulator};

fn render(style: GroundStyle) -> Vec<u8> {
    let cfg = common::four_drones(7, 20.0);
    let settings = SimConfig {
        ground: style,
        ..cfg.section().unwrap()
    };
    let mut sim = Simulator::with_settings(&cfg, &settings).unwrap();
    for _ in 0..10 {
        sim.step(1.0 / 30.0);
    }
    let (mut buf, w, h) = common::frame(&sim, 0);
    sim.render_into(0, &mut buf, w * 3).unwrap();
    if let Ok(dir) = std::env::var("INGEST_DUMP") {
        let path = format!("{dir}/{style:?}.png");
        image::save_buffer(
            &path,
            &buf,
            w as u32,
            h as u32,
            image::ExtendedColorType::Rgb8,
        )
        .unwrap();
    }
    buf
}

fn luma_std(buf: &[u8]) -> f64 {
    let l: Vec<f64> = buf
        .chunks_exact(3)
        .map(|p| 0.3 * p[0] as f64 + 0.59 * p[1] as f64 + 0.11 * p[2] as f64)
        .collect();
    let m = l.iter().sum::<f64>() / l.len() as f64;
    (l.iter().map(|x| (x - m).powi(2)).sum::<f64>() / l.len() as f64).sqrt()
}

fn mean_rgb(buf: &[u8]) -> [f64; 3] {
    let n = (buf.len() / 3) as f64;
    std::array::from_fn(|c| {
        buf.iter()
            .skip(c)
            .step_by(3)
            .map(|&v| v as f64)
            .sum::<f64>()
            / n
    })
}

#[test]
fn every_ground_style_renders_its_own_textured_picture() {
    let park = render(GroundStyle::Park);
    let plaza = render(GroundStyle::Plaza);
    let field = render(GroundStyle::Field);
    let randomized = render(GroundStyle::Randomized);
    for (name, f) in [
        ("park", &park),
        ("plaza", &plaza),
        ("field", &field),
        ("randomized", &randomized),
    ] {
        assert!(luma_std(f) > 8.0, "{name} looks flat: {}", luma_std(f));
    }
    // grass is green, paving grey-ish, a dry field yellow-brown
    let [r, g, b] = mean_rgb(&park);
    assert!(g > r && g > b, "park {r} {g} {b}");
    let [r, g, b] = mean_rgb(&field);
    assert!(r > b && g > b, "field {r} {g} {b}");
    let [r, g, b] = mean_rgb(&plaza);
    assert!(
        (r - g).abs() < 25.0 && (g - b).abs() < 30.0,
        "plaza {r} {g} {b}"
    );
}
