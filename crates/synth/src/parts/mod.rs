//! Procedural parts: machined housings, pocketed blocks, angle blocks, flanges and castings,
//! each drawn from a seed with its own sizes and features, meshed from a constructive solid
//! ([`solid`]) by surface nets ([`nets`]).
//!
//! Families and what they test:
//! - [`PartFamily::Housing`]: a filleted box on a base plate with a pocket and bolt holes —
//!   exactly symmetric under a half turn about its axis (two poses explain any scan), or
//!   symmetric but for one boss ([`Symmetry::AlmostSymmetric`]: one pose is right);
//! - [`PartFamily::PocketedBlock`]: a chamfered block with pockets and holes at random places;
//! - [`PartFamily::AngleBlock`]: an L with a filleted inner corner, holes in both legs and
//!   an optional gusset;
//! - [`PartFamily::Flange`]: a disc with a hub, a bore and a bolt circle — `n`-fold
//!   symmetric, or but for one flat on the rim;
//! - [`PartFamily::Casting`]: smooth blobs joined by ribs, on a machined flat.

mod nets;
mod solid;

use solid::Solid;

use crate::vec3::V3;
use grindvis_core::mesh::TriMesh;
use grindvis_core::rng::Rng;

/// The kind of a procedural part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PartFamily {
    /// Filleted box on a base plate, with a pocket and bolt holes.
    Housing,
    /// Chamfered block with pockets and holes at random places.
    PocketedBlock,
    /// L-shaped bracket with a filleted inner corner.
    AngleBlock,
    /// Disc with a hub, a bore and a bolt circle.
    Flange,
    /// Smooth blobs joined by ribs, on a machined flat.
    Casting,
}

impl PartFamily {
    /// Every family, in a fixed order.
    pub const ALL: [PartFamily; 5] = [
        PartFamily::Housing,
        PartFamily::PocketedBlock,
        PartFamily::AngleBlock,
        PartFamily::Flange,
        PartFamily::Casting,
    ];

    /// A short lower-case name (`"housing"`, `"pocketed block"`, …).
    pub fn name(self) -> &'static str {
        match self {
            PartFamily::Housing => "housing",
            PartFamily::PocketedBlock => "pocketed block",
            PartFamily::AngleBlock => "angle block",
            PartFamily::Flange => "flange",
            PartFamily::Casting => "casting",
        }
    }
}

/// The rigid symmetries of a part: motions that carry it onto itself, so that scans of it
/// may not determine the pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Symmetry {
    /// No rigid symmetry.
    None,
    /// `n`-fold rotation about the part's z axis through its bounding-box center (n ≥ 2).
    Rotational(u32),
    /// `n`-fold symmetric about the z axis but for one small feature: one pose is right, its
    /// twins are nearly as good.
    AlmostSymmetric(u32),
}

/// A generated part: its mesh (mm, outward, closed) and what it is.
#[derive(Debug, Clone)]
pub struct ProceduralPart {
    /// Family it was drawn from.
    pub family: PartFamily,
    /// Its rigid symmetry.
    pub symmetry: Symmetry,
    /// The closed surface mesh (mm), bounding-box center near the origin.
    pub mesh: TriMesh,
}

/// The part of `family` drawn from `seed` (deterministic), meshed on a grid of about
/// 1/140 of its longest side (≈ 1 mm for a 140 mm part).
pub fn procedural_part(family: PartFamily, seed: u64) -> ProceduralPart {
    let (solid, lo, hi, symmetry) = build(family, seed);
    let longest = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
    let mut mesh = nets::mesh_solid(&solid, lo, hi, (longest / 140.0).max(0.3));
    if symmetry == Symmetry::None {
        let c = mesh.bbox_center();
        mesh = mesh.transformed(&grindvis_core::math::Iso3::translation(-c[0], -c[1], -c[2]));
    }
    ProceduralPart { family, symmetry, mesh }
}

