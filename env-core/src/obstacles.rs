//! Obstacle encounters: when they happen, on which fin, the sphere, the safe interval they
//! impose, and the contact they can make.
//!
//! An encounter has a warning start t_w, a start t_s = t_w + warning and an end
//! t_e = t_s + duration. The obstacle is physically at the fin (contact possible) for
//! t ∈ [t_s, t_e). It is known (announced in the observation) from t_w.
//!
//! # Arrivals
//! - `poisson`: from t = 0, and after each encounter's end, the next warning starts after an
//!   exponential gap of mean `mean_gap_s` (a renewal process, so encounters never overlap).
//! - `schedule`: the listed encounters.
//!
//! # Sampled spheres
//! Radius R ~ `radius_m`; target bound b ~ `bound_deg`; fin uniform over `fins`; side
//! (`upper`/`lower`, or random) and edge (leading/trailing) with equal probability; span
//! position uniform in [0.1, 0.9] of the span; contact tilt uniform in [0, 1] (see
//! [`place_sphere`]). The centre is then placed so that the exact safe interval of the
//! fin's own angle is `[-max, b]` (upper) or `[-b, max]` (lower).
//!
//! # The shield
//! The interval an encounter imposes on its pair's commands over time, and the projection:
//! [`crate::shield`]. Contact (penetration of the sphere into its fin) is measured at every
//! substep end while the obstacle is at its fin (`ObstacleModel::penetration`).

use rand::{Rng, RngExt};
use rand_distr::{Distribution, Exp1};
use serde::{Deserialize, Serialize};

use crate::config::{Arrivals, Config, EncounterSpec, ObstacleConfig, Placement};
use crate::fins::{is_starboard, own_angle, own_to_pair_interval, pair_of};
use crate::geometry::{place_sphere, Edge, FinGeometry};

/// One encounter of an obstacle with a fin.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Encounter {
    /// Fin index: 0 front port, 1 front starboard, 2 rear port, 3 rear starboard.
    pub fin: u8,
    /// Warning start, s.
    pub warn_s: f64,
    /// Encounter start (obstacle at the fin), s.
    pub start_s: f64,
    /// Encounter end, s.
    pub end_s: f64,
    /// Sphere radius R, m.
    pub radius_m: f64,
    /// Sphere centre in the fin frame, m.
    pub center_m: [f64; 3],
    /// Safe interval of the fin's own angle, rad.
    pub own_interval: (f64, f64),
    /// Safe interval mapped to its pair's angle, rad.
    pub pair_interval: (f64, f64),
}

impl Encounter {
    /// The pair of the fin: 0 front, 1 rear.
    pub fn pair(&self) -> usize {
        pair_of(self.fin)
    }

    /// Whether the fin is a starboard fin.
    pub fn starboard(&self) -> bool {
        is_starboard(self.fin)
    }

    /// Whether the obstacle is at the fin at time `t` (s).
    pub fn active_at(&self, t: f64) -> bool {
        t >= self.start_s && t < self.end_s
    }

    /// Whether the encounter is announced but not yet started at time `t` (s).
    pub fn warning_at(&self, t: f64) -> bool {
        t >= self.warn_s && t < self.start_s
    }

    /// Whether the encounter is over at time `t` (s).
    pub fn over_at(&self, t: f64) -> bool {
        t >= self.end_s
    }
}

/// Static obstacle parameters of one env.
#[derive(Clone, Debug)]
pub struct ObstacleModel {
    cfg: ObstacleConfig,
    geo: FinGeometry,
    max_rad: f64,
}

impl ObstacleModel {
    /// From a validated config.
    pub fn new(c: &Config) -> Self {
        ObstacleModel {
            cfg: c.obstacles.clone(),
            geo: FinGeometry::from_config(&c.fins),
            max_rad: c.fins.max_angle_deg.to_radians(),
        }
    }

    /// The fin geometry.
    pub fn geometry(&self) -> &FinGeometry {
        &self.geo
    }

