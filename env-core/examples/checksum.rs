//! Prints the checksum of everything observable over long runs with autoresets (the
//! scenarios of the `checksum` test, which pins them), to check that a change of layout or
//! an optimisation changes no bit: `cargo run --release -p finstab-core --example checksum
//! [threads]`.
#[path = "../tests/suite/common/checksum.rs"]
mod checksum;

use finstab_core::AutoresetMode;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let threads: usize = match std::env::args().nth(1) {
        Some(t) => t.parse()?,
        None => 2,
    };
    let mut total = checksum::Fnv::new();
    for (name, cfg, n) in checksum::scenarios() {
        for mode in [
            AutoresetMode::NextStep,
            AutoresetMode::SameStep,
            AutoresetMode::Disabled,
        ] {
            let steps = checksum::steps_for(n);
            let d = checksum::run(&cfg, n, mode, threads, steps);
            println!("{name:>9} {n:>3} envs {mode:?}: {d:016x}");
            total.u64(d);
        }
    }
    println!("total {:016x}", total.finish());
    Ok(())
}