/// The solid of `family` drawn from `seed`, its bounds and symmetry.
fn build(family: PartFamily, seed: u64) -> Built {
    let mut rng = Rng::stream(seed, 0x9a27 + family as u64);
    match family {
        PartFamily::Housing => housing(&mut rng),
        PartFamily::PocketedBlock => pocketed_block(&mut rng),
        PartFamily::AngleBlock => angle_block(&mut rng),
        PartFamily::Flange => flange(&mut rng),
        PartFamily::Casting => casting(&mut rng),
    }
}

/// A part whose symmetry is known by construction: a 120 × 70 × 30 mm box (edges rounded by
/// 2 mm) with a Ø30 × 12 mm boss in the middle of its top face (+z) — exactly symmetric under
/// a half turn about z — and, with `hole`, a blind Ø8 × 10 mm hole in the top face 35 mm off
/// centre, which breaks that symmetry where a scan sees the top. Meshed like
/// [`procedural_part`]; the box's center is the origin.
pub fn boss_box(hole: bool) -> ProceduralPart {
    let body = boxed([0.0; 3], [60.0, 35.0, 15.0], 2.0);
    let boss = Solid::CylinderZ { center: [0.0, 0.0, 20.5], radius: 15.0, height: 13.0 };
    let mut solid = Solid::Union(vec![body, boss], 1.0);
    let symmetry = if hole {
        let bore = Solid::CylinderZ { center: [35.0, 15.0, 15.0], radius: 4.0, height: 20.0 };
        solid = Solid::Difference(Box::new(solid), vec![bore], 0.0);
        Symmetry::AlmostSymmetric(2)
    } else {
        Symmetry::Rotational(2)
    };
    let (lo, hi) = ([-61.0, -36.0, -16.0], [61.0, 36.0, 28.0]);
    let mesh = nets::mesh_solid(&solid, lo, hi, 122.0 / 140.0);
    ProceduralPart { family: PartFamily::Housing, symmetry, mesh }
}

/// A part with a translational repeat known by construction: a 200 × 80 × 10 mm plate (edges
/// rounded by 1.5 mm) with five Ø10 mm through holes in a row 10 mm off its long centre
/// line, at [`HOLE_PLATE_PITCH_MM`] along x from x = −80 mm. Shifted by the pitch, four of
/// the holes land on holes and four fifths of the plate on the plate; no rigid motion
/// carries it wholly onto itself (the row is off both centre lines, so no half turn does).
/// Meshed like [`procedural_part`]; the plate's center is the origin.
pub fn hole_plate() -> ProceduralPart {
    let body = boxed([0.0; 3], [100.0, 40.0, 5.0], 1.5);
    let holes = (0..5)
        .map(|k| Solid::CylinderZ {
            center: [-80.0 + f64::from(k) * HOLE_PLATE_PITCH_MM, 10.0, 0.0],
            radius: 5.0,
            height: 14.0,
        })
        .collect();
    let solid = Solid::Difference(Box::new(body), holes, 0.0);
    let (lo, hi) = ([-101.0, -41.0, -6.0], [101.0, 41.0, 6.0]);
    let mesh = nets::mesh_solid(&solid, lo, hi, 0.8);
    ProceduralPart { family: PartFamily::PocketedBlock, symmetry: Symmetry::None, mesh }
}

/// Pitch (mm) of [`hole_plate`]'s holes.
pub const HOLE_PLATE_PITCH_MM: f64 = 36.0;

/// A part of a family chosen by `seed` (each family equally often over consecutive seeds).
pub fn random_part(seed: u64) -> ProceduralPart {
    procedural_part(PartFamily::ALL[(seed % PartFamily::ALL.len() as u64) as usize], seed)
}

fn boxed(center: V3, half: V3, radius: f64) -> Solid {
    Solid::Box { center, half, radius }
}

fn hole_z(x: f64, y: f64, radius: f64) -> Solid {
    Solid::CylinderZ { center: [x, y, 0.0], radius, height: 1000.0 }
}

