//! `skyweave config reference`: the configuration reference (docs/src/reference/configuration.md)
//! written from each table's own type: its keys, their types, defaults, ranges and doc
//! comments, through the JSON Schema the type derives (`schemars`). One source: the code.
//! The ranges shown are the ones [`ipc_types::section::check_ranges`] enforces at load.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use ipc_types::Section;
use ipc_types::config::{CameraConfig, DroneConfig, FabricConfig, ServiceConfig};
use ipc_types::section::resolve;
use schemars::{JsonSchema, Schema};
use serde_json::Value;

/// One top-level table of the deployment file.
pub struct Table {
    /// Its name in the file (`detector` for `[detector]`, `drone` for `[[drone]]`).
    pub name: &'static str,
    /// An array of tables (`[[drone]]`).
    pub array: bool,
    /// The crate whose type defines it.
    pub owner: &'static str,
    /// The table's JSON Schema.
    pub schema: fn() -> Schema,
}

fn schema_of<T: JsonSchema>() -> Schema {
    schemars::schema_for!(T)
}

fn section<T: Section>(owner: &'static str) -> Table {
    Table {
        name: T::NAME,
        array: false,
        owner,
        schema: schema_of::<T>,
    }
}

/// Every table the deployment loader accepts, in the order of the reference.
pub fn tables() -> Vec<Table> {
    let core = |name, array, schema| Table {
        name,
        array,
        owner: "ipc-types",
        schema,
    };
    vec![
        core("fabric", false, schema_of::<FabricConfig>),
        core("camera", false, schema_of::<CameraConfig>),
        core("drone", true, schema_of::<DroneConfig>),
        core("service", true, schema_of::<ServiceConfig>),
        section::<ingest::IngestConfig>("ingest"),
        section::<sim::SimConfig>("sim"),
        section::<detector::DetectorConfig>("detector"),
        section::<embedder::EmbedderConfig>("embedder"),
        section::<localizer::Settings>("localizer"),
        section::<guidance::GuidanceConfig>("guidance"),
        section::<global_tracker::GlobalConfig>("global-tracker"),
        section::<skyweave_console::ConsoleConfig>("skyweave-console"),
        section::<gateway::GatewayConfig>("gateway"),
    ]
}

/// A doc comment as one table cell: one line, intra-doc links as plain code, pipes escaped.
pub fn cell(text: &str) -> String {
    let one_line = text.split_whitespace().collect::<Vec<_>>().join(" ");
    let mut out = String::with_capacity(one_line.len());
    let mut rest = one_line.as_str();
    // [`a`](Self::b) and [`a`] -> `a`
    while let Some(i) = rest.find("[`") {
        out.push_str(&rest[..i]);
        let after = &rest[i + 1..];
        match after.find("`]") {
            Some(j) => {
                out.push_str(&after[..j + 1]);
                rest = &after[j + 2..];
                if rest.starts_with('(')
                    && let Some(k) = rest.find(')')
                {
                    rest = &rest[k + 1..];
                }
            }
            None => {
                out.push_str("[`");
                rest = after.strip_prefix('`').unwrap_or(after);
            }
        }
    }
    out.push_str(rest);
    out.replace('|', "\\|")
}

fn description(s: &Value) -> String {
    s.get("description")
        .and_then(Value::as_str)
        .map(cell)
        .unwrap_or_default()
}

/// The non-null branch of an `Option<T>`'s `anyOf`, else `s`.
fn unwrap_option(s: &Value) -> (&Value, bool) {
    if let Some(alts) = s.get("anyOf").and_then(Value::as_array) {
        let some: Vec<&Value> = alts
            .iter()
            .filter(|a| a.get("type").and_then(Value::as_str) != Some("null"))
            .collect();
        if some.len() == 1 && alts.len() == 2 {
            return (some[0], true);
        }
    }
    (s, false)
}

fn types(s: &Value) -> Vec<&str> {
    match s.get("type") {
        Some(Value::String(t)) => vec![t.as_str()],
        Some(Value::Array(a)) => a.iter().filter_map(Value::as_str).collect(),
        _ => Vec::new(),
    }
}

