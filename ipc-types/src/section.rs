//! Sections of the deployment config owned by the services that read them.
//!
//! The deployment file is one TOML document. Its core (`[fabric]`, `[camera]`, `[[drone]]`,
//! `[[service]]`) is [`crate::DeploymentConfig`]; every other table (`[detector]`,
//! `[global]`, ...) is a [`Section`] whose type lives in the crate of the service that uses
//! it, deserialised straight into what its algorithm uses. A section is read with
//! [`crate::DeploymentConfig::section`], which parses that table out of the same text, so
//! its errors carry the same `file:line:col`, unknown keys are refused the same way, and the
//! range checks of [`Section::validate`] are named `section.key`.

use std::fmt;
use std::marker::PhantomData;

use serde::de::{DeserializeOwned, IgnoredAny, MapAccess, Visitor};
use serde::{Deserialize, Deserializer};

use crate::config::DeploymentConfig;

/// A table of the deployment file that one service (or library) owns.
pub trait Section: DeserializeOwned + Default {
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

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Demo {
        gain_forward: f64,
    }

    impl Section for Demo {
        const NAME: &'static str = "guidance";
        fn validate(&self, _: &DeploymentConfig) -> Result<(), (String, String)> {
            check::in_range("gain_forward", self.gain_forward, 0.0, 10.0)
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
    }
}
