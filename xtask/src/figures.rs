//! `cargo xtask figures [ID...] [--list]`: makes the book's figures again.
//!
//! Every measured figure of the performance and accuracy pages names the command that makes
//! it in `docs/figures/*.toml` (`[[figure]]`: id, page, heading, what, command, minutes).
//! This runs those commands with bash from the repository root, one after another, each one's
//! output kept in `target/figures/ID.log`, and prints which ran and how long each took. The
//! figures are then read from the logs (and the files the commands write under
//! `target/figures/`) and put in the page by hand: a figure is only as good as the run it
//! comes from, with its machine and load, which the page says.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Instant;

use anyhow::{Context, Result, bail};

use crate::{root, target_dir};

#[derive(Debug, Clone)]
pub struct Figure {
    pub id: String,
    /// The page (under docs/src/) that holds the figure.
    pub page: String,
    /// The heading of that page under which it is.
    pub heading: String,
    pub what: String,
    pub command: String,
    /// About how long it runs on the 2-core machine.
    pub minutes: f64,
}

const KEYS: &[&str] = &["id", "page", "heading", "what", "command", "minutes"];

/// One `[[figure]]` table: every key there, of its type, and no other.
fn figure(t: &toml::Table) -> Result<Figure, String> {
    if let Some(k) = t.keys().find(|k| !KEYS.contains(&k.as_str())) {
        return Err(format!("unknown key {k:?} (keys: {})", KEYS.join(", ")));
    }
    let text = |k: &str| {
        t.get(k)
            .and_then(toml::Value::as_str)
            .map(String::from)
            .ok_or_else(|| format!("{k} must be a string"))
    };
    let minutes = match t.get("minutes") {
        Some(toml::Value::Integer(i)) => *i as f64,
        Some(toml::Value::Float(f)) => *f,
        _ => return Err("minutes must be a number".into()),
    };
    Ok(Figure {
        id: text("id")?,
        page: text("page")?,
        heading: text("heading")?,
        what: text("what")?,
        command: text("command")?,
        minutes,
    })
}

/// Every figure of `dir/*.toml`, in file then declaration order; a bad file or entry is an
/// error naming it.
pub fn load(dir: &Path) -> Result<Vec<Figure>> {
    let mut files: Vec<PathBuf> = fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    let mut all: Vec<Figure> = Vec::new();
    for f in files {
        let text =
            fs::read_to_string(&f).with_context(|| format!("cannot read {}", f.display()))?;
        let doc: toml::Table = text.parse().with_context(|| format!("{}", f.display()))?;
        if let Some(k) = doc.keys().find(|k| *k != "figure") {
            bail!("{}: unknown table {k:?} (only [[figure]])", f.display());
        }
        let tables = doc.get("figure").and_then(toml::Value::as_array);
        for (i, t) in tables.into_iter().flatten().enumerate() {
            let fig = t
                .as_table()
                .ok_or_else(|| "not a table".to_string())
                .and_then(figure)
                .map_err(|e| anyhow::anyhow!("{}: figure[{i}]: {e}", f.display()))?;
            let ok_id = !fig.id.is_empty()
                && fig
                    .id
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-');
            if !ok_id {
                bail!("{}: figure id {:?} is not [a-z0-9-]+", f.display(), fig.id);
            }
            if all.iter().any(|o| o.id == fig.id) {
                bail!("{}: figure id {:?} is used twice", f.display(), fig.id);
            }
            if fig.command.trim().is_empty() {
                bail!("{}: figure {:?} has no command", f.display(), fig.id);
            }
            all.push(fig);
        }
    }
    Ok(all)
}

