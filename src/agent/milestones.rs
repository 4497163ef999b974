//! Milestone bookkeeping of one rollout: which planned milestone g_k the actor targets, when the
//! skill is refreshed, and when the agent moves on (reference §5, paper Algorithm 1, and ours:
//! `MilestoneRule::Boundary`).
//!
//! Notation: M is the list of remaining milestones (the last one is g_goal), τ the internal
//! timestep since the target last changed, δ the squared-L2 reach threshold in the 64-d milestone
//! space, τ_lim the time limit per milestone.
//!
//! Each environment step calls [`MilestoneTracker::observe`] with g(s_t) when
//! [`wants_encoding`](MilestoneTracker::wants_encoding) says so (the reach test), then
//! [`advance`](MilestoneTracker::advance), which returns the target when the skill must be refreshed.

use crate::config::{MilestoneRule, ReplanRows};

/// Why the target milestone changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwitchCause {
    /// Within δ of the target (code rule: of a later milestone too).
    Reached,
    /// τ exceeded τ_lim.
    Timeout,
}

/// One change of the target milestone.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Switch {
    /// Environment step (0-based) at which the change happened.
    pub step: usize,
    /// Milestones left afterwards (the goal included).
    pub remaining: usize,
    pub cause: SwitchCause,
    /// The closest approach to the abandoned target: the smallest ‖g(s) − g_k‖² over the reach
    /// tests made while it was the target (∞, written as null, when none was made).
    #[serde(deserialize_with = "null_as_infinity")]
    pub closest: f32,
}

/// Reads `closest` back: JSON has no ∞, so it was written as null.
fn null_as_infinity<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f32, D::Error> {
    Ok(<Option<f32> as serde::Deserialize>::deserialize(d)?.unwrap_or(f32::INFINITY))
}

/// Parameters of the rules.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    pub rule: MilestoneRule,
    /// δ
    pub delta: f32,
    /// τ_lim
    pub tau_lim: usize,
    /// Steps one skill is executed before the actor is asked again.
    pub skill_duration: usize,
    /// What a re-plan keeps of its fresh plan.
    pub replan_rows: ReplanRows,
}

impl TrackerParams {
    /// The milestone-following settings of an `[eval]` section.
    pub fn of(e: &crate::config::EvalConfig) -> TrackerParams {
        TrackerParams {
            rule: e.milestone_rule,
            delta: e.delta as f32,
            tau_lim: e.tau_lim,
            skill_duration: e.skill_duration,
            replan_rows: e.replan_rows,
        }
    }
}

#[derive(Debug, Clone)]
pub struct MilestoneTracker {
    p: TrackerParams,
    /// M: remaining milestones, the last one is g_goal.
    list: Vec<Vec<f32>>,
    /// τ
    tau: usize,
    /// Code rule: the list length at the last check (its change resets τ one step late, as in the code).
    n_prev: usize,
    /// Paper rule: steps since the skill was refreshed.
    since_skill: usize,
    /// Whether the current step refreshes the skill (set by `observe`).
    refresh: bool,
    step: usize,
    /// The smallest ‖g(s) − target‖² tested since the target last changed.
    closest: f32,
    pub switches: Vec<Switch>,
}

/// Squared L2 distance.
pub fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

impl MilestoneTracker {
    /// Starts following `plan` (g_1 … g_{H−1}, the last being g_goal; at least one row).
    pub fn new(plan: Vec<Vec<f32>>, p: TrackerParams) -> MilestoneTracker {
        assert!(!plan.is_empty(), "a plan has at least the goal milestone");
        let n = plan.len();
        MilestoneTracker {
            p,
            list: plan,
            tau: 0,
            n_prev: n,
            since_skill: 0,
            refresh: false,
            step: 0,
            closest: f32::INFINITY,
            switches: vec![],
        }
    }

    /// Records a change of the target (after `list` was cut) and starts a new closest approach.
    fn switch(&mut self, cause: SwitchCause) {
        self.switches.push(Switch { step: self.step, remaining: self.list.len(), cause, closest: self.closest });
        self.closest = f32::INFINITY;
    }

