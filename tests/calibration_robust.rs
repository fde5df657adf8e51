//! The calibration on a commissioning day: gross readings among the observations, designs
//! that leave a direction of the parameters weakly determined, the predicted error and the
//! poses it suggests — against simulated cells with known ground truth (the paper's noise:
//! sphere center 0.03 mm, tracker 0.015 mm, joints 0.001°).

use grindvis_core::calibration::{
    calibrate, CalibrateOptions, Calibration, CalibrationReport, Observation, ResidualStats,
};
use grindvis_core::math::Vec3;
use grindvis_core::rng::Rng;
use grindvis_synth::cell::{observe_at, prediction_errors, random_poses, simulate_cell, CellParams, SimulatedCell};

fn obs(cell: &SimulatedCell) -> Vec<Observation> {
    cell.train.iter().map(|s| s.observation.clone()).collect()
}

/// Held-out error of `cal` and the floor (the true parameters), mm.
fn held_out(cell: &SimulatedCell, cal: &Calibration) -> (ResidualStats, ResidualStats) {
    let floor = ResidualStats::of(&prediction_errors(&cell.model, &cell.truth, &cell.held_out));
    (ResidualStats::of(&prediction_errors(&cell.model, cal, &cell.held_out)), floor)
}

/// The joint ranges (joints 1..4) the held-out observations span: where the cell works.
fn working_volume(cell: &SimulatedCell) -> Vec<[f64; 2]> {
    (0..cell.model.mount_joint)
        .map(|k| {
            let v = cell.held_out.iter().map(|s| s.true_joints_deg[k]);
            [v.clone().fold(f64::INFINITY, f64::min), v.fold(f64::NEG_INFINITY, f64::max)]
        })
        .collect()
}

/// The default options with the cell's working volume.
fn working(cell: &SimulatedCell) -> CalibrateOptions {
    CalibrateOptions { working_volume: Some(working_volume(cell)), ..CalibrateOptions::default() }
}

fn plain() -> CalibrateOptions {
    CalibrateOptions { robust: false, prior: false, ..CalibrateOptions::default() }
}

/// The plain least-squares fit with the cell's working volume.
fn plain_working(cell: &SimulatedCell) -> CalibrateOptions {
    CalibrateOptions { working_volume: Some(working_volume(cell)), ..plain() }
}

/// The calibration observations taken with joint 4 within ±`spread_deg` at every position,
/// the cell then working over ±100°: the narrower the spread, the weaker the joint angles are
/// determined against each other and the worse a plain fit extrapolates to the other
/// orientations.
fn weak_design(seed: u64, spread_deg: f64) -> (SimulatedCell, CellParams) {
    let params = CellParams { seed, roll_spread_deg: spread_deg, ..CellParams::default() };
    (simulate_cell(&params), params)
}

/// Cells 1–40 of every design below: no seed is picked.
const CELLS: std::ops::RangeInclusive<u64> = 1..=40;

/// A design is weak here when its smallest identifiable singular value is below this share of
/// the largest (the paper's design: 6.7–8.2e-3 on these cells; a plain fit of such a weak
/// design can extrapolate to several times the floor's max).
const WEAK_RATIO: f64 = 5.5e-3;

#[test]
fn the_prior_keeps_a_weak_design_near_the_floor() {
    // Joint 4 within ±45°: every cell's weakest direction is weaker than `WEAK_RATIO`.
    let (mut sum_plain, mut sum_map, mut worst_max) = (0.0, 0.0, 0.0f64);
    for seed in CELLS {
        let (cell, _) = weak_design(seed, 45.0);
        let o = obs(&cell);
        let p = calibrate(&cell.model, &o, &plain_working(&cell)).unwrap();
        let m = calibrate(&cell.model, &o, &working(&cell)).unwrap();
        let (gp, floor) = held_out(&cell, &p.calibration);
        let (gm, _) = held_out(&cell, &m.calibration);
        let w = &p.weak_directions[0];
        assert!(w.ratio < WEAK_RATIO, "seed {seed}: the design is weak ({:.1e})", w.ratio);
        assert!(w.description.contains(" against "), "{}", w.description);
        assert!(gm.max_mm <= 1.5 * floor.max_mm, "seed {seed}: max {:.4} vs floor {:.4}", gm.max_mm, floor.max_mm);
        assert!(m.predicted.unwrap().max_mm < p.predicted.unwrap().max_mm, "seed {seed}");
        worst_max = worst_max.max(gm.max_mm / floor.max_mm);
        sum_plain += gp.mean_mm / floor.mean_mm;
        sum_map += gm.mean_mm / floor.mean_mm;
    }
    let n = CELLS.count() as f64;
    eprintln!(
        "±45°: held-out mean over the floor averaged: plain {:.3}, with the prior {:.3}; worst max with the prior {worst_max:.2}",
        sum_plain / n,
        sum_map / n
    );
    assert!(sum_map / n <= 1.1, "{}", sum_map / n);
    assert!(sum_map < sum_plain, "the prior must help where the data are weak");
}

