//! The detector's boxes of a simulated run, kept in a file so that the next evaluation of
//! the same scenario with the same model reads them instead of running the detector again
//! (`skyweave-eval global --input detector --detections FILE`): the simulator is
//! deterministic, so step `k` of a run sees the same frames every time.
//!
//! The file is text: a header (`skyweave-eval detections 1`, then `key <16 hex digits>`,
//! a fingerprint of the scenario, the `[detector]` section and the model file), then per
//! step a line `step` and one line per detection,
//! `<drone index> <x1> <y1> <x2> <y2> <score> <class>` (floats written so that they read
//! back exactly). A file of another key is not used (it is written anew).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use ipc_types::Detection;
use ipc_types::geometry::BoxPx;
use sim::Simulator;

use crate::localize::FrameDetector;

const MAGIC: &str = "skyweave-eval detections 1";

/// Detections of every step: `steps[k][drone index]`.
pub type Steps = Vec<Vec<Vec<Detection>>>;

#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {problem}")]
    Parse {
        path: PathBuf,
        line: usize,
        problem: String,
    },
}

/// FNV-1a over the parts (each followed by a zero byte): a stable fingerprint.
pub fn fingerprint(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in parts {
        for &b in p.iter().chain(&[0u8]) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// Writes `steps` under `key` to `path`.
pub fn write(path: &Path, key: u64, steps: &Steps) -> Result<(), CacheError> {
    let mut s = format!("{MAGIC}\nkey {key:016x}\n");
    for step in steps {
        s.push_str("step\n");
        for (i, dets) in step.iter().enumerate() {
            for d in dets {
                let b = d.bbox;
                let _ = writeln!(
                    s,
                    "{i} {} {} {} {} {} {}",
                    b.x1, b.y1, b.x2, b.y2, d.score, d.class_id
                );
            }
        }
    }
    std::fs::write(path, s).map_err(|source| CacheError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads the steps of `path` for `drones` drones, `None` when it holds another key.
pub fn read(path: &Path, key: u64, drones: usize) -> Result<Option<Steps>, CacheError> {
    let text = std::fs::read_to_string(path).map_err(|source| CacheError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |line: usize, problem: String| CacheError::Parse {
        path: path.to_path_buf(),
        line,
        problem,
    };
    let mut lines = text.lines().enumerate().map(|(n, l)| (n + 1, l));
    match lines.next() {
        Some((_, l)) if l == MAGIC => {}
        _ => return Err(bad(1, format!("not a detections file (no {MAGIC:?} line)"))),
    }
    match lines.next() {
        Some((_, l)) if l == format!("key {key:016x}") => {}
        Some((_, l)) if l.starts_with("key ") => return Ok(None),
        _ => return Err(bad(2, "no key line".into())),
    }
    let mut steps: Steps = Vec::new();
    for (n, l) in lines {
        if l == "step" {
            steps.push(vec![Vec::new(); drones]);
            continue;
        }
        let Some(step) = steps.last_mut() else {
            return Err(bad(n, "a detection before the first step line".into()));
        };
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() != 7 {
            return Err(bad(n, format!("{} fields, not 7", f.len())));
        }
        let num = |k: usize| {
            f[k].parse::<f32>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(n, format!("field {}: {:?} is not a number", k + 1, f[k])))
        };
        let drone: usize = f[0]
            .parse()
            .ok()
            .filter(|&d| d < drones)
            .ok_or_else(|| bad(n, format!("drone index {:?} of {drones} drones", f[0])))?;
        let class_id: u32 = f[6]
            .parse()
            .map_err(|_| bad(n, format!("class {:?} is not a number", f[6])))?;
        step[drone].push(Detection {
            bbox: BoxPx::new(num(1)?, num(2)?, num(3)?, num(4)?),
            score: num(5)?,
            class_id,
        });
    }
    Ok(Some(steps))
}

/// A detector whose answers are kept (then [`write`] them).
pub struct Recorder<'a> {
    inner: &'a mut dyn FrameDetector,
    pub steps: Steps,
}

impl<'a> Recorder<'a> {
    pub fn new(inner: &'a mut dyn FrameDetector) -> Self {
        Self {
            inner,
            steps: Vec::new(),
        }
    }
}

impl FrameDetector for Recorder<'_> {
    fn detect(&mut self, sim: &mut Simulator) -> Result<Vec<Vec<Detection>>, String> {
        let d = self.inner.detect(sim)?;
        self.steps.push(d.clone());
        Ok(d)
    }
}

/// The kept answers, step after step (the frames are not rendered).
pub struct Replay {
    steps: Steps,
    next: usize,
}

impl Replay {
    pub fn new(steps: Steps) -> Self {
        Self { steps, next: 0 }
    }
}

impl FrameDetector for Replay {
    fn detect(&mut self, sim: &mut Simulator) -> Result<Vec<Vec<Detection>>, String> {
        let d = self.steps.get(self.next).ok_or_else(|| {
            format!(
                "the detections file holds {} steps, step {} asked",
                self.steps.len(),
                self.next + 1
            )
        })?;
        if d.len() != sim.drone_count() {
            return Err(format!(
                "the detections file is of {} drones, the simulator has {}",
                d.len(),
                sim.drone_count()
            ));
        }
        self.next += 1;
        Ok(d.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f32, score: f32) -> Detection {
        Detection {
            bbox: BoxPx::new(x, 2.5, x + 0.1 / 3.0, 19.0),
            score,
            class_id: 0,
        }
    }

    #[test]
    fn steps_read_back_exactly_under_their_key_only() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.txt");
        let steps: Steps = vec![
            vec![vec![det(1.0, 0.9), det(300.7, 0.55512)], vec![]],
            vec![vec![], vec![det(639.99, 0.6)]],
            vec![vec![], vec![]],
        ];
        let key = fingerprint(&[b"scenario", b"model"]);
        assert_ne!(key, fingerprint(&[b"scenari", b"omodel"]));
        write(&p, key, &steps).unwrap();
        assert_eq!(read(&p, key, 2).unwrap(), Some(steps));
        assert_eq!(read(&p, key ^ 1, 2).unwrap(), None);
        // A drone index beyond the scenario's drones is refused, with its line.
        let e = read(&p, key, 1).unwrap_err().to_string();
        assert!(e.ends_with("d.txt:7: drone index \"1\" of 1 drones"), "{e}");
    }

    #[test]
    fn a_damaged_file_is_refused_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.txt");
        let key = 7;
        for (body, line, problem) in [
            ("step\n0 1 2 3 4 0.5\n", 4, "6 fields, not 7"),
            (
                "step\n0 1 2 x 4 0.5 0\n",
                4,
                "field 4: \"x\" is not a number",
            ),
            ("0 1 2 3 4 0.5 0\n", 3, "before the first step"),
        ] {
            std::fs::write(&p, format!("{MAGIC}\nkey {key:016x}\n{body}")).unwrap();
            let e = read(&p, key, 4).unwrap_err().to_string();
            assert!(
                e.contains(&format!("d.txt:{line}: ")) && e.contains(problem),
                "{e}"
            );
        }
        std::fs::write(&p, "hello\n").unwrap();
        assert!(read(&p, key, 4).is_err());
    }

    #[test]
    fn replay_answers_step_after_step_then_refuses() {
        let cfg = ipc_types::DeploymentConfig::parse(
            "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n",
            "t.toml",
        )
        .unwrap();
        let mut sim = Simulator::new(&cfg).unwrap();
        let mut r = Replay::new(vec![vec![vec![det(1.0, 0.9)]], vec![vec![]]]);
        assert_eq!(r.detect(&mut sim).unwrap(), vec![vec![det(1.0, 0.9)]]);
        assert_eq!(r.detect(&mut sim).unwrap(), vec![Vec::<Detection>::new()]);
        assert!(r.detect(&mut sim).unwrap_err().contains("holds 2 steps"));
        let mut two = Replay::new(vec![vec![vec![], vec![]]]);
        assert!(two.detect(&mut sim).unwrap_err().contains("of 2 drones"));
    }
}
