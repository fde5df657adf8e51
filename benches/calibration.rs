//! Calibration and sphere-fit timings at 2 threads: `cargo bench --bench calibration`.
//!
//! The simulated cell of `grindvis_synth::cell` (the paper's design: 3 layers of sphere
//! positions × 6 robot orientations): 54 observations (9 positions) and 540 (90 positions),
//! iterative method (robust, with the prior) with cross-validation and without, with six
//! suggested poses; plain least squares; the paper's linear step; and a
//! 5k-point sphere cap (19.05 mm ball, 0.03 mm ray noise, 0.5 % outliers).

use grindvis_core::calibration::sphere::{fit_sphere, SphereFitParams};
use grindvis_core::calibration::{calibrate, CalibrateOptions, Method, Observation};
use grindvis_core::math::Pt3;
use grindvis_synth::cell::{simulate_cell, CellParams};
use grindvis_synth::sphere::simulate_cap;

mod common;
use common::best_ms;

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    rayon::ThreadPoolBuilder::new().num_threads(2).build_global().ok();
    let runs = if quick { 3 } else { 15 };
    for per_layer in [3usize, 30] {
        let cell = simulate_cell(&CellParams { per_layer, ..CellParams::default() });
        let obs: Vec<Observation> = cell.train.iter().map(|s| s.observation.clone()).collect();
        for (name, opts) in [
            ("iterative + CV", CalibrateOptions::default()),
            ("iterative, no CV", CalibrateOptions { cross_validate: false, ..CalibrateOptions::default() }),
            (
                "plain LS, no CV",
                CalibrateOptions { robust: false, prior: false, cross_validate: false, ..CalibrateOptions::default() },
            ),
            ("iterative + CV + 6 poses", CalibrateOptions { suggest_poses: 6, ..CalibrateOptions::default() }),
            (
                "paper linear, no CV",
                CalibrateOptions { method: Method::PaperLinear, cross_validate: false, ..CalibrateOptions::default() },
            ),
        ] {
            let (ms, r) = best_ms(runs, || calibrate(&cell.model, &obs, &opts).expect("calibrate"));
            println!(
                "calibrate {:>3} observations, {name:<24} {ms:8.2} ms  ({} iterations, fit mean {:.4} mm, rank {})",
                obs.len(),
                r.iterations,
                r.fit.mean_mm,
                r.identifiability.rank
            );
        }
    }
    let center = Pt3::new(10.0, -20.0, 400.0);
    let cap = simulate_cap(center, 19.05, 5000, 0.03, 0.005, 7);
    for (name, radius) in [("known radius", Some(19.05)), ("free radius", None)] {
        let params = SphereFitParams { radius_mm: radius, ..SphereFitParams::default() };
        let (ms, fit) = best_ms(runs * 4, || fit_sphere(&cap, &params).expect("fit"));
        println!(
            "sphere fit, 5k-point cap, {name:<13} {ms:8.3} ms  (center error {:.4} mm, rms {:.4} mm, cap {:.0}°, {} outliers)",
            (fit.center - center).norm(),
            fit.rms_mm,
            fit.cap_angle_deg,
            fit.outliers
        );
    }
}
