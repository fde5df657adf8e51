//! Registration quality (fitness, inlier RMSE) and the gate that turns it into a verdict.

use rayon::prelude::*;

use crate::math::{to_f32, to_point, to_vec, Iso3};

use super::SampleModel;

/// Quality of a registration at a given inlier distance.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Quality {
    /// Fraction of scan points (fine level) with a registered-sample point within the
    /// inlier distance. The scan is the partial view, so a correct registration of a clean
    /// scan is near 1.
    pub fitness: f64,
    /// RMS point-to-plane distance (mm) of the inliers to the sample surface — at the noise
    /// floor when the registration is right.
    pub inlier_rmse_mm: f64,
    /// RMS point-to-point distance (mm) of the inliers (includes the sample's spacing).
    pub point_rmse_mm: f64,
    /// Inlier count.
    pub inliers: usize,
    /// Scan points considered.
    pub points: usize,
    /// Inlier distance used (mm).
    pub inlier_distance_mm: f64,
    /// Fitness of the best clearly different pose found (after its own ICP), if any.
    pub runner_up_fitness: Option<f64>,
    /// RMS offset (mm) of the sample between that pose and the chosen one.
    pub runner_up_offset_mm: Option<f64>,
    /// Inlier RMSE (mm) of that pose, on the chosen pose's scale.
    pub runner_up_rmse_mm: Option<f64>,
    /// Fraction of the judged scan points that lie behind the registered sample's visible
    /// surface (a scanner cannot see through material; see `visibility`). 0 when not measured.
    pub see_through: f64,
}

/// Measures `scan_from_sample` over scan points (the fine level, or an even subset of it)
/// against the model's fine level.
pub fn measure(
    model: &SampleModel,
    scan_fine: &[[f32; 3]],
    scan_from_sample: &Iso3,
    inlier_distance_mm: f64,
) -> Quality {
    let sample_from_scan = scan_from_sample.inverse();
    let normals = model.fine.normals();
    let d_in = inlier_distance_mm as f32;
    // Fixed chunks, summed in order: identical at any thread count.
    let parts: Vec<(usize, f64, f64)> = scan_fine
        .par_chunks(4096)
        .map(|chunk| {
            let (mut n, mut s_plane, mut s_point) = (0usize, 0.0f64, 0.0f64);
            for q in chunk {
                let p = sample_from_scan.transform_point(&to_point(q));
                let pf = to_f32(&p);
                if let Some(nb) = model.fine.grid.nearest_within(&pf, d_in) {
                    {
                        let s = to_point(&model.fine.cloud.points[nb.index]);
                        let r = normals.get(nb.index).map_or(f64::from(nb.distance), |nrm| to_vec(nrm).dot(&(p - s)));
                        n += 1;
                        s_plane += r * r;
                        s_point += f64::from(nb.distance).powi(2);
                    }
                }
            }
            (n, s_plane, s_point)
        })
        .collect();
    let (n, sp, spt) = parts.iter().fold((0, 0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2));
    let total = scan_fine.len();
    Quality {
        fitness: if total > 0 { n as f64 / total as f64 } else { 0.0 },
        inlier_rmse_mm: if n > 0 { (sp / n as f64).sqrt() } else { f64::INFINITY },
        point_rmse_mm: if n > 0 { (spt / n as f64).sqrt() } else { f64::INFINITY },
        inliers: n,
        points: total,
        inlier_distance_mm,
        runner_up_fitness: None,
        runner_up_offset_mm: None,
        runner_up_rmse_mm: None,
        see_through: 0.0,
    }
}

/// Thresholds that mark a registration unreliable (Detect refuses it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QualityGate {
    /// Minimum fitness. Default 0.4: clutter in view (a table, a fixture) legitimately
    /// leaves part of the scan unexplained — a table under the part measured 0.54 with the
    /// pose right — so wrong poses are caught chiefly by the RMSE and ambiguity tests.
    pub min_fitness: f64,
    /// Maximum inlier RMSE (mm). Default: 0.15 × the inlier distance — about 0.17 mm at
    /// 0.4 mm spacing, where right registrations measure 0.07–0.13 mm (noise of both clouds
    /// plus weld-bead flanks inside the inlier distance) and the wrong-but-plausible poses
    /// of symmetric CAD views 0.22 mm and more.
    pub max_rmse_mm: Option<f64>,
    /// Minimum inlier count. Default 200.
    pub min_inliers: usize,
    /// Refuse when a clearly different pose explains the scan within this much fitness of the
    /// chosen one, about as precisely (RMSE at most [`AMBIGUOUS_RMSE_RATIO`] × the chosen
    /// one's): a symmetric view. Default 0.05.
    pub ambiguity_margin: f64,
    /// Refuse when more than this fraction of the judged scan points lies behind the
    /// registered sample's visible surface ([`Quality::see_through`]). Default 0.2: over 140
    /// random scenes (`examples/sweep.rs`, outliers up to 3 %) right poses measured at most
    /// 0.03, and wrong ones 0.16–1.0 — one, 68 mm off at fitness 0.433, measured 0.996
    /// and had passed every other test.
    pub max_see_through: f64,
}

/// A rival pose makes a view ambiguous only if its inlier RMSE is within this factor of the
/// chosen pose's. Under a true symmetry both put the scan on the surface at the noise floor;
/// a rival that covers as much of the scan but twice as loosely (a flat face slid along
/// itself, a pocket half filled) is a worse fit, not an equal one. Measured on CAD views
/// (`examples/sweep.rs`, seeds 1000–1007 and 2000–2009): the right pose had rivals within
/// the fitness margin at 2.1× and 8.2× its RMSE; the views still refused as ambiguous had
/// both poses wrong (12–87 mm off), their RMSEs within 1.12× of each other.
pub const AMBIGUOUS_RMSE_RATIO: f64 = 1.5;

