//! Drone flight: scripted paths and the response to guidance commands.

use ipc_types::DeploymentConfig;
use sim::Simulator;

fn config(path: &str) -> DeploymentConfig {
    let text = format!(
        r#"
[sim]
actors = 0
trees = 0
half_extent = [5.0, 5.0]
command_timeout_ms = 1000
[sim.dynamics]
tau_s = 0.4
max_speed = 6.0
max_climb = 2.0
max_yaw_rate = 1.2
[[drone]]
id = 2
start = [20.0, 0.0, 15.0]
yaw_deg = 30.0
path = {path}
"#
    );
    DeploymentConfig::parse(&text, "flight.toml").unwrap()
}

const DT: f64 = 1.0 / 30.0;

#[test]
fn orbit_keeps_its_radius_and_faces_the_centre() {
    let cfg = config(r#"{ kind = "orbit", center = [0.0, 0.0], radius = 20.0, speed = 4.0 }"#);
    let mut sim = Simulator::new(&cfg).unwrap();
    let mut angle = 0.0;
    let mut last = 0.0f64;
    for k in 0..(40.0 / DT) as usize {
        sim.step(DT);
        let p = sim.drone_pose(0);
        let r = p.x.hypot(p.y);
        assert!((r - 20.0).abs() < 0.05, "step {k}: radius {r}");
        let to_centre = (-p.y).atan2(-p.x);
        let yaw_err = sim::world::wrap_pi(p.yaw - to_centre);
        if k > 60 {
            assert!(yaw_err.abs() < 0.02, "step {k}: yaw error {yaw_err}");
        }
        assert!((p.z - 15.0).abs() < 1e-6);
        let a = p.y.atan2(p.x);
        angle += sim::world::wrap_pi(a - last);
        last = a;
    }
    // 40 s at 4 m/s on a 20 m circle: 8 rad, counter-clockwise
    assert!((angle - 8.0).abs() < 0.1, "{angle}");
}

#[test]
fn commands_get_a_first_order_response_within_limits() {
    let cfg = config(r#"{ kind = "hover" }"#);
    let mut sim = Simulator::new(&cfg).unwrap();
    let steps_per_tau = (0.4 / DT).round() as usize; // 12 steps = one tau
    for _ in 0..steps_per_tau {
        let now = sim.sim_time();
        sim.apply_command(2, 3.0, 0.0, 1.0, 0.5, now).unwrap();
        sim.step(DT);
    }
    let v = sim.drone_velocity(0);
    let k = 1.0 - (-1.0f64).exp();
    assert!((v[0] - 3.0 * k).abs() < 0.02, "vx after one tau: {}", v[0]);
    assert!((v[2] - 1.0 * k).abs() < 0.01, "vz after one tau: {}", v[2]);
    assert!((sim.drone_yaw_rate(0) - 0.5 * k).abs() < 0.01);
    // limits: 10 m/s east + 10 north, 5 m/s up, 5 rad/s
    for _ in 0..(3.0 / DT) as usize {
        let now = sim.sim_time();
        sim.apply_command(2, 10.0, 10.0, 5.0, 5.0, now).unwrap();
        sim.step(DT);
        let v = sim.drone_velocity(0);
        assert!(v[0].hypot(v[1]) <= 6.0 + 1e-9 && v[2] <= 2.0 + 1e-9);
        assert!(sim.drone_yaw_rate(0) <= 1.2 + 1e-9);
    }
    let v = sim.drone_velocity(0);
    assert!((v[0].hypot(v[1]) - 6.0).abs() < 0.01, "{v:?}");
    assert!((v[2] - 2.0).abs() < 0.01);
    assert!((sim.drone_yaw_rate(0) - 1.2).abs() < 0.01);
    // unknown drone and non-finite commands are refused
    assert!(sim.apply_command(9, 0.0, 0.0, 0.0, 0.0, 0.0).is_err());
    assert!(sim.apply_command(2, f64::NAN, 0.0, 0.0, 0.0, 0.0).is_err());
}

#[test]
fn without_commands_the_drone_flies_back_to_its_path() {
    let cfg = config(r#"{ kind = "hover" }"#);
    let mut sim = Simulator::new(&cfg).unwrap();
    for _ in 0..(2.0 / DT) as usize {
        let now = sim.sim_time();
        sim.apply_command(2, 0.0, 4.0, 0.0, 0.0, now).unwrap();
        sim.step(DT);
    }
    let away = sim.drone_pose(0);
    assert!(away.y > 5.0, "{away:?}");
    // Still obeying the last command until the timeout.
    for _ in 0..(0.9 / DT) as usize {
        sim.step(DT);
        assert!(sim.drone_commanded(0));
    }
    let mut prev = sim.drone_pose(0);
    let mut t = 0.0;
    let mut back_at = None;
    while t < 20.0 {
        sim.step(DT);
        t += DT;
        let p = sim.drone_pose(0);
        // flies, never jumps
        let stepd = ((p.x - prev.x).powi(2) + (p.y - prev.y).powi(2)).sqrt();
        assert!(stepd <= 6.0 * DT + 1e-9, "jump of {stepd} m");
        prev = p;
        if back_at.is_none() && (p.x - 20.0).hypot(p.y) < 0.1 {
            back_at = Some(t);
        }
    }
    assert!(!sim.drone_commanded(0));
    let p = sim.drone_pose(0);
    assert!(
        (p.x - 20.0).hypot(p.y) < 0.05 && (p.z - 15.0).abs() < 0.05,
        "{p:?}"
    );
    assert!(back_at.is_some_and(|t| t > 1.0), "{back_at:?}");
}

#[test]
fn an_orbit_is_rejoined_after_commands() {
    let cfg = config(r#"{ kind = "orbit", center = [0.0, 0.0], radius = 20.0, speed = 3.0 }"#);
    let mut sim = Simulator::new(&cfg).unwrap();
    for _ in 0..(3.0 / DT) as usize {
        let now = sim.sim_time();
        sim.apply_command(2, 3.0, 0.0, 0.0, 0.0, now).unwrap();
        sim.step(DT);
    }
    let p = sim.drone_pose(0);
    assert!(p.x.hypot(p.y) > 25.0);
    for _ in 0..(30.0 / DT) as usize {
        sim.step(DT);
    }
    let p = sim.drone_pose(0);
    assert!((p.x.hypot(p.y) - 20.0).abs() < 0.1, "{p:?}");
}
