//! Views that leave the pose weakly determined along the part's faces: a thin plate with a
//! pocket, seen from above, constrains its in-plane position only through the pocket's rim
//! and walls. A pose slid a few mm along the plate is a minimum of point-to-plane ICP; the
//! slide search finds the true one by the points it explains, and leaves a right pose alone.

use std::path::Path;

use grindvis_core::math::{rms_between, Iso3};
use grindvis_core::registration::slide::unslide;
use grindvis_core::registration::{icp, register, RegistrationParams, RegistrationTimings, SampleModel, ScanFeatures};
use grindvis_synth::{generate, load_mesh, procedural_part, PartFamily, SceneParams, TriMesh};
use nalgebra::{Translation3, Vector3};

/// The octagonal-pocket plate of `tests/data` at 180 mm, as the sweep takes it.
fn plate() -> TriMesh {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/octagonal_pocket.stl");
    load_mesh(&data).expect("shipped mesh").scaled_to_longest_side(180.0)
}

/// Scenes of the plate under a cell's random conditions ([`SceneParams::random`]) whose
/// views leave the in-plane position weakly determined: from the true pose the whole ICP
/// schedule slides 2.4–2.7 mm along the plate and stays there.
const WEAK_VIEWS: [u64; 3] = [8001, 8012, 8016];

#[test]
fn a_pose_icp_slides_along_the_plate_is_brought_back() {
    let mesh = plate();
    let params = RegistrationParams::default();
    let mut slides = 0;
    for seed in WEAK_VIEWS {
        let scene = generate(&mesh, &SceneParams::random(seed, None));
        let model = SampleModel::build(&scene.sample, &params).unwrap();
        let feats = ScanFeatures::build(&model, &scene.scan, &params, &mut RegistrationTimings::default()).unwrap();
        let truth = scene.scan_from_sample;
        let start = icp::refine(&model, &feats, truth, &params, 50).scan_from_sample;
        let before = rms_between(&scene.sample.points, &start, &truth);
        if before < 0.5 {
            continue;
        }
        slides += 1;
        let u = unslide(&model, &feats, &start, &params)
            .unwrap_or_else(|| panic!("seed {seed}: ICP slid {before:.2} mm off and the search found nothing"));
        let after = rms_between(&scene.sample.points, &u.icp.scan_from_sample, &truth);
        eprintln!(
            "seed {seed}: ICP slid {before:.3} mm off, the search brought it to {after:.4} mm ({:?})",
            u.explained
        );
        assert!(after < 0.2, "seed {seed}: {after:.3} mm off after the search");
        // And a right pose is left where it is.
        if let Some(u) = unslide(&model, &feats, &u.icp.scan_from_sample, &params) {
            let again = rms_between(&scene.sample.points, &u.icp.scan_from_sample, &truth);
            assert!(again < 0.2, "seed {seed}: the search moved a right pose {again:.3} mm off");
        }
    }
    assert!(slides >= 2, "only {slides} of the weak views slid under ICP: the test shows nothing");
}

#[test]
fn register_finds_the_plate_on_weak_views() {
    let mesh = plate();
    let params = RegistrationParams::default();
    for seed in WEAK_VIEWS {
        let scene = generate(&mesh, &SceneParams::random(seed, None));
        let model = SampleModel::build(&scene.sample, &params).unwrap();
        let r = register(&model, &scene.scan, &params).unwrap();
        let off = rms_between(&scene.sample.points, &r.scan_from_sample, &scene.scan_from_sample);
        eprintln!("seed {seed}: registered {off:.4} mm off");
        assert!(off < 0.2, "seed {seed}: {off:.3} mm off");
        // And answered: the gate passes it (a refusal would be safe, but these views are solvable).
        assert_eq!(params.gate.check(&r.quality), Ok(()), "seed {seed}");
    }
}

#[test]
fn the_search_gives_the_same_pose_at_any_thread_count() {
    let mesh = plate();
    let params = RegistrationParams::default();
    // A view the search moves (8016: 2.5 mm from the truth under ICP alone).
    let scene = generate(&mesh, &SceneParams::random(8016, None));
    let model = SampleModel::build(&scene.sample, &params).unwrap();
    let poses: Vec<_> = [1, 2, 3]
        .into_iter()
        .map(|threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let feats =
                    ScanFeatures::build(&model, &scene.scan, &params, &mut RegistrationTimings::default()).unwrap();
                let start = icp::refine(&model, &feats, scene.scan_from_sample, &params, 50).scan_from_sample;
                let moved = unslide(&model, &feats, &start, &params).map(|u| u.icp.scan_from_sample);
                (moved, register(&model, &scene.scan, &params).unwrap().scan_from_sample)
            })
        })
        .collect();
    assert!(poses[0].0.is_some(), "the search must move this view");
    assert_eq!(poses[0], poses[1], "1 and 2 threads");
    assert_eq!(poses[0], poses[2], "1 and 3 threads");
}

/// A housing seen along its pocket: a pose slid 11 mm along the part's length, past the reach
/// of the near grid, explains all but the end of the pocket and the floor beyond it, and ICP
/// stays there. The far grid finds the end again.
#[test]
fn a_pose_slid_by_most_of_a_pocket_is_brought_back() {
    let params = RegistrationParams::default();
    let seed = 9015;
    let part = procedural_part(PartFamily::Housing, seed);
    let scene = generate(&part.mesh, &SceneParams::random(seed, None));
    let model = SampleModel::build(&scene.sample, &params).unwrap();
    let feats = ScanFeatures::build(&model, &scene.scan, &params, &mut RegistrationTimings::default()).unwrap();
    let truth = scene.scan_from_sample;
    let slid = truth * Iso3::from_parts(Translation3::from(Vector3::new(11.4, 0.0, 0.0)), Default::default());
    let start = icp::refine(&model, &feats, slid, &params, 50).scan_from_sample;
    let before = rms_between(&scene.sample.points, &start, &truth);
    assert!(before > 5.0, "ICP alone brought the slid pose back ({before:.2} mm): the test shows nothing");
    let u = unslide(&model, &feats, &start, &params)
        .unwrap_or_else(|| panic!("ICP left the pose {before:.2} mm off and the search found nothing"));
    let after = rms_between(&scene.sample.points, &u.icp.scan_from_sample, &truth);
    eprintln!("slid {before:.2} mm under ICP, {after:.4} mm after the search ({:?})", u.explained);
    assert!(after < 0.2, "{after:.3} mm off after the search");
}
