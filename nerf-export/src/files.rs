//! Mesh and point cloud files: PLY (binary little-endian by default, or ASCII) through the
//! `ply-rs-bw` crate, and Wavefront OBJ (with the common `v x y z r g b` colour extension).
//! Both are written atomically (a temporary sibling, then a rename).

use std::io::Write;
use std::path::Path;

use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{
    Addable, ElementDef, Encoding, Ply, PropertyAccess, PropertyDef, PropertyType, ScalarType,
};
use ply_rs_bw::ply::{DefaultElement, Property};
use ply_rs_bw::writer::Writer;

use crate::{ExportError, Mesh};

/// One PLY row: a vertex or a face (the writer asks each for the properties of its element).
#[derive(Debug, Clone, Default)]
struct Row {
    xyz: [f32; 3],
    normal: [f32; 3],
    rgb: [u8; 3],
    face: [u32; 3],
}

impl PropertyAccess for Row {
    fn new() -> Self {
        Self::default()
    }
    fn get_float(&self, name: &str) -> Option<f32> {
        match name {
            "x" => Some(self.xyz[0]),
            "y" => Some(self.xyz[1]),
            "z" => Some(self.xyz[2]),
            "nx" => Some(self.normal[0]),
            "ny" => Some(self.normal[1]),
            "nz" => Some(self.normal[2]),
            _ => None,
        }
    }
    fn get_uchar(&self, name: &str) -> Option<u8> {
        match name {
            "red" => Some(self.rgb[0]),
            "green" => Some(self.rgb[1]),
            "blue" => Some(self.rgb[2]),
            _ => None,
        }
    }
    fn get_list_uint(&self, name: &str) -> Option<&[u32]> {
        (name == "vertex_indices").then_some(&self.face[..])
    }
}

fn check(mesh: &Mesh, path: &Path, verb: &str) -> Result<(), ExportError> {
    let n = mesh.positions.len();
    let bad = |what: &str| {
        Err(ExportError::Invalid(format!(
            "{}: not {verb}: {what}",
            path.display()
        )))
    };
    if mesh.colours.len() != n || !(mesh.normals.is_empty() || mesh.normals.len() == n) {
        return bad("the vertex colours or normals do not match the vertices");
    }
    if mesh.triangles.iter().flatten().any(|&i| i as usize >= n) {
        return bad("a face names a vertex that does not exist");
    }
    if !mesh.positions.iter().flatten().all(|v| v.is_finite()) {
        return bad("a vertex position is not finite");
    }
    Ok(())
}

/// Writes `mesh` as its file's extension says: `.ply` (binary little-endian, or ASCII with
/// `ascii`) or `.obj` (always text).
///
/// # Errors
/// [`ExportError::Invalid`] for another extension or `ascii` with OBJ, and as
/// [`write_ply`] and [`write_obj`].
pub fn write_mesh(path: &Path, mesh: &Mesh, ascii: bool) -> Result<(), ExportError> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("ply") => write_ply(path, mesh, ascii),
        Some("obj") if !ascii => write_obj(path, mesh),
        Some("obj") => Err(ExportError::Invalid(
            "ASCII is a choice for .ply files (OBJ is always text)".into(),
        )),
        _ => Err(ExportError::Invalid(format!(
            "{}: write .ply or .obj",
            path.display()
        ))),
    }
}

/// Writes `mesh` as PLY: vertices with `x y z` (float), `nx ny nz` when it has normals,
/// `red green blue` (uchar), and faces as `vertex_indices` (uchar count, uint indices) when it
/// has triangles; binary little-endian unless `ascii`.
///
/// # Errors
/// [`ExportError::Invalid`] for an inconsistent mesh (nothing written), [`ExportError::Io`]
/// naming the file.
pub fn write_ply(path: &Path, mesh: &Mesh, ascii: bool) -> Result<(), ExportError> {
    check(mesh, path, "written")?;
    let mut ply = Ply::<Row>::new();
    ply.header.encoding = if ascii {
        Encoding::Ascii
    } else {
        Encoding::BinaryLittleEndian
    };
    ply.header
        .comments
        .push(format!("written by nerf-rs {}", env!("CARGO_PKG_VERSION")));
    let scalar =
        |name: &str, t: ScalarType| PropertyDef::new(name.to_owned(), PropertyType::Scalar(t));
    let mut vertex = ElementDef::new("vertex".to_owned());
    for name in ["x", "y", "z"] {
        vertex.properties.add(scalar(name, ScalarType::Float));
    }
    let normals = !mesh.normals.is_empty();
    if normals {
        for name in ["nx", "ny", "nz"] {
            vertex.properties.add(scalar(name, ScalarType::Float));
        }
    }
    for name in ["red", "green", "blue"] {
        vertex.properties.add(scalar(name, ScalarType::UChar));
    }
    ply.header.elements.add(vertex);
    let rows = (0..mesh.positions.len())
        .map(|i| Row {
            xyz: mesh.positions[i],
            normal: if normals { mesh.normals[i] } else { [0.0; 3] },
            rgb: mesh.colours[i],
            face: [0; 3],
        })
        .collect();
    ply.payload.insert("vertex".to_owned(), rows);
    if !mesh.triangles.is_empty() {
        let mut face = ElementDef::new("face".to_owned());
        face.properties.add(PropertyDef::new(
            "vertex_indices".to_owned(),
            PropertyType::List(ScalarType::UChar, ScalarType::UInt),
        ));
        ply.header.elements.add(face);
        let rows = mesh
            .triangles
            .iter()
            .map(|&t| Row {
                face: t,
                ..Row::default()
            })
            .collect();
        ply.payload.insert("face".to_owned(), rows);
    }
    let io = |source| ExportError::Io {
        path: path.to_owned(),
        source,
    };
    nerf_fs::write_with(path, |f| {
        Writer::<Row>::new().write_ply(f, &mut ply).map(|_| ())
    })
    .map_err(io)
}

