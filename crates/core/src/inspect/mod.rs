//! From a registered pair to machining targets and grinding paths (paper sec. 3.5–3.6).
//!
//! - [`difference`]: signed heights of every scan point above the registered sample surface.
//! - [`euclidean_clusters`]: the difference cloud split into connected targets.
//! - [`min_volume_obb`]: the refined minimum-volume oriented box of a target.
//! - [`extract_path`]: ordered path points (paper mode and refined mode); [`bead_width`]:
//!   the bead's width at its toes, from a cross-section fitted across the path.
//! - [`detect`]: the whole Detect job, refusing an unreliable registration.

mod cluster;
mod detect;
mod difference;
mod obb;
mod path;

pub use cluster::{euclidean_clusters, ClusterParams};
pub use detect::{
    detect, detect_cancellable, DetectError, DetectParams, DetectResult, DetectTimings, InspectScales, MachiningTarget,
    MIN_DIFFERENCE_MM,
};
pub use difference::{difference, Difference, DifferenceParams, PointClass};
pub use obb::{min_volume_obb, pca_obb, Obb};
pub use path::{bead_width, extract_path, PathMode, PathPoint, TargetPoints};
