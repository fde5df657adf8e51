//! Local shape descriptors.
//!
//! - [`compute_fpfh`]: Fast Point Feature Histograms (paper eq. 3–5; Rusu et al. 2009),
//!   33 bins laid out as PCL's `FPFHSignature33`.
//! - [`FeatureIndex`]: nearest neighbours in FPFH space.

mod fpfh;
mod index;
mod matching;

pub use fpfh::{compute_fpfh, pair_features, Fpfh, FpfhParams, FpfhWeighting, FPFH_BINS};
pub use index::{FeatureIndex, FeatureProjection, PROJECTED_DIMS};
pub use matching::{mutual_nearest, nearest_apart};
