//! Mesh files: PLY (read ascii, binary little and big endian, through the
//! `ply-rs` crate; write binary little endian) and Wavefront OBJ (read
//! through `tobj`, triangulated; write). A point cloud (no faces) reads as a
//! mesh without triangles.
//!
//! ```
//! use gaitrig_mesh::{io, Mesh};
//! use nalgebra::Point3;
//! let m = Mesh::new(vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)], vec![[0, 1, 2]]).unwrap();
//! let dir = std::env::temp_dir().join(format!("gaitrig-io-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let p = dir.join("t.ply");
//! io::write_ply(&p, &m).unwrap();
//! assert_eq!(io::read_mesh(&p).unwrap(), m);
//! ```

use super::Mesh;
use nalgebra::Point3;
use ply_rs::ply::{DefaultElement, Property};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Errors of mesh reading and writing.
#[derive(Debug, thiserror::Error)]
pub enum MeshIoError {
    /// The file could not be opened, read or written.
    #[error("cannot access mesh file: {source}: {}", path.display())]
    Io {
        /// Underlying error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// The PLY parser refused the file (its header or its data).
    #[error("malformed PLY: {source}: {}", path.display())]
    Ply {
        /// The parser's error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// The OBJ parser refused the file.
    #[error("malformed OBJ: {source}: {}", path.display())]
    Obj {
        /// The parser's error.
        source: tobj::LoadError,
        /// The file.
        path: PathBuf,
    },
    /// The file parses but is not a mesh.
    #[error("malformed {format} ({what}): {}", path.display())]
    Malformed {
        /// `"PLY"` or `"OBJ"`.
        format: &'static str,
        /// What is wrong, with the element / line where known.
        what: String,
        /// The file.
        path: PathBuf,
    },
    /// Unknown extension.
    #[error("unknown mesh format (expected .ply or .obj): {}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
    },
}

fn num(p: &Property) -> Option<f64> {
    Some(match p {
        Property::Char(v) => *v as f64,
        Property::UChar(v) => *v as f64,
        Property::Short(v) => *v as f64,
        Property::UShort(v) => *v as f64,
        Property::Int(v) => *v as f64,
        Property::UInt(v) => *v as f64,
        Property::Float(v) => *v as f64,
        Property::Double(v) => *v,
        _ => return None,
    })
}

fn list(p: &Property) -> Option<Vec<i64>> {
    Some(match p {
        Property::ListChar(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListUChar(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListShort(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListUShort(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListInt(v) => v.iter().map(|&x| x as i64).collect(),
        Property::ListUInt(v) => v.iter().map(|&x| x as i64).collect(),
        _ => return None,
    })
}

fn read_file(path: &Path) -> Result<Vec<u8>, MeshIoError> {
    std::fs::read(path).map_err(|source| MeshIoError::Io { source, path: path.to_path_buf() })
}

/// Reads a PLY file.
pub fn read_ply(path: &Path) -> Result<Mesh, MeshIoError> {
    parse_ply(&read_file(path)?, path)
}

/// Parses the bytes of a PLY file (ascii, binary little or big endian);
/// `path` names it in errors. Vertices need numeric `x`, `y`, `z`; faces
/// (optional) a `vertex_indices` (or `vertex_index`) list of at least three
/// vertices in range, fanned into triangles.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<Mesh, MeshIoError> {
    let bad = |what: String| MeshIoError::Malformed { format: "PLY", what, path: path.to_path_buf() };
    if let Some(n) = too_large_ply_header_number(bytes) {
        return Err(bad(format!("header number {n} is too large")));
    }
    let mut r = bytes;
    let parser = ply_rs::parser::Parser::<DefaultElement>::new();
    let ply = parser.read_ply(&mut r).map_err(|source| MeshIoError::Ply { source, path: path.to_path_buf() })?;
    let verts = ply.payload.get("vertex").ok_or_else(|| bad("no vertex element".into()))?;
    let mut vertices = Vec::with_capacity(verts.len());
    for (i, v) in verts.iter().enumerate() {
        let g = |k: &str| v.get(k).and_then(num).ok_or_else(|| bad(format!("vertex {i} has no numeric {k}")));
        let p = Point3::new(g("x")?, g("y")?, g("z")?);
        if !p.coords.iter().all(|c| c.is_finite()) {
            return Err(bad(format!("vertex {i} is not finite")));
        }
        vertices.push(p);
    }
    let mut triangles = Vec::new();
    if let Some(faces) = ply.payload.get("face") {
        for (i, fe) in faces.iter().enumerate() {
            let idx = fe
                .get("vertex_indices")
                .or_else(|| fe.get("vertex_index"))
                .and_then(list)
                .ok_or_else(|| bad(format!("face {i} has no vertex_indices list")))?;
            if idx.len() < 3 {
                return Err(bad(format!("face {i} has {} vertices", idx.len())));
            }
            for j in 1..idx.len() - 1 {
                let t = [idx[0], idx[j], idx[j + 1]];
                if t.iter().any(|&k| k < 0 || k as usize >= vertices.len()) {
                    return Err(bad(format!("face {i} refers to a vertex outside 0..{}", vertices.len())));
                }
                triangles.push(t.map(|k| k as u32));
            }
        }
    }
    Ok(Mesh { vertices, triangles, normals: None })
}

/// The first number of a PLY header that `ply-rs` would parse as `u64`
/// (element counts, the format version) and that does not fit one: `ply-rs`
/// panics on the overflow instead of returning an error.
fn too_large_ply_header_number(bytes: &[u8]) -> Option<String> {
    for line in bytes.split(|&b| b == b'\n').map(|l| String::from_utf8_lossy(l)) {
        let mut words = line.split_ascii_whitespace();
        let numbers: Vec<&str> = match words.next() {
            Some("end_header") => break,
            Some("element") => words.nth(1).into_iter().collect(),
            Some("format") => words.nth(1).map(|v| v.split('.').collect()).unwrap_or_default(),
            _ => continue,
        };
        for n in numbers {
            if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) && n.parse::<u64>().is_err() {
                return Some(n.to_string());
            }
        }
    }
    None
}

/// Reads an OBJ file (all objects merged, polygons triangulated; materials
/// are not read).
pub fn read_obj(path: &Path) -> Result<Mesh, MeshIoError> {
    parse_obj(&read_file(path)?, path)
}

/// Parses the bytes of an OBJ file (all objects merged, polygons
/// triangulated, points and lines ignored, `mtllib` not followed); `path`
/// names it in errors.
pub fn parse_obj(bytes: &[u8], path: &Path) -> Result<Mesh, MeshIoError> {
    let opts = tobj::LoadOptions { triangulate: true, single_index: true, ignore_points: true, ignore_lines: true };
    let mut r = bytes;
    let (models, _) = tobj::load_obj_buf(&mut r, &opts, |_| Ok((Vec::new(), Default::default())))
        .map_err(|source| MeshIoError::Obj { source, path: path.to_path_buf() })?;
    let mut m = Mesh::default();
    for model in models {
        let base = m.vertices.len() as u32;
        let p = &model.mesh.positions;
        for c in p.chunks_exact(3) {
            let v = Point3::new(c[0] as f64, c[1] as f64, c[2] as f64);
            if !v.coords.iter().all(|c| c.is_finite()) {
                return Err(MeshIoError::Malformed {
                    format: "OBJ",
                    what: format!("vertex {} is not finite", m.vertices.len()),
                    path: path.to_path_buf(),
                });
            }
            m.vertices.push(v);
        }
        for t in model.mesh.indices.chunks_exact(3) {
            m.triangles.push([base + t[0], base + t[1], base + t[2]]);
        }
    }
    if let Some((t, _)) =
        m.triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&i| i as usize >= m.vertices.len()))
    {
        return Err(MeshIoError::Malformed {
            format: "OBJ",
            what: format!("face {t} refers to a missing vertex"),
            path: path.to_path_buf(),
        });
    }
    Ok(m)
}

/// Reads `.ply` or `.obj` by extension.
pub fn read_mesh(path: &Path) -> Result<Mesh, MeshIoError> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("ply") => read_ply(path),
        Some("obj") => read_obj(path),
        _ => Err(MeshIoError::Format { path: path.to_path_buf() }),
    }
}

