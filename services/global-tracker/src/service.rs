//! The global tracker as the service runs it, free of IPC: checks each drone's `targets`
//! message, keeps the newest one of each drone in its slot, forms timesteps with the
//! [`Assembler`], fuses each with the [`Fusion`] and hands the fused step to the shell,
//! which loans the `global/tracks` message, lets [`Step::write`] fill it, stamps the send
//! and sends. Every figure goes into the health [`Counters`] by name.
//!
//! - **Inputs.** Drone slot `i` is the `i`-th `[[drone]]` of the config; a message on its
//!   topic from another drone, with a corrupt target list or a non-finite pose (the fusion
//!   reasons about what each camera sees from it), is refused (its sequence number still
//!   counts towards `messages_gap`).
//! - **Timesteps.** See [`crate::timestep`]: a step is fused when every live drone has a
//!   message waiting, when a drone sends again before its step was fused (its new message
//!   opens the next step), or at a tick `step_timeout` after the step opened (counted in
//!   `step_timeouts`).
//! - **Appearance** (`[global] appearance`): each drone's newest `track_embeddings` message
//!   waits in its slot and goes into the fusion with that drone's targets (joined by track
//!   id); one of an older frame than the targets is used all the same (a running mean moves
//!   little in a frame), counted in `appearance_behind`.
//! - **Time.** The step stands for its newest capture time; one older than the previous
//!   step's is counted as `out_of_order` and fused all the same. Its arrival is the
//!   earliest receive of its messages.

use std::time::{Duration, Instant};

use ipc_types::checks::{self, Rejected};
use ipc_types::config::ConfigError;
use ipc_types::health::{Counters, SeqGaps};
use ipc_types::{DeploymentConfig, GlobalTracks, Stage, Targets, TrackEmbeddings};

use crate::fusion::{DroneInput, Fusion, StepReport};
use crate::settings::GlobalConfig;
use crate::timestep::{Assembler, Pending};

/// The service's health counters, registered at start in this order (zero until counted).
pub const COUNTERS: [&str; 11] = [
    "messages_in",
    "messages_gap",
    "targets_in",
    "steps_out",
    "count",
    "live_drones",
    "step_timeouts",
    "out_of_order",
    "targets_skipped",
    "overflow",
    "step_us",
];

/// Counters registered as well with `[global] appearance`: messages taken, targets that
/// came with an appearance, and drones' steps whose appearance was of an older frame.
pub const APPEARANCE_COUNTERS: [&str; 3] =
    ["appearance_in", "targets_appearance", "appearance_behind"];

/// Settings of the service (from the deployment config).
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceSettings {
    /// The drones, by slot.
    pub drones: Vec<u32>,
    /// The first step is taken to follow one of this length (`1 / fabric.rate_hz`).
    pub first_dt_s: f64,
    /// The `[global]` section: timesteps and fusion.
    pub global: GlobalConfig,
    /// The ground plane the targets stand on (`[localizer] ground_z`).
    pub ground_z: f64,
}

impl ServiceSettings {
    /// The drones and rate of `cfg`, its `[global]` section and its `[localizer]`'s ground.
    pub fn from_config(cfg: &DeploymentConfig) -> Result<Self, ConfigError> {
        Ok(Self {
            drones: cfg.drones.iter().map(|d| d.id).collect(),
            first_dt_s: 1.0 / cfg.fabric.rate_hz,
            global: cfg.section()?,
            ground_z: cfg.section::<localizer::Settings>()?.ground_z,
        })
    }

    /// How often the shell should call [`GlobalService::on_tick`]: the tick only closes a
    /// step whose late drones did not come in time.
    pub fn tick(&self) -> Duration {
        Duration::from_millis((self.global.step_timeout_ms / 2).max(5))
    }
}

/// A fused timestep, ready to be written into a `global/tracks` message.
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    fusion: &'a Fusion,
    /// The newest capture time of the step.
    pub time_ns: u64,
    /// The earliest receive of the step's messages.
    pub recv_ns: u64,
    pub report: StepReport,
}