/// Joint 4 within ±20°: a third of [`WEAK_RATIO`]. No prior of the robot's tolerances brings
/// the held-out mean to the floor here (the data do not hold the information); what the
/// calibration must do is say so — the covariance predicts the error it will have, the
/// warning names the weak direction — and show the way out: its suggested poses.
#[test]
fn a_design_too_weak_for_the_prior_is_predicted_warned_and_mended_by_the_suggested_poses() {
    const ADD: usize = 6;
    let (mut measured, mut predicted, mut mended, mut warned) = (0.0, 0.0, 0.0, 0);
    for seed in CELLS {
        let (cell, params) = weak_design(seed, 20.0);
        let o = obs(&cell);
        let opts = CalibrateOptions { suggest_poses: ADD, ..working(&cell) };
        let m = calibrate(&cell.model, &o, &opts).unwrap();
        let (gm, floor) = held_out(&cell, &m.calibration);
        let p = m.predicted.unwrap();
        measured += gm.mean_mm / floor.mean_mm;
        predicted += p.mean_mm / p.floor_mean_mm;
        warned += usize::from(m.warnings.iter().any(|x| x.starts_with("predicted ") && x.contains(" against ")));
        assert_eq!(m.suggested_poses.len(), ADD, "seed {seed}");
        let mut o2 = o.clone();
        for (k, s) in m.suggested_poses.iter().enumerate() {
            o2.push(
                observe_at(&cell, &params, &s.joints_deg, s.sphere_base, k as u64, format!("added-{k}")).observation,
            );
        }
        let again = calibrate(&cell.model, &o2, &working(&cell)).unwrap();
        let (g2, _) = held_out(&cell, &again.calibration);
        mended += g2.mean_mm / floor.mean_mm;
    }
    let n = CELLS.count() as f64;
    let (measured, predicted, mended) = (measured / n, predicted / n, mended / n);
    eprintln!(
        "±20°: held-out mean over the floor with the prior {measured:.3} (predicted {predicted:.3}), \
         {warned} of {n} warned; with the {ADD} suggested poses {mended:.3}"
    );
    assert!((measured / predicted - 1.0).abs() <= 0.05, "{measured} vs predicted {predicted}");
    assert_eq!(warned, CELLS.count(), "every cell is warned");
    assert!(mended <= 1.1 && mended < measured, "{mended}");
}

#[test]
fn a_well_conditioned_design_gets_no_warning_and_the_prior_costs_nothing() {
    for seed in [1, 2, 3] {
        let cell = simulate_cell(&CellParams { seed, ..CellParams::default() });
        let o = obs(&cell);
        let p = calibrate(&cell.model, &o, &plain()).unwrap();
        let m = calibrate(&cell.model, &o, &working(&cell)).unwrap();
        let (gp, floor) = held_out(&cell, &p.calibration);
        let (gm, _) = held_out(&cell, &m.calibration);
        assert!(m.warnings.is_empty(), "seed {seed}: {:?}", m.warnings);
        assert!(m.dropped.is_empty(), "seed {seed}: nothing is gross here: {:?}", m.dropped);
        assert!(gm.mean_mm <= 1.02 * gp.mean_mm.max(floor.mean_mm), "seed {seed}: {} vs {}", gm.mean_mm, gp.mean_mm);
    }
}

/// `count` distinct observation indices and gross offsets of 2–5 mm in random directions,
/// on the tracker reading or on the scanner's sphere center.
fn corrupt(o: &mut [Observation], count: usize, seed: u64) -> Vec<usize> {
    let mut rng = Rng::new(seed);
    let mut picked: Vec<usize> = Vec::new();
    while picked.len() < count {
        let i = (rng.range(0.0, o.len() as f64) as usize).min(o.len() - 1);
        if !picked.contains(&i) {
            picked.push(i);
        }
    }
    for (k, &i) in picked.iter().enumerate() {
        let dir = Vec3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()).normalize();
        let off = dir * rng.range(2.0, 5.0);
        if k % 2 == 0 {
            o[i].center_base += off;
        } else {
            o[i].center_scanner += off;
        }
    }
    picked.sort_unstable();
    picked
}