pub fn figures(ids: &[String], list: bool) -> Result<()> {
    let figs = load(&root().join("docs/figures"))?;
    for id in ids {
        if !figs.iter().any(|f| &f.id == id) {
            bail!("no figure {id:?} in docs/figures/*.toml (`cargo xtask figures --list`)");
        }
    }
    let chosen: Vec<&Figure> = figs
        .iter()
        .filter(|f| ids.is_empty() || ids.contains(&f.id))
        .collect();
    if list {
        for f in &chosen {
            println!(
                "{:<28} {:>5.0} min  {} ({})\n{:<28}            {}",
                f.id, f.minutes, f.page, f.heading, "", f.command
            );
        }
        return Ok(());
    }
    crate::setup::setup()?;
    let out = target_dir().join("figures");
    fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let total: f64 = chosen.iter().map(|f| f.minutes).sum();
    eprintln!(
        "xtask figures: {} command(s), about {total:.0} minutes; logs in {}",
        chosen.len(),
        out.display()
    );
    let mut results = Vec::new();
    for (i, f) in chosen.iter().enumerate() {
        eprintln!(
            "\nxtask figures [{}/{}] {} ({}): {}",
            i + 1,
            chosen.len(),
            f.id,
            f.what,
            f.command
        );
        let log = out.join(format!("{}.log", f.id));
        let file =
            fs::File::create(&log).with_context(|| format!("cannot write {}", log.display()))?;
        let err = file.try_clone()?;
        let t = Instant::now();
        let status = crate::command("bash")
            .args(["-c", &f.command])
            .stdin(Stdio::null())
            .stdout(file)
            .stderr(err)
            .status();
        let took = t.elapsed().as_secs_f64();
        let ok = status.as_ref().is_ok_and(|s| s.success());
        eprintln!(
            "xtask figures: {} {} in {:.0} s ({})",
            f.id,
            if ok { "done" } else { "FAILED" },
            took,
            log.display()
        );
        results.push((f.id.clone(), ok, took, status.map(|s| s.to_string())));
    }
    println!("\nfigure                        result   took");
    for (id, ok, took, status) in &results {
        let r = if *ok {
            "ok".to_string()
        } else {
            format!("{:?}", status.as_ref().map_err(|e| e.to_string()))
        };
        println!("{id:<29} {r:<8} {took:>5.0} s");
    }
    if results.iter().any(|r| !r.1) {
        bail!(
            "some figure commands failed: their logs are in {}",
            out.display()
        );
    }
    Ok(())
}

/// The program a figure's command starts (its first word that is not `VAR=value`).
#[cfg(test)]
fn program_of(command: &str) -> Option<String> {
    command
        .split_whitespace()
        .find(|w| !w.contains('=') || w.starts_with("--"))
        .map(String::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every figure names a page of the book and a heading of that page, and a program that
    /// exists (cargo, bash, python3 or a file of the repository).
    #[test]
    fn every_figure_points_at_its_page_heading_and_a_real_program() {
        let figs = load(&root().join("docs/figures")).unwrap();
        assert!(figs.len() >= 10, "{} figures", figs.len());
        for f in &figs {
            let page = root().join("docs/src").join(&f.page);
            let text = fs::read_to_string(&page)
                .unwrap_or_else(|e| panic!("{}: {}: {e}", f.id, page.display()));
            let heading = text
                .lines()
                .filter(|l| l.starts_with('#'))
                .any(|l| l.trim_start_matches('#').trim() == f.heading);
            assert!(
                heading,
                "{}: {} has no heading {:?}",
                f.id, f.page, f.heading
            );
            let prog = program_of(&f.command).unwrap_or_default();
            let known = [
                "cargo", "bash", "python3", "sudo", "env", "sed", "cd", "mkdir", "time",
            ];
            let exists = known.contains(&prog.as_str())
                || root().join(&prog).exists()
                || prog.starts_with("target/");
            assert!(exists, "{}: program {prog:?} of {:?}", f.id, f.command);
            assert!(f.minutes > 0.0 && f.minutes < 300.0, "{}", f.id);
        }
    }

    #[test]
    fn a_bad_figures_file_is_refused_naming_it() {
        let dir = std::env::temp_dir().join(format!("xtask-figs-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let entry = |id: &str| {
            format!(
                "[[figure]]\nid = \"{id}\"\npage = \"p.md\"\nheading = \"H\"\nwhat = \"w\"\n\
                 command = \"true\"\nminutes = 1\n"
            )
        };
        fs::write(dir.join("a.toml"), entry("one") + &entry("one")).unwrap();
        let e = load(&dir).unwrap_err().to_string();
        assert!(e.contains("a.toml") && e.contains("used twice"), "{e}");
        fs::write(dir.join("a.toml"), entry("Bad Id")).unwrap();
        assert!(
            load(&dir)
                .unwrap_err()
                .to_string()
                .contains("not [a-z0-9-]+")
        );
        fs::write(dir.join("a.toml"), entry("ok") + "colour = 1\n").unwrap();
        assert!(format!("{:#}", load(&dir).unwrap_err()).contains("a.toml"));
        fs::write(dir.join("a.toml"), entry("ok")).unwrap();
        assert_eq!(load(&dir).unwrap().len(), 1);
        let _ = fs::remove_dir_all(&dir);
    }
}
