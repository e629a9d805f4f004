//! Sections of the deployment config owned by the services that read them.
//!
//! The deployment file is one TOML document. Its core (`[fabric]`, `[camera]`, `[[drone]]`,
//! `[[service]]`) is [`crate::DeploymentConfig`]; every other table (`[detector]`,
//! `[global]`, ...) is a [`Section`] whose type lives in the crate of the service that uses
//! it, deserialised straight into what its algorithm uses. A section is read with
//! [`crate::DeploymentConfig::section`], which parses that table out of the same text, so
//! its errors carry the same `file:line:col`, unknown keys are refused the same way, and the
//! range checks of [`Section::validate`] are named `section.key`.
//!
//! A table's type is its documentation too: it derives `serde::Serialize` and
//! `schemars::JsonSchema`, so its keys, their types, defaults and doc comments make the
//! configuration reference (`skyweave config reference`), and its `#[schemars(range(min, max))]`
//! attributes are the range checks, applied by [`check_ranges`] before
//! [`Section::validate`] (which keeps what a range cannot say: checks across keys or
//! against the rest of the deployment).

use std::fmt;
use std::marker::PhantomData;

use schemars::JsonSchema;
use serde::de::{DeserializeOwned, IgnoredAny, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::Value;

use crate::config::DeploymentConfig;

/// A table of the deployment file that one service (or library) owns.
pub trait Section: DeserializeOwned + Serialize + JsonSchema + Default {
    /// The table's name in the file (`"detector"` for `[detector]`).
    const NAME: &'static str;

    /// Range checks, and checks against the rest of the deployment (`cfg`): `Err((key,
    /// problem))` with the key inside the section (`"batch_timeout_ms"`).
    fn validate(&self, cfg: &DeploymentConfig) -> Result<(), (String, String)> {
        let _ = cfg;
        Ok(())
    }
}

/// The one table named `T::NAME` of a document, if it is there; every other key is skipped
/// unread (the deployment's own parser checks them).
pub(crate) struct Only<T>(pub Option<T>);

impl<'de, T: Section> Deserialize<'de> for Only<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Pick<T>(PhantomData<T>);
        impl<'de, T: Section> Visitor<'de> for Pick<T> {
            type Value = Only<T>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(f, "a deployment config")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Only<T>, A::Error> {
                let mut found = None;
                while let Some(key) = map.next_key::<String>()? {
                    if key == T::NAME {
                        found = Some(map.next_value::<T>()?);
                    } else {
                        map.next_value::<IgnoredAny>()?;
                    }
                }
                Ok(Only(found))
            }
        }
        d.deserialize_map(Pick(PhantomData))
    }
}

/// Checks every number of `value` against the `minimum`/`maximum` its type's JSON Schema
/// declares (`#[schemars(range(...))]`, and the bounds of its integer type), nested tables
/// and array items included: `Err((key, problem))` with the key below `prefix`
/// (`"dynamics.tau_s"`, `"half_extent[1]"`, `"drone[2].camera.hfov_deg"`).
pub fn check_ranges<T: Serialize + JsonSchema>(
    prefix: &str,
    value: &T,
) -> Result<(), (String, String)> {
    let schema = schemars::schema_for!(T);
    let schema = schema.as_value();
    let value = serde_json::to_value(value)
        .map_err(|e| (prefix.to_string(), format!("cannot be checked: {e}")))?;
    let defs = schema.get("$defs").cloned().unwrap_or(Value::Null);
    walk(schema, &defs, &value, prefix)
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}

/// The schema `s` refers to (`{"$ref": "#/$defs/Name"}`, looked up in `defs`), else `s`.
pub fn resolve<'a>(s: &'a Value, defs: &'a Value) -> &'a Value {
    s.get("$ref")
        .and_then(Value::as_str)
        .and_then(|r| r.strip_prefix("#/$defs/"))
        .and_then(|name| defs.get(name))
        .unwrap_or(s)
}

fn walk(s: &Value, defs: &Value, v: &Value, key: &str) -> Result<(), (String, String)> {
    // serde_json writes NaN and infinities as null: a number that must be there is not.
    let ty = s.get("type").and_then(Value::as_str);
    if v.is_null() && matches!(ty, Some("number" | "integer")) {
        return Err((key.to_string(), "is not a finite number".into()));
    }
    if let Some(x) = v.as_f64() {
        let lo = s.get("minimum").and_then(Value::as_f64);
        let hi = s.get("maximum").and_then(Value::as_f64);
        if lo.is_some_and(|lo| x < lo) || hi.is_some_and(|hi| x > hi) {
            let shown = |b: Option<f64>, inf: &str| b.map_or(inf.to_string(), |b| b.to_string());
            let value = match (v.as_u64(), v.as_i64()) {
                (Some(u), _) => u.to_string(),
                (_, Some(i)) => i.to_string(),
                _ => x.to_string(),
            };
            return Err((
                key.to_string(),
                format!(
                    "{value} is out of range [{}, {}]",
                    shown(lo, "-inf"),
                    shown(hi, "inf")
                ),
            ));
        }
    }
    let r = resolve(s, defs);
    if !std::ptr::eq(r, s) {
        return walk(r, defs, v, key);
    }
    if !v.is_null() {
        for alt in ["anyOf", "oneOf"] {
            let branches = s.get(alt).and_then(Value::as_array);
            for b in branches.into_iter().flatten() {
                if b.get("type").and_then(Value::as_str) != Some("null") {
                    // Tagged enums (oneOf of objects) are checked by their own validate.
                    if alt == "anyOf" {
                        walk(b, defs, v, key)?;
                    }
                }
            }
        }
    }
    if let (Some(props), Some(obj)) = (
        s.get("properties").and_then(Value::as_object),
        v.as_object(),
    ) {
        for (k, sub) in props {
            if let Some(x) = obj.get(k) {
                walk(sub, defs, x, &join(key, k))?;
            }
        }
    }
    if let (Some(items), Some(arr)) = (s.get("items"), v.as_array()) {
        for (i, x) in arr.iter().enumerate() {
            walk(items, defs, x, &format!("{key}[{i}]"))?;
        }
    }
    Ok(())
}

