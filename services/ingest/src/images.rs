//! The recorded-images source: a folder of frames (MOTChallenge `DIR/img1/000001.jpg`, or
//! the images directly in `DIR`), PNG or JPEG, sorted by file name, with an optional
//! per-frame pose CSV (`frame,x,y,z,roll,pitch,yaw`, frame numbers 1-based, angles in
//! radians, yaw CCW from +x). Frames are not resized: every frame must have the size of the
//! first.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use ipc_types::Pose;

/// Why the folder or a frame cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ImagesError {
    #[error("{dir}: no .png/.jpg/.jpeg frames (looked in {dir} and {dir}/img1)")]
    Empty { dir: PathBuf },
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: cannot decode: {source}")]
    Decode {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{path}: frame is {got_w}x{got_h}, the folder's frames are {want_w}x{want_h}")]
    WrongSize {
        path: PathBuf,
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("frame index {index} is out of range (the folder has {len} frames)")]
    OutOfRange { index: usize, len: usize },
    #[error(
        "output buffer of {got} bytes at stride {stride} is too small for {width}x{height} RGB"
    )]
    BufferTooSmall {
        width: u32,
        height: u32,
        stride: usize,
        got: usize,
    },
}

/// A line of the pose CSV that was skipped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CsvProblem {
    pub file: PathBuf,
    /// 1-based line number.
    pub line: usize,
    pub problem: String,
}

impl std::fmt::Display for CsvProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}: {}", self.file.display(), self.line, self.problem)
    }
}

/// An opened folder of frames.
#[derive(Debug, Clone)]
pub struct ImageFolder {
    files: Vec<PathBuf>,
    size: (u32, u32),
    /// Pose by 0-based frame index.
    poses: HashMap<usize, Pose>,
    problems: Vec<CsvProblem>,
}

