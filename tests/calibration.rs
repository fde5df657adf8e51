//! Scanner-to-robot calibration against a simulated cell with known ground truth.

use grindvis::calibration::{calibrate, CalibrateOptions, Method, ResidualStats};
use grindvis::synth::cell::{prediction_errors, simulate_cell, CellParams};

fn obs(v: &[grindvis::synth::cell::SimulatedObservation]) -> Vec<grindvis::calibration::Observation> {
    v.iter().map(|s| s.observation.clone()).collect()
}

#[test]
fn iterative_reaches_the_noise_floor_on_held_out_positions() {
    let cell = simulate_cell(&CellParams::default());
    assert_eq!(cell.train.len(), 54, "9 positions x 6 orientations");
    assert_eq!(cell.held_out.len(), 60);
    let report = calibrate(&cell.model, &obs(&cell.train), &CalibrateOptions::default()).unwrap();
    let floor = ResidualStats::of(&prediction_errors(&cell.model, &cell.truth, &cell.held_out));
    let got = ResidualStats::of(&prediction_errors(&cell.model, &report.calibration, &cell.held_out));
    eprintln!(
        "coarse {:?}\nfit {:?}\nident rank {} cond {:.1} fixed {:?}",
        report.coarse,
        report.fit,
        report.identifiability.rank,
        report.identifiability.condition_number,
        report.identifiability.fixed.iter().map(|f| &f.name).collect::<Vec<_>>()
    );
    eprintln!("floor {floor:?}\ngot {got:?}\ncv {:?} its {}", report.cross_validation, report.iterations);
    for e in &report.estimates {
        eprintln!("{} {:.5} ± {:.5}", e.name, e.value, e.std);
    }
    assert!(got.mean_mm <= 1.15 * floor.mean_mm);
    assert!(got.max_mm <= 1.3 * floor.max_mm);
}