    /// The remaining milestones M (the last is g_goal).
    pub fn remaining(&self) -> &[Vec<f32>] {
        &self.list
    }

    /// The current target g_k.
    pub fn target(&self) -> &[f32] {
        &self.list[0]
    }

    /// Whether this step's reach test needs g(s_t). Never with only g_goal left: neither rule
    /// tests the goal (so an agent without a planner encodes nothing while it acts).
    pub fn wants_encoding(&self) -> bool {
        self.list.len() > 1
            && match self.p.rule {
                MilestoneRule::Code | MilestoneRule::Boundary => self.tau.is_multiple_of(self.p.skill_duration),
                MilestoneRule::Paper => self.step > 0,
            }
    }

    /// The reach test at state s_t with g = g(s_t) (`None` when not wanted). Returns true when a
    /// milestone was reached within δ; the list has then been cut so that the milestones after the
    /// reached one are `remaining()[1..]` (code rule, the reached one stays the target) or
    /// `remaining()` (paper rule, the agent moved past it).
    pub fn observe(&mut self, g: Option<&[f32]>) -> bool {
        let delta = self.p.delta;
        match self.p.rule {
            MilestoneRule::Code => match self.refresh_test(g) {
                Some(Some(j)) => {
                    if j > 0 {
                        self.list.drain(..j);
                        self.switch(SwitchCause::Reached);
                    }
                    true
                }
                _ => false,
            },
            MilestoneRule::Boundary => match self.refresh_test(g) {
                Some(Some(j)) => {
                    // Past the reached milestone: the skill refreshed now aims at the next one.
                    self.list.drain(..=j);
                    self.tau = 0;
                    self.switch(SwitchCause::Reached);
                    true
                }
                Some(None) if self.tau >= self.p.tau_lim => {
                    // Out of time: dropped at this refresh, so the new target gets its skill at once.
                    self.list.remove(0);
                    self.tau = 0;
                    self.switch(SwitchCause::Timeout);
                    false
                }
                _ => false,
            },
            MilestoneRule::Paper => {
                let first = self.step == 0;
                let mut changed = first;
                let mut reached = false;
                if !first && self.list.len() > 1 {
                    let g = g.expect("the paper rule tests g(s) at every step");
                    let d = sq_dist(g, &self.list[0]);
                    self.closest = self.closest.min(d);
                    reached = d < delta;
                    if reached || self.tau > self.p.tau_lim {
                        self.list.remove(0);
                        self.tau = 0;
                        changed = true;
                        self.switch(if reached { SwitchCause::Reached } else { SwitchCause::Timeout });
                    }
                }
                self.refresh = changed || self.since_skill >= self.p.skill_duration;
                reached
            }
        }
    }

    /// The reach test of the code and boundary rules, made at a skill refresh (τ a multiple of the
    /// skill duration) while milestones other than the goal remain: `Some(j*)`, the furthest milestone
    /// within δ of g (the goal excluded), or `Some(None)`; `None` when no test is due.
    fn refresh_test(&mut self, g: Option<&[f32]>) -> Option<Option<usize>> {
        self.refresh = self.tau.is_multiple_of(self.p.skill_duration);
        if !self.refresh || self.list.len() == 1 {
            return None;
        }
        let g = g.expect("the reach test needs g(s) at every skill refresh");
        self.closest = self.closest.min(sq_dist(g, &self.list[0]));
        let last = self.list.len() - 1;
        Some((0..last).rev().find(|&j| sq_dist(g, &self.list[j]) < self.p.delta))
    }

    /// Replaces the milestones after the reached one by a fresh plan from there (DTAMP +
    /// Replanning; `plan` ends at g_goal): all its rows, or as many as were left
    /// (`TrackerParams::replan_rows`).
    pub fn replan(&mut self, plan: Vec<Vec<f32>>) {
        assert!(!plan.is_empty());
        let rest = match self.p.replan_rows {
            ReplanRows::Budget => subsample(&plan, self.replan_len()),
            ReplanRows::Planned => plan,
        };
        match self.p.rule {
            // The reached milestone is the head: move past it onto the fresh plan.
            MilestoneRule::Code => {
                self.list = rest;
                self.switch(SwitchCause::Reached);
            }
            MilestoneRule::Paper | MilestoneRule::Boundary => self.list = rest,
        }
    }