/// The chamfer of the edge where the faces with outward normals `a` and `b` meet at the
/// point `edge` (on both faces): the half-space cutting `c` mm off each face.
fn chamfer(a: V3, b: V3, edge: V3, c: f64) -> Solid {
    let n = [0, 1, 2].map(|k| (a[k] + b[k]) / 2f64.sqrt());
    let on_plane = [0, 1, 2].map(|k| edge[k] - c * a[k]);
    Solid::HalfSpace { n, offset: n[0] * on_plane[0] + n[1] * on_plane[1] + n[2] * on_plane[2] }
}

/// What a family builder returns: the solid, the corners of a box that holds it (mm) and its
/// symmetry.
type Built = (Solid, V3, V3, Symmetry);

/// The box `±half` (mm) about the origin, as builder bounds.
fn centered(half: V3) -> (V3, V3) {
    (half.map(|x| -x), half)
}

fn housing(rng: &mut Rng) -> Built {
    let l = rng.range(90.0, 160.0);
    let w = l * rng.range(0.45, 0.8);
    let h = rng.range(25.0, 55.0);
    let plate_t = rng.range(6.0, 10.0);
    let (hl, hw, hh) = (0.5 * l, 0.5 * w, 0.5 * h);
    let rim = rng.range(8.0, 14.0).min(0.2 * hw);
    let z0 = -hh; // bottom of the plate
    let body = boxed(
        [0.0, 0.0, z0 + plate_t + 0.5 * (h - plate_t) - 0.5],
        [hl - rim, hw - rim, 0.5 * (h - plate_t) + 0.5],
        rng.range(2.0, 5.0),
    );
    let plate = boxed([0.0, 0.0, z0 + 0.5 * plate_t], [hl, hw, 0.5 * plate_t], rng.range(1.0, 3.0));
    let wall = rng.range(5.0, 9.0).min(0.2 * hw);
    let depth = (h - plate_t) * rng.range(0.3, 0.6);
    let pocket = boxed(
        [0.0, 0.0, hh],
        [hl - rim - wall, hw - rim - wall, depth],
        rng.range(3.0, 0.9 * (hw - rim - wall).min(8.0)),
    );
    let r_hole = rim * rng.range(0.2, 0.3);
    let (hx, hy) = (hl - 0.5 * rim, hw - 0.5 * rim);
    let mut cuts = vec![pocket];
    for (sx, sy) in [(1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)] {
        cuts.push(hole_z(sx * hx, sy * hy, r_hole));
    }
    let fillet = rng.range(1.5, 4.0);
    let mut solid = Solid::Difference(Box::new(Solid::Union(vec![plate, body], fillet)), cuts, 0.0);
    let symmetry = if rng.below(2) == 0 {
        Symmetry::Rotational(2)
    } else {
        // One boss on one side wall breaks the half-turn symmetry.
        let r = rng.range(5.0, 9.0);
        let x = rng.range(-0.4, 0.4) * (hl - rim);
        let boss = Solid::CylinderY {
            center: [x, hw - rim + 2.0, z0 + plate_t + 0.55 * (h - plate_t)],
            radius: r,
            height: 8.0,
        };
        solid = Solid::Union(vec![solid, boss], 1.5);
        Symmetry::AlmostSymmetric(2)
    };
    let (lo, hi) = centered([hl + 1.0, hw + 1.0, hh + 1.0]);
    (solid, lo, hi, symmetry)
}