impl Step<'_> {
    /// Writes the step into `out` (the tracks, the count, the drones) and stamps its trace
    /// with the capture and the arrival; the caller stamps [`Stage::GlobalSend`] and sends.
    pub fn write(&self, out: &mut GlobalTracks, c: &mut Counters) {
        let dropped = self.fusion.write(out);
        c.add_to("overflow", dropped as u64);
        // The step stands for its newest capture: the age a probe shows is from there.
        out.trace.stamp(Stage::Capture, self.time_ns);
        out.trace.stamp(Stage::GlobalRecv, self.recv_ns);
    }
}

/// The global tracker's state: the timestep assembler, the fusion, each drone's waiting
/// message and its sequence gaps.
#[derive(Debug, Clone)]
pub struct GlobalService {
    settings: ServiceSettings,
    asm: Assembler,
    fusion: Fusion,
    msgs: Vec<Box<Targets>>,
    recv_ns: Vec<u64>,
    gaps: Vec<SeqGaps>,
    last_time_ns: u64,
    /// Each drone's newest `track_embeddings` (with appearance), and whether it has one.
    apps: Vec<(bool, Box<TrackEmbeddings>)>,
}

impl GlobalService {
    /// A service with nothing received yet; registers its [`COUNTERS`] in `c`.
    pub fn new(settings: ServiceSettings, c: &mut Counters) -> Self {
        c.register_all(&COUNTERS);
        if settings.global.appearance {
            c.register_all(&APPEARANCE_COUNTERS);
        }
        let n = settings.drones.len();
        Self {
            asm: Assembler::new(
                n,
                settings.global.step_timeout_ns(),
                settings.global.drone_timeout_ns(),
            ),
            fusion: Fusion::new(settings.global, settings.ground_z),
            msgs: (0..n).map(|_| Box::<Targets>::default()).collect(),
            recv_ns: vec![0; n],
            gaps: vec![SeqGaps::default(); n],
            last_time_ns: 0,
            apps: (0..n).map(|_| (false, Box::default())).collect(),
            settings,
        }
    }

    /// Drone slot `slot`'s `track_embeddings` message: checked and kept for its drone's next
    /// targets (the caller counts it as `appearance_in`).
    pub fn on_track_embeddings(
        &mut self,
        slot: usize,
        msg: &TrackEmbeddings,
    ) -> Result<(), Rejected> {
        checks::drone("track_embeddings", &msg.origin, self.settings.drones[slot])?;
        checks::list("track_embeddings", msg.tracks.is_corrupt())?;
        let (has, kept) = &mut self.apps[slot];
        *has = true;
        **kept = *msg;
        Ok(())
    }

    pub fn settings(&self) -> &ServiceSettings {
        &self.settings
    }

    pub fn fusion(&self) -> &Fusion {
        &self.fusion
    }

    /// Drone slot `slot`'s message `msg`, received at `now_ns`: checked, then stored for
    /// its step. Each step this fuses (none, one, or two: the waiting one that `msg` closes
    /// and the one `msg` completes) goes to `publish`. On `Err` nothing but the input
    /// counters changed.
    pub fn on_targets(
        &mut self,
        slot: usize,
        msg: &Targets,
        now_ns: u64,
        c: &mut Counters,
        publish: &mut impl FnMut(&Step, &mut Counters),
    ) -> Result<(), Rejected> {
        c.add_to("messages_in", 1);
        c.add_to("messages_gap", self.gaps[slot].observe(msg.origin.seq));
        checks::drone("targets", &msg.origin, self.settings.drones[slot])?;
        checks::list("targets", msg.targets.is_corrupt())?;
        checks::pose("targets", &msg.origin.pose)?;
        if self.asm.arrive(slot, now_ns) == Pending::FuseFirst {
            self.fuse(false, now_ns, c, publish);
            self.asm.store(slot, now_ns);
        }
        c.add_to("targets_in", msg.targets.len() as u64);
        *self.msgs[slot] = *msg;
        self.recv_ns[slot] = now_ns;
        if self.asm.due(now_ns) {
            self.fuse(false, now_ns, c, publish);
        }
        Ok(())
    }