/// Writes a binary little-endian PLY (float64 vertices, uint32 faces), with
/// optional comment lines.
pub fn write_ply_with_comments(path: &Path, m: &Mesh, comments: &[String]) -> Result<(), MeshIoError> {
    let io = |source| MeshIoError::Io { source, path: path.to_path_buf() };
    let f = std::fs::File::create(path).map_err(io)?;
    let mut w = std::io::BufWriter::new(f);
    let mut h = String::from("ply\nformat binary_little_endian 1.0\n");
    for c in comments {
        h.push_str(&format!("comment {}\n", c.replace('\n', " ")));
    }
    h.push_str(&format!(
        "element vertex {}\nproperty double x\nproperty double y\nproperty double z\nelement face {}\nproperty list uchar uint vertex_indices\nend_header\n",
        m.vertices.len(),
        m.triangles.len()
    ));
    w.write_all(h.as_bytes()).map_err(io)?;
    for v in &m.vertices {
        for c in [v.x, v.y, v.z] {
            w.write_all(&c.to_le_bytes()).map_err(io)?;
        }
    }
    for t in &m.triangles {
        w.write_all(&[3u8]).map_err(io)?;
        for i in t {
            w.write_all(&i.to_le_bytes()).map_err(io)?;
        }
    }
    w.flush().map_err(io)
}

