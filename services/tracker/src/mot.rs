//! MOTChallenge text files: `frame, id, left, top, width, height, conf, x, y, z`, one box a
//! line, frames from 1. Detections files have id -1.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use ipc_types::geometry::BoxPx;
use ipc_types::messages::{Detection, Track};

#[derive(Debug, thiserror::Error)]
pub enum MotError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write tracks: {0}")]
    Write(#[from] std::io::Error),
}

/// Why a line was skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct BadLine {
    /// 1-based line number.
    pub line: usize,
    pub reason: String,
}

/// One parsed line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotRow {
    pub frame: u32,
    pub id: i64,
    pub bbox: BoxPx,
    pub conf: f32,
}

/// Parses one line; `Ok(None)` for blank lines and `#` comments.
pub fn parse_line(line: &str) -> Result<Option<MotRow>, String> {
    let t = line.trim();
    if t.is_empty() || t.starts_with('#') {
        return Ok(None);
    }
    let fields: Vec<&str> = t
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|f| !f.is_empty())
        .collect();
    if fields.len() < 7 {
        return Err(format!("{} fields, need at least 7", fields.len()));
    }
    let num = |k: usize| -> Result<f64, String> {
        let v: f64 = fields[k]
            .parse()
            .map_err(|_| format!("field {} ({:?}) is not a number", k + 1, fields[k]))?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(format!("field {} is not finite", k + 1))
        }
    };
    let frame = num(0)?;
    if frame < 1.0 || frame.fract() != 0.0 || frame > u32::MAX as f64 {
        return Err(format!("frame {frame} is not a positive integer"));
    }
    let id = num(1)?;
    if id.fract() != 0.0 {
        return Err(format!("id {id} is not an integer"));
    }
    let (l, tp, w, h, conf) = (num(2)?, num(3)?, num(4)?, num(5)?, num(6)?);
    if w <= 0.0 || h <= 0.0 {
        return Err(format!("box of {w}x{h} is empty"));
    }
    // Corners in f64 as the reference computes them, then stored as f32 pixels.
    let bbox = BoxPx::new(l as f32, tp as f32, (l + w) as f32, (tp + h) as f32);
    Ok(Some(MotRow {
        frame: frame as u32,
        id: id as i64,
        bbox,
        conf: conf as f32,
    }))
}

/// Rows grouped by frame, with the lines that were skipped.
#[derive(Debug, Default, Clone)]
pub struct MotFile {
    pub frames: BTreeMap<u32, Vec<MotRow>>,
    pub bad_lines: Vec<BadLine>,
}

impl MotFile {
    pub fn parse<R: BufRead>(reader: R) -> std::io::Result<Self> {
        let mut out = MotFile::default();
        for (n, line) in reader.lines().enumerate() {
            let line = line?;
            match parse_line(&line) {
                Ok(Some(row)) => out.frames.entry(row.frame).or_default().push(row),
                Ok(None) => {}
                Err(reason) => out.bad_lines.push(BadLine {
                    line: n + 1,
                    reason,
                }),
            }
        }
        Ok(out)
    }

    /// Reads a file; each skipped line is logged as a warning with file and line number.
    pub fn read(path: &Path) -> Result<Self, MotError> {
        let f = std::fs::File::open(path).map_err(|source| MotError::Read {
            path: path.to_owned(),
            source,
        })?;
        let out = Self::parse(std::io::BufReader::new(f)).map_err(|source| MotError::Read {
            path: path.to_owned(),
            source,
        })?;
        for b in &out.bad_lines {
            tracing::warn!(file = %path.display(), line = b.line, "skipped malformed line: {}", b.reason);
        }
        Ok(out)
    }

    /// The last frame number (0 when empty).
    pub fn last_frame(&self) -> u32 {
        self.frames.keys().next_back().copied().unwrap_or(0)
    }

    /// Detections of one frame (empty when none).
    pub fn detections(&self, frame: u32) -> Vec<Detection> {
        self.frames
            .get(&frame)
            .map(|rows| {
                rows.iter()
                    .map(|r| Detection {
                        bbox: r.bbox,
                        score: r.conf,
                        class_id: 0,
                    })
                    .collect()
            })
            .unwrap_or_default()
    }
}

/// Writes tracks as the reference does: `frame,id,left,top,width,height,1,-1,-1,-1`, two
/// decimals.
pub fn write_tracks<W: Write>(out: &mut W, frame: u32, tracks: &[Track]) -> std::io::Result<()> {
    for t in tracks {
        let b = t.bbox;
        writeln!(
            out,
            "{},{},{:.2},{:.2},{:.2},{:.2},1,-1,-1,-1",
            frame,
            t.id,
            b.x1,
            b.y1,
            b.x2 - b.x1,
            b.y2 - b.y1
        )?;
    }
    Ok(())
}

/// Runs a tracker over every frame from 1 to the last (empty frames included, as the
/// reference) and writes its reported tracks.
pub fn track_file<W: Write>(
    file: &MotFile,
    tracker: &mut crate::Tracker,
    dt_s: f64,
    out: &mut W,
) -> std::io::Result<u64> {
    let mut frames = 0;
    for frame in 1..=file.last_frame() {
        let dets = file.detections(frame);
        let tracks = tracker.update(&dets, dt_s);
        write_tracks(out, frame, tracks)?;
        frames += 1;
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_det_lines_and_reports_bad_ones() {
        let text = "1,-1,281.931,187.466,79.93,209.537,0.997784,-1,-1,-1\n\
                    \n\
                    2,-1,abc,1,2,3,0.9\n\
                    2,-1,1,1,0,3,0.9,-1,-1,-1\n\
                    3,-1,1,1\n\
                    3,-1,10,20,30,40,0.5,-1,-1,-1\n";
        let f = MotFile::parse(text.as_bytes()).unwrap();
        assert_eq!(f.frames.len(), 2);
        assert_eq!(f.last_frame(), 3);
        let lines: Vec<usize> = f.bad_lines.iter().map(|b| b.line).collect();
        assert_eq!(lines, vec![3, 4, 5]);
        let d = f.detections(3);
        assert_eq!(d[0].bbox, BoxPx::new(10.0, 20.0, 40.0, 60.0));
        assert!(f.detections(2).is_empty());
    }
}