/// Unit-variant enum values: `(value, description)`.
fn enum_values(s: &Value) -> Option<Vec<(String, String)>> {
    let mut out = Vec::new();
    if let Some(e) = s.get("enum").and_then(Value::as_array) {
        out.extend(
            e.iter()
                .filter_map(Value::as_str)
                .map(|v| (v.into(), String::new())),
        );
    }
    for alt in s
        .get("oneOf")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
    {
        if let Some(c) = alt.get("const").and_then(Value::as_str) {
            out.push((c.into(), description(alt)));
        } else if let Some(e) = alt.get("enum").and_then(Value::as_array) {
            let d = description(alt);
            out.extend(
                e.iter()
                    .filter_map(Value::as_str)
                    .map(|v| (v.into(), d.clone())),
            );
        } else {
            return None;
        }
    }
    (!out.is_empty()).then_some(out)
}

/// Variants of an internally tagged enum: `(tag value, variant schema)`.
fn tagged_variants(s: &Value) -> Option<(String, Vec<(String, &Value)>)> {
    let alts = s.get("oneOf").and_then(Value::as_array)?;
    let mut tag = None;
    let mut out = Vec::new();
    for a in alts {
        let props = a.get("properties").and_then(Value::as_object)?;
        let (k, v) = props
            .iter()
            .find(|(_, v)| v.get("const").and_then(Value::as_str).is_some())?;
        tag.get_or_insert_with(|| k.clone());
        out.push((v.get("const")?.as_str()?.to_string(), a));
    }
    Some((tag?, out))
}

fn is_object(s: &Value) -> bool {
    s.get("properties").is_some()
}

/// An integer format's own bounds: they go unsaid in the range column.
fn natural_bounds(format: Option<&str>) -> (Option<f64>, Option<f64>) {
    match format {
        Some("uint8") => (Some(0.0), Some(255.0)),
        Some("uint16") => (Some(0.0), Some(65_535.0)),
        Some("uint32") => (Some(0.0), Some(4_294_967_295.0)),
        Some("uint" | "uint64") => (Some(0.0), None),
        Some("int8") => (Some(-128.0), Some(127.0)),
        Some("int16") => (Some(-32_768.0), Some(32_767.0)),
        Some("int32") => (Some(-2_147_483_648.0), Some(2_147_483_647.0)),
        _ => (None, None),
    }
}

/// `float` -> `floats`, `array of 3 floats` -> `arrays of 3 floats`.
fn plural(item: &str) -> String {
    match item.strip_prefix("array of ") {
        Some(rest) => format!("arrays of {rest}"),
        None if item.ends_with(')') => format!("values: {item}"),
        None => format!("{item}s"),
    }
}

fn number(v: f64) -> String {
    if v.abs() >= 10_000.0 && v.fract() == 0.0 && v.abs() < 1e15 {
        // 3 600 000, as people read it.
        let digits = format!("{}", v.abs() as u64);
        let mut grouped = String::new();
        for (i, c) in digits.chars().enumerate() {
            if i > 0 && (digits.len() - i) % 3 == 0 {
                grouped.push('\u{202f}');
            }
            grouped.push(c);
        }
        if v < 0.0 {
            format!("-{grouped}")
        } else {
            grouped
        }
    } else {
        format!("{v}")
    }
}

fn range(s: &Value) -> String {
    let format = s.get("format").and_then(Value::as_str);
    let (nlo, nhi) = natural_bounds(format);
    let lo = s.get("minimum").and_then(Value::as_f64);
    let hi = s.get("maximum").and_then(Value::as_f64);
    let lo_said = lo.filter(|l| Some(*l) != nlo);
    let hi_said = hi.filter(|h| Some(*h) != nhi);
    match (lo_said.or(lo.filter(|_| hi_said.is_some())), hi_said) {
        (Some(l), Some(h)) => format!("{} to {}", number(l), number(h)),
        (Some(l), None) => format!("≥ {}", number(l)),
        (None, Some(h)) => format!("≤ {}", number(h)),
        (None, None) => String::new(),
    }
}

