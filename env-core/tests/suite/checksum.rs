//! Bit-identity of everything observable, pinned: the checksum of long runs with autoresets
//! (see `common/checksum.rs`) for several configs, batch sizes, autoreset modes and thread
//! counts must stay the values below. A change of the layout or an optimisation that alters
//! any bit of any observation, reward or info fails here; a deliberate change of the physics
//! must update the table (and say why in its commit).

use crate::common::checksum;

use finstab_core::AutoresetMode;

/// (scenario, mode, checksum).
const PINNED: &[(&str, &str, u64)] = &[
    ("train", "next_step", 0x86633ea2ba167ecf),
    ("train", "same_step", 0x9a879f8e6b3c2513),
    ("train", "disabled", 0x70bcba9c2d39127f),
    ("paper", "next_step", 0x4c7836b2648c199e),
    ("paper", "same_step", 0xbc66a497b73ee7da),
    ("paper", "disabled", 0xf3b434381f1fdbde),
    ("realistic", "next_step", 0xe327c2f3ced200d8),
    ("realistic", "same_step", 0x43f4bb416721044e),
    ("realistic", "disabled", 0x2c4a5806c7cb8f9f),
    ("capsize", "next_step", 0x5bed30e99cbba06b),
    ("capsize", "same_step", 0x3efc153a3599ae9e),
    ("capsize", "disabled", 0xf162ec71dbddaa6e),
    ("penalize", "next_step", 0x61bbc28de46dcad6),
    ("penalize", "same_step", 0xfbf3f43c377c760e),
    ("penalize", "disabled", 0xc3d1a103458ae969),
    ("terminate", "next_step", 0x76179ac7ad0a0ffd),
    ("terminate", "same_step", 0x1088899a46fb8862),
    ("terminate", "disabled", 0x2186650667bb0b48),
];

fn mode_name(m: AutoresetMode) -> &'static str {
    match m {
        AutoresetMode::NextStep => "next_step",
        AutoresetMode::SameStep => "same_step",
        AutoresetMode::Disabled => "disabled",
    }
}

#[test]
fn checksums_are_pinned_for_every_thread_count() {
    let mut got = Vec::new();
    for (name, cfg, n) in checksum::scenarios() {
        for mode in [
            AutoresetMode::NextStep,
            AutoresetMode::SameStep,
            AutoresetMode::Disabled,
        ] {
            // The large batch crosses MIN_PARALLEL_ENVS, so its threads really split it.
            let threads: &[usize] = if n >= 512 { &[1, 2, 3] } else { &[1, 2] };
            let steps = checksum::steps_for(n);
            let hashes: Vec<u64> = threads
                .iter()
                .map(|&t| checksum::run(&cfg, n, mode, t, steps))
                .collect();
            assert!(
                hashes.iter().all(|&x| x == hashes[0]),
                "{name} {mode:?}: thread counts {threads:?} give {hashes:x?}"
            );
            got.push((name, mode_name(mode), hashes[0]));
        }
    }
    // The table in the form of `PINNED`, for a deliberate update.
    for (name, mode, h) in &got {
        println!("    (\"{name}\", \"{mode}\", 0x{h:016x}),");
    }
    assert_eq!(got.len(), PINNED.len(), "pinned table size");
    for ((name, mode, h), (pn, pm, ph)) in got.iter().zip(PINNED) {
        assert_eq!((name, mode), (pn, pm));
        assert_eq!(h, ph, "{name} {mode}: checksum {h:016x}, pinned {ph:016x}");
    }
}
