//! The `skyweave` CLI's pure parts: the supervisor's restart policy, duration parsing and
//! the probe's statistics, kept apart from the process shell so they are easy to test.

pub mod breakdown_plot;
pub mod check;
pub mod chrome_trace;
pub mod export;
pub mod notify;
pub mod policy;
pub mod profiling;
pub mod recording;
pub mod reference;
pub mod stats;
pub mod topics_reference;
pub mod topview;

/// Parses a duration as `humantime` reads it (`30s`, `500ms`, `2m`, `1h 30m`), or decimal
/// seconds, bare or with `s` (`3`, `1.5s`: what `cargo xtask demo` passes on).
pub fn parse_duration(s: &str) -> Result<std::time::Duration, String> {
    let s = s.trim();
    if let Ok(d) = humantime::parse_duration(s) {
        return Ok(d);
    }
    let secs: f64 = s
        .strip_suffix('s')
        .unwrap_or(s)
        .parse()
        .map_err(|_| format!("{s:?} is not a duration (e.g. 30s, 500ms, 2m)"))?;
    if !secs.is_finite() || secs < 0.0 {
        return Err(format!("{s:?} is not a positive duration"));
    }
    Ok(std::time::Duration::from_secs_f64(secs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn durations() {
        assert_eq!(parse_duration("30s"), Ok(Duration::from_secs(30)));
        assert_eq!(parse_duration("500ms"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_duration("2m"), Ok(Duration::from_secs(120)));
        assert_eq!(parse_duration("3"), Ok(Duration::from_secs(3)));
        assert_eq!(parse_duration("1.5s"), Ok(Duration::from_millis(1500)));
        assert_eq!(parse_duration("1h 30m"), Ok(Duration::from_secs(5400)));
        assert!(parse_duration("3x").is_err());
        assert!(parse_duration("-1s").is_err());
    }
}