/// A default value as it would be written in TOML.
fn toml_value(v: &Value, f32_numbers: bool) -> String {
    match v {
        Value::Null => "not set".into(),
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => match (n.as_u64(), n.as_i64(), n.as_f64()) {
            (Some(u), _, _) => u.to_string(),
            (_, Some(i), _) => i.to_string(),
            (_, _, Some(f)) if f32_numbers => {
                let s = (f as f32).to_string();
                if s.contains('.') || s.contains('e') {
                    s
                } else {
                    format!("{s}.0")
                }
            }
            (_, _, Some(f)) => format!("{f:?}"),
            _ => n.to_string(),
        },
        Value::String(s) => format!("{s:?}"),
        Value::Array(a) => {
            let items: Vec<String> = a.iter().map(|x| toml_value(x, f32_numbers)).collect();
            format!("[{}]", items.join(", "))
        }
        Value::Object(_) => "(table)".into(),
    }
}

/// Where a key's nested table is documented: a subsection of its own.
struct Sub<'a> {
    path: String,
    array: bool,
    schema: &'a Value,
    tagged: Option<(String, Vec<(String, &'a Value)>)>,
}

struct Writer<'a> {
    defs: &'a Value,
    out: String,
}

/// The anchor mdBook gives a heading: lower case, spaces to `-`, other punctuation dropped.
pub fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

impl<'a> Writer<'a> {
    /// The table of `schema`'s keys under `path`; nested tables come after it.
    fn table(&mut self, path: &str, schema: &'a Value, skip: Option<&str>) {
        let Some(props) = schema.get("properties").and_then(Value::as_object) else {
            return;
        };
        let required: Vec<&str> = schema
            .get("required")
            .and_then(Value::as_array)
            .map(|r| r.iter().filter_map(Value::as_str).collect())
            .unwrap_or_default();
        let mut subs = Vec::new();
        let mut enums = Vec::new();
        let _ = writeln!(self.out, "| key | type | default | range | meaning |");
        let _ = writeln!(self.out, "| --- | --- | --- | --- | --- |");
        for (key, prop) in props {
            if Some(key.as_str()) == skip {
                continue;
            }
            let (inner, wrapped) = unwrap_option(prop);
            let optional = wrapped || types(inner).contains(&"null");
            let target = resolve(inner, self.defs);
            let (ty, sub) = self.type_of(path, key, inner, target, optional);
            if let Some(s) = sub {
                subs.push(s);
            }
            if let Some(values) = enum_values(target) {
                enums.push((key.clone(), values));
            }
            let f32s = target.get("format").and_then(Value::as_str) == Some("float")
                || target
                    .get("items")
                    .and_then(|i| i.get("format"))
                    .and_then(Value::as_str)
                    == Some("float");
            let default = if required.contains(&key.as_str()) {
                "required".to_string()
            } else {
                match prop.get("default") {
                    Some(Value::Object(_)) => "see below".into(),
                    Some(Value::Null) | None if optional => "not set".into(),
                    Some(v) => format!("`{}`", toml_value(v, f32s)),
                    None => String::new(),
                }
            };
            let rng = match target.get("items") {
                Some(items) if types(target).contains(&"array") => {
                    let r = range(resolve(items, self.defs));
                    if r.is_empty() { r } else { format!("each {r}") }
                }
                _ => range(target),
            };
            let _ = writeln!(
                self.out,
                "| `{key}` | {ty} | {default} | {rng} | {} |",
                description(prop)
            );
        }
        let _ = writeln!(self.out);
        for (key, values) in enums {
            let _ = writeln!(self.out, "`{key}`:");
            let _ = writeln!(self.out);
            for (v, d) in values {
                if d.is_empty() {
                    let _ = writeln!(self.out, "- `\"{v}\"`");
                } else {
                    let _ = writeln!(self.out, "- `\"{v}\"`: {d}");
                }
            }
            let _ = writeln!(self.out);
        }
        for s in subs {
            self.sub(s);
        }
    }

