//! Renderer behaviour: projection conventions, truth boxes from the rasterisation,
//! occlusion, determinism.

mod common;

use ipc_types::{BoxPx, DeploymentConfig, Pose};
use sim::world::Tree;
use sim::{RenderStyle, SimConfig, Simulator, key_colour};

/// The camera model written out by hand from the conventions of `ipc-types/src/camera.rs`: yaw CCW from
/// +x, off-nadir from straight down, camera roll 0, OpenCV axes, pinhole fx fy cx cy.
#[allow(clippy::too_many_arguments)]
fn hand_project(
    pose: &Pose,
    off_nadir: f64,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    p: [f64; 3],
) -> (f64, f64) {
    let (sy, cyaw) = pose.yaw.sin_cos();
    let (st, ct) = off_nadir.sin_cos();
    // optical axis: tilted from straight down toward the heading by off_nadir
    let fwd = [st * cyaw, st * sy, -ct];
    // image right: the drone's right (heading rotated clockwise by 90 deg), horizontal
    let right = [sy, -cyaw, 0.0];
    // image down: completes x right, y down, z forward
    let down = [-ct * cyaw, -ct * sy, -st];
    let q = [p[0] - pose.x, p[1] - pose.y, p[2] - pose.z];
    let dot = |a: [f64; 3]| a[0] * q[0] + a[1] * q[1] + a[2] * q[2];
    let (x, y, z) = (dot(right), dot(down), dot(fwd));
    (fx * x / z + cx, fy * y / z + cy)
}

fn one_actor_config(trees: usize) -> DeploymentConfig {
    let text = format!(
        r#"
[camera]
off_nadir_deg = 45.0
hfov_deg = 70.0
[sim]
actors = 1
trees = {trees}
pattern = "static"
half_extent = [12.0, 12.0]
[[drone]]
id = 5
start = [0.0, -20.0, 20.0]
yaw_deg = 90.0
"#
    );
    DeploymentConfig::parse(&text, "one.toml").unwrap()
}

/// Tight box (pixel-edge coordinates) of the pixels that have colour `key`, and their count.
fn key_box(buf: &[u8], w: usize, h: usize, key: [u8; 3]) -> Option<(BoxPx, usize)> {
    let mut b = [usize::MAX, usize::MAX, 0, 0];
    let mut n = 0;
    for j in 0..h {
        for i in 0..w {
            let o = (j * w + i) * 3;
            if buf[o..o + 3] == key {
                n += 1;
                b = [b[0].min(i), b[1].min(j), b[2].max(i), b[3].max(j)];
            }
        }
    }
    (n > 0).then(|| {
        (
            BoxPx::new(
                b[0] as f32,
                b[1] as f32,
                b[2] as f32 + 1.0,
                b[3] as f32 + 1.0,
            ),
            n,
        )
    })
}

fn near(a: &BoxPx, b: &BoxPx, tol: f32) -> bool {
    (a.x1 - b.x1).abs() <= tol
        && (a.y1 - b.y1).abs() <= tol
        && (a.x2 - b.x2).abs() <= tol
        && (a.y2 - b.y2).abs() <= tol
}

#[test]
fn camera_contract_matches_a_hand_computation() {
    let cfg = common::four_drones(1, 10.0);
    let sim = Simulator::new(&cfg).unwrap();
    for i in 0..sim.drone_count() {
        let cam = sim.camera(i);
        let pose = sim.drone_pose(i);
        for p in [[0.0, 0.0, 0.0], [2.0, -3.0, 1.7], [-4.0, 5.0, 0.3]] {
            let (u, v) = hand_project(&pose, cam.off_nadir, cam.fx, cam.fy, cam.cx, cam.cy, p);
            let (u2, v2, _) = cam
                .project(&pose, &nalgebra::Point3::new(p[0], p[1], p[2]))
                .unwrap();
            assert!(
                (u - u2).abs() < 1e-6 && (v - v2).abs() < 1e-6,
                "{u},{v} vs {u2},{v2}"
            );
        }
    }
}