/// Writes a binary little-endian PLY.
pub fn write_ply(path: &Path, m: &Mesh) -> Result<(), MeshIoError> {
    write_ply_with_comments(path, m, &[])
}

/// Writes an OBJ.
pub fn write_obj(path: &Path, m: &Mesh) -> Result<(), MeshIoError> {
    let io = |source| MeshIoError::Io { source, path: path.to_path_buf() };
    let f = std::fs::File::create(path).map_err(io)?;
    let mut w = std::io::BufWriter::new(f);
    for v in &m.vertices {
        writeln!(w, "v {} {} {}", v.x, v.y, v.z).map_err(io)?;
    }
    for t in &m.triangles {
        writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1).map_err(io)?;
    }
    w.flush().map_err(io)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn tri() -> Mesh {
        Mesh::new(
            vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 1.0, 0.5),
                Point3::new(1.0, 1.0, 0.25),
            ],
            vec![[0, 1, 2], [1, 3, 2]],
        )
        .unwrap()
    }

    #[test]
    fn round_trips_and_formats() {
        let d = tempfile::tempdir().unwrap();
        let m = tri();
        let p = d.path().join("a.ply");
        write_ply(&p, &m).unwrap();
        assert_eq!(read_mesh(&p).unwrap(), m);
        let o = d.path().join("a.obj");
        write_obj(&o, &m).unwrap();
        assert_eq!(read_mesh(&o).unwrap(), m);
        // ASCII PLY with a quad, and big-endian binary.
        let a = d.path().join("b.ply");
        std::fs::write(&a, "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n").unwrap();
        let q = read_mesh(&a).unwrap();
        assert_eq!(q.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        let b = d.path().join("c.ply");
        let mut bytes = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        for v in [1.5f32, -2.0, 0.25] {
            bytes.extend_from_slice(&v.to_be_bytes());
        }
        std::fs::write(&b, bytes).unwrap();
        assert_eq!(read_mesh(&b).unwrap().vertices, vec![Point3::new(1.5, -2.0, 0.25)]);
    }

    #[test]
    fn errors_name_the_file() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("bad.ply");
        std::fs::write(&a, "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 1 2\n").unwrap();
        let e = read_mesh(&a).unwrap_err().to_string();
        assert!(e.contains("face 0") && e.ends_with("bad.ply"), "{e}");
        let e = read_mesh(&d.path().join("missing.obj")).unwrap_err().to_string();
        assert!(e.ends_with("missing.obj"), "{e}");
        assert!(matches!(read_mesh(&d.path().join("x.stl")), Err(MeshIoError::Format { .. })));
        let t = d.path().join("trunc.ply");
        std::fs::write(&t, "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n").unwrap();
        assert!(read_mesh(&t).is_err());
    }
}