fn pocketed_block(rng: &mut Rng) -> Built {
    let l = rng.range(80.0, 150.0);
    let w = l * rng.range(0.4, 0.75);
    let h = rng.range(20.0, 45.0);
    let (hl, hw, hh) = (0.5 * l, 0.5 * w, 0.5 * h);
    let c = rng.range(1.0, 3.0);
    let mut parts = vec![boxed([0.0; 3], [hl, hw, hh], 0.0)];
    for (a, e) in [
        ([1.0, 0.0, 0.0], [hl, 0.0, hh]),
        ([-1.0, 0.0, 0.0], [-hl, 0.0, hh]),
        ([0.0, 1.0, 0.0], [0.0, hw, hh]),
        ([0.0, -1.0, 0.0], [0.0, -hw, hh]),
    ] {
        parts.push(chamfer(a, [0.0, 0.0, 1.0], e, c));
    }
    let block = Solid::Intersection(parts);
    let mut cuts = Vec::new();
    let mut taken: Vec<(f64, f64, f64, f64)> = Vec::new();
    for _ in 0..1 + rng.below(3) {
        // A pocket clear of the others and of the outer walls (8 tries).
        for _ in 0..8 {
            let (px, py) = (rng.range(8.0, 0.35 * l), rng.range(6.0, 0.4 * w));
            let (cx, cy) =
                (rng.range(-1.0, 1.0) * (hl - px - 6.0).max(0.0), rng.range(-1.0, 1.0) * (hw - py - 6.0).max(0.0));
            if taken.iter().all(|&(x, y, a, b)| (cx - x).abs() > px + a + 4.0 || (cy - y).abs() > py + b + 4.0) {
                let depth = rng.range(3.0, 0.6 * h);
                cuts.push(boxed([cx, cy, hh], [px, py, depth], rng.range(2.0, 0.9 * px.min(py).min(6.0))));
                taken.push((cx, cy, px, py));
                break;
            }
        }
    }
    for _ in 0..rng.below(4) {
        let r = rng.range(2.5, 6.0);
        let (x, y) = (rng.range(-1.0, 1.0) * (hl - r - 4.0), rng.range(-1.0, 1.0) * (hw - r - 4.0));
        if taken.iter().all(|&(cx, cy, a, b)| (x - cx).abs() > a + r + 2.0 || (y - cy).abs() > b + r + 2.0) {
            cuts.push(hole_z(x, y, r));
        }
    }
    let solid = Solid::Difference(Box::new(block), cuts, rng.range(0.0, 1.0));
    let (lo, hi) = centered([hl + 1.0, hw + 1.0, hh + 1.0]);
    (solid, lo, hi, Symmetry::None)
}

fn angle_block(rng: &mut Rng) -> Built {
    let l = rng.range(70.0, 130.0);
    let w = rng.range(40.0, 90.0);
    let up = rng.range(40.0, 90.0);
    let t = rng.range(8.0, 16.0);
    let (hl, hw, hu) = (0.5 * l, 0.5 * w, 0.5 * up);
    let base = boxed([0.0, 0.0, -hu + 0.5 * t], [hl, hw, 0.5 * t], rng.range(0.5, 2.0));
    let upright = boxed([-hl + 0.5 * t, 0.0, 0.0], [0.5 * t, hw, hu], rng.range(0.5, 2.0));
    let mut members = vec![base, upright];
    let gusset = rng.below(2) == 0;
    if gusset {
        // A gusset in the middle: a thin plate cut on the diagonal.
        let g = rng.range(0.4, 0.7);
        let (a, b) = (g * (l - t), g * (up - t));
        let plate = boxed([-hl + t + 0.5 * a, 0.0, -hu + t + 0.5 * b], [0.5 * a, rng.range(2.5, 4.5), 0.5 * b], 0.0);
        let n = [b, 0.0, a].map(|x| x / (a * a + b * b).sqrt());
        let corner = [-hl + t, 0.0, -hu + t];
        let offset = n[0] * (corner[0] + a) + n[2] * corner[2];
        members.push(Solid::Intersection(vec![plate, Solid::HalfSpace { n, offset }]));
    }
    let body = Solid::Union(members, rng.range(3.0, 8.0));
    let mut cuts = Vec::new();
    let r = rng.range(3.0, 6.0);
    // Two holes beside a gusset, one or two without.
    let n_holes = if gusset { 2 } else { 1 + rng.below(2) };
    for k in 0..n_holes {
        let y = if n_holes == 1 { 0.0 } else { (2.0 * k as f64 - 1.0) * 0.45 * hw };
        cuts.push(hole_z(rng.range(0.1, 0.6) * hl, y, r));
        cuts.push(Solid::CylinderX { center: [0.0, y, rng.range(0.0, 0.6) * hu], radius: r, height: 1000.0 });
    }
    let solid = Solid::Difference(Box::new(body), cuts, 0.0);
    let (lo, hi) = centered([hl + 1.0, hw + 1.0, hu + 1.0]);
    (solid, lo, hi, Symmetry::None)
}