    /// The periodic tick at `now_ns`: fuses a step whose late drones did not come within
    /// the step timeout.
    pub fn on_tick(
        &mut self,
        now_ns: u64,
        c: &mut Counters,
        publish: &mut impl FnMut(&Step, &mut Counters),
    ) {
        if self.asm.due(now_ns) {
            self.fuse(true, now_ns, c, publish);
        }
    }

    /// Fuses the waiting messages (if any) as one step and publishes it.
    fn fuse(
        &mut self,
        timeout: bool,
        now_ns: u64,
        c: &mut Counters,
        publish: &mut impl FnMut(&Step, &mut Counters),
    ) {
        let taken = self.asm.take();
        if taken.is_empty() {
            return;
        }
        if timeout {
            c.add_to("step_timeouts", 1);
        }
        let time_ns = self.step_time(&taken, c);
        let inputs: Vec<DroneInput> = taken
            .iter()
            .map(|&i| {
                let m = &self.msgs[i];
                DroneInput {
                    drone: self.settings.drones[i],
                    pose: m.origin.pose,
                    camera: m.origin.camera,
                    targets: m.targets.as_slice(),
                }
            })
            .collect();
        let appearance: Vec<Option<&TrackEmbeddings>> = if self.settings.global.appearance {
            let apps = taken.iter().map(|&i| (&self.apps[i], &self.msgs[i]));
            let behind = apps
                .clone()
                .filter(|((h, a), m)| *h && a.origin.seq < m.origin.seq);
            c.add_to("appearance_behind", behind.count() as u64);
            apps.map(|((h, a), _)| h.then_some(&**a)).collect()
        } else {
            Vec::new()
        };
        let started = Instant::now();
        let report = self
            .fusion
            .step_with(time_ns, self.settings.first_dt_s, &inputs, &appearance);
        if self.settings.global.appearance {
            c.add_to("targets_appearance", report.with_appearance as u64);
        }
        let took_ns = started.elapsed().as_nanos() as u64;
        c.set_to("step_us", took_ns / 1000);
        c.add_to("targets_skipped", report.skipped as u64);
        c.set_to("count", report.count as u64);
        let live = self.asm.live_count(now_ns + took_ns);
        c.set_to("live_drones", live as u64);
        let recv_ns = taken
            .iter()
            .map(|&i| self.recv_ns[i])
            .min()
            .unwrap_or(now_ns);
        let step = Step {
            fusion: &self.fusion,
            time_ns,
            recv_ns,
            report,
        };
        publish(&step, c);
    }

