//! `skyweave topics reference`: the fabric's topics and message types
//! (docs/src/reference/topics.md), written from ipc-types: the topic list and each topic's
//! payload type from [`TopicId::visit`] (the one place a name meets its type), the sizes from
//! `size_of`, the trace stages from [`Stage::ALL`], and the doc comments and fields of the
//! `#[repr(C)]` message structs from ipc-types' own source (compiled in, read as rustfmt
//! writes it).

use std::fmt::Write as _;
use std::mem::size_of;

use ipc_types::messages::{Frame, FrameHeader, Health, Message, Stage, Traced};
use ipc_types::names::{PREFIX, Topic, TopicId, TopicVisitor, health};

/// The sources the message structs are read from, in the order the page lists them.
const SOURCES: &[(&str, &str)] = &[
    (
        "ipc-types/src/messages.rs",
        include_str!("../../../ipc-types/src/messages.rs"),
    ),
    (
        "ipc-types/src/camera.rs",
        include_str!("../../../ipc-types/src/camera.rs"),
    ),
    (
        "ipc-types/src/geometry.rs",
        include_str!("../../../ipc-types/src/geometry.rs"),
    ),
];

const NAMES: &str = include_str!("../../../ipc-types/src/names.rs");

/// Drone placeholder in topic names.
const D: u32 = 7;

/// Every kind of topic, once (per-drone ones with drone [`D`]).
pub fn all_topics() -> Vec<TopicId> {
    // Exhaustive on purpose: a topic added to TopicId does not compile until it is listed.
    fn listed(t: TopicId) -> bool {
        match t {
            TopicId::Frame(_)
            | TopicId::Detections(_)
            | TopicId::Embeddings(_)
            | TopicId::Tracks(_)
            | TopicId::TrackEmbeddings(_)
            | TopicId::Targets(_)
            | TopicId::Command(_)
            | TopicId::Select(_)
            | TopicId::Pose(_)
            | TopicId::GlobalTracks
            | TopicId::SimTruth => true,
        }
    }
    let all = vec![
        TopicId::Frame(D),
        TopicId::Detections(D),
        TopicId::Embeddings(D),
        TopicId::Tracks(D),
        TopicId::TrackEmbeddings(D),
        TopicId::Targets(D),
        TopicId::Command(D),
        TopicId::Select(D),
        TopicId::Pose(D),
        TopicId::GlobalTracks,
        TopicId::SimTruth,
    ];
    all.into_iter().filter(|t| listed(*t)).collect()
}

/// What a topic carries: its payload type's name and size, and whether it is traced.
struct Payload {
    type_name: &'static str,
    size: usize,
    kind: &'static str,
}

