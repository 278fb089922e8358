//! What users take out of a trained scene: a mesh of its surface ([`extract_mesh`]: naive
//! surface nets over the density on a grid, vertex colours from the radiance field seen along
//! the surface normal, small floating components removed), a coloured point cloud from the
//! rendered depth of its views ([`point_cloud`]), PLY and OBJ files ([`write_ply`],
//! [`write_obj`]), and the measures that say how good the geometry is: distances between
//! point sets ([`nearest_distances`], [`Chamfer`]) and the agreement of a point cloud with
//! other views ([`reprojection_agreement`]).
//!
//! Geometry comes out in world units (the scene scale undone); callers move it into the
//! dataset's own frame (`nerf_data::to_source_frame`) with [`Mesh::transform`].
#![deny(missing_docs)]

mod error;
mod files;
mod geometry;
mod mesh;
mod points;

pub use error::ExportError;
pub use files::{read_ply, write_mesh, write_obj, write_ply};
pub use geometry::{Agreement, Chamfer, Summary, nearest_distances, reprojection_agreement};
pub use mesh::{
    Mesh, MeshOptions, MeshReport, Threshold, calibration_views, default_region, extract_mesh,
};
pub use points::{PointOptions, point_cloud};
