//! The user guide (`docs/`, mdBook) and the README: every chapter is in the summary, every
//! internal link and picture resolves (and, where the book has been built, every link of the
//! built HTML lands on an element that exists), the blocks marked `sh,test` run as written (the
//! debug build's `teletwin` in place of `cargo run --release --`, `out/` in a temporary folder),
//! and every option that any command in a shell block names is one its `--help` lists.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The guide's chapters and the README, with their text.
fn documents() -> Vec<(PathBuf, String)> {
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs/src"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    docs.push(root().join("README.md"));
    docs.into_iter()
        .map(|p| {
            let text = std::fs::read_to_string(&p).unwrap();
            (p, text)
        })
        .collect()
}

/// The text outside fenced code blocks, and the fenced blocks with their info strings.
fn split_code(text: &str) -> (String, Vec<(String, String)>) {
    let mut prose = String::new();
    let mut blocks = Vec::new();
    let mut current: Option<(String, String)> = None;
    for line in text.lines() {
        if let Some(info) = line.trim_start().strip_prefix("```") {
            match current.take() {
                Some(block) => blocks.push(block),
                None => current = Some((info.trim().to_owned(), String::new())),
            }
            continue;
        }
        match &mut current {
            Some((_, body)) => {
                body.push_str(line);
                body.push('\n');
            }
            None => {
                prose.push_str(line);
                prose.push('\n');
            }
        }
    }
    (prose, blocks)
}

/// A heading's anchor as mdBook and GitHub make it: lower case, letters, digits, `-` and `_`
/// kept, spaces as `-`, the rest (backticks, punctuation) dropped.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .chars()
        .filter_map(|c| {
            if c.is_alphanumeric() || c == '-' || c == '_' {
                Some(c.to_lowercase().next().unwrap_or(c))
            } else if c == ' ' {
                Some('-')
            } else {
                None
            }
        })
        .collect()
}

fn anchors(prose: &str) -> BTreeSet<String> {
    prose
        .lines()
        .filter_map(|l| {
            let t = l.trim_start_matches('#');
            (l.starts_with('#') && t.starts_with(' ')).then(|| anchor(t))
        })
        .collect()
}

/// Markdown links and pictures: `](target)`.
fn links(prose: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = prose;
    while let Some(i) = rest.find("](") {
        let after = &rest[i + 2..];
        match after.find(')') {
            Some(end) => {
                out.push(after[..end].to_owned());
                rest = &after[end..];
            }
            None => break,
        }
    }
    out
}

#[test]
fn every_chapter_is_in_the_summary_and_every_internal_link_resolves() {
    let docs = documents();
    let summary = std::fs::read_to_string(root().join("docs/src/SUMMARY.md")).unwrap();
    let by_path: BTreeMap<PathBuf, BTreeSet<String>> = docs
        .iter()
        .map(|(p, t)| (p.canonicalize().unwrap(), anchors(&split_code(t).0)))
        .collect();
    let mut bad = Vec::new();
    for (path, _) in &docs {
        let name = path.file_name().unwrap().to_str().unwrap();
        if path.parent() == Some(&root().join("docs/src"))
            && name != "SUMMARY.md"
            && !summary.contains(&format!("]({name})"))
        {
            bad.push(format!("{name} is not in SUMMARY.md"));
        }
    }
    let mut checked = 0;
    for (path, text) in &docs {
        let (prose, _) = split_code(text);
        for link in links(&prose) {
            if link.starts_with("http://") || link.starts_with("https://") {
                continue;
            }
            checked += 1;
            let (file, frag) = link.split_once('#').unwrap_or((&link, ""));
            let target = if file.is_empty() {
                path.clone()
            } else {
                path.parent().unwrap().join(file)
            };
            let Ok(target) = target.canonicalize() else {
                bad.push(format!("{}: `{link}`: no such file", path.display()));
                continue;
            };
            if !frag.is_empty() {
                match by_path.get(&target) {
                    Some(ids) if ids.contains(frag) => {}
                    Some(_) => bad.push(format!("{}: `{link}`: no such heading", path.display())),
                    None => bad.push(format!(
                        "{}: `{link}`: an anchor into a file that is not a document",
                        path.display()
                    )),
                }
            }
        }
    }
    assert!(
        checked > 30,
        "only {checked} links found: is the parser right?"
    );
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn the_built_books_links_land_on_elements_that_exist() {
    let book = root().join("target/book");
    if !book.join("index.html").exists() {
        eprintln!(
            "the book is not built here (`mdbook build docs`): its HTML links are not checked"
        );
        return;
    }
    let mut pages = BTreeMap::new();
    for e in std::fs::read_dir(&book).unwrap().flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "html") {
            pages.insert(
                p.file_name().unwrap().to_str().unwrap().to_owned(),
                std::fs::read_to_string(&p).unwrap(),
            );
        }
    }
    let mut bad = Vec::new();
    let mut checked = 0;
    for (name, html) in &pages {
        if name == "print.html" || name == "404.html" {
            continue;
        }
        let mut rest = html.as_str();
        while let Some(i) = rest.find("href=\"") {
            let after = &rest[i + 6..];
            let end = after.find('"').unwrap_or(after.len());
            let href = &after[..end];
            rest = &after[end..];
            if href.contains("://")
                || href.starts_with("mailto:")
                || !href.contains(".html") && !href.starts_with('#')
            {
                continue;
            }
            let (file, frag) = href.split_once('#').unwrap_or((href, ""));
            let file = if file.is_empty() { name.as_str() } else { file };
            if file.contains('/') {
                continue;
            }
            checked += 1;
            match pages.get(file) {
                None => bad.push(format!("{name}: {href}: no such page")),
                Some(page) if !frag.is_empty() && !page.contains(&format!("id=\"{frag}\"")) => {
                    bad.push(format!("{name}: {href}: no such element"))
                }
                Some(_) => {}
            }
        }
    }
    assert!(checked > 30, "only {checked} links found");
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// A shell block's commands: continuation lines joined, comments and blank lines dropped.
fn commands(block: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut current = String::new();
    for line in block.lines() {
        let line = line.trim();
        if current.is_empty() && (line.is_empty() || line.starts_with('#')) {
            continue;
        }
        match line.strip_suffix('\\') {
            Some(part) => {
                current.push_str(part);
                current.push(' ');
            }
            None => {
                current.push_str(line);
                out.push(std::mem::take(&mut current));
            }
        }
    }
    out
}

