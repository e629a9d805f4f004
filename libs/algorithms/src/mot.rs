//! MOTChallenge text files: `frame, id, left, top, width, height, conf, x, y, z`, one box a
//! line, frames from 1. Detections files have id -1.
//!
//! Reading: [`MotFile`] (malformed lines are reported with their line number and skipped).
//! Writing: [`MotLine`], the one form skyweave writes (the reference's: box with two
//! decimals, `-1,-1,-1` for the world coordinates), and [`write_tracks`] for a frame's
//! tracks.

use std::collections::BTreeMap;
use std::fmt;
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

/// The confidence column as skyweave writes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Conf {
    /// `1`: ground truth and tracks.
    One,
    /// A detection's score, three decimals.
    Score(f32),
}

/// One line as skyweave writes it, without the newline:
/// `frame,id,left,top,width,height,conf,-1,-1,-1`, the box with two decimals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotLine<'a> {
    pub frame: u64,
    /// MOTChallenge ids start at 1; detections have -1.
    pub id: i64,
    pub bbox: &'a BoxPx,
    pub conf: Conf,
}

impl fmt::Display for MotLine<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let b = self.bbox;
        write!(
            f,
            "{},{},{:.2},{:.2},{:.2},{:.2},",
            self.frame,
            self.id,
            b.x1,
            b.y1,
            b.width(),
            b.height()
        )?;
        match self.conf {
            Conf::One => f.write_str("1")?,
            Conf::Score(s) => write!(f, "{s:.3}")?,
        }
        f.write_str(",-1,-1,-1")
    }
}

/// Writes tracks as the reference does: `frame,id,left,top,width,height,1,-1,-1,-1`, two
/// decimals.
pub fn write_tracks<W: Write>(out: &mut W, frame: u32, tracks: &[Track]) -> std::io::Result<()> {
    for t in tracks {
        let line = MotLine {
            frame: frame.into(),
            id: t.id as i64,
            bbox: &t.bbox,
            conf: Conf::One,
        };
        writeln!(out, "{line}")?;
    }
    Ok(())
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

    #[test]
    fn lines_are_written_in_the_references_form_and_read_back() {
        let b = BoxPx::new(10.0, 20.5, 40.25, 60.0);
        let gt = MotLine {
            frame: 3,
            id: 7,
            bbox: &b,
            conf: Conf::One,
        };
        assert_eq!(gt.to_string(), "3,7,10.00,20.50,30.25,39.50,1,-1,-1,-1");
        let det = MotLine {
            id: -1,
            conf: Conf::Score(0.8765),
            ..gt
        };
        assert_eq!(
            det.to_string(),
            "3,-1,10.00,20.50,30.25,39.50,0.877,-1,-1,-1"
        );
        let row = parse_line(&det.to_string()).unwrap().unwrap();
        assert_eq!((row.frame, row.id), (3, -1));
        assert!((row.conf - 0.877).abs() < 1e-6, "{}", row.conf);
        assert_eq!(row.bbox, b);

        let track = Track {
            id: 2,
            bbox: b,
            ..Track::default()
        };
        let mut out = Vec::new();
        write_tracks(&mut out, 5, &[track]).unwrap();
        assert_eq!(out, b"5,2,10.00,20.50,30.25,39.50,1,-1,-1,-1\n");
    }
}
