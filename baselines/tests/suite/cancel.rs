//! Cancelling the long calls (`finstab_baselines::cancel`): a cancelled token stops the
//! closed loops, the bound's solves and the MPC within a fraction of a second, with
//! `EnvError::Interrupted`, and leaves a bound's or an MPC's preparation as it was.

use std::time::{Duration, Instant};

use finstab_baselines::bound::{self, Bound, BoundError, BoundOptions};
use finstab_baselines::catalog::{AnyPolicy, Kind};
use finstab_baselines::mpc::{Mpc, MpcOptions};
use finstab_baselines::{runner, Cancel, GainRequest, Mode};
use finstab_core::inputs::record;
use finstab_core::{Config, EnvError};

fn rbf(n: usize) -> (Vec<Config>, AnyPolicy) {
    let cfgs = vec![Config::default(); n];
    let p = AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset).unwrap();
    (cfgs, p)
}

fn interrupted<T>(r: Result<T, BoundError>) -> bool {
    matches!(r, Err(BoundError::Env(EnvError::Interrupted)))
}

/// Runs `work` with a token that another thread cancels after `after`; returns whether it
/// ended interrupted and the time from the cancel to its end.
fn cancel_after(after: Duration, work: impl FnOnce(&Cancel) -> bool) -> (bool, Duration) {
    let cancel = Cancel::new();
    let c = cancel.clone();
    let canceller = std::thread::spawn(move || {
        std::thread::sleep(after);
        c.cancel();
        Instant::now()
    });
    let was_interrupted = work(&cancel);
    let end = Instant::now();
    let at = canceller.join().unwrap();
    (was_interrupted, end.saturating_duration_since(at))
}

#[test]
fn a_cancelled_token_stops_every_long_call_before_it_starts() {
    let cancel = Cancel::new();
    cancel.cancel();
    let (cfgs, mut p) = rbf(2);
    let r = runner::evaluate_cancellable(&cfgs, p.policy(), 1, 0, 1, &cancel);
    assert!(matches!(r, Err(EnvError::Interrupted)));
    let r = runner::rollout_cancellable(&cfgs, p.policy(), 10, 0, 1, &cancel, |_, _| {});
    assert!(matches!(r, Err(EnvError::Interrupted)));
    let opts = BoundOptions {
        num_threads: 1,
        ..BoundOptions::default()
    };
    let mut b = Bound::new(&cfgs, opts).unwrap();
    assert!(interrupted(b.prepare_cancellable(0, &cancel)));
    assert_eq!(b.seed(), None);
    assert!(b.solutions().is_empty());
    assert!(interrupted(bound::solve_cancellable(
        &cfgs[0], 0, &opts, &cancel
    )));
    let mut m = Mpc::new(&cfgs, MpcOptions::default()).unwrap();
    assert!(interrupted(m.prepare_cancellable(0, &cancel)));
    assert!(!m.is_prepared());
    // The token that is never cancelled changes nothing.
    let never = Cancel::never();
    never.cancel();
    let a = runner::evaluate_cancellable(&cfgs, p.policy(), 1, 3, 1, &never).unwrap();
    let b = runner::evaluate(&cfgs, p.policy(), 1, 3, 1).unwrap();
    assert_eq!(a, b);
}

#[test]
fn cancelling_from_another_thread_stops_a_closed_loop_at_once() {
    // 512 envs × 20 episodes of 200 s: tens of seconds if it were not stopped.
    let (cfgs, mut p) = rbf(512);
    let (stopped, late) = cancel_after(Duration::from_millis(300), |c| {
        matches!(
            runner::evaluate_cancellable(&cfgs, p.policy(), 20, 0, 1, c),
            Err(EnvError::Interrupted)
        )
    });
    assert!(stopped);
    assert!(late < Duration::from_millis(200), "stopped {late:?} late");
}

#[test]
fn cancelling_stops_the_bound_inside_its_solve_and_keeps_what_it_had() {
    let cfgs = vec![Config::default(); 2];
    let opts = BoundOptions {
        num_threads: 2,
        ..BoundOptions::default()
    };
    let mut b = Bound::new(&cfgs, opts).unwrap();
    let (stopped, late) = cancel_after(Duration::from_millis(300), |c| {
        interrupted(b.prepare_cancellable(0, c))
    });
    assert!(stopped);
    assert!(late < Duration::from_millis(200), "stopped {late:?} late");
    assert_eq!(b.seed(), None);
    assert!(b.solutions().is_empty());
    // One solve alone, stopped inside Clarabel's iterations or between SQP iterations.
    let inputs = record(&cfgs[0], 1).unwrap();
    let (stopped, late) = cancel_after(Duration::from_millis(200), |c| {
        interrupted(bound::solve_inputs_cancellable(&inputs, None, &opts, c))
    });
    assert!(stopped);
    assert!(late < Duration::from_millis(200), "stopped {late:?} late");
}

#[test]
fn cancelling_stops_the_mpc_between_its_plans() {
    let mut c = Config::default();
    c.sim.episode_s = 100.0;
    let cfgs = vec![c; 8];
    let opts = MpcOptions {
        num_threads: 2,
        ..MpcOptions::default()
    };
    let mut m = Mpc::new(&cfgs, opts).unwrap();
    m.prepare(4).unwrap();
    let (stopped, late) = cancel_after(Duration::from_millis(300), |c| {
        matches!(
            runner::evaluate_cancellable(&cfgs, &mut m, 1, 4, 1, c),
            Err(EnvError::Interrupted)
        )
    });
    assert!(stopped);
    assert!(late < Duration::from_millis(200), "stopped {late:?} late");
    // An interrupted plan is not a failure; the preparation is kept.
    assert_eq!(m.failures(), 0);
    assert_eq!(m.seed(), Some(4));
}