#[test]
fn an_actor_appears_where_the_hand_computed_projection_says() {
    let cfg = one_actor_config(0);
    let mut sim = Simulator::new(&cfg).unwrap();
    sim.set_render_style(RenderStyle::Keyed);
    let (x, y) = (1.5, 0.5);
    sim.world_mut().actors[0].pos = [x, y];
    let hgt = sim.world().actors[0].height;
    let (mut buf, w, h) = common::frame(&sim, 0);
    sim.render_into(0, &mut buf, w * 3).unwrap();
    let (bb, _) = key_box(&buf, w, h, key_colour(0)).expect("actor visible");
    // by hand: hfov 70 deg on 640 px, square pixels, centred principal point
    let fx = 320.0 / (35f64.to_radians()).tan();
    let pose = Pose {
        x: 0.0,
        y: -20.0,
        z: 20.0,
        yaw: 90f64.to_radians(),
        ..Pose::default()
    };
    let on = 45f64.to_radians();
    let (u_top, v_top) = hand_project(&pose, on, fx, fx, 320.0, 180.0, [x, y, hgt]);
    let (u_mid, _) = hand_project(&pose, on, fx, fx, 320.0, 180.0, [x, y, hgt / 2.0]);
    let (_, v_feet) = hand_project(&pose, on, fx, fx, 320.0, 180.0, [x, y, 0.0]);
    let (cu, _) = bb.centre();
    assert!(
        (cu as f64 - u_mid).abs() < 1.5,
        "centre {cu} vs {u_mid} ({bb:?})"
    );
    assert!(
        (bb.y1 as f64 - v_top).abs() < 1.5,
        "top {} vs {v_top}",
        bb.y1
    );
    assert!(
        (bb.y2 as f64 - v_feet).abs() < 2.0,
        "feet {} vs {v_feet}",
        bb.y2
    );
    let _ = u_top;
}

#[test]
fn truth_boxes_match_the_rendered_pixels() {
    let cfg = common::four_drones(11, 12.0);
    let mut sim = Simulator::new(&cfg).unwrap();
    sim.set_render_style(RenderStyle::Keyed);
    let n_actors = sim.world().actors.len();
    let mut checked = 0;
    for step in 0..6 {
        for _ in 0..10 {
            sim.step(1.0 / 30.0);
        }
        for i in 0..sim.drone_count() {
            let (mut buf, w, h) = common::frame(&sim, i);
            sim.render_into(i, &mut buf, w * 3).unwrap();
            let boxes = sim.truth_boxes(i).unwrap().to_vec();
            for a in 0..n_actors {
                let px = key_box(&buf, w, h, key_colour(a));
                let tb = boxes.iter().find(|b| b.actor_id as usize == a);
                match (px, tb) {
                    (None, None) => {}
                    (Some((pb, n)), Some(tb)) => {
                        assert!(
                            near(&pb, &tb.bbox, 1.0),
                            "step {step} drone {i} actor {a}: pixels {pb:?} truth {tb:?}"
                        );
                        assert!(tb.visible_fraction > 0.0 && tb.visible_fraction <= 1.0);
                        assert!(tb.full_bbox.x1 <= tb.bbox.x1 && tb.full_bbox.x2 >= tb.bbox.x2);
                        assert!(tb.full_bbox.y1 <= tb.bbox.y1 && tb.full_bbox.y2 >= tb.bbox.y2);
                        assert!(n as f32 <= tb.bbox.area());
                        checked += 1;
                    }
                    (p, t) => panic!("drone {i} actor {a}: pixels {p:?} but truth {t:?}"),
                }
            }
        }
    }
    assert!(checked >= 10, "only {checked} boxes checked");
}

