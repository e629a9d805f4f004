//! `cargo xtask docs [--check]`: the book in `docs/` (mdBook).
//!
//! 1. The generated pages, written by the `skyweave` CLI from the code:
//!    `docs/src/reference/configuration.md` (`skyweave config reference`) and
//!    `docs/src/reference/topics.md` (`skyweave topics reference`). With `--check` they are
//!    compared with the committed ones instead of written (CI: a page that differs fails).
//! 2. Every internal link of the book and of README.md: the page or file it names exists,
//!    and so does the heading its `#anchor` names (mdBook does not check them).
//! 3. `mdbook build docs` into `target/book/` (mdBook pinned in [`MDBOOK_VERSION`], built
//!    from crates.io by setup into the user's cache).

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Component, Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use pulldown_cmark::{Event, HeadingLevel, Parser, Tag, TagEnd};

use crate::{root, run_cmd, target_dir};

/// mdBook's version, installed by `cargo xtask setup`.
pub const MDBOOK_VERSION: &str = "0.5.4";

/// The generated pages: (path under the repository, `skyweave` arguments).
const GENERATED: &[(&str, &[&str])] = &[
    (
        "docs/src/reference/configuration.md",
        &["config", "reference"],
    ),
    ("docs/src/reference/topics.md", &["topics", "reference"]),
];

/// Where setup installs mdBook: `<cache>/mdbook-<version>/bin/mdbook`.
pub fn mdbook_root() -> PathBuf {
    crate::setup::cache_dir().join(format!("mdbook-{MDBOOK_VERSION}"))
}

pub fn mdbook_bin() -> PathBuf {
    mdbook_root().join("bin/mdbook")
}

/// Builds mdBook from crates.io (`cargo install --locked`, without its server and watcher)
/// unless that version is there.
pub fn install_mdbook() -> Result<()> {
    let bin = mdbook_bin();
    let have = Command::new(&bin)
        .arg("--version")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains(MDBOOK_VERSION));
    if have {
        return Ok(());
    }
    eprintln!(
        "xtask setup: building mdBook {MDBOOK_VERSION} from crates.io into {} (once)",
        mdbook_root().display()
    );
    let mut c = crate::cargo();
    c.args(["install", "mdbook", "--locked", "--quiet"])
        .args(["--version", MDBOOK_VERSION])
        .args(["--no-default-features", "--features", "search", "--root"])
        .arg(mdbook_root())
        // Its own build directory: the workspace's target/ is not for tools.
        .env("CARGO_TARGET_DIR", mdbook_root().join("build"));
    run_cmd(c).context("cannot build mdBook (check network access to crates.io)")?;
    let _ = fs::remove_dir_all(mdbook_root().join("build"));
    Ok(())
}

