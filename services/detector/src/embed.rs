//! The embedder on its own thread of the detector's process, free of IPC. The detector's
//! loop cuts each step's crops from the frames it still holds ([`Cropper::crop_step`]: a
//! resize of each box into the model's input, never a frame copy) right after the step's
//! detections are out, gives the frames back, and hands the crops to the thread, which runs
//! the re-id model ([`ReidModel::embed`]) at a lower scheduling priority (`[embedder] nice`),
//! so the detector's own model run comes first on a busy machine.
//!
//! The hand-over is a queue of one, latest wins: a step that waits while the thread is busy
//! is replaced by the next one and comes back as [`Ready::LeftOut`] (the caller publishes it
//! as an embeddings message with every detection left out and counts it: never silently).
//! [`EmbedThread::ready`] gives every step back in the order it was handed over, embedded or
//! left out, so a drone's embeddings go out in its frames' order (the tracker takes a later
//! frame's embeddings to mean an earlier one's will not come).
//!
//! With `[embedder] placement = "inline"` (the default deployment's) the same type runs the
//! model in the caller's loop instead, at the hand-over: no thread, no queue, nothing left
//! out; on two cores that measured faster than the thread (docs/src/performance.md, "Soak").

use std::collections::VecDeque;
use std::thread::JoinHandle;

use crossbeam::channel::{self, Receiver, Sender, TryRecvError, TrySendError};
use embedder::{
    Cropper, EmbedderConfig, EmbedderError, FrameEmbeddings, Placement, ReidModel, StepCrops,
    StepFrame, StepReport,
};
use ipc_types::{Origin, Trace};
use ort::environment::Environment;

/// Where a frame of a step goes back to: its slot, origin, trace and detection count.
#[derive(Debug, Clone, Copy)]
pub struct FrameMeta {
    pub slot: usize,
    pub origin: Origin,
    pub trace: Trace,
    pub detections: usize,
}

/// A step handed to the thread.
struct Job {
    id: u64,
    crops: StepCrops,
}

/// What the model made of a step.
type Embedded = (Vec<FrameEmbeddings>, StepReport);

/// A step the thread is done with.
struct Done {
    id: u64,
    result: Result<Embedded, EmbedderError>,
}

/// A step's answer: embedded, or none (`None`: left out, else the error).
type Answer = Result<Embedded, Option<EmbedderError>>;

/// A step back from the thread, in hand-over order.
#[derive(Debug)]
pub enum Ready {
    /// Embedded: one [`FrameEmbeddings`] per frame of `frames`, and the step's cost.
    Embedded {
        frames: Vec<FrameMeta>,
        embeddings: Vec<FrameEmbeddings>,
        report: StepReport,
        /// When it was handed over (`CLOCK_MONOTONIC` ns).
        handed_ns: u64,
    },
    /// Replaced in the queue by a later step while the thread was busy: no embeddings.
    LeftOut { frames: Vec<FrameMeta> },
    /// The model run failed.
    Failed {
        frames: Vec<FrameMeta>,
        error: EmbedderError,
    },
}

/// A step handed over and not yet given back.
struct Entry {
    id: u64,
    frames: Vec<FrameMeta>,
    handed_ns: u64,
    /// `Some` once its answer is in (or it was left out).
    ready: Option<Answer>,
}

/// The embedder's thread and the detector loop's end of it.
pub struct EmbedThread {
    cropper: Cropper,
    jobs: Option<Sender<Job>>,
    /// The same queue, to take back a job that is still waiting (latest wins).
    steal: Receiver<Job>,
    done: Receiver<Done>,
    entries: VecDeque<Entry>,
    next_id: u64,
    thread: Option<JoinHandle<()>>,
    /// `placement = "inline"`: the model, run by the caller in [`submit`](Self::submit)
    /// (no thread, no queue).
    inline: Option<ReidModel>,
}

impl std::fmt::Debug for EmbedThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "EmbedThread({:?})", self.cropper)
    }
}

impl EmbedThread {
    /// Starts the thread: it lowers its priority to `cfg.nice`, opens the model on `env`
    /// (its warm-up run included) and waits for steps. With `placement = "inline"` there is
    /// no thread: the model is opened here and [`submit`](Self::submit) runs it; steps come
    /// back through [`ready`](Self::ready) all the same, none left out. Fails as the model
    /// does.
    pub fn start(cfg: &EmbedderConfig, env: &'static Environment) -> Result<Self, EmbedderError> {
        if cfg.placement == Placement::Inline {
            let model = ReidModel::open(cfg, env)?;
            let (_, steal) = channel::bounded::<Job>(1);
            let (_, done) = channel::unbounded::<Done>();
            return Ok(Self {
                cropper: Cropper::new(cfg, model.input_w, model.input_h),
                jobs: None,
                steal,
                done,
                entries: VecDeque::new(),
                next_id: 0,
                thread: None,
                inline: Some(model),
            });
        }
        let (jobs, job_rx) = channel::bounded::<Job>(1);
        let job_rx_main = job_rx.clone();
        let (done_tx, done) = channel::unbounded::<Done>();
        let (opened_tx, opened) = channel::bounded::<Result<(u32, u32), EmbedderError>>(1);
        let c = cfg.clone();
        let thread = std::thread::Builder::new()
            .name("embedder".into())
            .spawn(move || {
                if let Err(e) = lower_priority(c.nice) {
                    tracing::warn!("embedder thread: cannot set nice {}: {e}", c.nice);
                }
                let model = match ReidModel::open(&c, env) {
                    Ok(m) => m,
                    Err(e) => {
                        let _ = opened_tx.send(Err(e));
                        return;
                    }
                };
                if opened_tx.send(Ok((model.input_w, model.input_h))).is_ok() {
                    work(model, job_rx, done_tx);
                }
            })
            .map_err(|e| EmbedderError::Run(format!("cannot start the embedder thread: {e}")))?;
        let (w, h) = opened
            .recv()
            .map_err(|_| EmbedderError::Run("the embedder thread ended at start".into()))??;
        Ok(Self {
            cropper: Cropper::new(cfg, w, h),
            steal: job_rx_main,
            jobs: Some(jobs),
            done,
            entries: VecDeque::new(),
            next_id: 0,
            thread: Some(thread),
            inline: None,
        })
    }