#[test]
fn an_actor_behind_a_tree_is_partly_hidden() {
    let cfg = one_actor_config(0);
    let mut sim = Simulator::new(&cfg).unwrap();
    sim.world_mut().actors[0].pos = [0.0, 0.0];
    let (mut buf, w, _) = common::frame(&sim, 0);
    sim.render_into(0, &mut buf, w * 3).unwrap();
    let clear = sim.truth_boxes(0).unwrap()[0];
    assert!(clear.visible_fraction > 0.999, "{clear:?}");
    assert_eq!(clear.bbox, clear.full_bbox);

    // A tree between the camera (0, -20, 20) and the actor, beside the line of sight,
    // its canopy at the height where that line passes (about 4.5 m at y = -3).
    sim.world_mut().trees.push(Tree {
        pos: [0.9, -3.0],
        trunk_radius: 0.15,
        trunk_height: 3.5,
        canopy_radius: 1.0,
        canopy_half_height: 1.0,
        canopy_z: 4.5,
        leaves: [0.2, 0.4, 0.1],
    });
    sim.render_into(0, &mut buf, w * 3).unwrap();
    let hidden = sim.truth_boxes(0).unwrap()[0];
    assert!(
        hidden.visible_fraction < 0.9 && hidden.visible_fraction > 0.05,
        "{hidden:?}"
    );
    assert!(
        hidden.bbox.area() < clear.bbox.area(),
        "{hidden:?} vs {clear:?}"
    );
    assert!(near(&hidden.full_bbox, &clear.full_bbox, 0.0));
}

#[test]
fn same_seed_same_frames_other_seed_other_frames() {
    let run = |seed: u64| {
        let cfg = common::four_drones(seed, 12.0);
        let mut sim = Simulator::new(&cfg).unwrap();
        let mut frames = Vec::new();
        for _ in 0..4 {
            sim.step(0.1);
            for i in 0..sim.drone_count() {
                let (mut buf, w, _) = common::frame(&sim, i);
                sim.render_into(i, &mut buf, w * 3).unwrap();
                frames.push(buf);
            }
        }
        frames
    };
    let a = run(3);
    let b = run(3);
    assert!(a == b, "same seed gave different frames");
    let c = run(4);
    assert!(
        a.iter().zip(&c).all(|(x, y)| x != y),
        "another seed gave an equal frame"
    );
}

#[test]
fn render_into_respects_stride_and_refuses_small_buffers() {
    let cfg = one_actor_config(2);
    let mut sim = Simulator::new(&cfg).unwrap();
    let (mut tight, w, h) = common::frame(&sim, 0);
    sim.render_into(0, &mut tight, w * 3).unwrap();
    let stride = w * 3 + 16;
    let mut padded = vec![7u8; stride * h];
    sim.render_into(0, &mut padded, stride).unwrap();
    for j in 0..h {
        assert_eq!(
            &padded[j * stride..j * stride + w * 3],
            &tight[j * w * 3..(j + 1) * w * 3]
        );
        assert!(
            padded[j * stride + w * 3..(j + 1) * stride]
                .iter()
                .all(|&b| b == 7)
        );
    }
    assert!(sim.render_into(0, &mut tight[1..], w * 3).is_err());
    assert!(sim.render_into(0, &mut tight, w * 3 - 1).is_err());
    assert!(sim.render_into(1, &mut tight, w * 3).is_err());
}

#[test]
fn light_changes_colours() {
    let cfg = one_actor_config(0);
    let mut settings: SimConfig = cfg.section().unwrap();
    let render = |settings: &SimConfig| {
        let mut sim = Simulator::with_settings(&cfg, settings).unwrap();
        let (mut buf, w, _) = common::frame(&sim, 0);
        sim.render_into(0, &mut buf, w * 3).unwrap();
        buf.iter().map(|&b| b as u64).sum::<u64>()
    };
    let noon = render(&settings);
    settings.brightness = 0.5;
    let dim = render(&settings);
    assert!((dim as f64) < 0.7 * noon as f64, "{dim} vs {noon}");
}
