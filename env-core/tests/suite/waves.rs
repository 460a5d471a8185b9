//! Generated waves against their target: the phasor recursion against direct evaluation,
//! and the variance and spectrum of the generated wave slope against S_α(ω) = ω⁴/g² S(ω).

use finstab_core::config::{Config, Spectrum};
use finstab_core::waves::{slope_at, SeaParams};
use finstab_core::{AutoresetMode, BatchEnv, Sampled, Seeds};

fn wave_config(spectrum: Spectrum, episode_s: f64) -> Config {
    let mut c = Config::default();
    c.waves.spectrum = spectrum;
    c.obstacles.enabled = false;
    c.sim.episode_s = episode_s;
    c.sim.capsize_deg = 90.0;
    c
}

/// α_m at every step end of `n` envs over one episode.
fn slopes(c: &Config, n: usize, seed: u64) -> (Vec<Vec<f64>>, BatchEnv) {
    let mut env = BatchEnv::new(n, c, AutoresetMode::Disabled, 0).unwrap();
    env.reset(Seeds::Base(seed), None).unwrap();
    let steps = c.episode_steps() as usize;
    let c1 = c.ship.c1_value(c.sim.gravity_m_s2);
    let mut out = vec![Vec::with_capacity(steps); n];
    let zeros = vec![0.0; 2 * n];
    for _ in 0..steps {
        env.step(&zeros).unwrap();
        for (i, o) in out.iter_mut().enumerate() {
            o.push(-env.info(i).wave_moment_nm / c1);
        }
    }
    (out, env)
}

fn integrate(f: impl Fn(f64) -> f64, a: f64, b: f64) -> f64 {
    let n = 20_000;
    let h = (b - a) / n as f64;
    let mut s = f(a) + f(b);
    for i in 1..n {
        s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(a + h * i as f64);
    }
    s * h / 3.0
}

#[test]
fn phasor_recursion_matches_direct_evaluation() {
    let mut c = wave_config(Spectrum::Ittc, 200.0);
    c.waves.heading_deg = Sampled::Fixed(60.0); // non-zero Doppler shift
    c.ship.speed_kn = Sampled::Fixed(18.0);
    let mut env = BatchEnv::new(3, &c, AutoresetMode::Disabled, 1).unwrap();
    env.reset(Seeds::Base(11), None).unwrap();
    let c1 = c.ship.c1_value(c.sim.gravity_m_s2);
    let mut worst: f64 = 0.0;
    for k in 1..=2000 {
        env.step(&[0.0; 6]).unwrap();
        for i in 0..3 {
            let t = k as f64 * c.sim.dt_s;
            let direct = slope_at(env.wave_components(i), t);
            let got = -env.info(i).wave_moment_nm / c1;
            worst = worst.max((got - direct).abs());
        }
    }
    // Slope amplitudes are ~1e-2 rad; 8000 rotations keep the recursion within 1e-13.
    assert!(worst < 1e-12, "max |phasor - direct| = {worst}");
}

