//! Fin–obstacle geometry: the exact safe interval of a fin angle from the 3-D distance
//! between the fin's equivalent cuboid (rotating about its stock) and the obstacle's
//! equivalent sphere, the paper's closed form (15) for comparison, and the sampler that
//! places a sphere so that the exact bound takes a chosen value.
//!
//! # Frame
//! Each fin has its own frame: origin on the stock (the rotation axis) where it leaves the
//! hull, **x aft** along the chord, **y outboard** along the span, **z up**. A fin's own
//! angle θ is positive when the **leading edge goes up**. At θ = 0 the fin occupies the
//! cuboid `x ∈ [-f·c, (1-f)·c]`, `y ∈ [0, span]`, `z ∈ [-t/2, t/2]` (c chord, f stock
//! fraction, t thickness); at θ it is that cuboid rotated by θ about the y axis, a body
//! point (x, z) going to (x cos θ + z sin θ, −x sin θ + z cos θ).
//!
//! The frame is mirrored for port and starboard fins (y always points outboard), so the same
//! geometry serves all four fins; [`crate::fins::own_to_pair_interval`] maps a fin's own
//! safe interval to its pair's angle.
//!
//! # Safe interval
//! The clearance `c(θ) = dist(P, cuboid(θ)) − R` is Lipschitz in θ with constant
//! ρ = |(P_x, P_z)| (P moves on a circle of radius ρ in the fin's body frame). Starting
//! from a safe angle, stepping by `c(θ)/ρ` can never jump over a root ("sphere tracing" in
//! angle), so the interval found is certified safe (clearance ≥ a tiny margin everywhere
//! in it), and tight to ~1e-10 rad.

use crate::config::FinConfig;
/// The own/pair angle mapping, which lives in [`crate::fins`] (re-exported here, where it
/// used to be).
pub use crate::fins::{own_angle, own_to_pair_interval};

/// Clearance margin kept inside every safe interval, m: the shield keeps the fin at least
/// this far from the sphere, so rounding can never turn a boundary angle into contact.
pub const SAFE_MARGIN_M: f64 = 1e-9;

/// Tolerance of the root search on the clearance, m.
const ROOT_TOL_M: f64 = 1e-12;

/// The fin's equivalent cuboid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FinGeometry {
    /// Chord c, m.
    pub chord_m: f64,
    /// Span, m.
    pub span_m: f64,
    /// Thickness t, m.
    pub thickness_m: f64,
    /// Stock position behind the leading edge as a fraction f of the chord.
    pub stock_fraction: f64,
}

impl FinGeometry {
    /// The geometry of a [`FinConfig`].
    pub fn from_config(f: &FinConfig) -> Self {
        FinGeometry {
            chord_m: f.chord_m,
            span_m: f.span_m,
            thickness_m: f.thickness_m,
            stock_fraction: f.stock_fraction,
        }
    }

    /// x of the leading edge (negative), m.
    pub fn x_leading(&self) -> f64 {
        -self.stock_fraction * self.chord_m
    }

    /// x of the trailing edge (positive), m.
    pub fn x_trailing(&self) -> f64 {
        (1.0 - self.stock_fraction) * self.chord_m
    }

    /// Distance from a point `p` (fin frame, m) to the fin's cuboid at own angle `theta`
    /// (rad); 0 if the point is inside.
    pub fn distance(&self, p: [f64; 3], theta: f64) -> f64 {
        let (s, c) = theta.sin_cos();
        // Fin frame -> body frame (inverse rotation).
        let xb = p[0] * c - p[2] * s;
        let zb = p[0] * s + p[2] * c;
        let half_t = 0.5 * self.thickness_m;
        let dx = (self.x_leading() - xb).max(xb - self.x_trailing()).max(0.0);
        let dy = (-p[1]).max(p[1] - self.span_m).max(0.0);
        let dz = (-half_t - zb).max(zb - half_t).max(0.0);
        (dx * dx + dy * dy + dz * dz).sqrt()
    }

    /// Clearance between the fin at own angle `theta` (rad) and a sphere of radius `r` (m)
    /// centred at `p` (fin frame, m): distance minus radius, m. Negative is penetration.
    pub fn clearance(&self, p: [f64; 3], r: f64, theta: f64) -> f64 {
        self.distance(p, theta) - r
    }