#[test]
fn gross_observations_are_dropped_named_and_cost_nothing() {
    let mut worst_max = 0.0f64;
    for seed in 1..=20 {
        let cell = simulate_cell(&CellParams { seed, ..CellParams::default() });
        let clean = obs(&cell);
        let c = calibrate(&cell.model, &clean, &CalibrateOptions::default()).unwrap();
        let (gc, _) = held_out(&cell, &c.calibration);
        for count in [1, 2, 3] {
            let mut o = clean.clone();
            let bad = corrupt(&mut o, count, 100 * seed + count as u64);
            let r: CalibrationReport = calibrate(&cell.model, &o, &CalibrateOptions::default()).unwrap();
            let dropped: Vec<usize> = r.dropped.iter().map(|d| d.index).collect();
            assert_eq!(dropped, bad, "seed {seed}, {count} gross: exactly those are reported");
            for d in &r.dropped {
                assert_eq!(d.label, o[d.index].label);
                assert!(d.residual_mm > 1.0 && d.sigmas > 5.0, "{d:?}");
            }
            let (g, _) = held_out(&cell, &r.calibration);
            let (gp, _) = held_out(&cell, &calibrate(&cell.model, &o, &plain()).unwrap().calibration);
            eprintln!(
                "seed {seed}, {count} gross: held-out mean/max clean {:.4}/{:.4}, robust {:.4}/{:.4}, plain {:.4}/{:.4}",
                gc.mean_mm, gc.max_mm, g.mean_mm, g.max_mm, gp.mean_mm, gp.max_mm
            );
            assert!(
                (g.mean_mm / gc.mean_mm - 1.0).abs() <= 0.05,
                "seed {seed}, {count}: mean {} vs {}",
                g.mean_mm,
                gc.mean_mm
            );
            // The max of sixty held-out errors moves more than their mean when a few readings
            // fewer determine the fit.
            assert!(g.max_mm <= 1.1 * gc.max_mm, "seed {seed}, {count}: max {} vs {}", g.max_mm, gc.max_mm);
            worst_max = worst_max.max(g.max_mm / gc.max_mm);
            assert!(gp.mean_mm > 1.3 * gc.mean_mm, "a plain fit should suffer from {count} gross readings");
            // The fit statistics are over the observations kept.
            assert!(r.fit.max_mm < 0.5, "{:?}", r.fit);
        }
    }
    eprintln!("worst held-out max after the drop over the clean set's: {worst_max:.3}");
}

#[test]
fn a_model_that_does_not_fit_is_not_trimmed_to_fit() {
    // A third of the tracker readings off by millimetres is not a few gross readings: nothing is
    // dropped and the warning says what to check.
    let cell = simulate_cell(&CellParams::default());
    let mut o = obs(&cell);
    let bad = corrupt(&mut o, 18, 7);
    assert_eq!(bad.len(), 18);
    let r = calibrate(&cell.model, &o, &CalibrateOptions::default()).unwrap();
    assert!(r.dropped.is_empty(), "{:?}", r.dropped);
    assert!(r.warnings.iter().any(|w| w.contains("too many to be gross readings")), "{:?}", r.warnings);
}

#[test]
fn suggested_poses_beat_random_ones() {
    const ADD: usize = 6;
    let (mut sum_suggested, mut sum_random, mut sum_before) = (0.0, 0.0, 0.0);
    for seed in CELLS {
        let (cell, params) = weak_design(seed, 20.0);
        let o = obs(&cell);
        // Without the prior, where the weak direction shows in the held-out error.
        let opts = CalibrateOptions { suggest_poses: ADD, ..plain_working(&cell) };
        let r = calibrate(&cell.model, &o, &opts).unwrap();
        assert_eq!(r.suggested_poses.len(), ADD);
        // Without the prior the weak direction's consequence is a warning that names it.
        assert!(
            r.warnings.iter().any(|x| x.starts_with("predicted ") && x.contains(" against ")),
            "seed {seed}: {:?}",
            r.warnings
        );
        let mut last = f64::INFINITY;
        for s in &r.suggested_poses {
            cell.model.check_joints(&s.joints_deg).unwrap();
            assert!(s.predicted_max_mm <= last + 1e-12, "each pose lowers the predicted max");
            last = s.predicted_max_mm;
        }
        assert!(last < r.predicted.unwrap().max_mm);
        let with = |extra: Vec<(Vec<f64>, grindvis_core::math::Pt3)>| {
            let mut o2 = o.clone();
            for (k, (q, p)) in extra.into_iter().enumerate() {
                o2.push(observe_at(&cell, &params, &q, p, k as u64, format!("added-{k}")).observation);
            }
            let r2 = calibrate(&cell.model, &o2, &plain_working(&cell)).unwrap();
            held_out(&cell, &r2.calibration)
        };
        let (suggested, floor) =
            with(r.suggested_poses.iter().map(|s| (s.joints_deg.clone(), s.sphere_base)).collect());
        let random_set = random_poses(&cell, &params, ADD, seed);
        assert_eq!(random_set.len(), ADD);
        let (random, _) = with(random_set);
        let (before, _) = held_out(&cell, &r.calibration);
        eprintln!(
            "seed {seed}: held-out max over the floor: before {:.3}, +{ADD} suggested {:.3}, +{ADD} random {:.3}",
            before.max_mm / floor.max_mm,
            suggested.max_mm / floor.max_mm,
            random.max_mm / floor.max_mm
        );
        sum_suggested += suggested.max_mm / floor.max_mm;
        sum_random += random.max_mm / floor.max_mm;
        sum_before += before.max_mm / floor.max_mm;
    }
    let n = CELLS.count() as f64;
    eprintln!(
        "averaged: before {:.3}, suggested {:.3}, random {:.3}",
        sum_before / n,
        sum_suggested / n,
        sum_random / n
    );
    assert!(sum_suggested < sum_random, "suggested {sum_suggested} vs random {sum_random}");
}

