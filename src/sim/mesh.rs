//! Triangle-mesh files for collision geometry: STL (binary and ASCII) and Wavefront OBJ.
//!
//! The physics twin gives a link with a mesh `<collision>` the convex hull of the mesh's
//! vertices (the usual treatment of robot link meshes: a dynamic body's collider must be convex to
//! collide robustly). Only the vertices are needed for that, so the readers return them.

use std::path::{Path, PathBuf};

/// Errors of mesh reading; each names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MeshError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a mesh teletwin can read.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

fn format_err(path: &Path, message: impl Into<String>) -> MeshError {
    MeshError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// The vertices of a mesh file (STL or OBJ, by extension; STL binary or ASCII by content), each
/// scaled by `scale`.
pub fn vertices(path: &Path, scale: [f64; 3]) -> Result<Vec<[f64; 3]>, MeshError> {
    let bytes = std::fs::read(path).map_err(|source| MeshError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let v = match ext.as_deref() {
        Some("stl") => stl(path, &bytes)?,
        Some("obj") => obj(path, &bytes)?,
        other => {
            return Err(format_err(
                path,
                format!(
                    "unsupported mesh format {:?} (use .stl or .obj)",
                    other.unwrap_or("")
                ),
            ))
        }
    };
    if v.len() < 4 {
        return Err(format_err(
            path,
            format!("{} vertices: a solid needs at least 4", v.len()),
        ));
    }
    if v.iter().flatten().any(|x| !x.is_finite()) {
        return Err(format_err(path, "non-finite vertex coordinates"));
    }
    Ok(v.into_iter()
        .map(|p| [p[0] * scale[0], p[1] * scale[1], p[2] * scale[2]])
        .collect())
}

fn stl(path: &Path, b: &[u8]) -> Result<Vec<[f64; 3]>, MeshError> {
    // Binary STL: 80-byte header, u32 triangle count, 50 bytes per triangle. An ASCII file starts
    // with "solid" and does not have that exact length.
    if b.len() >= 84 {
        let n = u32::from_le_bytes([b[80], b[81], b[82], b[83]]) as usize;
        if n.checked_mul(50).and_then(|x| x.checked_add(84)) == Some(b.len()) {
            let mut v = Vec::with_capacity(3 * n);
            for t in 0..n {
                let base = 84 + 50 * t + 12;
                for k in 0..3 {
                    let mut p = [0.0; 3];
                    for (c, pc) in p.iter_mut().enumerate() {
                        let o = base + 12 * k + 4 * c;
                        *pc = f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]) as f64;
                    }
                    v.push(p);
                }
            }
            return Ok(v);
        }
    }
    let text = std::str::from_utf8(b).map_err(|_| {
        format_err(
            path,
            "neither a binary STL (size does not match its triangle count) nor ASCII",
        )
    })?;
    if !text.trim_start().starts_with("solid") {
        return Err(format_err(
            path,
            "not an STL file (ASCII STL starts with `solid`)",
        ));
    }
    vertex_lines(path, text, "vertex")
}

fn obj(path: &Path, b: &[u8]) -> Result<Vec<[f64; 3]>, MeshError> {
    let text = std::str::from_utf8(b).map_err(|_| format_err(path, "an OBJ file must be text"))?;
    vertex_lines(path, text, "v")
}

/// The three coordinates following `keyword` on every line that starts with it (ASCII STL's
/// `vertex`, OBJ's `v`).
fn vertex_lines(path: &Path, text: &str, keyword: &str) -> Result<Vec<[f64; 3]>, MeshError> {
    let mut v = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let mut w = line.split_whitespace();
        if w.next() == Some(keyword) {
            let mut p = [0.0; 3];
            for c in &mut p {
                *c = w
                    .next()
                    .and_then(|s| s.parse().ok())
                    .ok_or_else(|| format_err(path, format!("line {}: malformed vertex", i + 1)))?;
            }
            v.push(p);
        }
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube_triangles() -> Vec<[[f32; 3]; 3]> {
        let c = |x: u8| if x == 1 { 0.5f32 } else { -0.5f32 };
        let mut tris = Vec::new();
        for axis in 0..3 {
            for side in 0..2u8 {
                let mut q = Vec::new();
                for (a, b) in [(0u8, 0u8), (1, 0), (1, 1), (0, 1)] {
                    let mut p = [0.0f32; 3];
                    p[axis] = c(side);
                    p[(axis + 1) % 3] = c(a);
                    p[(axis + 2) % 3] = c(b);
                    q.push(p);
                }
                tris.push([q[0], q[1], q[2]]);
                tris.push([q[0], q[2], q[3]]);
            }
        }
        tris
    }

    #[test]
    fn binary_and_ascii_stl_and_obj() {
        let dir = tempfile::tempdir().unwrap();
        let tris = cube_triangles();
        let mut bin = vec![0u8; 80];
        bin.extend_from_slice(&(tris.len() as u32).to_le_bytes());
        let mut ascii = String::from("solid cube\n");
        let mut objs = String::new();
        for t in &tris {
            bin.extend_from_slice(&[0u8; 12]);
            ascii.push_str("facet normal 0 0 0\nouter loop\n");
            for p in t {
                for c in p {
                    bin.extend_from_slice(&c.to_le_bytes());
                }
                ascii.push_str(&format!("vertex {} {} {}\n", p[0], p[1], p[2]));
                objs.push_str(&format!("v {} {} {}\n", p[0], p[1], p[2]));
            }
            bin.extend_from_slice(&[0u8; 2]);
            ascii.push_str("endloop\nendfacet\n");
        }
        let files = [
            ("c.stl", bin),
            ("a.stl", ascii.into_bytes()),
            ("o.obj", objs.into_bytes()),
        ];
        for (name, data) in files {
            let p = dir.path().join(name);
            std::fs::write(&p, data).unwrap();
            let v = vertices(&p, [2.0, 2.0, 2.0]).unwrap();
            assert_eq!(v.len(), 36, "{name}");
            assert!(
                v.iter().flatten().all(|x| (x.abs() - 1.0).abs() < 1e-6),
                "{name}"
            );
        }
        let bad = dir.path().join("bad.stl");
        std::fs::write(&bad, b"hello").unwrap();
        let e = vertices(&bad, [1.0; 3]).unwrap_err().to_string();
        assert!(e.contains("bad.stl") && e.contains("not an STL"), "{e}");
        let e = vertices(&dir.path().join("m.dae"), [1.0; 3])
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.dae"), "{e}");
    }
}