    /// Replaces every milestone by a fresh plan from the current state (receding horizon), called
    /// between the reach test and `advance` of a refresh step: the refreshed skill aims at
    /// `plan[0]`, and τ starts again, so τ_lim never fires on a plan that is renewed each skill.
    pub fn restart(&mut self, plan: Vec<Vec<f32>>) {
        assert!(!plan.is_empty());
        self.list = plan;
        self.n_prev = self.list.len();
        self.tau = 0;
        self.closest = f32::INFINITY;
    }

    /// Whether the step just observed dropped the target after τ_lim.
    pub fn timed_out(&self) -> bool {
        self.switches.last().is_some_and(|s| s.step == self.step && s.cause == SwitchCause::Timeout)
    }

    /// Whether the step just observed refreshes the skill.
    pub fn refreshing(&self) -> bool {
        self.refresh
    }

    /// Environment steps observed so far.
    pub fn step(&self) -> usize {
        self.step
    }

    /// How many milestones a re-plan after the reach just observed keeps under the budget.
    fn replan_len(&self) -> usize {
        match self.p.rule {
            MilestoneRule::Code => (self.list.len() - 1).max(1),
            MilestoneRule::Paper | MilestoneRule::Boundary => self.list.len(),
        }
    }

    /// Ends the step: returns the target when the skill must be refreshed now (the actor runs on
    /// it), and updates τ and the time limit.
    pub fn advance(&mut self) -> Option<Vec<f32>> {
        let target = self.refresh.then(|| self.list[0].clone());
        self.tau += 1;
        match self.p.rule {
            MilestoneRule::Code => {
                if self.list.len() != self.n_prev {
                    self.n_prev = self.list.len();
                    self.tau = 0;
                }
                if self.tau > self.p.tau_lim && self.list.len() > 1 {
                    self.list.remove(0);
                    self.tau = 0;
                    self.switch(SwitchCause::Timeout);
                }
            }
            // τ_lim is applied by the reach test, at a skill refresh.
            MilestoneRule::Boundary => {}
            MilestoneRule::Paper => {
                if self.refresh {
                    self.since_skill = 0;
                }
                self.since_skill += 1;
            }
        }
        self.refresh = false;
        self.step += 1;
        target
    }
}