#[test]
fn slope_variance_and_spectrum_match_the_target() {
    for spectrum in [Spectrum::Ittc, Spectrum::Jonswap] {
        let c = wave_config(spectrum, 2000.0);
        let n = 32;
        let (series, env) = slopes(&c, n, 1000);
        let g = c.sim.gravity_m_s2;
        let sea = SeaParams {
            spectrum,
            hs_m: 3.3,
            t0_s: 9.7,
            gamma: 3.3,
        };
        let wp = sea.omega_peak();
        let (lo, hi) = (0.5 * wp, 3.0 * wp);
        let target = integrate(|w| sea.slope_density(w, g), lo, hi);
        // Variance: time variance of each series, averaged over envs.
        let var: f64 = series
            .iter()
            .map(|s| {
                let m = s.iter().sum::<f64>() / s.len() as f64;
                s.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / s.len() as f64
            })
            .sum::<f64>()
            / n as f64;
        eprintln!("{spectrum:?} variance ratio {:.4}", var / target);
        assert!(
            (var / target - 1.0).abs() < 0.015,
            "{spectrum:?}: variance {var} vs {target}"
        );

        // Spectrum: Hann-windowed periodogram of each series, averaged, integrated over 8
        // sub-bands of the discretisation band, against ∫ S_α over each sub-band.
        let dt = c.sim.dt_s;
        let len = series[0].len();
        let w: Vec<f64> = (0..len)
            .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / len as f64).cos())
            .collect();
        let nw: f64 = w.iter().map(|x| x * x).sum();
        let dw = 2.0 * std::f64::consts::PI / (len as f64 * dt);
        let k_lo = (lo / dw).ceil() as usize;
        let k_hi = (hi / dw).floor() as usize;
        let mut psd = vec![0.0; k_hi + 1];
        for s in &series {
            for (k, p) in psd.iter_mut().enumerate().skip(k_lo) {
                // DFT bin k by a rotating phasor (e^{-iωj dt}, re-normalised each block).
                let (rs, rc) = (-(k as f64) * dw * dt).sin_cos();
                let (mut cs, mut sn) = (1.0f64, 0.0f64);
                let (mut re, mut im) = (0.0, 0.0);
                for (j, (x, wj)) in s.iter().zip(&w).enumerate() {
                    re += wj * x * cs;
                    im += wj * x * sn;
                    let nc = cs * rc - sn * rs;
                    sn = cs * rs + sn * rc;
                    cs = nc;
                    if j % 1024 == 1023 {
                        let r = (cs * cs + sn * sn).sqrt();
                        cs /= r;
                        sn /= r;
                    }
                }
                *p += dt / (std::f64::consts::PI * nw) * (re * re + im * im) / n as f64;
            }
        }
        let bands = 8;
        for b in 0..bands {
            let a = lo + (hi - lo) * b as f64 / bands as f64;
            let z = lo + (hi - lo) * (b + 1) as f64 / bands as f64;
            let est: f64 = (k_lo..=k_hi)
                .filter(|&k| {
                    let om = k as f64 * dw;
                    om >= a && om < z
                })
                .map(|k| psd[k] * dw)
                .sum();
            let want = integrate(|w| sea.slope_density(w, g), a, z);
            eprintln!("{spectrum:?} band {b}: {:.3}", est / want);
            assert!(
                (est / want - 1.0).abs() < 0.06,
                "{spectrum:?} band [{a:.3}, {z:.3}] rad/s: estimated {est:.3e}, target {want:.3e}"
            );
        }
        // The components themselves: Σ A²/2 per env, averaged, is the band integral.
        let comp: f64 = (0..n)
            .map(|i| {
                env.wave_components(i)
                    .iter()
                    .map(|c| 0.5 * c.slope_amp.powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / n as f64;
        assert!(
            (comp / target - 1.0).abs() < 0.02,
            "{spectrum:?}: {comp} vs {target}"
        );
    }
}

#[test]
fn heading_scales_the_slope_by_sin_beta() {
    // Same seed, beam vs 30° off the stern: the slope amplitudes scale by sin β exactly.
    let mut a = wave_config(Spectrum::Ittc, 10.0);
    a.ship.speed_kn = Sampled::Fixed(12.0);
    let mut b = a.clone();
    b.waves.heading_deg = Sampled::Fixed(30.0);
    let mut ea = BatchEnv::new(1, &a, AutoresetMode::Disabled, 1).unwrap();
    let mut eb = BatchEnv::new(1, &b, AutoresetMode::Disabled, 1).unwrap();
    ea.reset(Seeds::Base(5), None).unwrap();
    eb.reset(Seeds::Base(5), None).unwrap();
    for (ca, cb) in ea.wave_components(0).iter().zip(eb.wave_components(0)) {
        assert!((cb.slope_amp - 0.5 * ca.slope_amp).abs() < 1e-15);
        assert_eq!(ca.omega, cb.omega);
        assert!(cb.omega_e < cb.omega);
    }
}

#[test]
fn calm_water_has_no_wave_moment() {
    let c = wave_config(Spectrum::None, 20.0);
    let (series, _) = slopes(&c, 2, 0);
    assert!(series.iter().flatten().all(|&x| x == 0.0));
}