    /// The largest penetration (m, 0 if none) of encounter `e`'s sphere into its fin at the
    /// substep ends of the control step [`t_start_s`, `t_end_s`] (s) of length `dt_s` in
    /// `substeps` substeps at which the obstacle is at the fin, where `pair_angle_at(τ)` is
    /// the fin's pair angle τ into the step (rad).
    pub(crate) fn penetration(
        &self,
        e: &Encounter,
        (t_start_s, t_end_s): (f64, f64),
        dt_s: f64,
        substeps: u32,
        pair_angle_at: impl Fn(f64) -> f64,
    ) -> f64 {
        let mut depth: f64 = 0.0;
        if e.end_s > t_start_s && e.start_s <= t_end_s {
            let h = dt_s / substeps as f64;
            for j in 1..=substeps {
                let tau = if j == substeps { dt_s } else { h * j as f64 };
                if e.active_at(t_start_s + tau) {
                    let own = own_angle(pair_angle_at(tau), e.starboard());
                    depth = depth.max(-self.geo.clearance(e.center_m, e.radius_m, own));
                }
            }
        }
        depth
    }

    /// Replaces `current` by the next encounter once it is over at time `t_s` (drawing it
    /// from `rng`; `next_index` is the schedule position, see [`ObstacleModel::next`]).
    pub(crate) fn advance<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        current: &mut Option<Encounter>,
        next_index: &mut u32,
        t_s: f64,
    ) {
        while let Some(e) = *current {
            if !e.over_at(t_s) {
                break;
            }
            *current = None;
            if let Some((ne, next)) = self.next(rng, e.end_s, *next_index as usize) {
                *current = Some(ne);
                *next_index = next as u32;
            }
        }
    }

    /// The first encounter of an episode, or the one after `prev` (whose index in the
    /// schedule, for `schedule` arrivals, is `next_index - 1`). Returns the encounter and the
    /// next schedule index. `None` when obstacles are off or the schedule is exhausted.
    pub fn next<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        after_s: f64,
        next_index: usize,
    ) -> Option<(Encounter, usize)> {
        if !self.cfg.enabled {
            return None;
        }
        match self.cfg.arrivals {
            Arrivals::Poisson => {
                let mean = self.cfg.mean_gap_s.sample(rng);
                let e: f64 = Exp1.sample(rng);
                let warn_s = after_s + mean * e;
                let warning = self.cfg.warning_s.sample(rng);
                let duration = self.cfg.duration_s.sample(rng);
                let radius = self.cfg.radius_m.sample(rng);
                let bound = self.cfg.bound_deg.sample(rng).to_radians();
                let u_fin: f64 = rng.random();
                let fins = &self.cfg.fins;
                let fin = fins[((u_fin * fins.len() as f64) as usize).min(fins.len() - 1)];
                let u_side: f64 = rng.random();
                let upper = match self.cfg.placement {
                    Placement::Upper => true,
                    Placement::Lower => false,
                    Placement::Random => u_side < 0.5,
                };
                let enc = self.sampled_encounter(
                    rng,
                    fin,
                    warn_s,
                    warn_s + warning,
                    duration,
                    radius,
                    bound,
                    upper,
                );
                Some((enc, next_index))
            }
            Arrivals::Schedule => {
                let spec = self.cfg.schedule.get(next_index)?;
                let warning = self.cfg.warning_s.sample(rng);
                let enc = self.scheduled_encounter(rng, spec, warning);
                Some((enc, next_index + 1))
            }
        }
    }

    fn scheduled_encounter<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        spec: &EncounterSpec,
        warning: f64,
    ) -> Encounter {
        let warn_s = (spec.start_s - warning).max(0.0);
        match spec.center_m {
            Some(center) => {
                // Validated: an allowed interval exists.
                let own = self
                    .geo
                    .allowed_interval(center, spec.radius_m, self.max_rad)
                    .unwrap_or((0.0, 0.0));
                Encounter {
                    fin: spec.fin,
                    warn_s,
                    start_s: spec.start_s,
                    end_s: spec.start_s + spec.duration_s,
                    radius_m: spec.radius_m,
                    center_m: center,
                    own_interval: own,
                    pair_interval: own_to_pair_interval(own, is_starboard(spec.fin)),
                }
            }
            None => {
                let bound = match spec.bound_deg {
                    Some(b) => {
                        // Keep the stream aligned with the sampled case.
                        let _: f64 = rng.random();
                        b.to_radians()
                    }
                    None => self.cfg.bound_deg.sample(rng).to_radians(),
                };
                let u_side: f64 = rng.random();
                let upper = match spec.placement {
                    Placement::Upper => true,
                    Placement::Lower => false,
                    Placement::Random => u_side < 0.5,
                };
                self.sampled_encounter(
                    rng,
                    spec.fin,
                    warn_s,
                    spec.start_s,
                    spec.duration_s,
                    spec.radius_m,
                    bound,
                    upper,
                )
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn sampled_encounter<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        fin: u8,
        warn_s: f64,
        start_s: f64,
        duration_s: f64,
        radius: f64,
        bound: f64,
        upper: bool,
    ) -> Encounter {
        let contact = if upper { bound } else { -bound };
        let u_edge: f64 = rng.random();
        let edge = if u_edge < 0.5 {
            Edge::Leading
        } else {
            Edge::Trailing
        };
        let u_y: f64 = rng.random();
        let y_frac = 0.1 + 0.8 * u_y;
        let mut tilt: f64 = rng.random();
        // The placement makes the first contact at `contact` by construction; check it with
        // the exact interval and fall back to smaller tilts (straight above the edge) in the
        // rare case another part of the fin would touch first.
        let mut center = place_sphere(&self.geo, upper, edge, contact, radius, y_frac, tilt);
        let mut own = self.geo.allowed_interval(center, radius, self.max_rad);
        for _ in 0..4 {
            if let Some((lo, hi)) = own {
                let ok = if upper {
                    lo == -self.max_rad && (hi - contact).abs() < 1e-6
                } else {
                    hi == self.max_rad && (lo - contact).abs() < 1e-6
                };
                if ok {
                    break;
                }
            }
            tilt *= 0.5;
            center = place_sphere(&self.geo, upper, edge, contact, radius, y_frac, tilt);
            own = self.geo.allowed_interval(center, radius, self.max_rad);
        }
        let own = own.unwrap_or(if upper {
            (-self.max_rad, contact)
        } else {
            (contact, self.max_rad)
        });
        Encounter {
            fin,
            warn_s,
            start_s,
            end_s: start_s + duration_s,
            radius_m: radius,
            center_m: center,
            own_interval: own,
            pair_interval: own_to_pair_interval(own, is_starboard(fin)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn poisson_encounters_cover_the_documented_bounds() {
        let c = Config::default();
        let m = ObstacleModel::new(&c);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut t = 0.0;
        let (mut lo_b, mut hi_b) = (f64::INFINITY, f64::NEG_INFINITY);
        for _ in 0..2000 {
            let (e, _) = m.next(&mut rng, t, 0).unwrap();
            assert!(e.warn_s >= t);
            assert!((e.start_s - e.warn_s - 5.0).abs() < 1e-12);
            assert!((3.0..=10.0).contains(&(e.end_s - e.start_s)));
            assert!((0.15..=0.40).contains(&e.radius_m));
            let (olo, ohi) = e.own_interval;
            let bound = if olo == -m.max_rad { ohi } else { -olo };
            lo_b = lo_b.min(bound.to_degrees());
            hi_b = hi_b.max(bound.to_degrees());
            assert!(bound.to_degrees() >= -0.5 - 1e-6 && bound.to_degrees() <= 7.0 + 1e-6);
            t = e.end_s;
        }
        assert!(lo_b < 0.0 && hi_b > 6.5, "{lo_b} {hi_b}");
    }
}
