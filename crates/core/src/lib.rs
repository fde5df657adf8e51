//! # grindvis-core
//!
//! The compute core of grindvis: register a test scan against a qualified sample, find the
//! extra material, turn it into a grinding path, and calibrate the scanner against the robot.
//! Method: Diao, Chen & Luo, *Sensors* 2018 (the "paper"), sections 3–4, improved where noted
//! in each item's docs.
//!
//! This crate knows nothing of files, the network or the wire format: it depends on
//! nalgebra, kiddo, parry3d, rayon, thiserror and tracing only (`cargo tree -p grindvis-core -e normal`).
//! Files are `grindvis-io`, the gRPC service is `grindvis-service`.
//!
//! # Layout
//!
//! | module | what lives there |
//! |---|---|
//! | [`cloud`] | [`cloud::PointCloud`], kd-tree ([`cloud::KdIndex`], the only kiddo user), voxel grid (eq. 2), PCA normals |
//! | [`features`] | FPFH descriptors (eq. 3–5) and their matching |
//! | [`registration`] | RANSAC / SAC-IA + LM (sec. 3.3), ICP (sec. 3.4), quality gate, free-space check, [`registration::register`] |
//! | [`mesh`] | [`mesh::TriMesh`], area-uniform sampling, exact signed distance to the triangles ([`mesh::MeshSurface`], the only parry3d user) |
//! | [`inspect`] | difference cloud, targets, OBB, grinding paths, [`inspect::detect`] |
//! | [`robot`] | the robot model (MDH table), kinematics of the mount frame, analytic Jacobians |
//! | [`calibration`] | sphere fit, coarse and accurate scanner-to-robot calibration, Transform |
//! | [`math`] | f64 transform aliases and f32 ↔ f64 conversions |
//! | [`rng`] | the seeded PRNG every random stage draws from |
//!
//! Conventions (`docs/DESIGN.md`): millimetres and degrees at interfaces, clouds `f32`,
//! transforms and solvers `f64`; a transform `b_from_a` maps coordinates in frame *a* into
//! frame *b* (`p_in_scan = scan_from_sample * p_in_sample`; `sample_to_scan` on the wire).
#![deny(missing_docs)]

pub mod calibration;
pub mod cloud;
pub mod features;
pub mod inspect;
pub mod math;
pub mod mesh;
pub mod registration;
pub mod rng;
pub mod robot;