/// Writes `mesh` as Wavefront OBJ: `v x y z r g b` (colours in `[0, 1]`), `vn` normals when it
/// has them, and 1-based faces (`f a//a b//b c//c` with normals).
///
/// # Errors
/// As [`write_ply`].
pub fn write_obj(path: &Path, mesh: &Mesh) -> Result<(), ExportError> {
    check(mesh, path, "written")?;
    let normals = !mesh.normals.is_empty();
    nerf_fs::write_with(path, |f| {
        writeln!(f, "# written by nerf-rs {}", env!("CARGO_PKG_VERSION"))?;
        for (p, c) in mesh.positions.iter().zip(&mesh.colours) {
            let c = c.map(|v| f32::from(v) / 255.0);
            writeln!(
                f,
                "v {} {} {} {:.4} {:.4} {:.4}",
                p[0], p[1], p[2], c[0], c[1], c[2]
            )?;
        }
        if normals {
            for n in &mesh.normals {
                writeln!(f, "vn {} {} {}", n[0], n[1], n[2])?;
            }
        }
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| i + 1);
            if normals {
                writeln!(f, "f {a}//{a} {b}//{b} {c}//{c}")?;
            } else {
                writeln!(f, "f {a} {b} {c}")?;
            }
        }
        Ok(())
    })
    .map_err(|source| ExportError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Reads a PLY mesh or point cloud (any of the three encodings): vertex `x y z`, and where
/// present `nx ny nz`, `red green blue` (uchar) and triangle faces (`vertex_indices`;
/// polygons are fanned into triangles). Vertices without colours come out grey.
///
/// # Errors
/// [`ExportError::Io`] for an unreadable file, [`ExportError::Invalid`] naming the file for a
/// malformed one (no vertices, a missing coordinate, a face naming a missing vertex).
pub fn read_ply(path: &Path) -> Result<Mesh, ExportError> {
    let bad = |what: String| ExportError::Invalid(format!("{}: {what}", path.display()));
    let file = std::fs::File::open(path).map_err(|source| ExportError::Io {
        path: path.to_owned(),
        source,
    })?;
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut std::io::BufReader::new(file))
        .map_err(|e| bad(format!("not a readable PLY file: {e}")))?;
    let rows = ply
        .payload
        .get("vertex")
        .ok_or_else(|| bad("no vertex element".into()))?;
    let float = |row: &DefaultElement, name: &str| match row.get(name) {
        Some(Property::Float(v)) => Some(*v),
        Some(Property::Double(v)) => Some(*v as f32),
        _ => None,
    };
    let byte = |row: &DefaultElement, name: &str| match row.get(name) {
        Some(Property::UChar(v)) => Some(*v),
        _ => None,
    };
    let mut mesh = Mesh::default();
    for (i, row) in rows.iter().enumerate() {
        let p = ["x", "y", "z"].map(|n| float(row, n));
        let [Some(x), Some(y), Some(z)] = p else {
            return Err(bad(format!("vertex {i} lacks a float x, y or z")));
        };
        mesh.positions.push([x, y, z]);
        if let [Some(a), Some(b), Some(c)] = ["nx", "ny", "nz"].map(|n| float(row, n)) {
            mesh.normals.push([a, b, c]);
        }
        mesh.colours
            .push(match ["red", "green", "blue"].map(|n| byte(row, n)) {
                [Some(r), Some(g), Some(b)] => [r, g, b],
                _ => [180; 3],
            });
    }
    if mesh.normals.len() != mesh.positions.len() {
        mesh.normals.clear();
    }
    for (f, row) in ply.payload.get("face").into_iter().flatten().enumerate() {
        let indices: Vec<u32> = match row
            .get("vertex_indices")
            .or_else(|| row.get("vertex_index"))
        {
            Some(Property::ListUInt(v)) => v.clone(),
            Some(Property::ListInt(v)) => v
                .iter()
                .map(|&i| u32::try_from(i).unwrap_or(u32::MAX))
                .collect(),
            _ => return Err(bad(format!("face {f} has no vertex_indices list"))),
        };
        for k in 2..indices.len() {
            mesh.triangles
                .push([indices[0], indices[k - 1], indices[k]]);
        }
    }
    check(&mesh, path, "read")?;
    Ok(mesh)
}