fn short(name: &'static str) -> &'static str {
    name.rsplit("::").next().unwrap_or(name)
}

struct Learn;

impl TopicVisitor for Learn {
    type Output = Payload;
    fn frame(self, _: Topic<Frame>) -> Payload {
        Payload {
            type_name: short(std::any::type_name::<FrameHeader>()),
            size: size_of::<FrameHeader>(),
            kind: "frame: header + pixels",
        }
    }
    fn traced<T: Message + Traced>(self, _: Topic<T>) -> Payload {
        Payload {
            type_name: short(std::any::type_name::<T>()),
            size: size_of::<T>(),
            kind: "traced",
        }
    }
    fn plain<T: Message>(self, _: Topic<T>) -> Payload {
        Payload {
            type_name: short(std::any::type_name::<T>()),
            size: size_of::<T>(),
            kind: "plain",
        }
    }
}

/// A `#[repr(C)]` struct of ipc-types: its doc and fields (name, type, doc).
pub struct Struct {
    pub name: String,
    pub file: &'static str,
    pub doc: String,
    pub fields: Vec<(String, String, String)>,
}

/// The text of `///` lines, one paragraph.
fn doc_text(lines: &[&str]) -> String {
    crate::reference::cell(&lines.join("\n"))
}

/// Every public `#[repr(C)]` struct of `text`, read as rustfmt writes Rust: doc lines and
/// attributes right above `pub struct Name {`, one `pub field: Type,` a line.
fn structs_of(file: &'static str, text: &str) -> Vec<Struct> {
    let mut out = Vec::new();
    let mut doc: Vec<&str> = Vec::new();
    let mut repr_c = false;
    let mut lines = text.lines().map(str::trim);
    while let Some(line) = lines.next() {
        if let Some(d) = line.strip_prefix("///") {
            doc.push(d.strip_prefix(' ').unwrap_or(d));
            continue;
        }
        if line.starts_with("#[") {
            repr_c |= line == "#[repr(C)]";
            // An attribute rustfmt broke over lines ends with `)]`.
            let mut l = line;
            while !l.ends_with(']') {
                match lines.next() {
                    Some(next) => l = next,
                    None => break,
                }
            }
            continue;
        }
        let name = line
            .strip_prefix("pub struct ")
            .and_then(|r| r.strip_suffix(" {"));
        if let (Some(name), true) = (name, repr_c) {
            let mut fields = Vec::new();
            let mut fdoc: Vec<&str> = Vec::new();
            for l in lines.by_ref() {
                if l == "}" {
                    break;
                }
                if let Some(d) = l.strip_prefix("///") {
                    fdoc.push(d.strip_prefix(' ').unwrap_or(d));
                    continue;
                }
                if let Some((n, ty)) = l.strip_prefix("pub ").and_then(|f| f.split_once(": ")) {
                    let ty = ty.trim_end_matches(',').to_string();
                    fields.push((n.to_string(), ty, doc_text(&fdoc)));
                }
                if !l.starts_with("#[") {
                    fdoc.clear();
                }
            }
            out.push(Struct {
                name: name.to_string(),
                file,
                doc: doc_text(&doc),
                fields,
            });
        }
        doc.clear();
        repr_c = false;
    }
    out
}

/// Every public `#[repr(C)]` struct of the message sources.
pub fn structs() -> Vec<Struct> {
    SOURCES
        .iter()
        .flat_map(|(file, text)| structs_of(file, text))
        .collect()
}

/// The doc comment of each `pub const fn` of `names.rs`'s `topic` module, by name.
fn constructor_docs() -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut doc: Vec<&str> = Vec::new();
    let body = NAMES
        .split_once("pub mod topic {")
        .map(|(_, b)| b)
        .unwrap_or_default();
    for raw in body.lines() {
        // The module's own closing brace is the one at the start of its line.
        if raw == "}" {
            break;
        }
        let line = raw.trim();
        if let Some(d) = line.strip_prefix("///") {
            doc.push(d.strip_prefix(' ').unwrap_or(d));
            continue;
        }
        if let Some(name) = line
            .strip_prefix("pub const fn ")
            .and_then(|r| r.split_once('('))
            .map(|(n, _)| n)
        {
            out.push((name.to_string(), doc_text(&doc)));
        }
        doc.clear();
    }
    out
}

/// The `topic::` constructor of a topic (`frame`, `global_tracks`).
fn constructor(t: TopicId) -> &'static str {
    match t {
        TopicId::Frame(_) => "frame",
        TopicId::Detections(_) => "detections",
        TopicId::Embeddings(_) => "embeddings",
        TopicId::Tracks(_) => "tracks",
        TopicId::TrackEmbeddings(_) => "track_embeddings",
        TopicId::Targets(_) => "targets",
        TopicId::Command(_) => "command",
        TopicId::Select(_) => "select",
        TopicId::Pose(_) => "pose",
        TopicId::GlobalTracks => "global_tracks",
        TopicId::SimTruth => "sim_truth",
    }
}

fn pattern(t: TopicId) -> String {
    t.to_string().replace(&format!("/{D}/"), "/{d}/")
}

