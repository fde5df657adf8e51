use super::*;

#[test]
fn every_family_gives_closed_outward_parts_of_a_real_size() {
    for family in PartFamily::ALL {
        for seed in 0..3 {
            let part = procedural_part(family, seed);
            let m = &part.mesh;
            assert!(m.is_closed_and_consistent(), "{} {seed}: not closed", family.name());
            assert!(m.signed_volume() > 0.0, "{} {seed}: inside out", family.name());
            let e = m.extent();
            let longest = e[0].max(e[1]).max(e[2]);
            assert!((60.0..=220.0).contains(&longest), "{} {seed}: {e:?} mm", family.name());
            assert!(m.triangles.len() < 400_000, "{} {seed}: {} triangles", family.name(), m.triangles.len());
            let c = m.bbox_center();
            assert!(c.iter().all(|x| x.abs() < 1.0), "{} {seed}: center {c:?}", family.name());
        }
    }
}

#[test]
fn the_mesh_lies_on_the_solid_and_symmetries_are_what_they_claim() {
    for family in [PartFamily::Housing, PartFamily::Flange] {
        let (mut exact, mut broken) = (0, 0);
        for seed in 0..6 {
            let part = procedural_part(family, seed);
            let (solid, ..) = build(family, seed);
            // Every vertex on the surface but where a sharp edge is cut (within a cell).
            let off_solid: Vec<f64> = part.mesh.vertices.iter().map(|p| solid.distance(*p).abs()).collect();
            let cut = off_solid.iter().filter(|&&d| d > 1e-3).count();
            let worst = off_solid.iter().copied().fold(0.0, f64::max);
            assert!(
                cut * 100 < off_solid.len() && worst < 0.5,
                "{} {seed}: {cut} vertices off, by up to {worst} mm",
                family.name()
            );
            // The turn that carries the part (all but one feature of it) onto itself.
            let n = match part.symmetry {
                Symmetry::Rotational(n) | Symmetry::AlmostSymmetric(n) => n,
                Symmetry::None => panic!("{} {seed}: no symmetry recorded", family.name()),
            };
            let a = std::f64::consts::TAU / f64::from(n);
            let (s, c) = a.sin_cos();
            let off = part
                .mesh
                .vertices
                .iter()
                .zip(&off_solid)
                .map(|(p, own)| solid.distance([c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]]).abs() - own)
                .fold(0.0, f64::max);
            match part.symmetry {
                Symmetry::Rotational(_) => {
                    assert!(off < 1e-3, "{} {seed}: the {n}-fold turn moves a vertex {off} mm", family.name());
                    exact += 1;
                }
                Symmetry::AlmostSymmetric(_) => {
                    assert!(off > 2.0, "{} {seed}: the feature that breaks the symmetry is missing", family.name());
                    broken += 1;
                }
                Symmetry::None => panic!("{} {seed}: no symmetry recorded", family.name()),
            }
        }
        assert!(exact > 0 && broken > 0, "{}: {exact} symmetric, {broken} almost", family.name());
    }
}

#[test]
fn parts_are_deterministic_and_differ_by_seed() {
    let a = procedural_part(PartFamily::PocketedBlock, 5);
    let b = procedural_part(PartFamily::PocketedBlock, 5);
    let c = procedural_part(PartFamily::PocketedBlock, 6);
    assert_eq!(a.mesh, b.mesh);
    assert_ne!(a.mesh.vertices.len(), c.mesh.vertices.len());
    assert_eq!(random_part(7).family, PartFamily::ALL[2]);
}
