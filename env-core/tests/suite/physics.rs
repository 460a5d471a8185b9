//! The roll physics against independent solutions: a fine-step solution (RK4 at 1/2000 of
//! the control step, the right-hand side written out here independently of the crate), the
//! linear natural period, the static heel equation, and RK4's convergence order.

use crate::common;

use common::{calm, run_constant};
use finstab_core::config::{Config, G_STD, KNOT_M_S};
use finstab_core::Sampled;

/// The roll equation with both fin pairs at angle `delta` (rad), written independently of
/// the crate: I φ̈ + B1 φ̇ + B2|φ̇|φ̇ + C1φ + C2φ³ + C3φ⁵ = −4·½ρv²A C_Lα clamp(δ + φ̇ l/v)·l + I·f.
#[derive(Clone)]
struct Roll {
    i: f64,
    b1: f64,
    b2: f64,
    c1: f64,
    c2: f64,
    c3: f64,
    fin_gain: f64, // ½ρv²A C_Lα l per fin
    lv: f64,
    stall: f64,
    delta: f64,
    fins: bool,
    unc: f64,
}

impl Roll {
    fn from_config(c: &Config, delta: f64, fins: bool, unc: f64) -> Self {
        let v = match c.ship.speed_kn {
            Sampled::Fixed(v) => v * KNOT_M_S,
            Sampled::Range(..) => panic!("fixed speed expected"),
        };
        let f = &c.fins;
        Roll {
            i: c.ship.inertia_kg_m2,
            b1: c.ship.b1,
            b2: c.ship.b2,
            c1: c.ship.c1_value(G_STD),
            c2: c.ship.c2,
            c3: c.ship.c3,
            fin_gain: 0.5
                * f.water_density_kg_m3
                * v
                * v
                * f.area_m2
                * f.lift_slope_per_rad
                * f.arm_m,
            lv: f.arm_m / v,
            stall: f.stall_deg.to_radians(),
            delta,
            fins,
            unc,
        }
    }
}

impl Roll {
    fn rhs(&self, t: f64, y: [f64; 2]) -> [f64; 2] {
        let (p, v) = (y[0], y[1]);
        let mut m = -self.b1 * v
            - self.b2 * v.abs() * v
            - self.c1 * p
            - self.c2 * p.powi(3)
            - self.c3 * p.powi(5);
        if self.fins {
            let eff = (self.delta + v * self.lv).clamp(-self.stall, self.stall);
            m -= 4.0 * self.fin_gain * eff;
        }
        [v, m / self.i + self.unc * t.sin()]
    }
}