/// The whole page.
pub fn generate() -> String {
    let mut out = String::from(
        "<!-- Generated by `skyweave topics reference` (`cargo xtask docs`) from ipc-types; do \
         not edit: change the doc comments in ipc-types and generate again. -->\n\n\
         # Topics and message types\n\n\
         Every topic is an iceoryx2 publish-subscribe service of the same name, with an event \
         service of that name that wakes its subscribers. A topic carries one `#[repr(C)]` type \
         of fixed size, written in place in shared memory by its publisher (loaned, never \
         copied) and read in place by its subscribers; a `Topic<T>` in code carries its type, \
         so a sender or receiver of the wrong type does not compile. `{d}` is a drone id of the \
         deployment (0 to 15). Processes started with the same `SKYWEAVE_NAMESPACE` see only \
         each other's topics.\n\n\
         A *traced* message carries its frame's origin (drone, sequence number, capture time, \
         pose, camera) and the trace stamps of every stage it passed (below); a *plain* one \
         does not.\n\n",
    );
    let docs = constructor_docs();
    let _ = writeln!(out, "## Topics\n");
    let _ = writeln!(out, "| topic | message | bytes | kind | what |");
    let _ = writeln!(out, "| --- | --- | --- | --- | --- |");
    for t in all_topics() {
        let p = t.visit(Learn);
        let what = docs
            .iter()
            .find(|(n, _)| n == constructor(t))
            .map(|(_, d)| d.clone())
            .unwrap_or_default();
        let _ = writeln!(
            out,
            "| `{}` | [`{}`](#{}) | {} | {} | {what} |",
            pattern(t),
            p.type_name,
            p.type_name.to_lowercase(),
            p.size,
            p.kind
        );
    }
    let _ = writeln!(
        out,
        "| `{}` | [`Health`](#health) | {} | plain | Every unit's heartbeat and counters, each `health_interval_ms`. |\n",
        health("{unit}"),
        size_of::<Health>()
    );
    let _ = writeln!(
        out,
        "A frame sample is a `FrameHeader` followed by the pixels (`stride` x `height` bytes, \
         RGB8); the bytes above are the header's. Names start with `{PREFIX}/`.\n"
    );
    let _ = writeln!(out, "## Trace stages\n");
    let _ = writeln!(
        out,
        "`Trace.stamps_ns[i]` is the `CLOCK_MONOTONIC` time (ns) at which the message's frame \
         passed stage `i`, 0 when it did not; `skyweave profile` joins them by drone and \
         sequence number.\n"
    );
    let _ = writeln!(out, "| index | stage |");
    let _ = writeln!(out, "| --- | --- |");
    for s in Stage::ALL {
        let _ = writeln!(out, "| {} | `{}` |", s as usize, s.name());
    }
    let _ = writeln!(out, "\n## Message types\n");
    for s in structs() {
        let _ = writeln!(out, "### {}\n", s.name);
        let _ = writeln!(
            out,
            "`{}`{}\n",
            s.file,
            if s.doc.is_empty() {
                String::new()
            } else {
                format!(": {}", s.doc)
            }
        );
        if s.fields.is_empty() {
            continue;
        }
        let _ = writeln!(out, "| field | type | meaning |");
        let _ = writeln!(out, "| --- | --- | --- |");
        for (name, ty, doc) in &s.fields {
            let _ = writeln!(out, "| `{name}` | `{ty}` | {doc} |");
        }
        let _ = writeln!(out);
    }
    while out.ends_with("\n\n") {
        out.pop();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAGE: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/src/reference/topics.md"
    );

    #[test]
    fn the_committed_topics_page_is_the_generated_one() {
        let committed = std::fs::read_to_string(PAGE).unwrap_or_default();
        assert!(
            committed == generate(),
            "docs/src/reference/topics.md differs from what ipc-types generates: run \
             `cargo xtask docs` and commit the page"
        );
    }

    #[test]
    fn every_topic_is_listed_once_with_its_message_type_documented() {
        let page = generate();
        let types: Vec<String> = structs().into_iter().map(|s| s.name).collect();
        let topics = all_topics();
        for t in &topics {
            // The name on the page parses back to the same topic.
            let name = pattern(*t).replace("{d}", &D.to_string());
            assert_eq!(TopicId::parse(&name), Some(*t), "{name}");
            let p = t.visit(Learn);
            assert!(
                types.iter().any(|n| n == p.type_name),
                "{} is not documented",
                p.type_name
            );
            assert_eq!(page.matches(&format!("| `{}` |", pattern(*t))).count(), 1);
        }
        let undocumented: Vec<String> = structs()
            .into_iter()
            .filter(|s| s.doc.is_empty())
            .map(|s| s.name)
            .collect();
        assert!(
            undocumented.is_empty(),
            "message types without a doc comment: {undocumented:?}"
        );
        assert!(page.contains("| `skyweave/drone/{d}/frame` | [`FrameHeader`](#frameheader) |"));
        assert!(page.contains("### GlobalTracks"));
        assert_eq!(topics.len(), 11);
        // The reader sees what rustfmt writes: a broken attribute, docs, non-pub fields.
        let src = "/// A thing.\n#[derive(\n    Debug,\n)]\n#[repr(C)]\npub struct Thing {\n    /// Its id.\n    pub id: u32,\n    _pad: u32,\n    #[allow(x)]\n    pub list: [u64; N],\n}\n\n#[repr(C)]\nstruct Private {\n}\n";
        let got = structs_of("t.rs", src);
        assert_eq!(got.len(), 1);
        assert_eq!(
            (got[0].name.as_str(), got[0].doc.as_str()),
            ("Thing", "A thing.")
        );
        let f: Vec<(&str, &str, &str)> = got[0]
            .fields
            .iter()
            .map(|(a, b, c)| (a.as_str(), b.as_str(), c.as_str()))
            .collect();
        assert_eq!(f, [("id", "u32", "Its id."), ("list", "[u64; N]", "")]);
    }
}
