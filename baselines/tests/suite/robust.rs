//! Every reference policy returns finite actions in [-1, 1] for every observation of the
//! env's observation space (inverted allowed intervals and zero speed included), for any
//! sequence of such observations (the adaptive weights and integrators keep state).

use finstab_baselines::catalog::{AnyPolicy, Kind, POLICY_NAMES};
use finstab_baselines::GainRequest;
use finstab_core::{observation_bounds, Config, ACT_DIM, OBS_DIM};
use proptest::prelude::*;

fn obs_in_space(cfg: &Config) -> impl Strategy<Value = Vec<f32>> {
    let (lo, hi) = observation_bounds(cfg);
    let per: Vec<_> = (0..OBS_DIM)
        .map(|i| prop_oneof![Just(lo[i]), Just(hi[i]), Just(0.0f32), lo[i]..=hi[i]])
        .collect();
    per
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, .. ProptestConfig::default() })]
    #[test]
    fn actions_are_finite_and_in_range(
        which in 0..POLICY_NAMES.len(),
        paper in any::<bool>(),
        seq in prop::collection::vec(obs_in_space(&Config::default()), 1..40),
    ) {
        let cfg = Config::preset(if paper { "paper" } else { "realistic" }).unwrap();
        let (_, kind, mode) = POLICY_NAMES[which];
        let mut p = AnyPolicy::new(kind, &[cfg], mode, &GainRequest::Preset).unwrap();
        let mut a = [0.0; ACT_DIM];
        for o in &seq {
            p.policy().act(o, &mut a);
            prop_assert!(a.iter().all(|x| x.is_finite() && x.abs() <= 1.0), "{kind:?} {o:?} -> {a:?}");
        }
        if kind == Kind::Passive {
            prop_assert_eq!(a, [0.0; ACT_DIM]);
        }
    }
}
