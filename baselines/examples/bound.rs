//! The clairvoyant bound of the default sea: solves episodes `0..N` (default 8) of the
//! `realistic` preset without obstacles (SS5 beam sea, 12 kn), one at a time on one thread,
//! and prints each solve's iterations, time and the roll reduction of its replay in the env
//! beside rbf-coop's.
//!
//! ```sh
//! cargo run --release -p finstab-baselines --example bound [-- N [obstacles]]
//! ```

use finstab_baselines::bound::{Bound, BoundOptions};
use finstab_baselines::catalog::{AnyPolicy, Kind};
use finstab_baselines::{runner, GainRequest, Mode};
use finstab_core::Config;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(Ok(8), |s| s.parse())?;
    let mut cfg = Config::default();
    cfg.obstacles.enabled = args.next().as_deref() == Some("obstacles");
    let cfgs = vec![cfg; n];
    let opts = BoundOptions {
        num_threads: 1,
        ..BoundOptions::default()
    };
    let mut bound = Bound::new(&cfgs, opts)?;
    let t = std::time::Instant::now();
    bound.prepare(0)?;
    let wall = t.elapsed().as_secs_f64();
    let rec = runner::evaluate(&cfgs, &mut bound, 1, 0, 1)?;
    let mut rbf = AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset)?;
    let reference = runner::evaluate(&cfgs, rbf.policy(), 1, 0, 1)?;
    println!("seed  iterations  converged  solve (s)  RR bound  RR rbf-coop");
    let (mut sb, mut sr) = (0.0, 0.0);
    for (i, s) in bound.solutions().iter().enumerate() {
        let (b, r) = (
            rec[i].stats.roll_reduction,
            reference[i].stats.roll_reduction,
        );
        sb += b;
        sr += r;
        println!(
            "{i:>4}  {:>10}  {:>9}  {:>9.2}  {:>7.1}%  {:>10.1}%",
            s.iterations,
            s.converged,
            s.solve_s,
            100.0 * b,
            100.0 * r
        );
    }
    println!(
        "mean RR: bound {:.1}%, rbf-coop {:.1}%; {wall:.1} s for {n} episodes ({:.2} s each)",
        100.0 * sb / n as f64,
        100.0 * sr / n as f64,
        wall / n as f64
    );
    Ok(())
}