    /// The safe own-angle interval for a sphere (`center`, `radius`) within the mechanical
    /// limit `[-max, max]` (rad): the connected set of safe angles that contains one end of
    /// the range (the longer one if both ends are safe and the safe set is split), or the
    /// longest interior safe interval if neither end is safe. `None` if no angle is safe.
    ///
    /// Every angle of the returned interval has clearance ≥ [`SAFE_MARGIN_M`].
    pub fn allowed_interval(&self, center: [f64; 3], radius: f64, max: f64) -> Option<(f64, f64)> {
        let lip = self.lipschitz(center);
        let g = |th: f64| self.clearance(center, radius, th) - SAFE_MARGIN_M;
        if g(-max) > 0.0 {
            let hi = trace(&g, -max, max, lip);
            if hi >= max {
                return Some((-max, max));
            }
            let low_part = (-max, hi);
            if g(max) > 0.0 {
                let lo = trace(&g, max, -max, lip);
                if max - lo > hi + max {
                    return Some((lo, max));
                }
            }
            return Some(low_part);
        }
        if g(max) > 0.0 {
            let lo = trace(&g, max, -max, lip);
            return Some((lo, max));
        }
        self.interior_interval(&g, max, lip)
    }

    /// Lipschitz constant of the clearance in θ for a sphere centred at `p`, m/rad.
    fn lipschitz(&self, p: [f64; 3]) -> f64 {
        (p[0] * p[0] + p[2] * p[2]).sqrt() * (1.0 + 1e-9) + 1e-300
    }

    /// Longest safe interval strictly inside the range (both ends unsafe): a scan on a grid
    /// of 4096 cells (skipping cells the Lipschitz bound proves unsafe), tracing outwards
    /// from every safe grid point. Safe intervals narrower than a grid cell
    /// (2·max/4096) can be missed; that only matters for user-placed spheres that almost
    /// pinch the fin.
    fn interior_interval(&self, g: &dyn Fn(f64) -> f64, max: f64, lip: f64) -> Option<(f64, f64)> {
        let n = 4096usize;
        let cell = 2.0 * max / n as f64;
        let mut best: Option<(f64, f64)> = None;
        let mut i = 0usize;
        while i <= n {
            let th = -max + cell * i as f64;
            let v = g(th);
            if v > 0.0 {
                let lo = trace(g, th, -max, lip);
                let hi = trace(g, th, max, lip);
                if best.is_none_or(|(a, b)| hi - lo > b - a) {
                    best = Some((lo, hi));
                }
                i = i.max(((hi + max) / cell).floor() as usize) + 1;
            } else {
                i += ((-v / lip / cell).floor() as usize).max(1);
            }
        }
        best
    }
}

/// Sphere tracing from a safe angle `from` (g(from) > 0) towards `to`: the farthest angle
/// reached before the first root of `g`, or `to` if there is none. Each step is `g/lip`,
/// the distance to the nearest possible root, so a root is never passed and every angle
/// between `from` and the result has g ≥ 0 (up to rounding, far below
/// [`SAFE_MARGIN_M`]). A tangential contact converges slowly; the iteration cap then
/// returns a safe but slightly conservative angle.
fn trace(g: &dyn Fn(f64) -> f64, from: f64, to: f64, lip: f64) -> f64 {
    let dir = if to >= from { 1.0 } else { -1.0 };
    let mut th = from;
    for _ in 0..100_000 {
        let v = g(th);
        if v <= ROOT_TOL_M {
            return th;
        }
        let step = v / lip;
        if step >= (to - th) * dir {
            return to;
        }
        th += dir * step;
    }
    th
}

/// The paper's closed form (15): α_fmax = arcsin((a cos α − R)/d), rad, with `a` the distance
/// OP from the fin axis to the sphere centre (m), `alpha` the angle ∠EPO between the vertical
/// through P and OP (rad), `r` the sphere radius (m) and `d` the fin's length from the axis to
/// the edge facing the obstacle (m). `None` outside arcsin's domain.
///
/// It treats the fin as a thin plate and the contact as vertical: a cos α is the height of P
/// above the fin plane, and the edge at distance d rises by d sin α_f. It neglects the
/// thickness and the chord-wise offset between P and the edge, so it agrees with
/// [`FinGeometry::allowed_interval`] only for a thin fin with P above its edge (tested).
pub fn paper_closed_form_bound(a: f64, alpha: f64, r: f64, d: f64) -> Option<f64> {
    let arg = (a * alpha.cos() - r) / d;
    if (-1.0..=1.0).contains(&arg) {
        Some(arg.asin())
    } else {
        None
    }
}

/// The inputs of (15) for a sphere centre `p` in the fin frame: `(a, alpha, d)` with a = |OP|
/// in the plane of rotation, alpha the angle between the vertical and OP, and d the lever of
/// the edge on P's side (leading edge if P is forward of the stock).
pub fn paper_closed_form_inputs(geo: &FinGeometry, p: [f64; 3]) -> (f64, f64, f64) {
    let a = (p[0] * p[0] + p[2] * p[2]).sqrt();
    let alpha = if a > 0.0 {
        (p[2].abs() / a).acos()
    } else {
        0.0
    };
    let d = if p[0] < 0.0 {
        -geo.x_leading()
    } else {
        geo.x_trailing()
    };
    (a, alpha, d)
}

/// Which edge of the fin faces the obstacle when it is placed by [`place_sphere`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Edge {
    /// The leading edge (forward of the stock, lever f·c).
    Leading,
    /// The trailing edge (aft of the stock, lever (1−f)·c).
    Trailing,
}