fn is_frame(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .map(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        .unwrap_or(false)
}

fn list_frames(dir: &Path) -> Result<Vec<PathBuf>, ImagesError> {
    let rd = std::fs::read_dir(dir).map_err(|source| ImagesError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut files = Vec::new();
    for e in rd {
        let e = e.map_err(|source| ImagesError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let p = e.path();
        if p.is_file() && is_frame(&p) {
            files.push(p);
        }
    }
    files.sort();
    Ok(files)
}

impl ImageFolder {
    /// Opens `dir` (its `img1/` subfolder when there is one) and, when given, the pose CSV.
    /// Malformed CSV lines are skipped and listed in [`csv_problems`](Self::csv_problems)
    /// (and logged); an unreadable CSV file is an error.
    pub fn open(dir: &Path, pose_csv: Option<&Path>) -> Result<Self, ImagesError> {
        let mot = dir.join("img1");
        let mut files = if mot.is_dir() {
            list_frames(&mot)?
        } else {
            Vec::new()
        };
        if files.is_empty() {
            files = list_frames(dir)?;
        }
        let first = files.first().ok_or_else(|| ImagesError::Empty {
            dir: dir.to_path_buf(),
        })?;
        let size = image::image_dimensions(first).map_err(|source| ImagesError::Decode {
            path: first.clone(),
            source,
        })?;
        let (poses, problems) = match pose_csv {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|source| ImagesError::Io {
                    path: p.to_path_buf(),
                    source,
                })?;
                parse_pose_csv(&text, p)
            }
            None => (HashMap::new(), Vec::new()),
        };
        for pr in &problems {
            tracing::warn!("skipping pose line: {pr}");
        }
        Ok(Self {
            files,
            size,
            poses,
            problems,
        })
    }

    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// Width and height of every frame (those of the first).
    pub fn frame_size(&self) -> (u32, u32) {
        self.size
    }

    /// File of frame `index`.
    pub fn path(&self, index: usize) -> Option<&Path> {
        self.files.get(index).map(|p| p.as_path())
    }

    /// Pose of frame `index` from the CSV, if it has one.
    pub fn pose(&self, index: usize) -> Option<Pose> {
        self.poses.get(&index).copied()
    }

    /// The pose CSV lines that were skipped.
    pub fn csv_problems(&self) -> &[CsvProblem] {
        &self.problems
    }

    /// Decodes frame `index` into `out` (RGB8, rows `stride` bytes apart) and returns its
    /// pose from the CSV, or `Pose::default()` when it has none.
    pub fn load_into(
        &self,
        index: usize,
        out: &mut [u8],
        stride: usize,
    ) -> Result<Pose, ImagesError> {
        let path = self.files.get(index).ok_or(ImagesError::OutOfRange {
            index,
            len: self.files.len(),
        })?;
        let (w, h) = self.size;
        let row = w as usize * 3;
        if stride < row || out.len() < stride * (h as usize - 1) + row {
            return Err(ImagesError::BufferTooSmall {
                width: w,
                height: h,
                stride,
                got: out.len(),
            });
        }
        let img = image::open(path).map_err(|source| ImagesError::Decode {
            path: path.clone(),
            source,
        })?;
        if img.width() != w || img.height() != h {
            return Err(ImagesError::WrongSize {
                path: path.clone(),
                got_w: img.width(),
                got_h: img.height(),
                want_w: w,
                want_h: h,
            });
        }
        let rgb = img.into_rgb8();
        for (j, src) in rgb.as_raw().chunks_exact(row).enumerate() {
            out[j * stride..j * stride + row].copy_from_slice(src);
        }
        Ok(self.pose(index).unwrap_or_default())
    }
}

/// Parses the pose CSV: the header line `frame,x,y,z,roll,pitch,yaw` (checked), then one
/// frame per line. Blank lines and lines starting with `#` are ignored.
pub fn parse_pose_csv(text: &str, file: &Path) -> (HashMap<usize, Pose>, Vec<CsvProblem>) {
    let mut poses = HashMap::new();
    let mut problems = Vec::new();
    let problem = |line: usize, p: String| CsvProblem {
        file: file.to_path_buf(),
        line,
        problem: p,
    };
    let mut header_seen = false;
    for (n, raw) in text.lines().enumerate() {
        let line_no = n + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let cols: Vec<&str> = line.split(',').map(|c| c.trim()).collect();
        if !header_seen {
            header_seen = true;
            if cols
                .first()
                .is_some_and(|c| c.eq_ignore_ascii_case("frame"))
            {
                let want = ["frame", "x", "y", "z", "roll", "pitch", "yaw"];
                let ok = cols.len() == 7
                    && cols
                        .iter()
                        .zip(want)
                        .all(|(c, w)| c.eq_ignore_ascii_case(w));
                if !ok {
                    problems.push(problem(
                        line_no,
                        format!("header {line:?} is not \"frame,x,y,z,roll,pitch,yaw\""),
                    ));
                }
                continue;
            }
            problems.push(problem(
                line_no,
                "no header line \"frame,x,y,z,roll,pitch,yaw\"; reading as data".into(),
            ));
        }
        if cols.len() != 7 {
            problems.push(problem(
                line_no,
                format!("{} columns, 7 expected", cols.len()),
            ));
            continue;
        }
        let frame = match cols[0].parse::<usize>() {
            Ok(f) if f >= 1 => f,
            _ => {
                problems.push(problem(
                    line_no,
                    format!("frame {:?} is not a number >= 1", cols[0]),
                ));
                continue;
            }
        };
        let mut v = [0.0f64; 6];
        let mut bad = None;
        for (k, c) in cols[1..].iter().enumerate() {
            match c.parse::<f64>() {
                Ok(x) if x.is_finite() => v[k] = x,
                _ => {
                    bad = Some(format!("column {} ({c:?}) is not a finite number", k + 2));
                    break;
                }
            }
        }
        if let Some(b) = bad {
            problems.push(problem(line_no, b));
            continue;
        }
        let pose = Pose {
            x: v[0],
            y: v[1],
            z: v[2],
            roll: v[3],
            pitch: v[4],
            yaw: v[5],
        };
        if poses.insert(frame - 1, pose).is_some() {
            problems.push(problem(
                line_no,
                format!("frame {frame} given again; this line wins"),
            ));
        }
    }
    (poses, problems)
}
