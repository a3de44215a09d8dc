//! The dependency rule of ARCHITECTURE.md, checked on the source itself: arrows point down only.
//!
//! Read from `src/` (the library; the binary's `main.rs` and `cli/` sit on top and may use
//! anything): every path a file names through `crate::`, `super::`, `self::` or a module it
//! declares, inside and outside `use`, resolved to the file that defines that module. Then:
//! - the leaves (filters, trace, sim, haptics, human, media, net, vr, stats, rng, text) import nothing
//!   of `session`, `trial`, `telemetry` or `bench`;
//! - `haptics/` (the devices) imports nothing of `sim` or `human`;
//! - `session/` imports nothing of `trial`, `telemetry` or `bench`;
//! - no files import each other in a loop. A folder's `mod.rs` declares its children and
//!   re-exports what they define: those edges are the folder's shape, not imports, and do not
//!   count; every other edge does.
//!
//! Test modules (from the first `#[cfg(test)]` of a file on) are left out: a test may reach up.
//! The checker is shown finding each kind of fault on a planted tree
//! (`tests/fixtures/architecture/`), so a checker that finds nothing cannot pass.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A module's path from the crate root: `sim/urdf.rs` is `["sim", "urdf"]`, `sim/mod.rs` is
/// `["sim"]`, `lib.rs` is `[]`.
type Module = Vec<String>;

const LEAVES: [&str; 12] = [
    "filters", "trace", "sim", "haptics", "human", "media", "net", "vr", "stats", "rng", "text",
    "ros2",
];
const ABOVE_THE_SESSION: [&str; 3] = ["trial", "telemetry", "bench"];

struct Tree {
    /// Every module and its file, relative to the source folder.
    files: BTreeMap<Module, String>,
    /// Which modules each module imports.
    edges: BTreeMap<Module, BTreeSet<Module>>,
}

/// The code of a Rust file without comments, string and character literals, and without its
/// test modules.
fn code_of(src: &str) -> String {
    let b = src.as_bytes();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'/' if b.get(i + 1) == Some(&b'*') => {
                let mut depth = 0;
                while i < b.len() {
                    if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
                        depth += 1;
                        i += 2;
                    } else if b[i] == b'*' && b.get(i + 1) == Some(&b'/') {
                        depth -= 1;
                        i += 2;
                        if depth == 0 {
                            break;
                        }
                    } else {
                        i += 1;
                    }
                }
                out.push(' ');
            }
            b'r' if matches!(b.get(i + 1), Some(b'"' | b'#'))
                && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_')) =>
            {
                // A raw string r"…" or r#"…"#.
                let mut j = i + 1;
                let mut hashes = 0;
                while b.get(j) == Some(&b'#') {
                    hashes += 1;
                    j += 1;
                }
                if b.get(j) != Some(&b'"') {
                    out.push('r');
                    i += 1;
                    continue;
                }
                j += 1;
                let close: Vec<u8> = std::iter::once(b'"')
                    .chain(std::iter::repeat_n(b'#', hashes))
                    .collect();
                while j < b.len() && !b[j..].starts_with(&close) {
                    j += 1;
                }
                i = j + close.len();
                out.push_str("\"\"");
            }
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
                i += 1;
                out.push_str("\"\"");
            }
            b'\'' => {
                // A character literal ('x', '\n', '\u{..}') or a lifetime ('a).
                let end = if b.get(i + 1) == Some(&b'\\') {
                    b[i + 2..]
                        .iter()
                        .position(|c| *c == b'\'')
                        .map(|p| i + 2 + p)
                } else {
                    let c_len = src[i + 1..].chars().next().map_or(1, char::len_utf8);
                    (b.get(i + 1 + c_len) == Some(&b'\'')).then_some(i + 1 + c_len)
                };
                match end {
                    Some(e) => {
                        out.push_str("' '");
                        i = e + 1;
                    }
                    None => {
                        out.push('\'');
                        i += 1;
                    }
                }
            }
            _ => {
                let c_len = src[i..].chars().next().map_or(1, char::len_utf8);
                out.push_str(&src[i..i + c_len]);
                i += c_len;
            }
        }
    }
    match out.find("#[cfg(test)]") {
        Some(k) => out[..k].to_string(),
        None => out,
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Ident(String),
    Path,
    Open,
    Close,
    Comma,
    Other,
}

