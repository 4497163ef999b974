//! The robustness experiment's perturbation (paper Table 5): with probability p a control step
//! executes a uniformly random action instead of the commanded one. Used by the play-data
//! collector (which records the action really executed) and by the evaluation rollouts.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `sim.random_action_prob` and the generator of one episode or rollout.
#[derive(Debug, Clone)]
pub struct RandomActions {
    p: f64,
    rng: ChaCha8Rng,
}

impl RandomActions {
    /// The perturbation with probability `p` for the episode or rollout `id` (deterministic in
    /// both).
    pub fn new(p: f64, id: u64) -> RandomActions {
        RandomActions { p, rng: ChaCha8Rng::seed_from_u64(id ^ 0x0DD5_EED5) }
    }

    /// The action to execute: `action`, or with probability p a uniform random one (the six
    /// end-effector dims uniform in [−1, 1], the gripper ±1 with equal odds). With p = 0 no random
    /// number is drawn.
    pub fn apply(&mut self, action: &[f64; 7]) -> [f64; 7] {
        if self.p <= 0.0 || !self.rng.random_bool(self.p.min(1.0)) {
            return *action;
        }
        let mut a = [0.0; 7];
        for v in a.iter_mut().take(6) {
            *v = self.rng.random_range(-1.0..=1.0);
        }
        a[6] = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_perturbation_rate_is_p_and_zero_leaves_actions_alone() {
        let a = [0.5, -0.2, 0.1, 0.0, 0.0, 0.3, 1.0];
        let mut none = RandomActions::new(0.0, 1);
        assert!((0..1000).all(|_| none.apply(&a) == a));
        let mut half = RandomActions::new(0.5, 1);
        let changed = (0..4000).filter(|_| half.apply(&a) != a).count();
        assert!((1800..2200).contains(&changed), "{changed} of 4000 steps perturbed at p = 0.5");
        let mut all = RandomActions::new(1.0, 2);
        for _ in 0..200 {
            let r = all.apply(&a);
            assert!(r[..6].iter().all(|v| (-1.0..=1.0).contains(v)) && r[6].abs() == 1.0);
        }
        let (mut x, mut y) = (RandomActions::new(0.3, 9), RandomActions::new(0.3, 9));
        assert!((0..100).all(|_| x.apply(&a) == y.apply(&a)), "deterministic in (p, id)");
    }
}
