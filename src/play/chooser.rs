//! What the operator attempts next: a feasible task, favouring the least practised ones in the
//! episode (and those that open the way to them), rarely the one that undoes the previous task.

use super::skills::{Ctx, Plan, plan, plan_put_down};
use super::symbolic::Loc;
use crate::sim::env::Env;
use crate::sim::tasks::{Door, Predicate, TASKS};
use crate::sim::{Block, TableLink};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// How much each task has been practised in an episode (completed = 1, failed attempt = ½): the
/// chooser favours the least practised feasible task, so rare skills are not starved.
#[derive(Debug, Clone)]
pub(super) struct Practice {
    pub(super) tasks: [f64; TASKS.len()],
}

impl Practice {
    /// How urgent `task` is: its own practice, or that of the least practised task it opens the
    /// way to (one step of look-ahead, so that blocks behind the door, in the closed drawer or on
    /// the shelf come back into play): moving the door serves lifting the shelf blocks, opening the
    /// drawer serves the drawer tasks, lifting a block serves the placements.
    fn urgency(&self, task: usize, ctx: &Ctx) -> f64 {
        let own = self.tasks[task];
        let served = |pred: &dyn Fn(&Predicate) -> bool| {
            TASKS.iter().filter(|t| pred(&t.predicate)).map(|t| self.tasks[t.id]).fold(f64::INFINITY, f64::min)
        };
        let on = |b: Block, l: Loc| ctx.sym.loc(b) == l;
        let enabled = match TASKS[task].predicate {
            Predicate::MoveDoor(Door::Slide, _) => {
                served(&|p| matches!(*p, Predicate::Lift(b, _, TableLink::Plank) if on(b, Loc::Shelf)))
            }
            Predicate::MoveDoor(Door::Drawer, th) if th > 0.0 => served(&|p| match *p {
                Predicate::Lift(b, _, TableLink::Drawer) => on(b, Loc::Drawer),
                Predicate::PushIntoDrawer => true,
                _ => false,
            }),
            // Lifting a block serves the placements, and lifting that block from where it goes.
            Predicate::Lift(b, ..) => served(&|p| match *p {
                Predicate::Place(TableLink::Plank | TableLink::Drawer) | Predicate::Stack => true,
                Predicate::Lift(x, _, TableLink::Plank | TableLink::Drawer) => x == b,
                _ => false,
            }),
            // Placing the held block serves lifting it from there.
            Predicate::Place(link @ (TableLink::Plank | TableLink::Drawer)) => match ctx.sym.held() {
                Some(h) => served(&|p| matches!(*p, Predicate::Lift(x, _, l) if x == h && l == link)),
                None => f64::INFINITY,
            },
            _ => f64::INFINITY,
        };
        own.min(enabled)
    }

    /// Putting a held block down on the table serves the tasks that need it there (rotating,
    /// pushing, lifting it from the table): it is as urgent as the least practised of those.
    fn put_down(&self, ctx: &Ctx) -> f64 {
        let Some(b) = ctx.sym.held() else { return f64::INFINITY };
        TASKS
            .iter()
            .filter(|t| match t.predicate {
                Predicate::Rotate(x, _) | Predicate::Push(x, _) => x == b,
                Predicate::Lift(x, _, link) => x == b && link == TableLink::Base,
                _ => false,
            })
            .map(|t| self.tasks[t.id])
            .fold(f64::INFINITY, f64::min)
    }
}

/// Whether task `b` undoes task `a` (the same door, light or block, the other way).
fn undoes(a: usize, b: usize) -> bool {
    use Predicate::*;
    match (TASKS[a].predicate, TASKS[b].predicate) {
        (MoveDoor(d, x), MoveDoor(e, y)) => d == e && x * y < 0.0,
        (Toggle(l, f, _), Toggle(m, g, _)) => l == m && f != g,
        (Rotate(p, x), Rotate(q, y)) | (Push(p, x), Push(q, y)) => p == q && x * y < 0.0,
        (Stack, Unstack) | (Unstack, Stack) => true,
        _ => false,
    }
}

/// A task that undoes the previous one right away is this much less likely (a person moves on
/// rather than toggling back and forth; chains of tasks stay chains).
const UNDO_WEIGHT: f64 = 0.15;

/// Sharpness of the chooser's preference for the least practised task (weight e^{−count/τ}).
const CHOOSER_TAU: f64 = 0.7;

/// Chooses the next plan: a feasible task (or putting a held block down), drawn with weight
/// e^{−urgency/τ} so that the least practised feasible tasks (and those that open the way to
/// them) come first. Returns the task id (`None` for a put-down) and its plan.
pub(super) fn choose(
    env: &Env,
    rng: &mut ChaCha8Rng,
    practice: &Practice,
    last: Option<usize>,
) -> Option<(Option<usize>, Plan)> {
    let ctx = Ctx::new(env);
    let weight = |t: usize| {
        let undo = if last.is_some_and(|l| undoes(l, t)) { UNDO_WEIGHT } else { 1.0 };
        undo * (-practice.urgency(t, &ctx) / CHOOSER_TAU).exp()
    };
    let mut options: Vec<(Option<usize>, Plan, f64)> =
        (0..TASKS.len()).filter_map(|t| plan(t, &ctx, rng).map(|p| (Some(t), p, weight(t)))).collect();
    if let Some(p) = plan_put_down(&ctx, rng) {
        options.push((None, p, (-practice.put_down(&ctx) / CHOOSER_TAU).exp()));
    }
    let total: f64 = options.iter().map(|o| o.2).sum();
    if options.is_empty() || total <= 0.0 {
        return None;
    }
    let mut x = rng.random_range(0.0..total);
    let k = options.iter().position(|o| {
        x -= o.2;
        x < 0.0
    });
    let (task, plan, _) = options.swap_remove(k.unwrap_or(options.len() - 1));
    Some((task, plan))
}