fn tokens(code: &str) -> Vec<Token> {
    let mut out = Vec::new();
    let mut chars = code.char_indices().peekable();
    while let Some((i, c)) = chars.next() {
        if c.is_alphanumeric() || c == '_' {
            let mut end = i + c.len_utf8();
            while let Some(&(j, d)) = chars.peek() {
                if d.is_alphanumeric() || d == '_' {
                    end = j + d.len_utf8();
                    chars.next();
                } else {
                    break;
                }
            }
            out.push(Token::Ident(code[i..end].to_string()));
        } else if c == ':' && chars.peek().map(|p| p.1) == Some(':') {
            chars.next();
            out.push(Token::Path);
        } else if c == '{' {
            out.push(Token::Open);
        } else if c == '}' {
            out.push(Token::Close);
        } else if c == ',' {
            out.push(Token::Comma);
        } else if !c.is_whitespace() {
            out.push(Token::Other);
        }
    }
    out
}

/// Read the path that starts at `toks[*i]` (its first segment already in `prefix`), adding every
/// full path it names to `paths` (a `{…}` group names one per item).
fn read_path(toks: &[Token], i: &mut usize, prefix: Vec<String>, paths: &mut Vec<Vec<String>>) {
    let mut path = prefix;
    while *i + 1 < toks.len() && toks[*i] == Token::Path {
        match &toks[*i + 1] {
            Token::Ident(s) => {
                path.push(s.clone());
                *i += 2;
            }
            Token::Open => {
                *i += 2;
                paths.push(path.clone());
                // Items until the matching `}`.
                loop {
                    match toks.get(*i) {
                        Some(Token::Ident(s)) => {
                            let mut item = path.clone();
                            if s != "self" {
                                item.push(s.clone());
                            }
                            *i += 1;
                            read_path(toks, i, item, paths);
                        }
                        Some(Token::Close) => {
                            *i += 1;
                            return;
                        }
                        Some(Token::Open) => {
                            // A nested group without a prefix: `{a, {b, c}}` is not Rust; skip.
                            *i += 1;
                        }
                        Some(_) => *i += 1,
                        None => return,
                    }
                    // Skip `as name` and anything else up to the next item.
                    while let Some(t) = toks.get(*i) {
                        match t {
                            Token::Comma => {
                                *i += 1;
                                break;
                            }
                            Token::Close => break,
                            _ => *i += 1,
                        }
                    }
                }
            }
            _ => break,
        }
    }
    paths.push(path);
}