    fn type_of(
        &self,
        path: &str,
        key: &str,
        inner: &'a Value,
        target: &'a Value,
        optional: bool,
    ) -> (String, Option<Sub<'a>>) {
        let child = format!("{path}.{key}");
        let opt = if optional { " (optional)" } else { "" };
        let link = |title: &str| format!("[`{title}`](#{})", anchor(title));
        if is_object(target) {
            let title = format!("[{child}]");
            let ty = format!("table{opt}: {}", link(&title));
            let sub = Sub {
                path: child,
                array: false,
                schema: target,
                tagged: None,
            };
            return (ty, Some(sub));
        }
        if let Some((tag, variants)) = tagged_variants(target) {
            let title = format!("[{child}]");
            let kinds: Vec<String> = variants.iter().map(|(k, _)| format!("`{k}`")).collect();
            let ty = format!(
                "table{opt}, `{tag}` = {}: {}",
                kinds.join(" \\| "),
                link(&title)
            );
            let sub = Sub {
                path: child,
                array: false,
                schema: target,
                tagged: Some((tag, variants)),
            };
            return (ty, Some(sub));
        }
        let t = types(target);
        if t.contains(&"array") {
            let items = target.get("items").map(|i| resolve(i, self.defs));
            if let Some(items) = items.filter(|i| is_object(i)) {
                let title = format!("[[{child}]]");
                let ty = format!("array of tables{opt}: {}", link(&title));
                let sub = Sub {
                    path: child,
                    array: true,
                    schema: items,
                    tagged: None,
                };
                return (ty, Some(sub));
            }
            let item = items
                .map(|i| self.scalar(i))
                .unwrap_or_else(|| "value".into());
            let n = target.get("minItems").and_then(Value::as_u64);
            let fixed = n.filter(|n| target.get("maxItems").and_then(Value::as_u64) == Some(*n));
            let ty = match fixed {
                Some(n) => format!("array of {n} {}{opt}", plural(&item)),
                None => format!("array of {}{opt}", plural(&item)),
            };
            return (ty, None);
        }
        let _ = inner;
        (format!("{}{opt}", self.scalar(target)), None)
    }

    fn scalar(&self, s: &Value) -> String {
        if enum_values(s).is_some() {
            return "string (one of below)".into();
        }
        let t = types(s);
        let format = s.get("format").and_then(Value::as_str);
        match t.iter().find(|t| **t != "null") {
            Some(&"number") => "float".into(),
            Some(&"integer") => match format {
                Some(f) if f.starts_with("uint") => "unsigned integer".into(),
                _ => "integer".into(),
            },
            Some(&"boolean") => "bool".into(),
            Some(&"string") => "string".into(),
            Some(&"array") => {
                let item = s
                    .get("items")
                    .map(|i| self.scalar(resolve(i, self.defs)))
                    .unwrap_or_else(|| "value".into());
                let n = s.get("minItems").and_then(Value::as_u64);
                match n.filter(|n| s.get("maxItems").and_then(Value::as_u64) == Some(*n)) {
                    Some(n) => format!("array of {n} {}", plural(&item)),
                    None => format!("array of {}", plural(&item)),
                }
            }
            _ => "value".into(),
        }
    }

    fn sub(&mut self, s: Sub<'a>) {
        let title = if s.array {
            format!("[[{}]]", s.path)
        } else {
            format!("[{}]", s.path)
        };
        let _ = writeln!(self.out, "### {title}");
        let _ = writeln!(self.out);
        let d = description(s.schema);
        if !d.is_empty() {
            let _ = writeln!(self.out, "{d}");
            let _ = writeln!(self.out);
        }
        match s.tagged {
            Some((tag, variants)) => {
                for (kind, v) in variants {
                    let d = description(v);
                    let _ = writeln!(
                        self.out,
                        "`{tag} = \"{kind}\"`{}",
                        if d.is_empty() {
                            String::new()
                        } else {
                            format!(": {d}")
                        }
                    );
                    let _ = writeln!(self.out);
                    let has_keys = v
                        .get("properties")
                        .and_then(Value::as_object)
                        .is_some_and(|p| p.len() > 1);
                    if has_keys {
                        self.table(&s.path, v, Some(&tag));
                    }
                }
            }
            None => self.table(&s.path, s.schema, None),
        }
    }
}

const INTRO: &str = "\
<!-- Generated by `skyweave config reference` (`cargo xtask docs`) from each table's own type; \
do not edit: change the doc comment, default or range in the code and generate again. -->

# Configuration reference

