//! Mesh and point cloud files: PLY (binary little-endian by default, or ASCII) through the
//! `ply-rs-bw` crate, and Wavefront OBJ (with the common `v x y z r g b` colour extension).
//! Both are written atomically (a temporary sibling, then a rename).

use std::io::Write;
use std::path::Path;

use ply_rs_bw::ply::{
    Addable, ElementDef, Encoding, Ply, PropertyAccess, PropertyDef, PropertyType, ScalarType,
};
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

fn check(mesh: &Mesh, path: &Path) -> Result<(), ExportError> {
    let n = mesh.positions.len();
    let bad = |what: &str| {
        Err(ExportError::Invalid(format!(
            "{}: not written: {what}",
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

/// Writes `mesh` as PLY: vertices with `x y z` (float), `nx ny nz` when it has normals,
/// `red green blue` (uchar), and faces as `vertex_indices` (uchar count, uint indices) when it
/// has triangles; binary little-endian unless `ascii`.
///
/// # Errors
/// [`ExportError::Invalid`] for an inconsistent mesh (nothing written), [`ExportError::Io`]
/// naming the file.
pub fn write_ply(path: &Path, mesh: &Mesh, ascii: bool) -> Result<(), ExportError> {
    check(mesh, path)?;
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
    check(mesh, path)?;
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
