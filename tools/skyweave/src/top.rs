//! `skyweave top`: a live terminal view of every unit of the fabric, redrawn twice a second
//! (ratatui on crossterm). It reads the fabric, never the supervisor: each unit's health
//! topic (state, pid, restarts, counters) and the data topics (rates, stage latency, the
//! global tracker's live count), plus /proc for CPU and RSS, so it shows a fabric under
//! `skyweave up` and under systemd alike. `q`, Esc or Ctrl-C quits (keys are looked at on the
//! loop's 100 ms tick; the loop itself wakes on the fabric's events).

use std::time::{Duration, Instant};

use crate::status::HealthWatch;
use anyhow::{Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use ipc_types::ports::Receiver;
use ipc_types::{
    DeploymentConfig, Frame, GlobalTracks, Message, Topic, TopicId, TopicVisitor, Traced,
    monotonic_ns, topic,
};
use ratatui::crossterm::event::{self, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Cell, Paragraph, Row as TableRow, Table};
use runtime::{Event, Flow, ServiceRuntime};
use skyweave_cli::topview::{Row, TopView, read_proc};

/// `skyweave top`'s arguments.
#[derive(Debug, clap::Args)]
pub struct TopArgs {
    #[arg(
        long = "config",
        value_name = "CONFIG",
        default_value = "configs/default.toml"
    )]
    pub config_path: std::path::PathBuf,
    /// Redraw this often.
    #[arg(long, default_value = "500ms", value_parser = skyweave_cli::parse_duration)]
    pub every: Duration,
    /// Quit after this long (default: at `q`).
    #[arg(long = "for", value_parser = skyweave_cli::parse_duration)]
    pub duration: Option<Duration>,
}

/// One subscribed data topic.
trait Input {
    fn listener(&self) -> &Listener<ipc::Service>;
    fn drain(&self, view: &mut TopView);
}

struct MessageInput<T: Message>(Receiver<T>, TopicId);
struct GlobalInput(Receiver<GlobalTracks>);

impl<T: Message + Traced> Input for MessageInput<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self, view: &mut TopView) {
        while let Ok(Some(s)) = self.0.receive() {
            view.on_message(self.1, s.payload().trace());
        }
    }
}

impl Input for GlobalInput {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self, view: &mut TopView) {
        while let Ok(Some(s)) = self.0.receive() {
            let g = s.payload();
            view.on_message(TopicId::GlobalTracks, &g.trace);
            view.live_count = Some((g.count, g.tracks.len()));
        }
    }
}

struct Open<'a>(&'a ServiceRuntime);

impl TopicVisitor for Open<'_> {
    type Output = Result<Box<dyn Input>>;
    fn frame(self, topic: Topic<Frame>) -> Self::Output {
        anyhow::bail!("top takes no frame subscriber ({topic})")
    }
    fn traced<T: Message + Traced>(self, topic: Topic<T>) -> Self::Output {
        let id = topic.id();
        Ok(Box::new(MessageInput(self.0.fabric().receiver(topic)?, id)))
    }
    fn plain<T: Message>(self, topic: Topic<T>) -> Self::Output {
        anyhow::bail!("{topic} carries no trace")
    }
}

/// Whether `q`, Esc or Ctrl-C is among the keys pressed since the last look (read at the
/// loop's tick, without waiting).
fn quit_pressed() -> bool {
    while let Ok(true) = event::poll(Duration::ZERO) {
        let Ok(event::Event::Key(k)) = event::read() else {
            continue;
        };
        if k.kind == KeyEventKind::Press
            && (matches!(k.code, KeyCode::Char('q') | KeyCode::Esc)
                || (k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL)))
        {
            return true;
        }
    }
    false
}

fn ticks_per_s() -> f64 {
    // SAFETY: sysconf reads a constant of the system.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as f64 } else { 100.0 }
}

fn cells(r: &Row) -> Vec<String> {
    let rate = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
    let ms = |v: Option<f64>| v.map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into());
    vec![
        r.unit.clone(),
        r.state.to_string(),
        r.pid.to_string(),
        r.restarts.to_string(),
        rate(r.in_per_s),
        rate(r.out_per_s),
        ms(r.p50_ms),
        ms(r.p99_ms),
        r.drops.to_string(),
        r.cpu_percent
            .map(|c| format!("{c:.1}"))
            .unwrap_or_else(|| "-".into()),
        r.rss_kib
            .map(|k| format!("{:.1}", k as f64 / 1024.0))
            .unwrap_or_else(|| "-".into()),
    ]
}