impl Default for QualityGate {
    fn default() -> Self {
        Self { min_fitness: 0.4, max_rmse_mm: None, min_inliers: 200, ambiguity_margin: 0.05, max_see_through: 0.2 }
    }
}

/// Why the gate refused a registration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GateFailure {
    /// Too little of the scan is explained by the sample.
    #[error("registration unreliable: fitness {fitness:.3} is below the minimum {min:.3} (is this the right workpiece, and is it in view?)")]
    LowFitness {
        /// Measured.
        fitness: f64,
        /// Required.
        min: f64,
    },
    /// The residuals are too large.
    #[error("registration unreliable: inlier RMSE {rmse_mm:.4} mm exceeds {max_mm:.4} mm")]
    HighRmse {
        /// Measured (mm).
        rmse_mm: f64,
        /// Allowed (mm).
        max_mm: f64,
    },
    /// Another, clearly different pose explains the scan about as well.
    #[error("registration ambiguous: a pose {offset_mm:.1} mm away explains the scan nearly as well (fitness {rival:.3} vs {fitness:.3}); the visible surface is too symmetric to tell them apart — scan from another angle")]
    Ambiguous {
        /// Chosen pose's fitness.
        fitness: f64,
        /// The rival's fitness.
        rival: f64,
        /// RMS offset between the two poses (mm).
        offset_mm: f64,
    },
    /// The scan sees through the registered sample: a wrong pose.
    #[error("registration contradicts the scan: {:.0} % of the scan points lie behind the registered sample's surface (at most {:.0} % allowed), which a scanner cannot see; the pose is wrong — is this the right workpiece?", fraction * 100.0, max * 100.0)]
    SeesThrough {
        /// Measured fraction.
        fraction: f64,
        /// Allowed fraction.
        max: f64,
    },
    /// Too few inliers to trust anything.
    #[error("registration unreliable: only {inliers} inlier points (need {min})")]
    FewInliers {
        /// Measured.
        inliers: usize,
        /// Required.
        min: usize,
    },
}

impl QualityGate {
    /// The maximum RMSE (mm) in force for `q`.
    pub fn max_rmse_for(&self, q: &Quality) -> f64 {
        self.max_rmse_mm.unwrap_or(0.15 * q.inlier_distance_mm)
    }

    /// Passes `q` or says why not.
    ///
    /// # Errors
    /// The first failed criterion.
    pub fn check(&self, q: &Quality) -> Result<(), GateFailure> {
        if q.inliers < self.min_inliers {
            return Err(GateFailure::FewInliers { inliers: q.inliers, min: self.min_inliers });
        }
        if q.fitness.is_nan() || q.fitness < self.min_fitness {
            return Err(GateFailure::LowFitness { fitness: q.fitness, min: self.min_fitness });
        }
        if q.see_through > self.max_see_through {
            return Err(GateFailure::SeesThrough { fraction: q.see_through, max: self.max_see_through });
        }
        if let (Some(rival), Some(offset_mm)) = (q.runner_up_fitness, q.runner_up_offset_mm) {
            let as_precise = q.runner_up_rmse_mm.is_none_or(|r| r <= AMBIGUOUS_RMSE_RATIO * q.inlier_rmse_mm);
            if rival >= q.fitness - self.ambiguity_margin && as_precise {
                return Err(GateFailure::Ambiguous { fitness: q.fitness, rival, offset_mm });
            }
        }
        let max = self.max_rmse_for(q);
        if q.inlier_rmse_mm.is_nan() || q.inlier_rmse_mm > max {
            return Err(GateFailure::HighRmse { rmse_mm: q.inlier_rmse_mm, max_mm: max });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quality(rival_fitness: f64, rival_rmse: Option<f64>) -> Quality {
        Quality {
            fitness: 0.90,
            inlier_rmse_mm: 0.08,
            point_rmse_mm: 0.2,
            inliers: 5000,
            points: 5600,
            inlier_distance_mm: 1.0,
            runner_up_fitness: Some(rival_fitness),
            runner_up_offset_mm: Some(20.0),
            runner_up_rmse_mm: rival_rmse,
            see_through: 0.0,
        }
    }

    /// A rival within the fitness margin makes the view ambiguous only when it fits about as
    /// precisely; one that fits twice as loosely is a worse pose, and one far below in
    /// fitness never counts.
    #[test]
    fn ambiguity_needs_a_rival_as_precise_as_the_choice() {
        let gate = QualityGate::default();
        assert!(matches!(gate.check(&quality(0.88, Some(0.085))), Err(GateFailure::Ambiguous { .. })));
        assert!(matches!(gate.check(&quality(0.88, None)), Err(GateFailure::Ambiguous { .. })));
        assert_eq!(gate.check(&quality(0.88, Some(0.16))), Ok(()));
        assert_eq!(gate.check(&quality(0.80, Some(0.08))), Ok(()));
    }

    #[test]
    fn a_pose_the_scan_sees_through_is_refused() {
        let gate = QualityGate::default();
        let mut q = quality(0.5, Some(0.2));
        q.see_through = 0.03;
        assert_eq!(gate.check(&q), Ok(()));
        q.see_through = 0.6;
        let e = gate.check(&q).unwrap_err();
        assert!(matches!(e, GateFailure::SeesThrough { .. }));
        assert!(e.to_string().contains("60 % of the scan points lie behind"), "{e}");
    }
}
