//! # grindvis
//!
//! The 3D vision core of a robotic grinding cell: register a test scan against a qualified
//! sample, find the extra material, turn it into a grinding path, and (later) calibrate the
//! scanner against the robot. Method: Diao, Chen & Luo, *Sensors* 2018 (the "paper"),
//! sections 3–4, improved where noted in each item's docs.
//!
//! # Layout
//!
//! | module | what lives there |
//! |---|---|
//! | [`cloud`] | [`cloud::PointCloud`], kd-tree ([`cloud::KdIndex`], the only kiddo user), voxel grid (eq. 2), PCA normals |
//! | [`features`] | FPFH descriptors (eq. 3–5) |
//! | [`registration`] | SAC-IA + LM (sec. 3.3), RANSAC default, ICP (sec. 3.4), quality gate, [`registration::register`] |
//! | [`math`] | f64 transform aliases and f32 ↔ f64 conversions |
//! | [`robot`] | robot model file, MDH kinematics of the mount frame, analytic Jacobians |
//! | [`calibration`] | sphere fit, coarse and accurate scanner-to-robot calibration, Transform |
//! | [`store`] | calibration history and workpiece library (crash-safe files), model cache |
//! | [`service`] | the tonic `VisionService`, health, reflection, metrics, compute queue |
//! | [`config`] | service settings: file, `GRINDVIS_*` environment, flags |
//! | [`rng`] | the seeded PRNG every random stage draws from |
//! | [`wire`] | proto <-> domain conversions with field-naming errors |
//! | [`inspect`] | difference cloud, targets, OBB, grinding paths, [`inspect::detect`] |
//! | [`io`] | PLY / PCD / XYZ readers and writers |
//! | [`synth`] | deterministic synthetic scenes with ground truth |
//! | [`proto`] | generated wire types of `proto/grindvis/v1/vision.proto` (with proto3 JSON) |
//!
//! Conventions (DESIGN.md): millimetres and degrees at interfaces, clouds `f32`,
//! transforms and solvers `f64`; a transform `scan_from_sample` maps sample coordinates into
//! the scan frame (`sample_to_scan` on the wire).
#![deny(missing_docs)]

pub mod calibration;
pub mod cloud;
pub mod config;
pub mod features;
pub mod inspect;
pub mod io;
pub mod math;
pub mod registration;
pub mod rng;
pub mod robot;
pub mod service;
pub mod store;
pub mod synth;
pub mod wire;

/// Generated wire types (`grindvis.v1`), with serde impls for the proto3 JSON mapping.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod proto {
    tonic::include_proto!("grindvis.v1");
    pub use crate::wire::packed::PackedPoints;
    include!(concat!(env!("OUT_DIR"), "/grindvis.v1.serde.rs"));
}