/// Range checks for [`Section::validate`], with the message every section uses.
pub mod check {
    /// `key` is finite.
    pub fn finite(key: &str, v: f64) -> Result<(), (String, String)> {
        if v.is_finite() {
            Ok(())
        } else {
            Err((key.into(), format!("{v} is not a finite number")))
        }
    }

    /// `lo <= v <= hi` and finite.
    pub fn in_range(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), (String, String)> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err((key.into(), format!("{v} is out of range [{lo}, {hi}]")))
        }
    }

    /// `lo <= v <= hi`.
    pub fn in_range_usize(
        key: &str,
        v: usize,
        lo: usize,
        hi: usize,
    ) -> Result<(), (String, String)> {
        if v >= lo && v <= hi {
            Ok(())
        } else {
            Err((key.into(), format!("{v} is out of range [{lo}, {hi}]")))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Default, Deserialize, Serialize, JsonSchema)]
    #[serde(deny_unknown_fields, default)]
    struct Demo {
        /// A gain.
        #[schemars(range(min = 0.0, max = 10.0))]
        gain_forward: f64,
        /// A nested table.
        inner: Inner,
        /// Pairs.
        #[schemars(inner(range(min = 1, max = 5)))]
        pairs: Vec<u32>,
        /// Maybe a limit.
        #[schemars(range(min = 1.0))]
        limit: Option<f64>,
    }

    #[derive(Debug, Default, Deserialize, Serialize, JsonSchema)]
    #[serde(deny_unknown_fields, default)]
    struct Inner {
        /// A time constant.
        #[schemars(range(max = 2.0))]
        tau_s: f64,
        /// A quality.
        quality: u8,
    }

    impl Section for Demo {
        const NAME: &'static str = "guidance";
        fn validate(&self, _: &DeploymentConfig) -> Result<(), (String, String)> {
            if self.gain_forward == 7.0 {
                return Err(("gain_forward".into(), "not seven".into()));
            }
            Ok(())
        }
    }

    const DRONE: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    fn section(text: &str) -> Result<Demo, crate::config::ConfigError> {
        DeploymentConfig::parse(text, "t.toml")?.section::<Demo>()
    }

    #[test]
    fn a_section_is_read_from_the_deployment_text_or_defaults() {
        assert_eq!(section(DRONE).map(|d| d.gain_forward).ok(), Some(0.0));
        let text = format!("{DRONE}[guidance]\ngain_forward = 2.5\n");
        assert_eq!(section(&text).map(|d| d.gain_forward).ok(), Some(2.5));
    }

    #[test]
    fn a_section_names_file_line_and_key_of_what_it_refuses() {
        let text = format!("{DRONE}[guidance]\ngain_forward = 11.0\n");
        let e = section(&text).unwrap_err();
        assert_eq!(
            (e.file.as_str(), e.key.as_str()),
            ("t.toml", "guidance.gain_forward")
        );
        assert!(e.problem.contains("out of range"), "{e}");
        assert_eq!(e.problem, "11 is out of range [0, 10]");
    }

    #[test]
    fn the_schema_ranges_are_checked_nested_in_arrays_and_options_then_validate() {
        let key = |extra: &str| section(&format!("{DRONE}{extra}")).map_err(|e| e.key);
        assert!(key("[guidance]\ngain_forward = 10.0\npairs = [1, 5]\nlimit = 1.0\n").is_ok());
        assert_eq!(
            key("[guidance.inner]\ntau_s = 2.5\n").unwrap_err(),
            "guidance.inner.tau_s"
        );
        assert_eq!(
            key("[guidance]\npairs = [1, 6]\n").unwrap_err(),
            "guidance.pairs[1]"
        );
        assert_eq!(
            key("[guidance]\nlimit = 0.5\n").unwrap_err(),
            "guidance.limit"
        );
        assert_eq!(
            key("[guidance]\ngain_forward = -0.5\n").unwrap_err(),
            "guidance.gain_forward"
        );
        // The integer type's own bounds are in the schema; a u8 past them does not parse.
        assert!(key("[guidance.inner]\nquality = 255\n").is_ok());
        // What a range cannot say is validate's.
        assert_eq!(
            key("[guidance]\ngain_forward = 7.0\n").unwrap_err(),
            "guidance.gain_forward"
        );
        assert_eq!(
            key("[guidance]\ngain_forward = nan\n").unwrap_err(),
            "guidance.gain_forward"
        );
        let e = check_ranges(
            "x",
            &Inner {
                tau_s: 3.0,
                quality: 0,
            },
        )
        .unwrap_err();
        assert_eq!(e, ("x.tau_s".into(), "3 is out of range [-inf, 2]".into()));
    }
}
