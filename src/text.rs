//! Input quoted back in error messages, bounded: a malformed field or line is named by its first
//! [`EXCERPT_CHARS`] characters and its length, never echoed whole (a 20 MB line stays out of
//! the terminal and the logs).

/// The most characters of an input an error quotes.
pub const EXCERPT_CHARS: usize = 80;

/// `s` as an error quotes it: whole when short, else its first [`EXCERPT_CHARS`] characters and
/// how long it is.
pub fn excerpt(s: &str) -> String {
    match s.char_indices().nth(EXCERPT_CHARS) {
        None => s.to_string(),
        Some((cut, _)) => format!("{}… ({} bytes)", &s[..cut], s.len()),
    }
}

/// A parser's message, each of its lines bounded as [`excerpt`] bounds a field (parsers quote the
/// offending line back, whatever its length), and at most a few lines of it.
pub fn bounded(message: &str) -> String {
    const LINES: usize = 12;
    let mut out: Vec<String> = message.lines().take(LINES).map(excerpt).collect();
    let n = message.lines().count();
    if n > LINES {
        out.push(format!("… ({} more lines)", n - LINES));
    }
    out.join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_input_is_quoted_whole_and_long_input_cut_with_its_length() {
        assert_eq!(excerpt("abc"), "abc");
        let long = "é".repeat(5000);
        let e = excerpt(&long);
        assert_eq!(e.chars().take_while(|c| *c == 'é').count(), EXCERPT_CHARS);
        assert!(e.ends_with("… (10000 bytes)"), "{e}");
        let m = bounded(&format!(
            "TOML parse error at line 1\n{}\n^\n",
            "x".repeat(1 << 20)
        ));
        assert!(m.len() < 200, "{m}");
        assert!(m.starts_with("TOML parse error at line 1\n"));
        let many: String = (0..100).map(|i| format!("line {i}\n")).collect();
        assert!(bounded(&many).ends_with("… (88 more lines)"));
    }
}
