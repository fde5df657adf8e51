//! # grindvis-synth
//!
//! Deterministic synthetic scenes with ground truth, for tests, benchmarks, examples and the
//! `demo` command; nothing in the service links it.
//!
//! A *sample* (the qualified part: its mesh surface with normals, or a single simulated scan
//! of it) and a *test scan* of the same part carrying extra material (ridges / weld beads),
//! seen by a scanner at the origin looking along +z (`docs/DESIGN.md` conventions), in a random
//! pose, with a partial view, range noise and outliers. Ground truth: the pose
//! [`Scene::scan_from_sample`], each ridge's crest polyline ([`Ridge`]) and a label and
//! excess height per scan point.
//!
//! - [`TriMesh`] with [`read_stl`] / [`read_obj`] / [`read_ply`] / [`load_mesh`], area-weighted
//!   [`TriMesh::sample`]ing and outward orientation.
//! - [`builtin_part`]: a procedural cast-like part (no files needed); [`cuboid`];
//!   [`parts`]: machined housings, pocketed blocks, angle blocks, flanges and castings drawn
//!   from a seed ([`procedural_part`], [`random_part`]).
//! - [`generate`] a [`Scene`] from [`SceneParams`].
//! - [`cell`]: a simulated calibration cell (robot, tracker, sphere observations);
//!   [`sphere`]: simulated scans of the tracker ball.
//! - [`ScannerModel`]: a realistic sensor for the test scan (range- and incidence-dependent
//!   noise, mixed pixels, dropout, organized order, a fixture beside the part).
//!
//! ```
//! use grindvis_synth::{builtin_part, generate, SceneParams};
//! let scene = generate(&builtin_part(), &SceneParams::with_seed(7));
//! assert_eq!(scene.ridges.len(), 1);
//! ```
//!
//! All lengths are mm, all angles degrees; geometry is f64, the output clouds f32. Every
//! random choice draws from [`grindvis_core::rng::Rng`] streams derived from [`SceneParams::seed`].

#![deny(missing_docs)]

pub mod cell;
mod generate;
mod grid;
pub mod parts;
mod ridge;
mod scanner;
mod scene;
pub mod shapes;
pub mod sphere;
mod view;

/// The `[f64; 3]` helpers of the mesh code, shared by the generator's hot loops.
pub(crate) use grindvis_core::mesh::vec3;

#[cfg(test)]
mod tests;

pub use generate::generate;
pub use grindvis_core::mesh::{Sampling, TriMesh};
pub use grindvis_io::mesh::{load_mesh, read_obj, read_ply, read_stl, MeshError};
pub use parts::{
    boss_box, hole_plate, procedural_part, random_part, PartFamily, ProceduralPart, Symmetry, HOLE_PLATE_PITCH_MM,
};
pub use scanner::ScannerModel;
pub use scene::{distance_to_polyline, BeadShape, Ground, PitSpec, PointKind, Ridge, RidgeSpec, Scene, SceneParams};
pub use shapes::{builtin_part, cuboid};