fn flange(rng: &mut Rng) -> Built {
    let r = rng.range(40.0, 75.0);
    let t = rng.range(10.0, 20.0);
    let hub_h = rng.range(10.0, 30.0);
    let hub_r = r * rng.range(0.4, 0.6);
    let total = t + hub_h;
    let z0 = -0.5 * total;
    let disc = Solid::CylinderZ { center: [0.0, 0.0, z0 + 0.5 * t], radius: r, height: t };
    let hub = Solid::CylinderZ { center: [0.0, 0.0, z0 + t + 0.5 * hub_h - 1.0], radius: hub_r, height: hub_h + 2.0 };
    let body = Solid::Union(vec![disc, hub], rng.range(2.0, 5.0));
    let n = [4u32, 6, 8][rng.below(3)];
    let bolt = rng.range(3.0, 0.08 * r + 2.0);
    let circle = 0.5 * (hub_r + r);
    let mut cuts = vec![hole_z(0.0, 0.0, hub_r * rng.range(0.35, 0.7))];
    for k in 0..n {
        let a = std::f64::consts::TAU * f64::from(k) / f64::from(n);
        cuts.push(hole_z(circle * a.cos(), circle * a.sin(), bolt));
    }
    let symmetry = if rng.below(2) == 0 {
        Symmetry::Rotational(n)
    } else {
        // One flat milled on the rim, between two bolt holes.
        let a = std::f64::consts::PI / f64::from(n);
        let depth = rng.range(3.0, 0.5 * (r - circle - bolt).max(3.5));
        // The cut is the half-space beyond `r − depth` along the direction `a`.
        cuts.push(Solid::HalfSpace { n: [-a.cos(), -a.sin(), 0.0], offset: -(r - depth) });
        Symmetry::AlmostSymmetric(n)
    };
    let solid = Solid::Difference(Box::new(body), cuts, 0.0);
    let (lo, hi) = centered([r + 1.0, r + 1.0, 0.5 * total + 1.0]);
    (solid, lo, hi, symmetry)
}

fn casting(rng: &mut Rng) -> Built {
    let blobs = 3 + rng.below(4);
    let mut centers: Vec<V3> = Vec::new();
    let mut parts = Vec::new();
    for i in 0..blobs {
        let c = if i == 0 {
            [0.0; 3]
        } else {
            // Next to an earlier blob, so the casting is one piece.
            let o = centers[rng.below(centers.len())];
            let d = rng.unit_vector();
            let s = rng.range(20.0, 40.0);
            [o[0] + s * d[0], o[1] + s * d[1], (o[2] + 0.4 * s * d[2]).clamp(-10.0, 10.0)]
        };
        let radii = [rng.range(15.0, 35.0), rng.range(12.0, 30.0), rng.range(10.0, 20.0)];
        parts.push(Solid::Ellipsoid { center: c, radii });
        centers.push(c);
    }
    for _ in 0..1 + rng.below(3) {
        let (a, b) = (centers[rng.below(blobs)], centers[rng.below(blobs)]);
        if a != b {
            parts.push(Solid::Capsule { a, b, radius: rng.range(3.0, 6.0) });
        }
    }
    let body = Solid::Union(parts, rng.range(5.0, 12.0));
    // A machined flat underneath.
    let floor = rng.range(-12.0, -6.0);
    let solid = Solid::Intersection(vec![body, Solid::HalfSpace { n: [0.0, 0.0, -1.0], offset: -floor }]);
    // Every blob lies within 35 mm (+ the blend) of its center.
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for c in &centers {
        for k in 0..3 {
            lo[k] = lo[k].min(c[k] - 42.0);
            hi[k] = hi[k].max(c[k] + 42.0);
        }
    }
    lo[2] = lo[2].max(floor - 1.0);
    (solid, lo, hi, Symmetry::None)
}

#[cfg(test)]
mod tests;
