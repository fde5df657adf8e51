//! [`Sample`]: a qualified sample as a point cloud or as a CAD mesh, read from whichever the
//! bytes hold.

use std::path::Path;

use grindvis_core::cloud::PointCloud;
use grindvis_core::mesh::TriMesh;

use crate::mesh::{read_mesh_bytes, MeshError, MeshFormat, MeshRepairs};
use crate::{read_bytes_limited, CloudFormat, CloudIoError};

/// A qualified sample: a point cloud (a scan of a good part, or points sampled from CAD) or
/// the part's mesh (its triangles, mm, oriented outward).
#[derive(Debug, Clone, PartialEq)]
pub enum Sample {
    /// Points (and normals, when the file has them).
    Cloud(PointCloud),
    /// Triangles, with what the reader repaired.
    Mesh(TriMesh, MeshRepairs),
}

impl Sample {
    /// Points of a cloud sample; vertices of a mesh.
    pub fn points(&self) -> usize {
        match self {
            Self::Cloud(c) => c.len(),
            Self::Mesh(m, _) => m.vertices.len(),
        }
    }

    /// Triangles of a mesh sample; 0 for a cloud.
    pub fn triangles(&self) -> usize {
        match self {
            Self::Cloud(_) => 0,
            Self::Mesh(m, _) => m.triangles.len(),
        }
    }

    /// The sample with every coordinate multiplied by `scale` (a part designed in metres
    /// takes 1000, in inches 25.4). Normals are unchanged.
    pub fn scaled(self, scale: f64) -> Self {
        if scale == 1.0 {
            return self;
        }
        match self {
            Self::Cloud(mut c) => {
                let s = scale as f32;
                for p in &mut c.points {
                    *p = p.map(|v| v * s);
                }
                Self::Cloud(c)
            }
            Self::Mesh(mut m, r) => {
                for v in &mut m.vertices {
                    *v = v.map(|c| c * scale);
                }
                Self::Mesh(m, r)
            }
        }
    }
}

/// Why a sample could not be read.
#[derive(Debug, thiserror::Error)]
pub enum SampleError {
    /// As a point cloud.
    #[error(transparent)]
    Cloud(#[from] CloudIoError),
    /// As a mesh.
    #[error("{format} mesh: {source}")]
    Mesh {
        /// `"STL"`, `"OBJ"` or `"PLY"`.
        format: &'static str,
        /// The reader's error.
        source: MeshError,
    },
}

/// Limits of [`read_sample_bytes`], checked before decoding where the file declares its size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleLimits {
    /// Most points of a cloud.
    pub max_points: usize,
    /// Most triangles of a mesh.
    pub max_triangles: usize,
}

/// Reads a sample held in memory: a mesh when the content is one ([`MeshFormat::sniff`]) or
/// `name`'s extension says `.stl` / `.obj`, otherwise a point cloud (format from `name`'s
/// extension, else sniffed). A PLY is a mesh when it declares faces.
///
/// # Errors
/// The cloud or mesh reader's error, each saying where in the file.
pub fn read_sample_bytes(bytes: &[u8], name: Option<&Path>, limits: SampleLimits) -> Result<Sample, SampleError> {
    let by_name = name.and_then(MeshFormat::from_path).filter(|f| *f != MeshFormat::Ply);
    if let Some(format) = MeshFormat::sniff(bytes).or(by_name) {
        let loaded = read_mesh_bytes(bytes, Some(format), Some(limits.max_triangles))
            .map_err(|source| SampleError::Mesh { format: format.name(), source })?;
        return Ok(Sample::Mesh(loaded.mesh, loaded.repairs));
    }
    let format = name.and_then(CloudFormat::from_path).or_else(|| CloudFormat::sniff(bytes));
    if format.is_none() && !bytes.trim_ascii().is_empty() {
        if let Some(path) = name {
            return Err(CloudIoError::UnknownFormat {
                hint: format!(
                    "{}: the content is no PLY, PCD, STL or OBJ and the extension names no format \
                     (.ply/.pcd/.xyz/.asc/.txt/.pts/.csv for clouds, .stl/.obj for meshes)",
                    path.display()
                ),
            }
            .into());
        }
    }
    Ok(Sample::Cloud(read_bytes_limited(bytes, format, Some(limits.max_points))?.cloud))
}
