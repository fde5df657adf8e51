//! Deterministic synthetic scenes for tests (scratch).

mod mesh;
mod meshio;
pub mod shapes;
mod vec3;

pub use mesh::{Sampling, TriMesh};
pub use meshio::{load_mesh, read_obj, read_stl, MeshError};
pub use shapes::{builtin_part, cuboid};