const HEADER: [&str; 11] = [
    "unit", "state", "pid", "restarts", "in/s", "out/s", "p50 ms", "p99 ms", "drops", "cpu %",
    "rss MiB",
];

fn draw(frame: &mut ratatui::Frame<'_>, view: &TopView, every: Duration) {
    let [head, table, foot] = Layout::vertical([
        Constraint::Length(2),
        Constraint::Min(3),
        Constraint::Length(2),
    ])
    .areas(frame.area());
    let rows = view.rows();
    let count = match view.live_count {
        Some((c, n)) => format!("global tracker: live count {c} ({n} tracks)"),
        None => "global tracker: no global/tracks yet".into(),
    };
    frame.render_widget(
        Paragraph::new(vec![
            Line::from(format!(
                "skyweave top: {} units, refreshed every {} ms; q quits",
                rows.len(),
                every.as_millis()
            )),
            Line::from(count),
        ]),
        head,
    );
    let widths = [
        Constraint::Length(16),
        Constraint::Length(9),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(7),
        Constraint::Length(8),
    ];
    let body = rows
        .iter()
        .map(|r| TableRow::new(cells(r).into_iter().map(Cell::from)));
    frame.render_widget(
        Table::new(body, widths).header(
            TableRow::new(HEADER.iter().map(|h| Cell::from(*h)))
                .style(Style::default().add_modifier(Modifier::BOLD)),
        ),
        table,
    );
    frame.render_widget(
        Paragraph::new(vec![
            Line::from(
                "in/out: messages/s on the unit's topics (frames: ingest frames_sent, detector frames_in); \
                 p50/p99: the unit's own recv .. send stamps",
            ),
            Line::from(
                "drops: the unit's loss counters (stale, gap, dropped, timeout, invalid, skipped, failed, overflow); cpu/rss: /proc",
            ),
        ]),
        foot,
    );
}

pub fn run(args: TopArgs, config: &DeploymentConfig) -> Result<()> {
    let name = format!("top-{}", std::process::id());
    let mut rt = ServiceRuntime::new(&name, config)?;
    let drones: Vec<u32> = config.drones.iter().map(|d| d.id).collect();
    let mut inputs: Vec<Box<dyn Input>> = Vec::new();
    for &d in &drones {
        for t in [
            TopicId::Detections(d),
            TopicId::Tracks(d),
            TopicId::Targets(d),
            TopicId::Command(d),
        ] {
            // A full service (every subscriber place taken) is left out (its rates read 0).
            if let Ok(input) = t.visit(Open(&rt)) {
                inputs.push(input);
            }
        }
    }
    inputs.push(Box::new(GlobalInput(
        rt.fabric().receiver(topic::global_tracks())?,
    )));
    let listeners: Vec<_> = inputs
        .iter()
        .enumerate()
        .map(|(i, input)| (i, input.listener()))
        .collect();
    let mut view = TopView::new(drones, config.fabric.health_interval_ms * 1_000_000);
    view.hide.push(name);
    let mut health = HealthWatch::new(Duration::from_secs(2), None);
    let mut terminal = ratatui::try_init().context("cannot set up the terminal")?;
    let (every, duration, started) = (args.every, args.duration, Instant::now());
    let ticks = ticks_per_s();
    let mut last_draw: Option<Instant> = None;
    let mut draw_error = None;
    let r = rt.run(&listeners, Some(Duration::from_millis(100)), |event, rt| {
        match event {
            Event::Input(i) => inputs[i].drain(&mut view),
            Event::Tick => {
                if quit_pressed() || duration.is_some_and(|d| started.elapsed() >= d) {
                    return Flow::Stop;
                }
                if last_draw.is_none_or(|t| t.elapsed() >= every) {
                    health.poll(rt.fabric(), |unit, h| {
                        view.on_health(
                            unit,
                            h.pid,
                            h.started_ns,
                            h.counters.iter().map(|c| (c.name.as_str(), c.value)),
                            monotonic_ns(),
                        )
                    });
                    view.refresh(monotonic_ns(), ticks, read_proc);
                    // The runtime's readiness line went to the screen before the first draw.
                    let first = last_draw.is_none();
                    last_draw = Some(Instant::now());
                    let cleared = if first { terminal.clear() } else { Ok(()) };
                    if let Err(e) =
                        cleared.and_then(|()| terminal.draw(|f| draw(f, &view, every)).map(|_| ()))
                    {
                        draw_error = Some(e);
                        return Flow::Stop;
                    }
                }
            }
        }
        Flow::Continue
    });
    ratatui::restore();
    r?;
    if let Some(e) = draw_error {
        return Err(e).context("cannot draw on the terminal");
    }
    Ok(())
}