/// `cargo xtask docs`: generate (or with `check`, compare) the generated pages, check the
/// links, build the book.
pub fn docs(check: bool) -> Result<()> {
    // The `skyweave` binary of the build `cargo xtask test` makes, built the same way (the
    // same features: a `cargo run -p skyweave` would build a second variant of half the
    // workspace); a no-op after that build.
    let mut c = crate::cargo();
    c.args(["build", "--quiet", "--workspace", "--all-targets"]);
    run_cmd(c)?;
    let skyweave = target_dir().join("debug").join("skyweave");
    let mut stale = Vec::new();
    for (page, args) in GENERATED {
        let mut c = crate::command(&skyweave);
        c.args(*args);
        let what = crate::describe(&c);
        let out = c.output().with_context(|| format!("cannot run {what}"))?;
        if !out.status.success() {
            bail!(
                "{what} failed: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        let path = root().join(page);
        let committed = fs::read(&path).unwrap_or_default();
        if committed != out.stdout {
            if check {
                stale.push(*page);
            } else {
                fs::write(&path, &out.stdout)
                    .with_context(|| format!("cannot write {}", path.display()))?;
                eprintln!("xtask docs: wrote {page}");
            }
        }
    }
    if !stale.is_empty() {
        bail!(
            "{} differ{} from what the code generates: run `cargo xtask docs` and commit",
            stale.join(" and "),
            if stale.len() == 1 { "s" } else { "" }
        );
    }
    let problems = check_links(&root())?;
    if !problems.is_empty() {
        for p in &problems {
            eprintln!("xtask docs: {p}");
        }
        bail!("{} broken internal link(s)", problems.len());
    }
    install_mdbook()?;
    let out_dir = target_dir().join("book");
    let mut c = Command::new(mdbook_bin());
    c.current_dir(root())
        .args(["build", "docs", "--dest-dir"])
        .arg(&out_dir);
    run_cmd(c)?;
    eprintln!(
        "xtask docs: the book is in {}",
        out_dir.join("index.html").display()
    );
    Ok(())
}

/// What one Markdown file holds: the anchors of its headings and its links.
#[derive(Debug, Default)]
struct Page {
    anchors: BTreeSet<String>,
    links: Vec<String>,
}

/// mdBook's id of a heading: its text lower-cased, spaces to `-`, other punctuation dropped;
/// a repeated one gets `-1`, `-2`, ...
fn anchor(text: &str) -> String {
    text.trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            c if c.is_whitespace() => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

fn read_page(text: &str) -> Page {
    let mut page = Page::default();
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut heading: Option<String> = None;
    // What mdBook's renderer enables (no wiki links: `[[drone]]` is text there).
    let options = pulldown_cmark::Options::ENABLE_TABLES
        | pulldown_cmark::Options::ENABLE_FOOTNOTES
        | pulldown_cmark::Options::ENABLE_STRIKETHROUGH
        | pulldown_cmark::Options::ENABLE_TASKLISTS
        | pulldown_cmark::Options::ENABLE_HEADING_ATTRIBUTES;
    for ev in Parser::new_ext(text, options) {
        match ev {
            Event::Start(Tag::Heading { level, .. }) if level <= HeadingLevel::H6 => {
                heading = Some(String::new());
            }
            Event::Text(t) | Event::Code(t) => {
                if let Some(h) = heading.as_mut() {
                    h.push_str(&t);
                }
            }
            Event::End(TagEnd::Heading(_)) => {
                if let Some(h) = heading.take() {
                    let a = anchor(&h);
                    let n = seen.entry(a.clone()).or_insert(0);
                    let id = if *n == 0 {
                        a.clone()
                    } else {
                        format!("{a}-{n}")
                    };
                    *n += 1;
                    page.anchors.insert(id);
                }
            }
            Event::Start(Tag::Link { dest_url, .. })
            | Event::Start(Tag::Image { dest_url, .. }) => {
                page.links.push(dest_url.to_string());
            }
            _ => {}
        }
    }
    page
}

/// `base/rel` with `.` and `..` folded, without touching the file system.
fn join(base: &Path, rel: &str) -> PathBuf {
    let mut out = PathBuf::new();
    for c in base.join(rel).components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            c => out.push(c),
        }
    }
    out
}

/// Every broken internal link of `docs/src/**/*.md` and `README.md` under `repo`: a page or
/// file that does not exist, an anchor that no heading of its page makes, a book page that
/// links out of the book (mdBook would not copy the file), or a page missing from SUMMARY.md.
pub fn check_links(repo: &Path) -> Result<Vec<String>> {
    let src = repo.join("docs/src");
    let mut files = vec![repo.join("README.md")];
    let mut stack = vec![src.clone()];
    while let Some(dir) = stack.pop() {
        for e in fs::read_dir(&dir).with_context(|| format!("cannot read {}", dir.display()))? {
            let p = e?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "md") {
                files.push(p);
            }
        }
    }
    files.sort();
    let mut pages = BTreeMap::new();
    for f in &files {
        let text = fs::read_to_string(f).with_context(|| format!("cannot read {}", f.display()))?;
        pages.insert(f.clone(), read_page(&text));
    }
    let mut problems = Vec::new();
    let rel = |p: &Path| p.strip_prefix(repo).unwrap_or(p).display().to_string();
    for (file, page) in &pages {
        let in_book = file.starts_with(&src);
        let dir = file.parent().unwrap_or(repo);
        for link in &page.links {
            if link.contains("://") || link.starts_with("mailto:") {
                continue;
            }
            let (path, frag) = match link.split_once('#') {
                Some((p, f)) => (p, Some(f)),
                None => (link.as_str(), None),
            };
            let target = if path.is_empty() {
                file.clone()
            } else {
                join(dir, path)
            };
            if in_book && !target.starts_with(&src) {
                problems.push(format!(
                    "{}: link {link:?} leaves the book (name repository files as `code`)",
                    rel(file)
                ));
                continue;
            }
            if !target.exists() {
                problems.push(format!("{}: link {link:?}: no such file", rel(file)));
                continue;
            }
            if let Some(frag) = frag {
                match pages.get(&target) {
                    Some(p) if p.anchors.contains(frag) => {}
                    Some(_) => problems.push(format!(
                        "{}: link {link:?}: {} has no heading with anchor #{frag}",
                        rel(file),
                        rel(&target)
                    )),
                    None => {}
                }
            }
        }
    }
    // Every page is reachable from SUMMARY.md (mdBook builds only those).
    let summary = src.join("SUMMARY.md");
    match pages.get(&summary) {
        Some(s) => {
            let listed: BTreeSet<PathBuf> = s.links.iter().map(|l| join(&src, l)).collect();
            for f in pages.keys() {
                if f.starts_with(&src) && *f != summary && !listed.contains(f) {
                    problems.push(format!("{}: not in docs/src/SUMMARY.md", rel(f)));
                }
            }
        }
        None => problems.push("docs/src/SUMMARY.md is missing".into()),
    }
    Ok(problems)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchors_are_mdbooks() {
        assert_eq!(
            anchor("Global tracker against the paper"),
            "global-tracker-against-the-paper"
        );
        assert_eq!(anchor("[sim.dynamics]"), "simdynamics");
        assert_eq!(
            anchor("Between sites (`skyweave-gateway`)"),
            "between-sites-skyweave-gateway"
        );
        let p = read_page("# A b\n\n## A b\n\n### `x_y` z\n\n[l](other.md#a-b) ![i](p.png)\n");
        assert_eq!(
            p.anchors.iter().map(String::as_str).collect::<Vec<_>>(),
            ["a-b", "a-b-1", "x_y-z"]
        );
        assert_eq!(p.links, ["other.md#a-b", "p.png"]);
    }

    #[test]
    fn broken_links_are_found_and_good_ones_pass() {
        let dir = std::env::temp_dir().join(format!("xtask-links-{}", std::process::id()));
        let src = dir.join("docs/src");
        fs::create_dir_all(src.join("guides")).unwrap();
        let w = |p: &str, t: &str| fs::write(dir.join(p), t).unwrap();
        w(
            "README.md",
            "[book](docs/src/intro.md#hello) [gone](docs/src/nope.md)\n",
        );
        w(
            "docs/src/SUMMARY.md",
            "- [Intro](intro.md)\n- [Guide](guides/g.md)\n",
        );
        w(
            "docs/src/intro.md",
            "# Hello\n\n[g](guides/g.md#step-one) [bad](guides/g.md#step-two)\n",
        );
        w(
            "docs/src/guides/g.md",
            "# G\n\n## Step one\n\n[up](../intro.md) [out](../../../configs/x.toml) [web](https://example.org)\n",
        );
        w("docs/src/orphan.md", "# Orphan\n");
        let mut got = check_links(&dir).unwrap();
        got.sort();
        let _ = fs::remove_dir_all(&dir);
        assert_eq!(got.len(), 4, "{got:#?}");
        assert!(
            got[0].starts_with("README.md: link \"docs/src/nope.md\": no such file"),
            "{got:#?}"
        );
        assert!(got.iter().any(|g| g.contains("#step-two")), "{got:#?}");
        assert!(
            got.iter().any(|g| g.contains("leaves the book")),
            "{got:#?}"
        );
        assert!(
            got.iter()
                .any(|g| g.contains("orphan.md: not in docs/src/SUMMARY.md")),
            "{got:#?}"
        );
    }

    #[test]
    fn the_books_links_hold() {
        let problems = check_links(&root()).unwrap();
        assert!(problems.is_empty(), "{problems:#?}");
    }
}