    /// Steps handed over and not yet given back by [`ready`](Self::ready).
    pub fn in_flight(&self) -> usize {
        self.entries.len()
    }

    /// Cuts the crops of `frames` (one step; `meta` says where each frame goes back to) here,
    /// from the frames the caller holds, and hands them to the thread at `now_ns`. A step
    /// still waiting in the queue is replaced (it comes back left out). An error cutting a
    /// crop (a frame that does not match its header) comes back at once.
    pub fn submit(
        &mut self,
        frames: &[StepFrame<'_>],
        meta: Vec<FrameMeta>,
        now_ns: u64,
    ) -> Result<(), EmbedderError> {
        let crops = self.cropper.crop_step(frames)?;
        let id = self.next_id;
        self.next_id += 1;
        self.entries.push_back(Entry {
            id,
            frames: meta,
            handed_ns: now_ns,
            ready: None,
        });
        if let Some(model) = &mut self.inline {
            let r = model.embed(crops).map_err(Some);
            self.resolve(id, r);
            return Ok(());
        }
        let ended = || EmbedderError::Run("the embedder thread has ended".into());
        let Some(jobs) = self.jobs.clone() else {
            return Err(ended());
        };
        let job = match jobs.try_send(Job { id, crops }) {
            Ok(()) => return Ok(()),
            Err(TrySendError::Full(job)) => job,
            Err(TrySendError::Disconnected(_)) => {
                self.entries.pop_back();
                return Err(ended());
            }
        };
        // Latest wins: the waiting step is left out (unless the thread took it meanwhile).
        match self.steal.try_recv() {
            Ok(old) => self.resolve(old.id, Err(None)),
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => {}
        }
        if jobs.try_send(job).is_err() {
            self.entries.pop_back();
            return Err(ended());
        }
        Ok(())
    }

    /// The steps the thread is done with (and those left out), in hand-over order; a step
    /// still running holds back the ones after it.
    pub fn ready(&mut self) -> Vec<Ready> {
        while let Ok(d) = self.done.try_recv() {
            self.resolve(d.id, d.result.map_err(Some));
        }
        let mut out = Vec::new();
        while self.entries.front().is_some_and(|e| e.ready.is_some()) {
            let Some(e) = self.entries.pop_front() else {
                break;
            };
            out.push(match e.ready {
                Some(Ok((embeddings, report))) => Ready::Embedded {
                    frames: e.frames,
                    embeddings,
                    report,
                    handed_ns: e.handed_ns,
                },
                Some(Err(Some(error))) => Ready::Failed {
                    frames: e.frames,
                    error,
                },
                Some(Err(None)) | None => Ready::LeftOut { frames: e.frames },
            });
        }
        out
    }

    fn resolve(&mut self, id: u64, r: Answer) {
        if let Some(e) = self.entries.iter_mut().find(|e| e.id == id) {
            e.ready = Some(r);
        }
    }
}

impl Drop for EmbedThread {
    /// Closes the queue and waits for the step the thread is running.
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The thread's loop: each step through the model, until the queue closes.
fn work(mut model: ReidModel, jobs: Receiver<Job>, done: Sender<Done>) {
    while let Ok(job) = jobs.recv() {
        let result = model.embed(job.crops);
        if done.send(Done { id: job.id, result }).is_err() {
            return;
        }
    }
}

/// Sets the calling thread's nice value (Linux: nice is per thread; ONNX Runtime's pool
/// threads made after this inherit it).
fn lower_priority(nice: i32) -> std::io::Result<()> {
    if nice == 0 {
        return Ok(());
    }
    // SAFETY: plain system calls on the calling thread's own id; no memory is shared.
    let r = unsafe {
        let tid = libc::gettid();
        libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice)
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_thread_can_lower_its_own_priority() {
        let got = std::thread::spawn(|| {
            lower_priority(5).expect("setpriority");
            // SAFETY: reads the calling thread's nice value.
            unsafe {
                *libc::__errno_location() = 0;
                libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t)
            }
        })
        .join()
        .expect("thread");
        assert!(got >= 5, "nice {got}");
        // The calling (test) thread keeps its own.
        let mine = unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t) };
        assert!(mine < got, "{mine} {got}");
    }
}
