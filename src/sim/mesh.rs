//! Triangle-mesh files for collision and visual geometry: STL (binary and ASCII, read by
//! `stl_io`), Wavefront OBJ (read by `tobj`) and COLLADA (`.dae`, the visuals of most ROS
//! description packages; read by `mesh-loader`, with the document's unit and node transforms
//! applied).
//!
//! The physics twin gives a link with a mesh `<collision>` the convex hull of the mesh's
//! vertices (the usual treatment of robot link meshes: a dynamic body's collider must be convex to
//! collide robustly). Only the vertices are needed for that, so the readers return them: each
//! distinct vertex of the mesh's faces once.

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
    /// The mesh's vertices enclose no volume (fewer than four, or all in one plane): it has no
    /// convex hull to collide with or to draw.
    #[error("{path}: its {vertices} vertices span no volume")]
    NoVolume {
        /// The file.
        path: PathBuf,
        /// How many vertices it has.
        vertices: usize,
    },
}

fn format_err(path: &Path, message: impl Into<String>) -> MeshError {
    MeshError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// The vertices of a mesh file (STL, OBJ or COLLADA, by extension; STL binary or ASCII by
/// content), each scaled by `scale`.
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
        Some("dae") => dae(path, &bytes)?,
        other => {
            return Err(format_err(
                path,
                format!(
                    "unsupported mesh format {:?} (use .stl, .obj or .dae)",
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
    let mesh = stl_io::read_stl(&mut std::io::Cursor::new(b))
        .map_err(|e| format_err(path, format!("not an STL file (binary or ASCII): {e}")))?;
    Ok(mesh
        .vertices
        .iter()
        .map(|v| [v.0[0] as f64, v.0[1] as f64, v.0[2] as f64])
        .collect())
}

fn obj(path: &Path, b: &[u8]) -> Result<Vec<[f64; 3]>, MeshError> {
    let options = tobj::LoadOptions {
        single_index: true,
        ..Default::default()
    };
    // Materials do not matter for collision geometry: none is loaded.
    let (models, _) = tobj::load_obj_buf(&mut std::io::Cursor::new(b), &options, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| format_err(path, format!("not an OBJ file: {e}")))?;
    Ok(models
        .iter()
        .flat_map(|m| m.mesh.positions.chunks_exact(3))
        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
        .collect())
}

fn dae(path: &Path, b: &[u8]) -> Result<Vec<[f64; 3]>, MeshError> {
    let scene = mesh_loader::collada::from_slice(b)
        .map_err(|e| format_err(path, format!("not a COLLADA file: {e}")))?;
    Ok(scene
        .meshes
        .iter()
        .flat_map(|m| m.vertices.iter())
        .map(|v| [v[0] as f64, v[1] as f64, v[2] as f64])
        .collect())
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
        for (i, t) in tris.iter().enumerate() {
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
            objs.push_str(&format!("f {} {} {}\n", 3 * i + 1, 3 * i + 2, 3 * i + 3));
        }
        ascii.push_str("endsolid cube\n");
        let files = [
            ("c.stl", bin),
            ("a.stl", ascii.into_bytes()),
            ("o.obj", objs.into_bytes()),
        ];
        for (name, data) in files {
            let p = dir.path().join(name);
            std::fs::write(&p, data).unwrap();
            let v = vertices(&p, [2.0, 2.0, 2.0]).unwrap();
            // The cube's corners, each at ±1 after scaling (the STL reader gives each distinct
            // vertex once; the OBJ one each face corner).
            assert!(v.len() == 8 || v.len() == 36, "{name}: {}", v.len());
            assert!(
                v.iter().flatten().all(|x| (x.abs() - 1.0).abs() < 1e-6),
                "{name}"
            );
            let mut corners: Vec<[i8; 3]> = v
                .iter()
                .map(|p| [p[0] as i8, p[1] as i8, p[2] as i8])
                .collect();
            corners.sort();
            corners.dedup();
            assert_eq!(corners.len(), 8, "{name}");
        }
        let bad = dir.path().join("bad.stl");
        std::fs::write(&bad, b"hello").unwrap();
        let e = vertices(&bad, [1.0; 3]).unwrap_err().to_string();
        assert!(e.contains("bad.stl") && e.contains("not an STL"), "{e}");
        let e = vertices(&dir.path().join("m.dae"), [1.0; 3])
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.dae"), "{e}");
        let bad = dir.path().join("bad.dae");
        std::fs::write(&bad, b"<robot/>").unwrap();
        let e = vertices(&bad, [1.0; 3]).unwrap_err().to_string();
        assert!(e.contains("bad.dae") && e.contains("not a COLLADA"), "{e}");
    }

    /// A COLLADA cube (2 units a side) in a document of unit `meter` whose node has `matrix`
    /// (row-major, as COLLADA writes it).
    fn collada_cube(meter: f64, matrix: &str) -> String {
        let tris = cube_triangles();
        let floats: Vec<String> = tris
            .iter()
            .flatten()
            .flatten()
            .map(|c| (c * 2.0).to_string())
            .collect();
        let n = floats.len();
        let idx: Vec<String> = (0..n / 3).map(|i| i.to_string()).collect();
        format!(
            r##"<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit meter="{meter}"/><up_axis>Z_UP</up_axis></asset>
  <library_geometries>
    <geometry id="cube" name="cube"><mesh>
      <source id="cube-pos">
        <float_array id="cube-pos-array" count="{n}">{}</float_array>
        <technique_common><accessor source="#cube-pos-array" count="{}" stride="3">
          <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>
        </accessor></technique_common>
      </source>
      <vertices id="cube-vtx"><input semantic="POSITION" source="#cube-pos"/></vertices>
      <triangles count="{}"><input semantic="VERTEX" source="#cube-vtx" offset="0"/><p>{}</p></triangles>
    </mesh></geometry>
  </library_geometries>
  <library_visual_scenes>
    <visual_scene id="scene"><node id="n"><matrix>{matrix}</matrix><instance_geometry url="#cube"/></node></visual_scene>
  </library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>"##,
            floats.join(" "),
            n / 3,
            tris.len(),
            idx.join(" ")
        )
    }

    /// COLLADA: the document's unit scales the vertices, and a node's transform moves them.
    /// (mesh-loader 0.1.13 leaves a node's translation unscaled by a unit other than the metre,
    /// so the two are tested apart: a unit with a rotation, which commutes with it, and a
    /// translation in metres.)
    #[test]
    fn collada_with_its_unit_and_node_transform() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cube.dae");
        // Centimetres, turned 90° about z: (x, y) → (−y, x), every coordinate ±0.01 m.
        std::fs::write(&p, collada_cube(0.01, "0 -1 0 0 1 0 0 0 0 0 1 0 0 0 0 1")).unwrap();
        let v = vertices(&p, [1.0; 3]).unwrap();
        assert!(!v.is_empty());
        assert!(
            v.iter().flatten().all(|x| (x.abs() - 0.01).abs() < 1e-7),
            "{v:?}"
        );
        // Metres, moved 1 m along x: x = 1 ± 1, y and z ±1.
        std::fs::write(&p, collada_cube(1.0, "1 0 0 1 0 1 0 0 0 0 1 0 0 0 0 1")).unwrap();
        let v = vertices(&p, [1.0; 3]).unwrap();
        for q in &v {
            assert!(
                (q[0] - 1.0).abs() - 1.0 < 1e-6 && (q[0] - 1.0).abs() > 0.99,
                "{q:?}"
            );
            assert!(
                (q[1].abs() - 1.0).abs() < 1e-6 && (q[2].abs() - 1.0).abs() < 1e-6,
                "{q:?}"
            );
        }
    }
}