#[cfg(test)]
mod floors {
    //! The dependency rules of the book's architecture page, read from every Cargo.toml.

    use std::collections::BTreeMap;

    /// Each workspace crate's name and the workspace crates its `[dependencies]` name.
    fn workspace() -> BTreeMap<String, Vec<String>> {
        let manifests = crate::workspace_manifests().unwrap();
        let names: Vec<String> = manifests.iter().map(|(n, _)| n.clone()).collect();
        let mut crates = BTreeMap::new();
        for (name, t) in manifests {
            let deps = t
                .get("dependencies")
                .and_then(toml::Value::as_table)
                .map(|d| d.keys().filter(|k| names.contains(k)).cloned().collect())
                .unwrap_or_default();
            crates.insert(name, deps);
        }
        crates
    }

    #[test]
    fn the_workspace_keeps_its_floors() {
        let ws = workspace();
        assert!(ws.len() >= 15, "{ws:?}");
        let deps = |c: &str| ws.get(c).unwrap_or_else(|| panic!("no crate {c}")).clone();
        // The contract depends on nothing of ours; the shell only on the contract.
        assert!(deps("ipc-types").is_empty(), "{:?}", deps("ipc-types"));
        assert_eq!(deps("runtime"), ["ipc-types"]);
        // Libraries without IPC know no runtime and no service.
        let services = [
            "ingest",
            "detector",
            "tracker",
            "localizer",
            "guidance",
            "global-tracker",
            "mavlink-bridge",
            "skyweave-console",
            "gateway",
        ];
        for lib in ["algorithms", "sim", "embedder"] {
            for d in deps(lib) {
                assert!(
                    d != "runtime" && !services.contains(&d.as_str()),
                    "{lib} -> {d}"
                );
            }
        }
        // No service builds on the tracker, the detector, ingest or guidance.
        for s in services {
            for d in deps(s) {
                assert!(
                    !["tracker", "detector", "ingest", "guidance"].contains(&d.as_str()),
                    "service {s} depends on service {d}"
                );
            }
        }
        // Nothing but the tests' harness depends on the tools.
        for (c, ds) in &ws {
            for d in ds {
                assert!(
                    !["skyweave", "skyweave-eval", "xtask"].contains(&d.as_str()),
                    "{c} -> {d}"
                );
            }
        }
    }
}