    /// The time of the step of drones `taken`: their newest capture. One older than the
    /// previous step's is counted as `out_of_order`.
    fn step_time(&mut self, taken: &[usize], c: &mut Counters) -> u64 {
        let time_ns = taken
            .iter()
            .map(|&i| self.msgs[i].origin.capture_ns)
            .max()
            .unwrap_or(0);
        if time_ns < self.last_time_ns {
            c.problem(
                "out_of_order",
                "a timestep's capture time is older than the previous one's",
            );
            // As before the move into the library: counted by the problem and once more.
            c.add_to("out_of_order", 1);
        }
        self.last_time_ns = self.last_time_ns.max(time_ns);
        time_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{Target, TrackState};

    const MS: u64 = 1_000_000;

    /// Drones 3 and 5, 100 ms step timeout, 1 s drone timeout.
    fn service(c: &mut Counters) -> GlobalService {
        let cfg = DeploymentConfig::parse(
            "[[drone]]\nid = 3\nstart = [0.0, 0.0, 10.0]\n\
             [[drone]]\nid = 5\nstart = [5.0, 0.0, 10.0]\n\
             [global]\nstep_timeout_ms = 100\ndrone_timeout_ms = 1000\n",
            "test",
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let s = ServiceSettings::from_config(&cfg).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.drones, vec![3, 5]);
        assert_eq!(s.tick(), Duration::from_millis(50));
        GlobalService::new(s, c)
    }

    /// Drone `drone`'s message `seq`, captured at `capture_ms`, seeing one person at `x`.
    fn targets(drone: u32, seq: u64, capture_ms: u64, x: f64) -> Targets {
        let mut m = Targets::default();
        m.origin.drone = drone;
        m.origin.seq = seq;
        m.origin.capture_ns = capture_ms * MS;
        m.targets.push(Target {
            track_id: 1,
            x,
            y: 2.0,
            cov: [0.04, 0.0, 0.0, 0.04],
            track_state: TrackState::Confirmed as u32,
            ..Default::default()
        });
        m
    }

    /// The messages the shell would send.
    fn sink(sent: &mut Vec<GlobalTracks>) -> impl FnMut(&Step, &mut Counters) + '_ {
        move |step, c| {
            let mut out = GlobalTracks::default();
            step.write(&mut out, c);
            sent.push(out);
        }
    }

    /// Both drones live, nothing waiting: drone 3 alone at start-up, then both.
    fn warm_up(g: &mut GlobalService, c: &mut Counters, sent: &mut Vec<GlobalTracks>) {
        for (slot, m) in [
            (0, targets(3, 1, 0, 1.0)),
            (1, targets(5, 1, 0, 1.0)),
            (0, targets(3, 2, 0, 1.0)),
        ] {
            g.on_targets(slot, &m, MS, c, &mut sink(sent))
                .unwrap_or_else(|e| panic!("{e}"));
        }
        assert_eq!(sent.len(), 2);
    }

    #[test]
    fn counters_are_registered_at_start_in_their_order() {
        let mut c = Counters::default();
        service(&mut c);
        let mut h = ipc_types::Health::default();
        c.write_into(&mut h);
        let names: Vec<&str> = h.counters.iter().map(|x| x.name.as_str()).collect();
        assert_eq!(names, COUNTERS);
    }

    #[test]
    fn a_message_of_another_drone_is_refused() {
        let mut c = Counters::default();
        let mut g = service(&mut c);
        let mut sent = Vec::new();
        let r = g.on_targets(0, &targets(5, 1, 0, 1.0), 0, &mut c, &mut sink(&mut sent));
        let e = r.unwrap_err();
        assert_eq!(
            e,
            Rejected::WrongDrone {
                what: "targets",
                got: 5,
                want: 3
            }
        );
        assert_eq!(e.kind(), "wrong_drone");
        assert!(sent.is_empty());
        assert_eq!(c.value("messages_in"), Some(1));
        assert_eq!(c.value("targets_in"), Some(0));
        // Nothing waits: a tick much later fuses nothing.
        g.on_tick(10_000 * MS, &mut c, &mut sink(&mut sent));
        assert!(sent.is_empty());
    }

    #[test]
    fn a_corrupt_target_list_is_refused() {
        let mut c = Counters::default();
        let mut g = service(&mut c);
        let mut m = targets(3, 1, 0, 1.0);
        // SAFETY: `FixedList` is `#[repr(C)]` with its `u32` length first.
        unsafe { *std::ptr::from_mut(&mut m.targets).cast::<u32>() = 99_999 };
        assert!(m.targets.is_corrupt());
        let mut sent = Vec::new();
        let e = g
            .on_targets(0, &m, 0, &mut c, &mut sink(&mut sent))
            .unwrap_err();
        assert_eq!(e, Rejected::CorruptList { what: "targets" });
        assert_eq!(e.kind(), "corrupt_list");
        assert!(sent.is_empty());
        assert_eq!(c.value("targets_in"), Some(0));
    }

