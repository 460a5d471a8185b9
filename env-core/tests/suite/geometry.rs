//! The exact safe interval against brute-force sampling of fin angles, and the paper's
//! closed form (15) on the case it describes.

use finstab_core::config::FinConfig;
use finstab_core::geometry::{
    paper_closed_form_bound, paper_closed_form_inputs, place_sphere, Edge, FinGeometry,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const N_GRID: usize = 20_001;

fn grid(max: f64) -> impl Iterator<Item = f64> {
    (0..N_GRID).map(move |i| -max + 2.0 * max * i as f64 / (N_GRID - 1) as f64)
}

/// Safe components of the grid, as (first, last) safe grid angles.
fn brute_components(geo: &FinGeometry, p: [f64; 3], r: f64, max: f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    let mut open: Option<(f64, f64)> = None;
    for th in grid(max) {
        if geo.clearance(p, r, th) > 0.0 {
            open = Some(match open {
                Some((a, _)) => (a, th),
                None => (th, th),
            });
        } else if let Some(c) = open.take() {
            out.push(c);
        }
    }
    out.extend(open);
    out
}

#[test]
fn safe_interval_agrees_with_brute_force_sampling() {
    let geo = FinGeometry::from_config(&FinConfig::default());
    let max = 20f64.to_radians();
    let cell = 2.0 * max / (N_GRID - 1) as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let (mut full, mut one_sided, mut none, mut split) = (0, 0, 0, 0);
    for _ in 0..600 {
        // Centres in a box around the fin's swept region, radii 0.05–0.5 m.
        let p = [
            rng.random_range(-1.2..2.6),
            rng.random_range(-0.3..1.9),
            rng.random_range(-1.0..1.0),
        ];
        let r = rng.random_range(0.05..0.5);
        let got = geo.allowed_interval(p, r, max);
        let comps = brute_components(&geo, p, r, max);
        match got {
            None => {
                none += 1;
                assert!(
                    comps.iter().all(|(a, b)| b - a < 2.0 * cell),
                    "{p:?} {r}: {comps:?}"
                );
            }
            Some((lo, hi)) => {
                // Every sampled angle inside is safe.
                for th in grid(max).filter(|t| *t >= lo && *t <= hi) {
                    assert!(
                        geo.clearance(p, r, th) > 0.0,
                        "{p:?} {r}: unsafe at {th} in [{lo}, {hi}]"
                    );
                }
                // It is a whole component: just outside (unless at the limit) is unsafe.
                if lo > -max {
                    assert!(
                        geo.clearance(p, r, lo - 1e-7) < 1e-6,
                        "{p:?} {r}: not tight at lo"
                    );
                }
                if hi < max {
                    assert!(
                        geo.clearance(p, r, hi + 1e-7) < 1e-6,
                        "{p:?} {r}: not tight at hi"
                    );
                }
                // It matches one brute-force component to within a grid cell.
                let m = comps
                    .iter()
                    .find(|(a, b)| (a - lo).abs() <= cell + 1e-9 && (b - hi).abs() <= cell + 1e-9);
                assert!(m.is_some(), "{p:?} {r}: [{lo}, {hi}] vs {comps:?}");
                // The choice rule: the component at an end of the range (the longer one if both).
                let ends: Vec<&(f64, f64)> = comps
                    .iter()
                    .filter(|(a, b)| *a <= -max + 1e-12 || *b >= max - 1e-12)
                    .collect();
                if !ends.is_empty() {
                    let best = ends
                        .iter()
                        .max_by(|x, y| (x.1 - x.0).partial_cmp(&(y.1 - y.0)).unwrap())
                        .unwrap();
                    assert!(
                        (best.0 - lo).abs() <= cell + 1e-9 && (best.1 - hi).abs() <= cell + 1e-9
                    );
                }
                if lo == -max && hi == max {
                    full += 1;
                } else if lo == -max || hi == max {
                    one_sided += 1;
                }
                if comps.len() > 1 {
                    split += 1;
                }
            }
        }
    }
    // The sample exercised every case.
    assert!(
        full > 20 && one_sided > 20 && none > 5 && split > 0,
        "{full} {one_sided} {none} {split}"
    );
}

#[test]
fn closed_form_matches_the_thin_fin_with_the_sphere_above_its_edge() {
    // (15) assumes a thin plate and a vertical contact: P straight above the edge. With a
    // negligible thickness and no tilt, the exact bound approaches it.
    let f = FinConfig {
        thickness_m: 1e-9,
        ..FinConfig::default()
    };
    let geo = FinGeometry::from_config(&f);
    let max = 20f64.to_radians();
    for &edge in &[Edge::Leading, Edge::Trailing] {
        for &r in &[0.15, 0.25, 0.40] {
            for &b_deg in &[0.5f64, 1.0, 2.0, 3.0] {
                // Put P at the height the closed form needs for α_fmax = b, above the edge.
                let d = match edge {
                    Edge::Leading => -geo.x_leading(),
                    Edge::Trailing => geo.x_trailing(),
                };
                let x = match edge {
                    Edge::Leading => geo.x_leading(),
                    Edge::Trailing => geo.x_trailing(),
                };
                let z = d * b_deg.to_radians().sin() + r;
                // Upper bound for the leading edge (above it); for the trailing edge the
                // sphere below it limits positive angles.
                let p = match edge {
                    Edge::Leading => [x, 0.8, z],
                    Edge::Trailing => [x, 0.8, -z],
                };
                let (a, alpha, dd) = paper_closed_form_inputs(&geo, p);
                assert!((dd - d).abs() < 1e-12);
                let closed = paper_closed_form_bound(a, alpha, r, dd).unwrap();
                assert!((closed - b_deg.to_radians()).abs() < 1e-12);
                let (lo, hi) = geo.allowed_interval(p, r, max).unwrap();
                assert_eq!(lo, -max);
                // The exact contact is at the rotated edge, which has moved inboard by
                // d(1 − cos α); (15) ignores that offset: agreement to 0.1° at these angles.
                assert!(
                    (hi - closed).abs().to_degrees() < 0.1,
                    "{edge:?} R={r} b={b_deg}: exact {} vs (15) {}",
                    hi.to_degrees(),
                    closed.to_degrees()
                );
                // The horizontal offset of the rotated edge only delays contact (up to the 1e-9 m
                // clearance margin the safe interval keeps).
                assert!(
                    hi >= closed - 1e-8,
                    "the exact bound is never tighter than (15) here"
                );
            }
        }
    }
}

#[test]
fn closed_form_neglects_thickness() {
    // With the real 0.3 m thickness (15) is optimistic: the fin's face reaches the sphere
    // before the thin plate would.
    let geo = FinGeometry::from_config(&FinConfig::default());
    let max = 20f64.to_radians();
    let p = place_sphere(&geo, true, Edge::Leading, 2f64.to_radians(), 0.25, 0.5, 0.0);
    let (a, alpha, d) = paper_closed_form_inputs(&geo, p);
    let closed = paper_closed_form_bound(a, alpha, 0.25, d).unwrap();
    let (_, hi) = geo.allowed_interval(p, 0.25, max).unwrap();
    assert!((hi - 2f64.to_radians()).abs() < 1e-8);
    assert!(
        closed > hi + 5f64.to_radians(),
        "(15) {} vs exact {}",
        closed.to_degrees(),
        hi.to_degrees()
    );
}