/// Independent fine-step solution: classical RK4 with 2000 substeps per control step
/// (h = 5e-5 s for dt = 0.1 s), the right-hand side evaluated directly (sin t, no phasors).
fn reference(sys: Roll, y0: [f64; 2], dt: f64, steps: usize) -> Vec<f64> {
    let sub = 2000;
    let h = dt / sub as f64;
    let mut y = y0;
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        for j in 0..sub {
            let t = dt * k as f64 + h * j as f64;
            let k1 = sys.rhs(t, y);
            let k2 = sys.rhs(
                t + h / 2.0,
                [y[0] + h / 2.0 * k1[0], y[1] + h / 2.0 * k1[1]],
            );
            let k3 = sys.rhs(
                t + h / 2.0,
                [y[0] + h / 2.0 * k2[0], y[1] + h / 2.0 * k2[1]],
            );
            let k4 = sys.rhs(t + h, [y[0] + h * k3[0], y[1] + h * k3[1]]);
            for i in 0..2 {
                y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        out.push(y[0]);
    }
    out
}

fn max_err(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn calm_sea_decay_matches_an_independent_solver() {
    for preset in ["realistic", "paper"] {
        let c = calm(preset, 0.02);
        let steps = (60.0 / c.sim.dt_s) as usize;
        let (roll, passive) = run_constant(&c, [0.0, 0.0], steps, 0);
        let with_fins = reference(
            Roll::from_config(&c, 0.0, true, 0.02),
            [0.2, 0.0],
            c.sim.dt_s,
            steps,
        );
        let bare = reference(
            Roll::from_config(&c, 0.0, false, 0.02),
            [0.2, 0.0],
            c.sim.dt_s,
            steps,
        );
        let e_fins = max_err(&roll, &with_fins);
        let e_bare = max_err(&passive, &bare);
        eprintln!("{preset}: max error fins {e_fins:.3e} rad, bare {e_bare:.3e} rad");
        // RK4 with h = 0.05 s (realistic) / 0.01 s (paper) on a 9 s period: measured
        // ~6e-9 rad (realistic) and ~2e-11 rad (paper) over 60 s.
        assert!(
            e_fins < 1e-7,
            "{preset}: fins at zero, max error {e_fins} rad"
        );
        assert!(e_bare < 1e-7, "{preset}: bare hull, max error {e_bare} rad");
        // Without the uncertainty forcing, the fixed fins' induced angle of attack (φ̇·l_f/v)
        // damps the free decay: the fin-equipped ship decays faster than its bare twin.
        let c0 = calm(preset, 0.0);
        let (roll0, passive0) = run_constant(&c0, [0.0, 0.0], steps, 0);
        let tail = steps / 2;
        let amp = |v: &[f64]| v[tail..].iter().map(|x| x.abs()).fold(0.0, f64::max);
        assert!(
            amp(&roll0) < 0.8 * amp(&passive0),
            "{preset}: {} vs {}",
            amp(&roll0),
            amp(&passive0)
        );
    }
}

#[test]
fn small_amplitude_period_is_the_natural_period() {
    // Undamped, small amplitude: the linear natural period 2π√(I/C1) = 9.0 s.
    let mut c = calm("realistic", 0.0);
    c.ship.b1 = 0.0;
    c.ship.b2 = 0.0;
    c.initial.roll_rad = Sampled::Fixed(1e-4);
    c.fins.area_m2 = 1e-9; // no fin damping
    let steps = (91.0 / c.sim.dt_s) as usize;
    let (_, passive) = run_constant(&c, [0.0, 0.0], steps, 0);
    // Upward zero crossings, linearly interpolated.
    let dt = c.sim.dt_s;
    let mut crossings = Vec::new();
    for k in 1..passive.len() {
        if passive[k - 1] < 0.0 && passive[k] >= 0.0 {
            let frac = -passive[k - 1] / (passive[k] - passive[k - 1]);
            crossings.push(dt * (k as f64 + frac));
        }
    }
    assert!(crossings.len() >= 9);
    let period = (crossings[crossings.len() - 1] - crossings[0]) / (crossings.len() - 1) as f64;
    let expected =
        2.0 * std::f64::consts::PI * (c.ship.inertia_kg_m2 / c.ship.c1_value(G_STD)).sqrt();
    assert!((expected - 9.0).abs() < 0.01, "{expected}");
    assert!(
        (period - expected).abs() < 1e-3,
        "period {period} s vs {expected} s"
    );
}

#[test]
fn steady_heel_solves_the_static_balance() {
    // Both pairs held at δ; at rest: C1φ + C2φ³ + C3φ⁵ = −4·½ρv²A C_Lα δ l.
    for (preset, delta_deg) in [("realistic", 10.0), ("realistic", -20.0), ("paper", 3.0)] {
        let mut c = calm(preset, 0.0);
        c.initial.roll_rad = Sampled::Fixed(0.0);
        c.sim.episode_s = 1000.0;
        let max = c.fins.max_angle_deg;
        let steps = (400.0 / c.sim.dt_s) as usize;
        let (roll, _) = run_constant(&c, [delta_deg / max, delta_deg / max], steps, 0);
        let sys = Roll::from_config(&c, delta_deg.to_radians(), true, 0.0);
        let rhs = -4.0 * sys.fin_gain * delta_deg.to_radians();
        let f = |p: f64| sys.c1 * p + sys.c2 * p.powi(3) + sys.c3 * p.powi(5) - rhs;
        // Bisection on [-1, 1] rad (f is increasing there for these coefficients).
        let (mut lo, mut hi) = (-1.0, 1.0);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if f(mid) > 0.0 {
                hi = mid
            } else {
                lo = mid
            }
        }
        let root = 0.5 * (lo + hi);
        let last = *roll.last().unwrap();
        assert!(
            (last - root).abs() < 1e-7,
            "{preset} δ={delta_deg}°: heel {last} vs root {root}"
        );
        assert!(root.signum() == -delta_deg.signum());
    }
}

#[test]
fn rk4_converges_with_fourth_order() {
    // Same decay, substeps 1, 2, 4 against the independent solver: the error falls by ~16
    // per halving of the step.
    let mut errs = Vec::new();
    for substeps in [1u32, 2, 4] {
        let mut c = calm("realistic", 0.02);
        c.sim.dt_s = 0.4;
        c.sim.substeps = substeps;
        c.sim.episode_s = 200.0;
        let steps = 100;
        let (roll, _) = run_constant(&c, [0.0, 0.0], steps, 0);
        let r = reference(
            Roll::from_config(&c, 0.0, true, 0.02),
            [0.2, 0.0],
            c.sim.dt_s,
            steps,
        );
        errs.push(max_err(&roll, &r));
    }
    for w in errs.windows(2) {
        let ratio = w[0] / w[1];
        assert!(ratio > 11.0 && ratio < 22.0, "errors {errs:?}");
    }
}

#[test]
fn stall_holds_the_lift_beyond_the_stall_angle() {
    // With stall at 10°, commanding 20° heels the ship exactly as much as commanding 10°.
    let mut c = calm("realistic", 0.0);
    c.initial.roll_rad = Sampled::Fixed(0.0);
    c.fins.stall_deg = 10.0;
    c.sim.episode_s = 1000.0;
    let steps = 3000;
    let (a, _) = run_constant(&c, [1.0, 1.0], steps, 0);
    let (b, _) = run_constant(&c, [0.5, 0.5], steps, 0);
    assert!((a[steps - 1] - b[steps - 1]).abs() < 1e-9);
    let (d, _) = run_constant(&c, [0.25, 0.25], steps, 0);
    assert!(d[steps - 1].abs() < a[steps - 1].abs() * 0.6);
}

#[test]
fn rate_limit_bounds_the_fin_speed() {
    let c = calm("realistic", 0.0);
    let mut env =
        finstab_core::BatchEnv::new(1, &c, finstab_core::AutoresetMode::Disabled, 1).unwrap();
    env.reset(finstab_core::Seeds::Base(0), None).unwrap();
    let max_step = 20f64.to_radians() * c.sim.dt_s; // 20°/s
    let mut prev = 0.0;
    for k in 0..30 {
        let a = if k < 15 { 1.0 } else { -1.0 };
        env.step(&[a, a]).unwrap();
        let f = env.info(0).fin_angle_rad[0];
        assert!((f - prev).abs() <= max_step + 1e-12);
        prev = f;
    }
    // +20° is reached after 1 s; 1.5 s at -20°/s then bring it to -10°.
    assert!(
        (prev - (-10f64).to_radians()).abs() < 1e-12,
        "{}",
        prev.to_degrees()
    );
}
