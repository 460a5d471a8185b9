//! Obstacle encounters: when they happen, on which fin, the sphere, and the safe interval
//! they impose; and the shield's allowed interval over time.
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
//! # Shield interval
//! For the pair whose fin has an encounter with own safe interval mapped to the pair angle
//! [lo, hi], the interval a command issued at time t is projected into is
//! - `[lo - r·τ, hi + r·τ] ∩ [-max, max]` with τ = max(0, t_s − t − dt) during the warning,
//! - `[lo, hi]` while the obstacle is there (t ∈ [t_s − dt, t_e)),
//! - `[-max, max]` otherwise,
//!
//! where r is the fin rate limit. The bound moves by exactly r·dt per step, which the
//! rate-limited fin can always follow; hence when the encounter starts the fin is inside
//! [lo, hi] whatever the commands were (given a warning ≥ 2·max/r + dt, checked by the
//! config validation).

use rand::{Rng, RngExt};
use rand_distr::{Distribution, Exp1};

use crate::config::{Arrivals, Config, EncounterSpec, ObstacleConfig, Placement};
use crate::geometry::{own_to_pair_interval, place_sphere, Edge, FinGeometry};

/// One encounter of an obstacle with a fin.
#[derive(Clone, Copy, Debug, PartialEq)]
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
        usize::from(self.fin / 2)
    }

    /// Whether the fin is a starboard fin.
    pub fn starboard(&self) -> bool {
        self.fin % 2 == 1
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

    /// The shield's interval for the pair angle of a command issued at time `t` (s) with
    /// control step `dt_s`, rate limit `rate` (rad/s, may be infinite) and mechanical
    /// limit `max` (rad). See the module docs.
    pub fn shield_interval(&self, t: f64, dt_s: f64, rate: f64, max: f64) -> (f64, f64) {
        if t < self.warn_s || t >= self.end_s {
            return (-max, max);
        }
        let (lo, hi) = self.pair_interval;
        let tau = self.start_s - t - dt_s;
        // Times are multiples of dt computed in floating point: treat a remainder below
        // 1e-9·dt as zero (closing a hair early, never late).
        if tau <= 1e-9 * dt_s {
            return (lo, hi);
        }
        if rate.is_infinite() {
            return (-max, max);
        }
        ((lo - rate * tau).max(-max), (hi + rate * tau).min(max))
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
                    pair_interval: own_to_pair_interval(own, spec.fin % 2 == 1),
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
            pair_interval: own_to_pair_interval(own, fin % 2 == 1),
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

    #[test]
    fn shield_interval_closes_at_the_rate_limit() {
        let e = Encounter {
            fin: 1,
            warn_s: 10.0,
            start_s: 15.0,
            end_s: 20.0,
            radius_m: 0.2,
            center_m: [0.0; 3],
            own_interval: (-0.35, 0.05),
            pair_interval: (-0.35, 0.05),
        };
        let (dt, r, m) = (0.1, 20f64.to_radians(), 20f64.to_radians());
        assert_eq!(e.shield_interval(9.9, dt, r, m), (-m, m));
        assert_eq!(e.shield_interval(10.0, dt, r, m), (-m, m));
        let (_, hi) = e.shield_interval(14.5, dt, r, m);
        assert!((hi - (0.05 + r * 0.4)).abs() < 1e-12, "{hi}");
        assert_eq!(e.shield_interval(14.0, dt, r, m).1, m);
        assert_eq!(e.shield_interval(14.9, dt, r, m), (-0.35, 0.05));
        assert_eq!(e.shield_interval(19.9, dt, r, m), (-0.35, 0.05));
        assert_eq!(e.shield_interval(20.0, dt, r, m), (-m, m));
        assert_eq!(e.shield_interval(14.0, dt, f64::INFINITY, m), (-m, m));
    }
}
