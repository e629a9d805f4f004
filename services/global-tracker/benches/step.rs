//! One global-tracker step (Algorithm 1 + world SORT + writing the message) at the paper's
//! size (4 drones, 6 actors) and a large deployment (16 drones, 100 actors). Each drone
//! sees each actor with probability 0.7, localized within 0.3 m; the tracker is warmed up
//! over 20 steps of the same walking scene so that the measured step has a full track set.
//! The `appearance` variant is the paper's with `[global] appearance`: every drone's tracks
//! come with a `track_embeddings` message (each actor its own unit vector, each drone's view
//! of it a little off; at most 64 tracks a drone, the message's capacity), given to every
//! variant (the others ignore it).

use criterion::{Criterion, criterion_group, criterion_main};
use global_tracker::{DroneInput, Fusion, GlobalConfig, GlobalCount, GlobalFusion, GlobalGating};
use ipc_types::messages::EMBEDDING_DIM;
use ipc_types::{
    CameraInfo, GlobalTracks, Pose, Target, TrackEmbedding, TrackEmbeddings, TrackState,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Scene {
    poses: Vec<Pose>,
    camera: CameraInfo,
    actors: Vec<([f64; 2], [f64; 2])>,
    rng: ChaCha8Rng,
}

impl Scene {
    fn new(drones: usize, actors: usize) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let half = if actors > 20 { 40.0 } else { 12.0 };
        let poses = (0..drones)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / drones as f64;
                let (x, y) = (1.3 * half * a.cos(), 1.3 * half * a.sin());
                Pose {
                    x,
                    y,
                    z: 15.0,
                    yaw: (-y).atan2(-x),
                    ..Default::default()
                }
            })
            .collect();
        let actors = (0..actors)
            .map(|_| {
                let p = [rng.random_range(-half..half), rng.random_range(-half..half)];
                let h: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                (p, [1.2 * h.cos(), 1.2 * h.sin()])
            })
            .collect();
        Self {
            poses,
            camera: CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 57f64.to_radians()),
            actors,
            rng,
        }
    }

    fn targets(&mut self, t: f64) -> Vec<Vec<Target>> {
        let n = self.poses.len();
        let mut out = vec![Vec::new(); n];
        for (k, (p, v)) in self.actors.iter().enumerate() {
            for (d, list) in out.iter_mut().enumerate() {
                if self.rng.random_bool(0.7) {
                    list.push(Target {
                        track_id: (d * 1000 + k + 1) as u64,
                        x: p[0] + v[0] * t + self.rng.random_range(-0.3..0.3),
                        y: p[1] + v[1] * t + self.rng.random_range(-0.3..0.3),
                        cov: [0.04, 0.0, 0.0, 0.04],
                        track_state: TrackState::Confirmed as u32,
                        ..Default::default()
                    });
                }
            }
        }
        out
    }

    /// Each drone's `track_embeddings`: actor `k`'s track of drone `d` looks like unit vector
    /// `k mod 128`, a little mixed with drone `d`'s own direction.
    fn appearance(&self) -> Vec<TrackEmbeddings> {
        (0..self.poses.len())
            .map(|d| {
                let mut m = TrackEmbeddings::default();
                for k in 0..self.actors.len() {
                    let mut v = [0.0f32; EMBEDDING_DIM];
                    v[k % EMBEDDING_DIM] = 1.0;
                    v[(d * 7 + 3) % EMBEDDING_DIM] += 0.2;
                    let id = (d * 1000 + k + 1) as u64;
                    if let Some(e) = TrackEmbedding::quantise(id, &v)
                        && !m.tracks.push(e)
                    {
                        m.left_out += 1;
                    }
                }
                m
            })
            .collect()
    }
}

fn bench_size(c: &mut Criterion, drones: usize, actors: usize) {
    for (label, g) in [
        ("paper", GlobalConfig::default()),
        (
            "evidence",
            GlobalConfig {
                multi_view_evidence: true,
                ..GlobalConfig::default()
            },
        ),
        (
            "appearance",
            GlobalConfig {
                appearance: true,
                ..GlobalConfig::default()
            },
        ),
        (
            "all-options",
            GlobalConfig {
                gating: GlobalGating::Mahalanobis,
                fusion: GlobalFusion::Covariance,
                count: GlobalCount::Confirmed,
                keep_ids_by_drone_tracks: true,
                hold_out_of_view: true,
                ..GlobalConfig::default()
            },
        ),
    ] {
        let mut scene = Scene::new(drones, actors);
        let apps = scene.appearance();
        let app: Vec<Option<&TrackEmbeddings>> = apps.iter().map(Some).collect();
        // The default `[localizer]`'s ground plane, z = 0.
        let mut fusion = Fusion::new(g, 0.0);
        let mut out = Box::<GlobalTracks>::default();
        let mut k = 0u64;
        let step = |fusion: &mut Fusion, scene: &mut Scene, k: &mut u64| {
            let t = *k as f64 * 0.1;
            let per = scene.targets(t);
            let inputs: Vec<DroneInput> = per
                .iter()
                .enumerate()
                .map(|(d, list)| DroneInput {
                    drone: d as u32,
                    pose: scene.poses[d],
                    camera: scene.camera,
                    targets: list,
                })
                .collect();
            *k += 1;
            let r = fusion.step_with(*k * 100_000_000, 0.1, &inputs, &app);
            (inputs.len(), r)
        };
        for _ in 0..20 {
            step(&mut fusion, &mut scene, &mut k);
        }
        // The inputs of one step, reused: the bench measures the step, not the scene.
        let per = scene.targets(2.0);
        let poses = scene.poses.clone();
        let camera = scene.camera;
        c.bench_function(&format!("step/{drones}x{actors}/{label}"), |b| {
            b.iter(|| {
                let inputs: Vec<DroneInput> = per
                    .iter()
                    .enumerate()
                    .map(|(d, list)| DroneInput {
                        drone: d as u32,
                        pose: poses[d],
                        camera,
                        targets: list,
                    })
                    .collect();
                k += 1;
                let r = fusion.step_with(k * 100_000_000, 0.1, &inputs, &app);
                fusion.write(&mut out);
                r.count
            })
        });
    }
}

fn all(c: &mut Criterion) {
    bench_size(c, 4, 6);
    bench_size(c, 16, 100);
}

criterion_group!(benches, all);
criterion_main!(benches);
