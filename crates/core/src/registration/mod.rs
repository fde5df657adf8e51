//! Registration of a qualified sample to a test scan (paper sec. 3.3–3.4, and better).
//!
//! Pipeline of [`register`]: voxel grid (eq. 2) → normals → FPFH (eq. 3–5) → coarse
//! registration → coarse-to-fine ICP → quality. The sample side is done once per workpiece
//! in [`SampleModel::build`]; a scan pays only for its own side.
//!
//! - [`ransac`]: the default coarse method — mutual FPFH matches, RANSAC with edge-length
//!   prerejection, confidence-based early stop, refit on all inliers, top hypotheses
//!   verified by geometric fitness.
//! - `clique`: the second road to the pose — maximal consistent sets of the matches
//!   (k-core pruned cliques, as TEASER++ and KISS-Matcher), each fitted by GNC-TLS.
//! - [`sac_ia`]: the paper's SAC-IA (sec. 3.3, Huber eq. 6) + Levenberg–Marquardt.
//! - [`icp`]: point-to-point (sec. 3.4) and point-to-plane with a robust kernel.
//! - [`quality`]: fitness, inlier RMSE and the gate Detect uses to refuse.
//! - [`visibility`]: the free-space check (a scan cannot see through the sample).
//! - [`slide`]: the search along the directions ICP leaves weakly determined (a plate's
//!   in-plane position), by the points each pose explains.
//! - [`support`]: the table the part lies on, found and set aside before registration.
//!
//! # Layout
//!
//! | file | what lives there |
//! |---|---|
//! | `types.rs` | [`RegistrationParams`], [`Registration`], [`CoarseResult`], [`RegistrationError`] |
//! | `pipeline.rs` | [`register`]: coarse stage → ICP → runner-up screen → quality |
//! | `congruent.rs` | the sample's own symmetries; the congruent-copy search of symmetric views |
//! | `clique.rs` | the consistency-graph solver: k-core cliques of the matches, GNC-TLS fit |
//! | `model.rs` | [`SampleModel`] (once per workpiece) and [`ScanFeatures`] (once per scan) |
//! | `ransac.rs`, `sac_ia.rs`, `icp.rs`, `kabsch.rs` | the algorithms |
//! | `quality.rs`, `visibility.rs`, `scale.rs` | measures, the gate, derived scales |
//! | `support.rs` | the support plane (table) of a scan |
//! | `slide.rs` | the slide search along weakly determined directions |

mod clique;
pub mod icp;
pub mod kabsch;
mod model;
pub mod ppf;
pub mod quality;
pub mod ransac;
pub mod sac_ia;
mod scale;
pub mod slide;
pub mod support;
pub mod visibility;

pub mod congruent;
mod pipeline;
mod types;

pub use congruent::{SampleSymmetry, EXACT_SYMMETRY};
pub use kabsch::rigid_fit;
pub use model::{ModelScales, SampleModel, ScanFeatures};
pub use pipeline::register;
pub use quality::{
    exclusive_inliers, noise_floor, Exclusive, Explained, GateFailure, Quality, QualityGate, MIN_SCAN_FITNESS,
    NEAR_SAMPLE_MM,
};
pub use scale::{feature_voxel, point_spacing};
pub use types::{
    CoarseMethod, CoarseResult, IcpMethod, Registration, RegistrationError, RegistrationParams, RegistrationTimings,
};