/// Places a sphere of radius `r` so that the fin, rotating towards it, first touches it at own
/// angle `contact` (rad): on the edge `edge`, at span fraction `y_frac` ∈ [0, 1], with the
/// contact direction tilted by `tilt` ∈ [0, 1] of the way from the face normal towards the
/// edge's critical angle (0 = straight above/below the edge).
///
/// `upper = true` places it where positive own angles move the fin into it (above the
/// leading edge, or below the trailing edge): the safe interval is then `[-max, contact]`.
/// `upper = false` mirrors it: the safe interval is `[contact, max]` (pass a negative
/// `contact` for a bound of the same size).
pub fn place_sphere(
    geo: &FinGeometry,
    upper: bool,
    edge: Edge,
    contact: f64,
    r: f64,
    y_frac: f64,
    tilt: f64,
) -> [f64; 3] {
    let half_t = 0.5 * geo.thickness_m;
    let (xc, lever) = match edge {
        Edge::Leading => (geo.x_leading(), -geo.x_leading()),
        Edge::Trailing => (geo.x_trailing(), geo.x_trailing()),
    };
    // Upper: LE top corner or TE bottom corner; lower: LE bottom or TE top.
    let zc = match (upper, edge) {
        (true, Edge::Leading) | (false, Edge::Trailing) => half_t,
        (true, Edge::Trailing) | (false, Edge::Leading) => -half_t,
    };
    // Normal cone of the corner: between the z face normal (sign of zc) and the x face normal
    // (sign of xc). The corner's velocity under rotation towards the sphere is (±t/2, ±lever)
    // in (x, z); the contact stays a first contact while the normal is within
    // atan(lever / (t/2)) of the z normal; use a fraction of that.
    let psi_crit = (lever / half_t).atan();
    let psi = tilt.clamp(0.0, 1.0) * 0.8 * psi_crit;
    let nx = xc.signum() * psi.sin();
    let nz = zc.signum() * psi.cos();
    // Rotate corner and normal from the body frame to the fin frame at the contact angle.
    let (s, c) = contact.sin_cos();
    let rot = |x: f64, z: f64| (x * c + z * s, -x * s + z * c);
    let (cx, cz) = rot(xc, zc);
    let (mx, mz) = rot(nx, nz);
    let y = y_frac.clamp(0.0, 1.0) * geo.span_m;
    [cx + r * mx, y, cz + r * mz]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geo() -> FinGeometry {
        FinGeometry::from_config(&FinConfig::default())
    }

    #[test]
    fn distance_is_zero_inside_and_rotates_with_the_fin() {
        let g = geo();
        assert_eq!(g.distance([0.0, 0.5, 0.0], 0.3), 0.0);
        // A point 1 m above the stock: distance 1 - t/2 at θ = 0.
        assert!((g.distance([0.0, 0.5, 1.0], 0.0) - (1.0 - 0.15)).abs() < 1e-12);
        // Leading edge up: a point just above the leading edge gets closer.
        let p = [g.x_leading(), 0.5, 0.4];
        assert!(g.distance(p, 0.1) < g.distance(p, 0.0));
        assert!(g.distance(p, -0.1) > g.distance(p, 0.0));
    }

    #[test]
    fn placed_sphere_touches_at_the_contact_angle() {
        let g = geo();
        let max = 20f64.to_radians();
        for &upper in &[true, false] {
            for &edge in &[Edge::Leading, Edge::Trailing] {
                for &b_deg in &[-0.5f64, 0.0, 2.0, 7.0] {
                    for &tilt in &[0.0, 0.5, 1.0] {
                        let b = if upper {
                            b_deg.to_radians()
                        } else {
                            -b_deg.to_radians()
                        };
                        let p = place_sphere(&g, upper, edge, b, 0.3, 0.5, tilt);
                        assert!(g.clearance(p, 0.3, b).abs() < 1e-12);
                        let (lo, hi) = g.allowed_interval(p, 0.3, max).unwrap();
                        if upper {
                            assert_eq!(lo, -max);
                            assert!(
                                (hi - b).abs() < 1e-8,
                                "{upper} {edge:?} {b_deg} {tilt}: {hi} vs {b}"
                            );
                        } else {
                            assert_eq!(hi, max);
                            assert!(
                                (lo - b).abs() < 1e-8,
                                "{upper} {edge:?} {b_deg} {tilt}: {lo} vs {b}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn far_obstacle_leaves_the_full_range() {
        let g = geo();
        let m = 0.35;
        assert_eq!(g.allowed_interval([0.0, 0.5, 5.0], 0.3, m), Some((-m, m)));
    }

    #[test]
    fn obstacle_at_the_stock_leaves_nothing() {
        let g = geo();
        assert_eq!(g.allowed_interval([0.0, 0.5, 0.0], 0.3, 0.35), None);
    }
}
