//! The file mode's line format, for checking the localizer against other tools.
//!
//! Input, one JSON object a line (angles of the pose in radians, ENU, yaw counter-clockwise
//! from +x as everywhere in skyweave; `roll` and `pitch` matter for `"mount":
//! "body_fixed"` only and default to 0; `mount` defaults to `"gimbal"`):
//!
//! ```json
//! {"u": 320, "v": 300, "pose": {"x": 0, "y": 0, "z": 15, "roll": 0, "pitch": 0, "yaw": 0},
//!  "off_nadir_deg": 53.2392,
//!  "camera": {"fx": 320, "fy": 320, "cx": 320, "cy": 180, "width": 640, "height": 360,
//!             "mount": "gimbal"}}
//! ```
//!
//! Output, one line per input line: `{"x": .., "y": .., "cov": [xx, xy, yx, yy]}`, or
//! `{"error": "horizon" | "grazing" | "camera_not_above_ground" | "invalid_input" |
//! "<parse error>", "line": N}` (N from 1) for a line that has no point; the next line goes
//! on. Blank lines are skipped without output.

use ipc_types::{CameraInfo, CameraMount, Pose};
use serde::Deserialize;

use crate::geometry::localize_pixel;
use crate::settings::Settings;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Line {
    u: f64,
    v: f64,
    pose: LinePose,
    off_nadir_deg: f64,
    camera: LineCamera,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LinePose {
    x: f64,
    y: f64,
    z: f64,
    #[serde(default)]
    roll: f64,
    #[serde(default)]
    pitch: f64,
    yaw: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LineCamera {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
    #[serde(default)]
    mount: CameraMount,
}

/// What one input line gave.
#[derive(Debug, Clone, PartialEq)]
pub enum LineResult {
    /// A blank line: nothing to write.
    Blank,
    Point {
        x: f64,
        y: f64,
        cov: [f64; 4],
    },
    Error(String),
}

/// Localizes one input line.
pub fn localize_line(line: &str, s: &Settings) -> LineResult {
    if line.trim().is_empty() {
        return LineResult::Blank;
    }
    let l: Line = match serde_json::from_str(line) {
        Ok(l) => l,
        Err(e) => return LineResult::Error(e.to_string()),
    };
    let camera = CameraInfo {
        fx: l.camera.fx,
        fy: l.camera.fy,
        cx: l.camera.cx,
        cy: l.camera.cy,
        width: l.camera.width,
        height: l.camera.height,
        off_nadir: l.off_nadir_deg.to_radians(),
        mount: l.camera.mount as u32,
        _reserved: 0,
    };
    let pose = Pose {
        x: l.pose.x,
        y: l.pose.y,
        z: l.pose.z,
        roll: l.pose.roll,
        pitch: l.pose.pitch,
        yaw: l.pose.yaw,
    };
    match localize_pixel(&camera, &pose, l.u, l.v, s) {
        Ok(f) => LineResult::Point {
            x: f.x,
            y: f.y,
            cov: f.cov,
        },
        Err(r) => LineResult::Error(r.kind().to_string()),
    }
}

/// The output line for `result` of input line `line_no` (from 1); `None` for a blank line.
pub fn output_line(result: &LineResult, line_no: usize) -> Option<String> {
    let v = match result {
        LineResult::Blank => return None,
        LineResult::Point { x, y, cov } => serde_json::json!({"x": x, "y": y, "cov": cov}),
        LineResult::Error(e) => serde_json::json!({"error": e, "line": line_no}),
    };
    Some(v.to_string())
}

/// Counts of a run over a whole input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunSummary {
    pub points: usize,
    pub errors: usize,
}

/// Localizes every line of `input` into `output`.
pub fn run(
    input: impl std::io::BufRead,
    mut output: impl std::io::Write,
    s: &Settings,
) -> std::io::Result<RunSummary> {
    let mut sum = RunSummary::default();
    for (i, line) in input.lines().enumerate() {
        let r = match line {
            Ok(l) => localize_line(&l, s),
            // Not UTF-8: that line is bad, the rest goes on.
            Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
                LineResult::Error(e.to_string())
            }
            Err(e) => return Err(e),
        };
        match &r {
            LineResult::Point { .. } => sum.points += 1,
            LineResult::Error(_) => sum.errors += 1,
            LineResult::Blank => {}
        }
        if let Some(out) = output_line(&r, i + 1) {
            writeln!(output, "{out}")?;
        }
    }
    output.flush()?;
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    const GOOD: &str = r#"{"u": 320, "v": 180, "pose": {"x": 1, "y": 2, "z": 10, "roll": 0, "pitch": 0, "yaw": 1.5707963267948966}, "off_nadir_deg": 45, "camera": {"fx": 320, "fy": 320, "cx": 320, "cy": 180, "width": 640, "height": 360, "mount": "gimbal"}}"#;

    fn value(s: &str) -> serde_json::Value {
        serde_json::from_str(s).unwrap()
    }

    #[test]
    fn good_and_bad_lines() {
        let body = r#"{"u": 320, "v": 250, "pose": {"x": 0, "y": 0, "z": 15, "roll": 0.1, "pitch": -0.05, "yaw": -2.0}, "off_nadir_deg": 40, "camera": {"fx": 400, "fy": 410, "cx": 321, "cy": 179, "width": 640, "height": 360, "mount": "body_fixed"}}"#;
        let horizon = GOOD.replace(r#""off_nadir_deg": 45"#, r#""off_nadir_deg": 90"#);
        let grazing = GOOD
            .replace(r#""v": 180"#, r#""v": 112"#)
            .replace("45,", "75,");
        let missing = r#"{"u": 1, "v": 2}"#;
        let unknown = GOOD.replace(r#""u": 320"#, r#""u": 320, "w": 1"#);
        let input = [
            GOOD, "not json", &horizon, "", &grazing, missing, &unknown, body,
        ]
        .join("\n");
        let mut out = Vec::new();
        let sum = run(input.as_bytes(), &mut out, &Settings::default()).unwrap();
        assert_eq!(
            sum,
            RunSummary {
                points: 2,
                errors: 5
            }
        );
        let lines: Vec<serde_json::Value> =
            String::from_utf8(out).unwrap().lines().map(value).collect();
        assert_eq!(lines.len(), 7, "{lines:?}");
        // Yaw 90 deg faces +y: the centre ray at 45 deg off nadir lands 10 m north.
        let p = &lines[0];
        assert!((p["x"].as_f64().unwrap() - 1.0).abs() < 1e-9, "{p}");
        assert!((p["y"].as_f64().unwrap() - 12.0).abs() < 1e-9, "{p}");
        assert_eq!(p["cov"].as_array().unwrap().len(), 4);
        assert!(p.get("error").is_none());
        assert_eq!(lines[1]["line"], 2);
        assert!(lines[1]["error"].as_str().unwrap().contains("expected"));
        assert_eq!(lines[2], value(r#"{"error": "horizon", "line": 3}"#));
        assert_eq!(lines[3], value(r#"{"error": "grazing", "line": 5}"#));
        assert_eq!(lines[4]["line"], 6);
        assert!(
            lines[4]["error"]
                .as_str()
                .unwrap()
                .contains("missing field")
        );
        assert_eq!(lines[5]["line"], 7);
        assert!(
            lines[5]["error"]
                .as_str()
                .unwrap()
                .contains("unknown field")
        );
        // The body-fixed line agrees with the camera model directly.
        let cam = CameraInfo {
            fx: 400.0,
            fy: 410.0,
            cx: 321.0,
            cy: 179.0,
            width: 640,
            height: 360,
            off_nadir: 40f64.to_radians(),
            mount: CameraMount::BodyFixed as u32,
            _reserved: 0,
        };
        let pose = Pose {
            z: 15.0,
            roll: 0.1,
            pitch: -0.05,
            yaw: -2.0,
            ..Default::default()
        };
        let g: Point3<f64> = cam.ground_point(&pose, 320.0, 250.0, 0.0).unwrap();
        let p = &lines[6];
        assert!((p["x"].as_f64().unwrap() - g.x).abs() < 1e-9, "{p}");
        assert!((p["y"].as_f64().unwrap() - g.y).abs() < 1e-9, "{p}");
    }

    #[test]
    fn pose_roll_pitch_and_mount_are_optional() {
        let line = r#"{"u": 320, "v": 180, "pose": {"x": 0, "y": 0, "z": 10, "yaw": 0}, "off_nadir_deg": 0, "camera": {"fx": 320, "fy": 320, "cx": 320, "cy": 180, "width": 640, "height": 360}}"#;
        match localize_line(line, &Settings::default()) {
            LineResult::Point { x, y, .. } => assert!(x.abs() < 1e-12 && y.abs() < 1e-12),
            r => panic!("{r:?}"),
        }
    }
}