/// The module a file is, from its path relative to the source folder.
fn module_of(rel: &Path) -> Module {
    let mut parts: Vec<String> = rel
        .with_extension("")
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The import graph of the library under `src`.
fn tree(src: &Path) -> Tree {
    let mut paths = Vec::new();
    rust_files(src, &mut paths);
    let mut files = BTreeMap::new();
    let mut codes = Vec::new();
    for p in &paths {
        let rel = p.strip_prefix(src).unwrap();
        let rel_s = rel.to_string_lossy().replace('\\', "/");
        // The binary sits on top of everything.
        if rel_s == "main.rs" || rel_s.starts_with("cli/") || rel_s.starts_with("bin/") {
            continue;
        }
        files.insert(module_of(rel), rel_s.clone());
        let text = std::fs::read_to_string(p).unwrap();
        codes.push((module_of(rel), rel_s, code_of(&text)));
    }
    let mut edges = BTreeMap::new();
    for (module, rel, code) in codes {
        let toks = tokens(&code);
        let is_folder = rel.ends_with("mod.rs") || rel == "lib.rs";
        // Child modules declared here (`mod x;`).
        let children: BTreeSet<String> = toks
            .windows(3)
            .filter_map(|w| match w {
                [Token::Ident(m), Token::Ident(name), Token::Other] if m == "mod" => {
                    Some(name.clone())
                }
                _ => None,
            })
            .collect();
        let mut named = Vec::new();
        let mut i = 0;
        while i < toks.len() {
            let starts = i == 0 || toks[i - 1] != Token::Path;
            match &toks[i] {
                Token::Ident(head)
                    if starts
                        && (matches!(head.as_str(), "crate" | "super" | "self")
                            || children.contains(head))
                        && toks.get(i + 1) == Some(&Token::Path) =>
                {
                    i += 1;
                    read_path(&toks, &mut i, vec![head.clone()], &mut named);
                }
                _ => i += 1,
            }
        }
        let mut deps = BTreeSet::new();
        for path in named {
            let (mut base, mut rest) = match path.first().map(String::as_str) {
                Some("crate") => (Vec::new(), &path[1..]),
                Some("self") => (module.clone(), &path[1..]),
                _ => (module.clone(), path.as_slice()),
            };
            while rest.first().map(String::as_str) == Some("super") {
                base.pop();
                rest = &rest[1..];
            }
            base.extend(rest.iter().cloned());
            // The longest prefix that is a module of the tree.
            let target = (1..=base.len())
                .rev()
                .map(|k| base[..k].to_vec())
                .find(|m| files.contains_key(m));
            if let Some(t) = target {
                let own_child =
                    is_folder && t.len() == module.len() + 1 && t[..module.len()] == module[..];
                if t != module && !own_child {
                    deps.insert(t);
                }
            }
        }
        edges.insert(module, deps);
    }
    Tree { files, edges }
}

/// The groups of files that import each other in a loop (strongly connected components of more
/// than one file), each with the edges inside it.
fn cycles(t: &Tree) -> Vec<Vec<(String, String)>> {
    // Tarjan's algorithm, iterative over a small graph: recursion depth is the file count.
    struct State<'a> {
        t: &'a Tree,
        index: BTreeMap<&'a Module, usize>,
        low: BTreeMap<&'a Module, usize>,
        stack: Vec<&'a Module>,
        on: BTreeSet<&'a Module>,
        out: Vec<Vec<&'a Module>>,
    }
    fn visit<'a>(s: &mut State<'a>, v: &'a Module) {
        let n = s.index.len();
        s.index.insert(v, n);
        s.low.insert(v, n);
        s.stack.push(v);
        s.on.insert(v);
        for w in s.t.edges.get(v).into_iter().flatten() {
            if !s.index.contains_key(w) {
                visit(s, w);
                let lw = s.low[w];
                let lv = s.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if s.on.contains(w) {
                let iw = s.index[w];
                let lv = s.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if s.low[v] == s.index[v] {
            let mut c = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on.remove(w);
                c.push(w);
                if w == v {
                    break;
                }
            }
            if c.len() > 1 {
                s.out.push(c);
            }
        }
    }
    let mut s = State {
        t,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in t.edges.keys() {
        if !s.index.contains_key(v) {
            visit(&mut s, v);
        }
    }
    s.out
        .iter()
        .map(|c| {
            let mut inside = Vec::new();
            for a in c {
                for b in &t.edges[*a] {
                    if c.contains(&b) {
                        inside.push((t.files[*a].clone(), t.files[b].clone()));
                    }
                }
            }
            inside.sort();
            inside
        })
        .collect()
}

/// Every breach of the rule, one line each.
fn breaches(t: &Tree) -> Vec<String> {
    let mut out = Vec::new();
    let top = |m: &Module| m.first().cloned().unwrap_or_default();
    for (a, deps) in &t.edges {
        for b in deps {
            let (ta, tb) = (top(a), top(b));
            let why = if LEAVES.contains(&ta.as_str())
                && (tb == "session" || ABOVE_THE_SESSION.contains(&tb.as_str()))
            {
                Some("a leaf imports what sits above it")
            } else if ta == "haptics" && (tb == "sim" || tb == "human") {
                Some("the devices import the twin or the scripted person")
            } else if ta == "session" && ABOVE_THE_SESSION.contains(&tb.as_str()) {
                Some("the session imports what sits above it")
            } else {
                None
            };
            if let Some(why) = why {
                out.push(format!("{} imports {}: {why}", t.files[a], t.files[b]));
            }
        }
    }
    for c in cycles(t) {
        let edges: Vec<String> = c.iter().map(|(a, b)| format!("{a} -> {b}")).collect();
        out.push(format!("files import each other: {}", edges.join(", ")));
    }
    out
}

#[test]
fn the_library_keeps_its_dependency_rule() {
    let t = tree(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    // The reading found the crate's modules and the imports between them.
    for m in [
        "sim/urdf.rs",
        "session/station.rs",
        "human/operator.rs",
        "lib.rs",
    ] {
        assert!(t.files.values().any(|f| f == m), "{m} not read");
    }
    let edge = |a: &str, b: &str| {
        let (ma, mb) = (module_of(Path::new(a)), module_of(Path::new(b)));
        t.edges.get(&ma).is_some_and(|d| d.contains(&mb))
    };
    assert!(edge("session/station.rs", "human/operator.rs"));
    assert!(edge("human/task.rs", "sim/drive.rs"));
    assert!(edge("trial/mod.rs", "session/clock.rs"));
    let b = breaches(&t);
    assert!(
        b.is_empty(),
        "the dependency rule is broken:\n{}",
        b.join("\n")
    );
}

#[test]
fn the_checker_finds_each_kind_of_breach_on_a_planted_tree() {
    let t = tree(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/architecture/src"));
    let b = breaches(&t);
    let expected = [
        // `use crate::session::Site;` inside a group, in a leaf.
        "filters/mod.rs imports session/mod.rs: a leaf imports what sits above it",
        // A path in an expression, not in `use`.
        "haptics/mod.rs imports sim/mod.rs: the devices import the twin or the scripted person",
        "session/mod.rs imports trial.rs: the session imports what sits above it",
        // A loop through `super::` and `self::`-free relative paths.
        "files import each other: sim/a.rs -> sim/b.rs, sim/b.rs -> sim/c.rs, sim/c.rs -> sim/a.rs",
    ];
    assert_eq!(b, expected, "{b:#?}");
    // What is not an import: comments, strings, test modules, a folder's `mod.rs` naming its
    // children.
    let sim = module_of(Path::new("sim/mod.rs"));
    assert_eq!(
        t.edges[&sim],
        BTreeSet::new(),
        "sim/mod.rs re-exports its children and names others only in comments and strings"
    );
}

/// The places in `code` where a `Result` has `String` for its error type: `Result<T, String>`,
/// whatever `T` is (its own generics and tuples included).
fn string_errors(code: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("Result<") {
        let boundary = rest[..i]
            .chars()
            .next_back()
            .is_none_or(|c| !(c.is_alphanumeric() || c == '_'));
        let args = &rest[i + "Result<".len()..];
        let (mut depth, mut last, mut end) = (0i32, 0, args.len());
        for (k, c) in args.char_indices() {
            match c {
                '<' | '(' | '[' => depth += 1,
                '>' | ')' | ']' if depth == 0 => {
                    end = k;
                    break;
                }
                '>' | ')' | ']' => depth -= 1,
                ',' if depth == 0 => last = k + 1,
                _ => {}
            }
        }
        let error: String = args[last..end].split_whitespace().collect();
        if boundary && last > 0 && matches!(error.as_str(), "String" | "std::string::String") {
            found.push(args[..end].split_whitespace().collect::<Vec<_>>().join(" "));
        }
        rest = &args[end.min(args.len())..];
    }
    found
}

#[test]
fn errors_are_typed_not_strings() {
    // The checker finds what it looks for, and only that.
    let planted = "fn a() -> Result<(u32, Vec<u8>), String> {}\n\
                   fn b() -> io::Result<String> {}\n\
                   fn c() -> Result<String, Invalid> {}\n\
                   fn d() -> std::result::Result<Vec<String>,\n    std::string::String> {}";
    assert_eq!(
        string_errors(planted),
        vec!["(u32, Vec<u8>), String", "Vec<String>, std::string::String"]
    );
    let mut files = Vec::new();
    rust_files(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &mut files,
    );
    let mut found = Vec::new();
    for f in &files {
        let code = code_of(&std::fs::read_to_string(f).unwrap());
        for r in string_errors(&code) {
            found.push(format!("{}: Result<{r}>", f.display()));
        }
    }
    assert!(
        found.is_empty(),
        "errors as strings (use a typed error: text::Invalid, or the module's enum):\n{}",
        found.join("\n")
    );
}