    #[test]
    fn a_step_is_fused_when_every_live_drone_has_sent() {
        let mut c = Counters::default();
        let mut g = service(&mut c);
        let mut sent = Vec::new();
        // Start-up: nobody is live yet, so drone 3's first message is a step of its own.
        g.on_targets(0, &targets(3, 1, 0, 1.0), MS, &mut c, &mut sink(&mut sent))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sent.len(), 1);
        assert_eq!(sent[0].drones_mask, 1 << 3);
        // Drone 5's waits for drone 3, which is live now.
        g.on_targets(
            1,
            &targets(5, 2, 100, 1.3),
            101 * MS,
            &mut c,
            &mut sink(&mut sent),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sent.len(), 1);
        // Drone 3's next one (one sequence number missed) completes the step.
        g.on_targets(
            0,
            &targets(3, 3, 98, 1.1),
            104 * MS,
            &mut c,
            &mut sink(&mut sent),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sent.len(), 2);
        let m = &sent[1];
        assert_eq!(m.step, 2);
        assert_eq!(m.drones_mask, (1 << 3) | (1 << 5));
        // The two drones see one person: Algorithm 1 keeps one of the two.
        assert_eq!(m.count, 1);
        assert_eq!(m.tracks.len(), 1);
        assert_eq!(m.time_ns, 100 * MS, "the newest capture");
        assert_eq!(m.trace.get(Stage::Capture), Some(100 * MS));
        assert_eq!(
            m.trace.get(Stage::GlobalRecv),
            Some(101 * MS),
            "the first arrival"
        );
        assert_eq!(c.value("targets_in"), Some(3));
        assert_eq!(c.value("messages_gap"), Some(1));
        assert_eq!(c.value("live_drones"), Some(2));
        assert_eq!(c.value("count"), Some(1));
        assert_eq!(c.value("step_timeouts"), Some(0));
    }

    #[test]
    fn a_drone_sending_again_closes_the_waiting_step_first() {
        let mut c = Counters::default();
        let mut g = service(&mut c);
        let mut sent = Vec::new();
        warm_up(&mut g, &mut c, &mut sent);
        let before = sent.len();
        g.on_targets(
            0,
            &targets(3, 3, 100, 1.0),
            101 * MS,
            &mut c,
            &mut sink(&mut sent),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sent.len(), before);
        g.on_targets(
            0,
            &targets(3, 4, 200, 1.0),
            201 * MS,
            &mut c,
            &mut sink(&mut sent),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        // Drone 3's second message closed its waiting step (without drone 5) and waits.
        assert_eq!(sent.len(), before + 1);
        assert_eq!(sent[before].drones_mask, 1 << 3);
        assert_eq!(sent[before].time_ns, 100 * MS);
        assert_eq!(c.value("step_timeouts"), Some(0));
    }

    #[test]
    fn a_step_a_late_drone_holds_up_is_closed_by_the_tick_and_counted() {
        let mut c = Counters::default();
        let mut g = service(&mut c);
        let mut sent = Vec::new();
        warm_up(&mut g, &mut c, &mut sent);
        let before = sent.len();
        g.on_targets(
            1,
            &targets(5, 2, 100, 1.0),
            101 * MS,
            &mut c,
            &mut sink(&mut sent),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        g.on_tick(150 * MS, &mut c, &mut sink(&mut sent));
        assert_eq!(sent.len(), before, "still within the step timeout");
        g.on_tick(201 * MS, &mut c, &mut sink(&mut sent));
        assert_eq!(sent.len(), before + 1);
        assert_eq!(sent[before].drones_mask, 1 << 5);
        assert_eq!(c.value("step_timeouts"), Some(1));
        // Nothing waits any more.
        g.on_tick(400 * MS, &mut c, &mut sink(&mut sent));
        assert_eq!(sent.len(), before + 1);
        assert_eq!(c.value("step_timeouts"), Some(1));
    }
}
