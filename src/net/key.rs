//! The pre-shared session key: 32 bytes, kept as 64 hex digits in a file that the remote site
//! creates (readable by its owner only) and the operator is given.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// The session key file is missing, unreadable or malformed.
#[derive(Debug, thiserror::Error)]
#[error("session key {path}: {problem}")]
pub struct KeyError {
    /// The key file.
    pub path: PathBuf,
    /// Why.
    pub problem: KeyProblem,
}

/// What is wrong with a session key file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KeyProblem {
    /// No random bytes for a new key.
    #[error("no randomness for a new key: {0}")]
    NoRandomness(std::io::Error),
    /// A new key could not be written.
    #[error("writing a new key: {0}")]
    Write(std::io::Error),
    /// The file could not be read.
    #[error("{0} (the remote site creates it; give the operator the same file)")]
    Read(std::io::Error),
    /// The file does not hold a key.
    #[error("the key must be 64 hex digits")]
    Malformed,
}

/// Read the 32-byte session key (64 hex digits) from `path`; with `create`, make a fresh random
/// one there first if the file does not exist (readable by its owner only).
pub fn session_key(path: &Path, create: bool) -> Result<[u8; 32], KeyError> {
    let err = |problem: KeyProblem| KeyError {
        path: path.to_path_buf(),
        problem,
    };
    if create && !path.exists() {
        let mut k = [0u8; 32];
        random_bytes(&mut k).map_err(|e| err(KeyProblem::NoRandomness(e)))?;
        let hex: String = k.iter().map(|b| format!("{b:02x}")).collect();
        let mut opts = std::fs::OpenOptions::new();
        opts.write(true).create_new(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        let mut f = opts.open(path).map_err(|e| err(KeyProblem::Write(e)))?;
        writeln!(f, "{hex}").map_err(|e| err(KeyProblem::Write(e)))?;
    }
    let text = std::fs::read_to_string(path).map_err(|e| err(KeyProblem::Read(e)))?;
    let hex = text.trim();
    if hex.len() != 64 || !hex.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err(err(KeyProblem::Malformed));
    }
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
            .map_err(|_| err(KeyProblem::Malformed))?;
    }
    Ok(k)
}

/// Fill `buf` from the operating system's random source.
pub fn random_bytes(buf: &mut [u8]) -> std::io::Result<()> {
    std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(buf))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_created_key_reads_back_and_a_bad_one_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("k");
        let k = session_key(&p, true).unwrap();
        assert_eq!(session_key(&p, false).unwrap(), k);
        std::fs::write(&p, "abc").unwrap();
        let e = session_key(&p, false).unwrap_err();
        assert!(e.to_string().contains("64 hex digits"), "{e}");
        assert!(session_key(&dir.path().join("none"), false).is_err());
    }
}