/// `n` rows evenly spaced along `plan` (g_1 … g_goal), always ending at g_goal: a fresh plan cut
/// to the number of milestones that were left (DTAMP + Replanning keeps the milestone budget).
pub fn subsample(plan: &[Vec<f32>], n: usize) -> Vec<Vec<f32>> {
    let h = plan.len();
    let n = n.clamp(1, h);
    (1..=n).map(|i| plan[(i * h).div_ceil(n) - 1].clone()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(rule: MilestoneRule) -> TrackerParams {
        TrackerParams { rule, delta: 0.1, tau_lim: 32, skill_duration: 16, replan_rows: ReplanRows::Budget }
    }

    fn plan(n: usize) -> Vec<Vec<f32>> {
        (0..n).map(|k| vec![k as f32, 0.0]).collect()
    }

    /// Runs `steps` steps at a state whose code is `g`; returns the steps that refreshed the skill.
    fn run(t: &mut MilestoneTracker, steps: usize, g: &[f32]) -> Vec<usize> {
        let mut refreshes = vec![];
        for _ in 0..steps {
            let step = t.step;
            let want = t.wants_encoding();
            t.observe(want.then_some(g));
            if t.advance().is_some() {
                refreshes.push(step);
            }
        }
        refreshes
    }

    #[test]
    fn code_rule_refreshes_every_skill_duration_and_drops_after_tau_lim() {
        let mut t = MilestoneTracker::new(plan(4), params(MilestoneRule::Code));
        let far = [100.0, 0.0];
        // τ runs 1..=33; at τ = 33 > 32 the head is dropped (step 32), and the list change resets
        // τ once more on the next step, so the actor runs twice in a row (steps 33 and 34), as in
        // the released code.
        let r = run(&mut t, 40, &far);
        assert_eq!(&r[..3], &[0, 16, 32]);
        // The closest approach to the dropped milestone [0, 0] was ‖(100, 0)‖² = 10⁴.
        assert_eq!(t.switches[0], Switch { step: 32, remaining: 3, cause: SwitchCause::Timeout, closest: 1e4 });
        assert_eq!(&r[3..5], &[33, 34]);
        // The goal is never dropped, and with only the goal left nothing needs encoding.
        run(&mut t, 500, &far);
        assert_eq!(t.remaining().len(), 1);
        assert!(!t.wants_encoding());
        assert!(!t.observe(None));
    }

    #[test]
    fn code_rule_jumps_to_the_furthest_reached_milestone_and_keeps_it() {
        let mut t = MilestoneTracker::new(plan(5), params(MilestoneRule::Code));
        // g(s) is within δ of milestone 2 only: the list is cut to start there.
        assert!(t.wants_encoding());
        assert!(t.observe(Some(&[2.0, 0.05])));
        assert_eq!(t.remaining()[0], vec![2.0, 0.0], "the reached milestone stays the target");
        assert_eq!(t.advance(), Some(vec![2.0, 0.0]));
        // The goal (index 4) is excluded from the test.
        let mut t = MilestoneTracker::new(plan(5), params(MilestoneRule::Code));
        assert!(!t.observe(Some(&[4.0, 0.0])));
        assert_eq!(t.remaining().len(), 5);
    }

    #[test]
    fn paper_rule_moves_past_a_reached_milestone() {
        let mut t = MilestoneTracker::new(plan(3), params(MilestoneRule::Paper));
        assert!(!t.wants_encoding(), "no test before the first step");
        t.observe(None);
        assert_eq!(t.advance(), Some(vec![0.0, 0.0]), "the first step refreshes the skill");
        assert!(t.observe(Some(&[0.0, 0.1])));
        assert_eq!(t.remaining()[0], vec![1.0, 0.0]);
        assert!((t.switches[0].closest - 0.01).abs() < 1e-6, "the reach test's distance is recorded");
        assert_eq!(t.advance(), Some(vec![1.0, 0.0]), "a new target refreshes the skill");
        // Far away: skill refreshed every 16 steps, target dropped once τ > τ_lim.
        let r = run(&mut t, 40, &[100.0, 0.0]);
        assert_eq!(&r[..2], &[17, 33]);
        assert_eq!(t.switches.last().unwrap().cause, SwitchCause::Timeout);
        assert_eq!(t.remaining().len(), 1);
    }

    #[test]
    fn boundary_rule_moves_past_the_furthest_reached_milestone_at_skill_refreshes() {
        let mut t = MilestoneTracker::new(plan(5), params(MilestoneRule::Boundary));
        // At the first refresh g(s) is within δ of milestone 1: the agent moves on to milestone 2.
        assert!(t.wants_encoding());
        assert!(t.observe(Some(&[1.0, 0.05])));
        assert_eq!(t.remaining()[0], vec![2.0, 0.0]);
        assert_eq!(t.switches[0].cause, SwitchCause::Reached);
        assert_eq!(t.advance(), Some(vec![2.0, 0.0]), "the refreshed skill aims past the reached one");
        // Between refreshes nothing is tested; the next test comes after a full skill.
        let r = run(&mut t, 16, &[2.0, 0.0]);
        assert_eq!(r, vec![16], "reached at the refresh of step 16 (the skill ran its 16 steps)");
        assert_eq!(t.remaining()[0], vec![3.0, 0.0]);
        // Far away: two skills on the target (τ_lim = 32 steps), then it is dropped at the refresh
        // of step 48, whose skill aims at the next milestone (one refresh, not two in a row).
        let r = run(&mut t, 40, &[100.0, 0.0]);
        assert_eq!(r, vec![32, 48]);
        assert_eq!(t.switches.last().unwrap().cause, SwitchCause::Timeout);
        assert_eq!(t.switches.last().unwrap().step, 48);
        assert_eq!(t.remaining().len(), 1);
        // The drop is visible right after that step's test only (DTAMP + Replanning on timeouts).
        assert!(!t.timed_out(), "the step after the drop");
        // The goal is never tested nor dropped.
        run(&mut t, 200, &[100.0, 0.0]);
        assert_eq!(t.remaining().len(), 1);
        assert!(!t.wants_encoding());
    }

    #[test]
    fn a_timeout_is_reported_at_the_test_that_drops_the_target_and_a_reach_is_not() {
        let mut t = MilestoneTracker::new(plan(4), params(MilestoneRule::Boundary));
        let mut dropped_at = vec![];
        for _ in 0..100 {
            let step = t.step;
            let want = t.wants_encoding();
            t.observe(want.then_some(&[100.0, 0.0][..]));
            if t.timed_out() {
                dropped_at.push(step);
            }
            t.advance();
        }
        assert_eq!(dropped_at, vec![32, 64, 96], "each milestone dropped after τ_lim, the goal never");
        let mut t = MilestoneTracker::new(plan(4), params(MilestoneRule::Boundary));
        assert!(t.observe(Some(&[0.0, 0.0])));
        assert!(!t.timed_out(), "a reached milestone is no timeout");
    }

    #[test]
    fn restart_replaces_the_plan_and_keeps_the_target_alive() {
        let mut t = MilestoneTracker::new(plan(5), params(MilestoneRule::Boundary));
        let far = [100.0, 0.0];
        // A fresh plan at every refresh (receding horizon): the refreshed skill aims at its first
        // milestone, and since τ restarts, τ_lim never drops a target.
        for k in 0..6 {
            let want = t.wants_encoding();
            assert!(want, "a reach test is due at every refresh");
            t.observe(Some(&far));
            assert!(t.refreshing());
            let fresh: Vec<Vec<f32>> = (0..4).map(|j| vec![10.0 * k as f32 + j as f32, 1.0]).collect();
            t.restart(fresh.clone());
            assert_eq!(t.advance(), Some(fresh[0].clone()));
            for _ in 1..16 {
                assert!(!t.wants_encoding());
                t.observe(None);
                assert_eq!(t.advance(), None);
            }
        }
        assert_eq!(t.step(), 96);
        assert!(t.switches.is_empty(), "no milestone timed out: {:?}", t.switches);
    }

    #[test]
    fn a_replan_keeps_the_budget_or_the_planned_rows() {
        let fresh = plan(15);
        for (rows, want) in [(ReplanRows::Budget, vec![4, 9, 14]), (ReplanRows::Planned, (0..15).collect())] {
            let mut t =
                MilestoneTracker::new(plan(4), TrackerParams { replan_rows: rows, ..params(MilestoneRule::Boundary) });
            // Milestone 0 is reached at the first refresh: three are left (the goal included).
            assert!(t.observe(Some(&[0.0, 0.0])));
            t.replan(fresh.clone());
            let got: Vec<usize> = t.remaining().iter().map(|r| r[0] as usize).collect();
            assert_eq!(got, want, "{rows:?}");
        }
    }

    #[test]
    fn subsample_keeps_the_goal_and_spreads_evenly() {
        let p = plan(15);
        let s = subsample(&p, 5);
        assert_eq!(s.len(), 5);
        assert_eq!(s.last().unwrap(), p.last().unwrap());
        assert_eq!(s.iter().map(|r| r[0] as usize).collect::<Vec<_>>(), vec![2, 5, 8, 11, 14]);
        assert_eq!(subsample(&p, 15), p);
        assert_eq!(subsample(&p, 1), vec![p[14].clone()]);
    }
}