A deployment is one TOML file (`configs/default.toml` is the four-drone default); every
process of the fabric reads the same file. Its core tables (`[fabric]`, `[camera]`,
`[[drone]]`, `[[service]]`) are checked whole when any process loads it; each other table
belongs to the service that reads it and is checked by that service's crate. `skyweave check
FILE` checks every table without starting anything.

Every key may be left out unless its default says *required*: the default is used. A key
that is not listed here, a value of the wrong type, or a number outside its range is refused
with exit status 2 and one line naming the file, the key and the problem, e.g.
`configs/x.toml: detector.iou_threshold: 1.5 is out of range [0, 1]`.

This page is generated from the code: each table's Rust type, its doc comments, its
`Default` and its `#[schemars(range(...))]` attributes, which are also the range checks the
loader applies. Checks across keys (a drone id used twice, a `drone_timeout_ms` below
`step_timeout_ms`, a TLS file without its key, ...) are written in the meaning column.
";

/// The whole reference page.
pub fn generate() -> String {
    let tables = tables();
    let mut out = String::from(INTRO);
    let _ = writeln!(out, "\n| table | read by | what |");
    let _ = writeln!(out, "| --- | --- | --- |");
    let schemas: Vec<(Table, Schema)> = tables
        .into_iter()
        .map(|t| {
            let s = (t.schema)();
            (t, s)
        })
        .collect();
    for (t, s) in &schemas {
        let title = if t.array {
            format!("[[{}]]", t.name)
        } else {
            format!("[{}]", t.name)
        };
        let _ = writeln!(
            out,
            "| [`{title}`](#{}) | `{}` | {} |",
            anchor(t.name),
            t.owner,
            description(s.as_value())
        );
    }
    let _ = writeln!(out);
    for (t, s) in &schemas {
        let v = s.as_value();
        let defs = v.get("$defs").unwrap_or(&Value::Null);
        let _ = writeln!(out, "## {}\n", t.name);
        let title = if t.array {
            format!("[[{}]]", t.name)
        } else {
            format!("[{}]", t.name)
        };
        let d = description(v);
        let _ = writeln!(
            out,
            "`{title}`{}\n",
            if d.is_empty() {
                String::new()
            } else {
                format!(": {d}")
            }
        );
        let mut w = Writer {
            defs,
            out: String::new(),
        };
        w.table(t.name, v, None);
        out.push_str(&w.out);
    }
    // One blank line at the end, none doubled.
    while out.ends_with("\n\n") {
        out.pop();
    }
    out
}

