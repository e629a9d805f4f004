//! Reading back what the test peers print: lines of the shape `KIND WORD... KEY=VALUE...`
//! (`tracks seq=3 origin_ok=1 ...`, `det 2 seq=5 n=1 ...`, `health guidance-0 pid=12 ...`).

use std::str::FromStr;
use std::time::Duration;

use crate::proc::Proc;

/// One printed line, split into its kind (the first word), the plain words after it and its
/// `KEY=VALUE` fields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Line<'a> {
    pub kind: &'a str,
    /// The words after the kind that are not `KEY=VALUE` (a drone id, a unit name).
    pub words: Vec<&'a str>,
    fields: Vec<(&'a str, &'a str)>,
}

/// Splits `line` (see [`Line`]); an empty line has the kind `""`.
pub fn parse_line(line: &str) -> Line<'_> {
    let mut it = line.split_whitespace();
    let kind = it.next().unwrap_or("");
    let (mut words, mut fields) = (Vec::new(), Vec::new());
    for w in it {
        match w.split_once('=') {
            Some(kv) => fields.push(kv),
            None => words.push(w),
        }
    }
    Line {
        kind,
        words,
        fields,
    }
}

impl<'a> Line<'a> {
    /// The value of field `key` (the first, were there several).
    pub fn get(&self, key: &str) -> Option<&'a str> {
        self.fields.iter().find(|(k, _)| *k == key).map(|(_, v)| *v)
    }

    /// Field `key` as a number (or anything else that parses).
    pub fn num<T: FromStr>(&self, key: &str) -> Option<T> {
        self.get(key)?.parse().ok()
    }

    /// Plain word `i` after the kind.
    pub fn word(&self, i: usize) -> Option<&'a str> {
        self.words.get(i).copied()
    }
}

/// Value `name` of a `health ...` line (a counter, or `pid`, `beat`); `None` for any other
/// line.
pub fn health_counter(line: &str, name: &str) -> Option<u64> {
    let l = parse_line(line);
    if l.kind != "health" {
        return None;
    }
    l.num(name)
}

/// Waits for a `health ...` line that `pred` accepts; returns it.
pub fn expect_health(
    p: &mut Proc,
    what: &str,
    timeout: Duration,
    pred: impl Fn(&str) -> bool,
) -> String {
    p.expect_line(what, timeout, |l| l.starts_with("health ") && pred(l))
}

/// Waits for a heartbeat whose counters have the `want`ed values; returns its line.
pub fn expect_counters(p: &mut Proc, timeout: Duration, want: &[(&str, u64)]) -> String {
    expect_health(p, &format!("health with {want:?}"), timeout, |l| {
        want.iter().all(|&(n, v)| health_counter(l, n) == Some(v))
    })
}

/// A feeder's lines of `kind` until its `done`, each read by `parse`; panics on one that
/// `parse` refuses.
pub fn collect_until_done<T>(
    p: &mut Proc,
    kind: &str,
    timeout: Duration,
    parse: impl Fn(&str) -> Option<T>,
) -> Vec<T> {
    let prefix = format!("{kind} ");
    let mut out = Vec::new();
    loop {
        let l = p.expect_line(&format!("{kind} or done"), timeout, |l| {
            l.starts_with(&prefix) || l == "done"
        });
        if l == "done" {
            return out;
        }
        out.push(parse(&l).unwrap_or_else(|| panic!("unparsable: {l}")));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_splits_into_kind_words_and_fields() {
        let l = parse_line("health guidance-0 pid=12 mode_follow=4 boxes= x=-1.5");
        assert_eq!(l.kind, "health");
        assert_eq!(l.words, ["guidance-0"]);
        assert_eq!(l.word(0), Some("guidance-0"));
        assert_eq!(l.word(1), None);
        assert_eq!(l.num::<u64>("pid"), Some(12));
        assert_eq!(l.get("boxes"), Some(""));
        assert_eq!(l.num::<f64>("x"), Some(-1.5));
        assert_eq!(l.num::<u64>("x"), None, "not an integer");
        assert_eq!(l.get("beat"), None);
        assert_eq!(parse_line("").kind, "");
    }

    #[test]
    fn health_counters_come_from_health_lines_only() {
        assert_eq!(
            health_counter("health pid=3 beat=7 frames_in=10", "beat"),
            Some(7)
        );
        assert_eq!(
            health_counter("tracks seq=3 frames_in=10", "frames_in"),
            None
        );
        assert_eq!(health_counter("health pid=3", "frames_in"), None);
    }
}