/// The teletwin arguments of a command line, if it runs teletwin.
fn teletwin_args(command: &str) -> Option<Vec<String>> {
    let command = command.split(" | ").next().unwrap_or(command);
    let command = command.split(" # ").next().unwrap_or(command);
    let command = command.split(" > ").next().unwrap_or(command);
    let words: Vec<&str> = command.split_whitespace().collect();
    let start = words
        .windows(3)
        .position(|w| w == ["cargo", "run", "--release"])
        .map(|i| i + 3)
        .or_else(|| {
            words
                .windows(2)
                .position(|w| w == ["cargo", "run"])
                .map(|i| i + 2)
        })
        .map(|i| (i < words.len() && words[i] == "--").then_some(i + 1))
        .or_else(|| {
            words
                .iter()
                .position(|w| *w == "teletwin" || w.ends_with("/teletwin"))
                .map(|i| Some(i + 1))
        })??;
    Some(words[start..].iter().map(|w| (*w).to_owned()).collect())
}

#[test]
fn every_option_a_command_in_the_guide_names_is_in_its_help() {
    let bin = env!("CARGO_BIN_EXE_teletwin");
    let mut helps: BTreeMap<Vec<String>, String> = BTreeMap::new();
    let mut help = |path: &[String]| -> String {
        helps
            .entry(path.to_vec())
            .or_insert_with(|| {
                let o = Command::new(bin).args(path).arg("--help").output().unwrap();
                String::from_utf8_lossy(&o.stdout).into_owned()
            })
            .clone()
    };
    let top = help(&[]);
    let mut bad = Vec::new();
    let mut checked = 0;
    for (path, text) in documents() {
        for (info, block) in split_code(&text).1 {
            if !info.starts_with("sh") {
                continue;
            }
            for command in commands(&block) {
                let Some(args) = teletwin_args(&command) else {
                    continue;
                };
                let Some(first) = args.first() else { continue };
                if first.starts_with('-') || !top.contains(&format!("  {first} ")) {
                    if !first.starts_with('-') {
                        bad.push(format!(
                            "{}: `{command}`: no command `{first}`",
                            path.display()
                        ));
                    }
                    continue;
                }
                // The subcommand path: as deep as the help lists the next word as a command.
                let mut sub = vec![first.clone()];
                for w in &args[1..] {
                    let h = help(&sub);
                    if !w.starts_with('-')
                        && h.contains("Commands:")
                        && h.contains(&format!("  {w} "))
                    {
                        sub.push(w.clone());
                    } else {
                        break;
                    }
                }
                let h = help(&sub);
                for w in &args {
                    let flag = w.trim_start_matches('[').trim_start_matches('(');
                    let Some(name) = flag.strip_prefix("--") else {
                        continue;
                    };
                    let name: String = name
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '-')
                        .collect();
                    if name.is_empty() {
                        continue;
                    }
                    checked += 1;
                    if !h.contains(&format!("--{name}")) {
                        bad.push(format!(
                            "{}: `teletwin {}` has no option --{name} (in `{command}`)",
                            path.display(),
                            sub.join(" ")
                        ));
                    }
                }
            }
        }
    }
    assert!(
        checked > 100,
        "only {checked} options found: is the parser right?"
    );
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn the_guides_runnable_commands_run_as_written() {
    let bin = env!("CARGO_BIN_EXE_teletwin");
    let out = tempfile::tempdir().unwrap();
    let mut ran = 0;
    for (path, text) in documents() {
        for (info, block) in split_code(&text).1 {
            if info != "sh,test" {
                continue;
            }
            for command in commands(&block) {
                let line = command
                    .replace("cargo run --release --", bin)
                    .replace("cargo run --", bin)
                    .replace(" out/", &format!(" {}/", out.path().display()));
                let o = Command::new("bash")
                    .arg("-c")
                    .arg(&line)
                    .current_dir(root())
                    .output()
                    .unwrap();
                assert!(
                    o.status.success(),
                    "{}: `{command}` failed:\n{}{}",
                    path.display(),
                    String::from_utf8_lossy(&o.stdout),
                    String::from_utf8_lossy(&o.stderr)
                );
                ran += 1;
            }
        }
    }
    assert!(ran >= 5, "only {ran} runnable commands");
    assert!(Path::new(&out.path().join("first-study")).exists());
}