#[test]
fn the_predicted_error_matches_the_held_out_error() {
    // The prediction is of the mean and of the median max a held-out set of this size shows;
    // one set's max scatters around the latter.
    let mut max_errors = Vec::new();
    for seed in CELLS {
        let cell = simulate_cell(&CellParams { seed, ..CellParams::default() });
        let r = calibrate(&cell.model, &obs(&cell), &working(&cell)).unwrap();
        let p = r.predicted.unwrap();
        let (got, _) = held_out(&cell, &r.calibration);
        eprintln!(
            "seed {seed}: predicted mean {:.4} max {:.4}, held-out mean {:.4} max {:.4}, cv mean {:.4} max {:.4}",
            p.mean_mm,
            p.max_mm,
            got.mean_mm,
            got.max_mm,
            r.cross_validation.unwrap().mean_mm,
            r.cross_validation.unwrap().max_mm
        );
        assert!((p.mean_mm / got.mean_mm - 1.0).abs() <= 0.3, "seed {seed}: {} vs {}", p.mean_mm, got.mean_mm);
        assert!((p.max_mm / got.max_mm - 1.0).abs() <= 0.4, "seed {seed}: max {} vs {}", p.max_mm, got.max_mm);
        assert!(p.grid_points >= 16);
        max_errors.push((p.max_mm / got.max_mm - 1.0).abs());
    }
    max_errors.sort_by(f64::total_cmp);
    let within = max_errors.iter().filter(|&&e| e <= 0.3).count();
    let median = max_errors[max_errors.len() / 2];
    eprintln!("max predicted within 30 % in {within} of {} cells, median error {median:.3}", max_errors.len());
    assert!(within as f64 >= 0.9 * max_errors.len() as f64 && median <= 0.15, "{max_errors:?}");
}

/// The weak design's figures over many cells, for BENCHMARKS.md (prints, asserts nothing
/// beyond the fits succeeding): `cargo test --release --test calibration_robust -- --ignored
/// --nocapture`. Joint 4 within ±20° … ±100° (the paper's design) while calibrating, ±100° in
/// use.
#[test]
#[ignore]
fn weak_designs_over_forty_cells() {
    for spread in [20.0, 30.0, 45.0, 60.0, 100.0] {
        let (mut plain_mean, mut map_mean, mut map_max, mut above) = (0.0, 0.0, 0.0f64, 0);
        let (mut weakest, mut least_weak) = (f64::INFINITY, 0.0f64);
        let n = CELLS.count() as f64;
        for seed in CELLS {
            let (cell, _) = weak_design(seed, spread);
            let o = obs(&cell);
            let p = calibrate(&cell.model, &o, &plain_working(&cell)).unwrap();
            let m = calibrate(&cell.model, &o, &working(&cell)).unwrap();
            let (gp, floor) = held_out(&cell, &p.calibration);
            let (gm, _) = held_out(&cell, &m.calibration);
            plain_mean += gp.mean_mm / floor.mean_mm / n;
            map_mean += gm.mean_mm / floor.mean_mm / n;
            map_max = map_max.max(gm.max_mm / floor.max_mm);
            above += usize::from(gm.mean_mm > 1.1 * floor.mean_mm);
            let ratio = p.weak_directions.first().map_or(1.0, |w| w.ratio);
            (weakest, least_weak) = (weakest.min(ratio), least_weak.max(ratio));
        }
        eprintln!(
            "±{spread}°, seeds 1–40 (weakest direction {weakest:.1e}–{least_weak:.1e}): held-out mean over the floor \
             averaged: plain {plain_mean:.3}, with the prior {map_mean:.3} ({above} cells above 1.1); with the prior \
             the largest max over the floor {map_max:.2}"
        );
    }
}
