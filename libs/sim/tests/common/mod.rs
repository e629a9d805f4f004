//! Shared helpers of the integration tests.
#![allow(dead_code)]

use ipc_types::DeploymentConfig;

/// Four drones orbiting / hovering around a small area, like `configs/default.toml`.
pub fn four_drones(seed: u64, half: f64) -> DeploymentConfig {
    let text = format!(
        r#"
[sim]
seed = {seed}
half_extent = [{half}, {half}]
[[drone]]
id = 0
start = [-15.0, 0.0, 20.0]
path = {{ kind = "orbit", center = [0.0, 0.0], radius = 15.0, speed = 3.0 }}
[[drone]]
id = 1
start = [0.0, -15.0, 20.0]
yaw_deg = 90.0
[[drone]]
id = 2
start = [15.0, 0.0, 20.0]
yaw_deg = 180.0
path = {{ kind = "orbit", center = [0.0, 0.0], radius = 15.0, speed = 2.0, clockwise = true }}
[[drone]]
id = 3
start = [0.0, 15.0, 25.0]
yaw_deg = -90.0
"#
    );
    DeploymentConfig::parse(&text, "test.toml").expect("test config parses")
}

pub fn frame(sim: &sim::Simulator, i: usize) -> (Vec<u8>, usize, usize) {
    let c = sim.camera(i);
    (
        vec![0u8; c.width as usize * c.height as usize * 3],
        c.width as usize,
        c.height as usize,
    )
}