/// Every key path of every table (`detector.model`, `drone.path.radius`,
/// `ingest.video.uri`), for the tests: what the reference lists.
pub fn key_paths() -> BTreeMap<String, String> {
    fn walk(path: &str, s: &Value, defs: &Value, out: &mut BTreeMap<String, String>) {
        let s = resolve(s, defs);
        if let Some(props) = s.get("properties").and_then(Value::as_object) {
            for (k, p) in props {
                // An internally tagged enum's tag (`kind = "orbit"`): a value, not a key.
                if p.get("const").is_some() {
                    continue;
                }
                let child = format!("{path}.{k}");
                out.insert(child.clone(), description(p));
                let (inner, _) = unwrap_option(p);
                let target = resolve(inner, defs);
                walk(&child, target, defs, out);
                if let Some(items) = target.get("items") {
                    walk(&child, items, defs, out);
                }
            }
        }
        for alt in s
            .get("oneOf")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            if alt.get("properties").is_some() {
                walk(path, alt, defs, out);
            }
        }
    }
    let mut out = BTreeMap::new();
    for t in tables() {
        let s = (t.schema)();
        let v = s.as_value();
        walk(t.name, v, v.get("$defs").unwrap_or(&Value::Null), &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    use serde_aux::serde_introspection::serde_introspect;

    const PAGE: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/src/reference/configuration.md"
    );

    #[test]
    fn the_committed_reference_is_the_generated_one() {
        let committed = std::fs::read_to_string(PAGE).unwrap_or_default();
        assert!(
            committed == generate(),
            "docs/src/reference/configuration.md differs from what the code generates: \
             run `cargo xtask docs` and commit the page"
        );
    }

    /// The keys serde accepts in a table, as its derive lists them (renames applied).
    fn accepted<'de, T: serde::Deserialize<'de>>() -> BTreeSet<String> {
        serde_introspect::<T>()
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    fn listed(prefix: &str) -> BTreeSet<String> {
        key_paths()
            .keys()
            .filter_map(|k| k.strip_prefix(&format!("{prefix}.")))
            .filter(|k| !k.contains('.'))
            .map(String::from)
            .collect()
    }

    #[test]
    fn every_key_the_loader_accepts_is_listed_with_its_meaning() {
        use ipc_types::config::{DeploymentConfig, MavlinkConfig};
        // Every table of the file: the core's fields, the sections among them.
        let tables: BTreeSet<String> = tables().iter().map(|t| t.name.to_string()).collect();
        assert_eq!(accepted::<DeploymentConfig>(), tables);
        let cases: Vec<(&str, BTreeSet<String>)> = vec![
            ("fabric", accepted::<FabricConfig>()),
            ("camera", accepted::<CameraConfig>()),
            ("drone", accepted::<DroneConfig>()),
            ("drone.camera", accepted::<CameraConfig>()),
            ("drone.mavlink", accepted::<MavlinkConfig>()),
            ("service", accepted::<ServiceConfig>()),
            ("ingest", accepted::<ingest::IngestConfig>()),
            ("ingest.video", accepted::<ingest::settings::VideoStream>()),
            ("sim", accepted::<sim::SimConfig>()),
            ("sim.dynamics", accepted::<sim::settings::DynamicsConfig>()),
            ("detector", accepted::<detector::DetectorConfig>()),
            ("embedder", accepted::<embedder::EmbedderConfig>()),
            ("localizer", accepted::<localizer::Settings>()),
            ("guidance", accepted::<guidance::GuidanceConfig>()),
            ("global", accepted::<global_tracker::GlobalConfig>()),
            ("console", accepted::<skyweave_console::ConsoleConfig>()),
            ("gateway", accepted::<gateway::GatewayConfig>()),
        ];
        for (prefix, keys) in cases {
            assert!(!keys.is_empty(), "{prefix}");
            assert_eq!(listed(prefix), keys, "[{prefix}]: listed against accepted");
        }
        // Every key says what it means, and the page shows it.
        let page = generate();
        for (path, meaning) in key_paths() {
            assert!(!meaning.is_empty(), "{path} has no doc comment");
            let key = path.rsplit('.').next().unwrap_or(&path);
            assert!(
                page.contains(&format!("| `{key}` |")),
                "{path} is not on the page"
            );
        }
    }

    #[test]
    fn every_default_is_inside_its_own_range() {
        use ipc_types::section::check_ranges;
        fn ok<T: serde::Serialize + JsonSchema + Default>(name: &str) {
            check_ranges(name, &T::default()).unwrap_or_else(|e| panic!("{e:?}"));
        }
        ok::<FabricConfig>("fabric");
        ok::<CameraConfig>("camera");
        ok::<ingest::IngestConfig>("ingest");
        ok::<sim::SimConfig>("sim");
        ok::<detector::DetectorConfig>("detector");
        ok::<embedder::EmbedderConfig>("embedder");
        ok::<localizer::Settings>("localizer");
        ok::<guidance::GuidanceConfig>("guidance");
        ok::<global_tracker::GlobalConfig>("global");
        ok::<skyweave_console::ConsoleConfig>("console");
        ok::<gateway::GatewayConfig>("gateway");
    }

    #[test]
    fn the_page_shows_types_defaults_ranges_and_enum_values() {
        let page = generate();
        for line in [
            "| `iou_threshold` | float | `0.45` | 0 to 1 |",
            "| `batch_timeout_ms` | unsigned integer | `50` | 1 to 10\u{202f}000 |",
            "| `model` | string | `\"models/person-832.onnx\"` |",
            "| `id` | unsigned integer | required |",
            "- `\"mosaic\"`: Four drones' frames in one 2x2 mosaic",
            "### [sim.dynamics]",
            "| `dynamics` | table: [`[sim.dynamics]`](#simdynamics) |",
            "### [[ingest.video]]",
            "`kind = \"orbit\"`",
        ] {
            assert!(page.contains(line), "the page lacks {line:?}");
        }
        assert_eq!(anchor("[sim.dynamics]"), "simdynamics");
        assert_eq!(anchor("[[ingest.video]]"), "ingestvideo");
        assert_eq!(cell("a [`b`](Self::b) | [`c`]\n d"), "a `b` \\| `c` d");
    }
}
