//! Scripted skills: one per CALVIN task (plus "put down"), planned from the symbolic state and
//! executed only through `Env::step` with CALVIN relative actions — the same 7-d actions a learner
//! outputs. `plan` decides whether a skill is feasible now and fixes its parameters; `execute` runs
//! it as a chain of the teleoperator's motions (`teleop`), with per-attempt variation of approach
//! heights and grasp points.

use super::symbolic::{DRAWER_OPEN_Q, HOME_YAW, Loc, Symbolic, block_yaw, footprint_half, grasp_yaw, hand_half};
use super::teleop::{Actuator, Teleop, Y_CLEAR};
use crate::sim::env::Env;
use crate::sim::math::{self, Vec3};
use crate::sim::tasks::{Door, Light, Predicate, SceneInfo, TASKS};
use crate::sim::{Block, SimError, TableLink};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// The widest side the open gripper takes with margin (the fingers open to 8 cm).
const GRIP_SPAN: f64 = 0.062;
/// TCP y in front of the cabinet opening, where shelf approaches start.
const Y_FRONT: f64 = -0.02;
/// Deepest TCP y on the shelf (the wrist meets the cabinet top plate beyond).
const Y_SHELF_MAX: f64 = 0.095;
/// Half extents (x, y) of the closed fingers at the home yaw, with 5 mm clearance.
const CLOSED_FINGERS: [f64; 2] = [0.021, 0.015];
/// Gripper yaw for pushing: the finger axis along y, so the closed fingers push with their wide face.
const PUSH_YAW: f64 = HOME_YAW - FRAC_PI_2;
/// How far the fingers travel when pushing a block sideways.
const PUSH_TRAVEL: f64 = 0.15;
/// How far the operator wants a pushed block to move (the oracle asks for 0.10), and the most they
/// follow one through that fell short.
const PUSH_GOAL: f64 = 0.12;
const PUSH_FOLLOW_MAX: f64 = 0.05;
/// Forward tilt of the gripper when it works the switch (extends the reach toward the cabinet).
const SWITCH_TILT: f64 = 0.4;
/// Front edge of the cabinet's top plate: the hand must stay in front of it inside the shelf.
const SHELF_PLATE: f64 = 0.15;
/// Inner faces of the shelf compartment (left wall, partition).
const SHELF_X: [f64; 2] = [-0.415, 0.163];
/// Door panel half width and its x span at q = 0.
const DOOR_SPAN_AT_0: [f64; 2] = [-0.10, 0.18];
/// Table region where blocks are put down (front working surface, clear of the button, where the
/// hand takes a block again in any orientation).
const TABLE_X: [f64; 2] = [-0.02, 0.34];
const TABLE_Y: [f64; 2] = [-0.15, -0.08];

/// A planned skill with its parameters fixed.
#[derive(Debug, Clone, PartialEq)]
pub enum Plan {
    OpenDrawer { handle: Vec3, dx: f64 },
    CloseDrawer { handle: Vec3, q: f64 },
    Slide { handle: Vec3, dx: f64 },
    Button { cap: Vec3 },
    Switch { knob: Vec3, up: bool },
    Lift { block: Block, pos: Vec3, psi: f64, from: Loc },
    PlaceShelf { spot: [f64; 2], psi: f64 },
    PlaceDrawer { spot: [f64; 2], psi: f64 },
    Stack { onto: Block, pos: Vec3, psi: f64 },
    PutDown { spot: [f64; 2], psi: f64 },
    Unstack { block: Block, pos: Vec3, psi: f64, spot: [f64; 2] },
    Push { block: Block, pos: Vec3, dir: f64, reach: f64 },
    Rotate { block: Block, pos: Vec3, psi0: f64, psi1: f64 },
    PushIntoDrawer { block: Block, pos: Vec3, back: f64, end_y: f64 },
}

/// What the planner looks at: the oracle's info, the symbolic state and the environment geometry.
pub struct Ctx<'a> {
    pub env: &'a Env,
    pub info: SceneInfo,
    pub sym: Symbolic,
}

impl<'a> Ctx<'a> {
    pub fn new(env: &'a Env) -> Ctx<'a> {
        let info = env.info();
        Ctx { env, sym: Symbolic::from_info(&info), info }
    }

    fn half(&self, b: Block) -> [f64; 3] {
        self.env.scene().ids.blocks[b.index()].half_size
    }

    /// Whether the open gripper also spans the block's long side (cubes, the short red block): it
    /// can then be taken across either side, every quarter turn.
    fn grasps_both_ways(&self, b: Block) -> bool {
        2.0 * self.half(b)[0] <= GRIP_SPAN
    }

    /// The gripper yaws ψ that take block `b` (closing across a side it spans), within a half turn
    /// of the home yaw, nearest first.
    fn grasp_options(&self, b: Block) -> Vec<f64> {
        let step = if self.grasps_both_ways(b) { FRAC_PI_2 } else { PI };
        let base = grasp_yaw(block_yaw(&self.info, b), self.grasps_both_ways(b), HOME_YAW);
        let mut v: Vec<f64> =
            (-4..=4).map(|k| base + k as f64 * step).filter(|p| (p - HOME_YAW).abs() <= PI + 1e-9).collect();
        v.sort_by(|a, c| (a - HOME_YAW).abs().total_cmp(&(c - HOME_YAW).abs()));
        v
    }

    fn pos(&self, b: Block) -> Vec3 {
        self.info.block(b).pos
    }

    fn footprint(&self, b: Block) -> [f64; 2] {
        footprint_half(self.half(b), block_yaw(&self.info, b))
    }

    /// Current x span of the sliding door panel.
    fn door_span(&self) -> [f64; 2] {
        [DOOR_SPAN_AT_0[0] - self.info.slide, DOOR_SPAN_AT_0[1] - self.info.slide]
    }

    /// Whether a hand at gripper yaw ψ can reach TCP (x, y) on the shelf: past the door, inside the
    /// compartment walls, in front of the back wall.
    fn shelf_access(&self, x: f64, y: f64, psi: f64) -> bool {
        let h = hand_half(psi);
        let hx = h[0] + 0.01;
        let d = self.door_span();
        x - hx > SHELF_X[0]
            && x + hx < SHELF_X[1]
            && (x + hx < d[0] || x - hx > d[1])
            && y + h[1] < SHELF_PLATE - 0.005
            && y <= Y_SHELF_MAX
    }

    /// Whether the axis-aligned box `c ± h` (xy) is clear of every block other than `except`.
    fn clear_of_blocks(&self, c: [f64; 2], h: [f64; 2], except: &[Block]) -> bool {
        Block::ALL.iter().filter(|b| !except.contains(b)).all(|&o| {
            let p = self.pos(o);
            let f = self.footprint(o);
            (p[0] - c[0]).abs() > f[0] + h[0] || (p[1] - c[1]).abs() > f[1] + h[1]
        })
    }

    /// Whether a hand of half extents `h` at TCP `pos` on the table stays clear of the cabinet
    /// front, the door handle and the button.
    fn clear_of_cabinet(&self, pos: Vec3, h: [f64; 2]) -> bool {
        let handle = self.env.geom_pos(self.env.scene().ids.slide_handle_geom);
        let front = if (pos[0] - handle[0]).abs() < h[0] + 0.02 { handle[1] - 0.012 } else { 0.012 };
        let button = self.env.geom_pos(self.env.scene().ids.button_geom);
        let near_button = (pos[0] - button[0]).abs() < h[0] + 0.04 && (pos[1] - button[1]).abs() < h[1] + 0.04;
        // The wrist (link 7, radius 4.5 cm) above the hand reaches the door panel's height too.
        pos[1] + h[1].max(0.05) < front && !near_button
    }

    /// Whether the arm reaches every point with the gripper down at yaw ψ.
    fn reach(&self, pts: &[Vec3], psi: f64) -> bool {
        let rot = math::euler_to_mat([PI, 0.0, psi]);
        pts.iter().all(|&p| self.env.kinematics().reachable(p, &rot))
    }

    /// Blocks standing on the table and free to be handled (nothing on top).
    fn table_blocks(&self) -> Vec<Block> {
        Block::ALL.into_iter().filter(|&b| self.sym.loc(b) == Loc::Table && !self.sym.covered(b)).collect()
    }
}

/// Plans the skill for `task` (a CALVIN task id) if it is feasible in this state.
pub fn plan(task: usize, ctx: &Ctx, rng: &mut ChaCha8Rng) -> Option<Plan> {
    let sym = &ctx.sym;
    let ids = &ctx.env.scene().ids;
    let held = sym.held();
    // Only placements are possible while a block is held.
    let placement = matches!(TASKS[task].predicate, Predicate::Place(_) | Predicate::Stack);
    if held.is_some() != placement {
        return None;
    }
    match TASKS[task].predicate {
        Predicate::MoveDoor(Door::Drawer, th) => {
            let handle = ctx.env.geom_pos(ids.drawer_handle_geom);
            if th > 0.0 && sym.drawer_closed {
                Some(Plan::OpenDrawer { handle, dx: rng.random_range(-0.03..0.03) })
            } else if th < 0.0 && ctx.info.drawer > 0.17 && drawer_clear_to_close(ctx) {
                Some(Plan::CloseDrawer { handle, q: ctx.info.drawer })
            } else {
                None
            }
        }
        Predicate::MoveDoor(Door::Slide, th) => {
            let handle = ctx.env.geom_pos(ids.slide_handle_geom);
            let ok = if th > 0.0 { sym.slider_right } else { sym.slider_left };
            ok.then(|| Plan::Slide { handle, dx: if th > 0.0 { -0.205 } else { 0.205 } })
        }
        Predicate::Toggle(Light::Led, from, _) => {
            (sym.led == from).then(|| Plan::Button { cap: ctx.env.geom_pos(ids.button_geom) })
        }
        Predicate::Toggle(Light::Bulb, from, _) => {
            let q = ctx.env.scene_obs()[3];
            let at_end = if from { q > 0.08 } else { q < 0.008 };
            (sym.bulb == from && at_end).then(|| Plan::Switch { knob: ctx.env.geom_pos(ids.switch_geom), up: !from })
        }
        Predicate::Lift(b, _, link) => plan_lift(ctx, b, link),
        Predicate::Place(TableLink::Plank) => {
            let b = held?;
            let psi = ctx.env.target_pose().1[2];
            let f = footprint_half(ctx.half(b), block_yaw(&ctx.info, b));
            (0..30).find_map(|_| {
                let x = rng.random_range(SHELF_X[0]..SHELF_X[1]);
                let y = rng.random_range(0.06..0.085f64);
                (ctx.shelf_access(x, y, psi)
                    && ctx.clear_of_blocks([x, y], [f[0] + 0.015, f[1] + 0.015], &[b])
                    && ctx.reach(&[[x, y, 0.47], [x, y, 0.505]], psi))
                .then_some(Plan::PlaceShelf { spot: [x, y], psi })
            })
        }
        Predicate::Place(TableLink::Drawer) => {
            let b = held?;
            if ctx.info.drawer < DRAWER_OPEN_Q {
                return None;
            }
            let psi = ctx.env.target_pose().1[2];
            let f = footprint_half(ctx.half(b), block_yaw(&ctx.info, b));
            let q = ctx.info.drawer;
            let hy = hand_half(psi)[1];
            let y_hi = (-0.19 - hy - 0.01).min(0.035 - q - f[1] - 0.015);
            let y_lo = -0.17 - q + f[1] + 0.015;
            if y_lo >= y_hi {
                return None;
            }
            (0..10).find_map(|_| {
                let spot = [rng.random_range(f[0] + 0.02..0.36 - f[0] - 0.02), rng.random_range(y_lo..y_hi)];
                ctx.reach(&[[spot[0], spot[1], 0.345], [spot[0], spot[1], 0.47]], psi)
                    .then_some(Plan::PlaceDrawer { spot, psi })
            })
        }
        Predicate::Place(_) => None,
        Predicate::Stack => {
            let b = held?;
            let targets: Vec<Block> = ctx.table_blocks().into_iter().filter(|&o| o != b).collect();
            let onto = *targets.get(rng.random_range(0..targets.len().max(1)))?;
            let psi_now = ctx.env.target_pose().1[2];
            let d = math::wrap_to_pi(2.0 * (block_yaw(&ctx.info, onto) - block_yaw(&ctx.info, b))) / 2.0;
            let pos = ctx.pos(onto);
            let psi = psi_now + d;
            let h = hand_half(psi);
            let f = footprint_half(ctx.half(b), block_yaw(&ctx.info, onto));
            (ctx.reach(&[[pos[0], pos[1], pos[2] + 0.05], [pos[0], pos[1], pos[2] + 0.12]], psi)
                && ctx.clear_of_cabinet(pos, [h[0].max(f[0]), h[1].max(f[1])]))
            .then_some(Plan::Stack { onto, pos, psi })
        }
        Predicate::Unstack => {
            let b = Block::ALL.into_iter().find(|&b| matches!(sym.loc(b), Loc::OnBlock(_)) && !sym.covered(b))?;
            let spot = free_table_spot(ctx, b, rng)?;
            let pos = ctx.pos(b);
            ctx.grasp_options(b).into_iter().find_map(|psi| {
                ctx.reach(&[[pos[0], pos[1], pos[2] + 0.005], [spot[0], spot[1], 0.47]], psi).then_some(Plan::Unstack {
                    block: b,
                    pos,
                    psi,
                    spot,
                })
            })
        }
        Predicate::Push(b, dx) => plan_push(ctx, b, dx.signum()),
        Predicate::Rotate(b, deg) => {
            if sym.loc(b) != Loc::Table || sym.covered(b) {
                return None;
            }
            let yaw = block_yaw(&ctx.info, b);
            let step = if ctx.grasps_both_ways(b) { FRAC_PI_2 } else { PI };
            let turn = deg.signum() * FRAC_PI_2;
            // Among the symmetric grasps, keep both ends of the turn closest to the home yaw.
            let psi0 = (-4..=4)
                .map(|k| yaw + k as f64 * step)
                .min_by(|a, b| {
                    let cost = |p: f64| (p - HOME_YAW).abs().max((p + turn - HOME_YAW).abs());
                    cost(*a).total_cmp(&cost(*b))
                })
                .unwrap_or(yaw);
            let pos = ctx.pos(b);
            let h = hand_half(psi0);
            let r = h[0].max(h[1]);
            let grasp = [pos[0], pos[1], pos[2] + 0.005];
            (ctx.clear_of_blocks([pos[0], pos[1]], [r * 0.6, r * 0.6], &[b])
                && ctx.clear_of_cabinet(pos, [r, r])
                && ctx.reach(&[grasp], psi0)
                && ctx.reach(&[grasp], psi0 + turn))
            .then_some(Plan::Rotate { block: b, pos, psi0, psi1: psi0 + turn })
        }
        Predicate::PushIntoDrawer => {
            if ctx.info.drawer < DRAWER_OPEN_Q {
                return None;
            }
            let cands: Vec<Block> = ctx
                .table_blocks()
                .into_iter()
                .filter(|&b| {
                    let p = ctx.pos(b);
                    let f = ctx.footprint(b);
                    let c = ctx.info.block(b).contacts;
                    c == crate::sim::tasks::PartSet::of(&[crate::sim::Part::Table(TableLink::Base)])
                        && p[0] - f[0] > 0.02
                        && p[0] + f[0] < 0.34
                        && ctx.clear_of_blocks(
                            [p[0], (p[1] - 0.18) / 2.0],
                            [f[0] + 0.03, (p[1] + 0.18) / 2.0 + 0.05],
                            &[b],
                        )
                })
                .collect();
            let b = *cands.get(rng.random_range(0..cands.len().max(1)))?;
            let f = ctx.footprint(b);
            let pos = ctx.pos(b);
            let back = f[1] + 0.022;
            let end_y = -0.18 - f[1] - 0.035;
            let start = [pos[0], pos[1] + back, 0.47];
            (ctx.clear_of_cabinet(start, hand_half(HOME_YAW))
                && ctx.clear_of_blocks([start[0], start[1]], CLOSED_FINGERS, &[b])
                && ctx.reach(&[start, [pos[0], end_y, 0.47]], HOME_YAW))
            .then_some(Plan::PushIntoDrawer { block: b, pos, back, end_y })
        }
    }
}

/// Plans putting a held block back on the table (not a CALVIN task, but part of play).
pub fn plan_put_down(ctx: &Ctx, rng: &mut ChaCha8Rng) -> Option<Plan> {
    let b = ctx.sym.held()?;
    let spot = free_table_spot(ctx, b, rng)?;
    let psi = ctx.env.target_pose().1[2];
    ctx.reach(&[[spot[0], spot[1], 0.47]], psi).then_some(Plan::PutDown { spot, psi })
}

fn drawer_clear_to_close(ctx: &Ctx) -> bool {
    // A block sticking out of the drawer front half would be crushed against the table.
    Block::ALL.iter().all(|&b| ctx.sym.loc(b) != Loc::Drawer || ctx.pos(b)[1] > -0.17 - ctx.info.drawer + 0.0)
}

/// A free spot on the table for block `b`, preferring (among a few random candidates) spots from
/// which it can later be pushed both ways: in the middle of the table, its lane along x clear.
fn free_table_spot(ctx: &Ctx, b: Block, rng: &mut ChaCha8Rng) -> Option<[f64; 2]> {
    let f = footprint_half(ctx.half(b), block_yaw(&ctx.info, b));
    let r = f[0].max(f[1]);
    let candidates: Vec<[f64; 2]> = (0..40)
        .filter_map(|_| {
            let x = rng.random_range(TABLE_X[0] + r..TABLE_X[1] - r);
            let y = rng.random_range(TABLE_Y[0] + 0.01..TABLE_Y[1]);
            ctx.clear_of_blocks([x, y], [r + 0.06, r + 0.06], &[b]).then_some([x, y])
        })
        .take(10)
        .collect();
    // The spot should also stay out of the push lanes of the other blocks free on the table.
    let table = ctx.table_blocks();
    let not_pushable: Vec<Block> = Block::ALL.into_iter().filter(|o| *o == b || !table.contains(o)).collect();
    let score = |c: &[f64; 2]| {
        let lane = ctx.clear_of_blocks([c[0], c[1]], [PUSH_TRAVEL + r + 0.04, r + 0.02], &[b]);
        let middle = (0.09..=0.25).contains(&c[0]);
        let others = ctx.clear_of_blocks(*c, [PUSH_TRAVEL + 0.03 + f[0], 0.01 + f[1]], &not_pushable);
        lane as u8 + middle as u8 + others as u8
    };
    candidates.iter().copied().max_by_key(score)
}

fn plan_lift(ctx: &Ctx, b: Block, link: TableLink) -> Option<Plan> {
    let loc = ctx.sym.loc(b);
    let want = match link {
        TableLink::Base => Loc::Table,
        TableLink::Plank => Loc::Shelf,
        TableLink::Drawer => Loc::Drawer,
        _ => return None,
    };
    if loc != want || ctx.sym.covered(b) {
        return None;
    }
    let pos = ctx.pos(b);
    let grasp = [pos[0], pos[1], pos[2] + 0.005];
    let lifted = [pos[0], pos[1], pos[2] + 0.09];
    ctx.grasp_options(b).into_iter().find_map(|psi| {
        let h = hand_half(psi);
        let ok = match loc {
            Loc::Table => {
                ctx.clear_of_blocks([pos[0], pos[1]], [h[0] * 0.7, h[1] + 0.005], &[b]) && ctx.clear_of_cabinet(pos, h)
            }
            Loc::Shelf => {
                ctx.shelf_access(pos[0], pos[1], psi)
                    && ctx.clear_of_blocks([pos[0], (pos[1] + Y_FRONT) / 2.0], [h[0], (pos[1] - Y_FRONT) / 2.0], &[b])
            }
            Loc::Drawer => ctx.info.drawer > DRAWER_OPEN_Q && pos[1] + h[1] < -0.19,
            _ => false,
        };
        (ok && ctx.reach(&[grasp, lifted], psi)).then_some(Plan::Lift { block: b, pos, psi, from: loc })
    })
}

fn plan_push(ctx: &Ctx, b: Block, dir: f64) -> Option<Plan> {
    if ctx.sym.loc(b) != Loc::Table || ctx.sym.covered(b) {
        return None;
    }
    let p = ctx.pos(b);
    let f = ctx.footprint(b);
    let end_x = p[0] + dir * PUSH_TRAVEL;
    if end_x - f[0] < -0.07 || end_x + f[0] > 0.41 {
        return None;
    }
    // Closed fingers turned so that their 3.2 cm wide face pushes: x extent ±1 cm.
    let reach = f[0] + 0.010 + 0.014;
    let start = [p[0] - dir * reach, p[1], 0.47];
    if !ctx.reach(&[start, [start[0] + dir * PUSH_TRAVEL, p[1], 0.47]], PUSH_YAW) {
        return None;
    }
    // The fingers' start and the block's sweep must be clear of the other blocks.
    let lo = (p[0] - dir * reach).min(end_x);
    let hi = (p[0] - dir * reach).max(end_x);
    let sweep_ok = ctx.clear_of_blocks([(lo + hi) / 2.0, p[1]], [(hi - lo) / 2.0 + f[0] + 0.01, f[1] + 0.01], &[b]);
    (sweep_ok
        && ctx.clear_of_cabinet(start, hand_half(PUSH_YAW))
        && ctx.clear_of_blocks([start[0], start[1]], [CLOSED_FINGERS[1], CLOSED_FINGERS[0]], &[b]))
    .then_some(Plan::Push { block: b, pos: p, dir, reach })
}

impl<'r, A: Actuator> Teleop<'r, A> {
    /// Runs a plan. Returns whether every motion arrived (a failed attempt is left as it is).
    pub fn execute(&mut self, plan: &Plan) -> Result<bool, SimError> {
        let r = self.execute_inner(plan)?;
        self.pause()?;
        Ok(r)
    }

    fn execute_inner(&mut self, plan: &Plan) -> Result<bool, SimError> {
        match *plan {
            Plan::OpenDrawer { handle, dx } => {
                let hook = [handle[0] + dx, handle[1] + 0.028, 0.352];
                self.grip = -1.0;
                chain(
                    &mut [
                        &mut |t| {
                            let psi = HOME_YAW + t.jit(0.2);
                            t.transit([hook[0], hook[1]], psi)
                        },
                        &mut |t| {
                            let z = 0.47 + t.jit(0.02);
                            t.go([hook[0], hook[1], z], false, 1.0)
                        },
                        &mut |t| t.go(hook, true, 0.5),
                        &mut |t| {
                            t.pause()?;
                            let pull = 0.19 + t.rng.random_range(0.0..0.02);
                            t.go([hook[0], hook[1] - pull, hook[2]], true, 0.45)
                        },
                        &mut |t| t.go([hook[0], hook[1] - 0.20, 0.47], true, 0.8),
                    ],
                    self,
                )
            }
            Plan::CloseDrawer { handle, q } => {
                let front = [handle[0], handle[1] - 0.026, 0.352];
                self.grip = -1.0;
                chain(
                    &mut [
                        &mut |t| {
                            let psi = HOME_YAW + t.jit(0.2);
                            t.transit([front[0], front[1]], psi)
                        },
                        &mut |t| {
                            let z = 0.47 + t.jit(0.02);
                            t.go([front[0], front[1], z], false, 1.0)
                        },
                        &mut |t| t.go(front, true, 0.5),
                        &mut |t| t.go([front[0], front[1] + q + 0.006, front[2]], true, 0.5),
                        &mut |t| t.go([front[0], front[1] + q - 0.02, 0.47], true, 0.8),
                    ],
                    self,
                )
            }
            Plan::Slide { handle, dx } => {
                let at = [handle[0], handle[1], 0.51];
                let front = [at[0], at[1] - 0.07, at[2]];
                self.grip = 1.0;
                chain(
                    &mut [
                        &mut |t| t.transit([front[0], front[1]], HOME_YAW),
                        &mut |t| t.go(front, false, 1.0),
                        &mut |t| t.go(at, true, 0.5),
                        &mut |t| t.grip(-1.0).map(|_| true),
                        &mut |t| t.go([at[0] + dx, at[1], at[2]], true, 0.45),
                        &mut |t| t.grip(1.0).map(|_| true),
                        &mut |t| t.go([at[0] + dx, front[1], at[2]], true, 0.7),
                    ],
                    self,
                )
            }
            Plan::Button { cap } => {
                let above = [cap[0], cap[1], 0.53];
                self.grip = -1.0;
                chain(
                    &mut [
                        &mut |t| {
                            let psi = HOME_YAW + t.jit(0.3);
                            t.transit([above[0], above[1]], psi)
                        },
                        &mut |t| {
                            let z = above[2] + t.jit(0.02);
                            t.go([above[0], above[1], z], false, 1.0)
                        },
                        &mut |t| t.go([cap[0], cap[1], 0.455], true, 0.4),
                        &mut |t| t.go(above, true, 0.7),
                    ],
                    self,
                )
            }
            Plan::Switch { knob, up } => {
                let d = [0.0, 0.5, 0.866_025];
                let s = if up { 0.085 } else { -0.085 };
                let at = [knob[0], knob[1], knob[2] - 0.0025];
                let end = [at[0], at[1] + s * d[1], at[2] + s * d[2]];
                let front = [at[0], at[1] - 0.10, at[2]];
                self.grip = 1.0;
                chain(
                    &mut [
                        &mut |t| t.transit_tilted([front[0], front[1]], HOME_YAW, SWITCH_TILT),
                        &mut |t| t.go(front, false, 1.0),
                        &mut |t| t.go(at, true, 0.5),
                        &mut |t| t.grip(-1.0).map(|_| true),
                        &mut |t| t.go(end, true, 0.4),
                        &mut |t| t.grip(1.0).map(|_| true),
                        &mut |t| t.go([end[0], end[1] - 0.10, end[2]], true, 0.7),
                    ],
                    self,
                )
            }
            Plan::Lift { pos, psi, from, .. } => {
                self.grip = 1.0;
                match from {
                    Loc::Shelf => chain(
                        &mut [
                            &mut |t| t.transit([pos[0], Y_CLEAR], psi),
                            &mut |t| t.go([pos[0], Y_CLEAR, pos[2] + 0.045], false, 1.0),
                            &mut |t| t.go([pos[0], pos[1], pos[2] + 0.045], true, 0.5),
                            &mut |t| t.go([pos[0], pos[1], pos[2] + 0.005], true, 0.4),
                            &mut |t| t.grip(-1.0).map(|_| true),
                            &mut |t| t.go([pos[0], pos[1], pos[2] + 0.05], true, 0.4),
                            &mut |t| t.go([pos[0], Y_CLEAR, pos[2] + 0.05], true, 0.5),
                        ],
                        self,
                    ),
                    _ => {
                        let up = if from == Loc::Drawer { 0.14 } else { 0.09 };
                        chain(
                            &mut [
                                &mut |t| t.transit([pos[0], pos[1]], psi),
                                &mut |t| {
                                    let z = pos[2] + 0.10 + t.jit(0.02);
                                    t.go([pos[0], pos[1], z], false, 1.0)
                                },
                                &mut |t| t.go([pos[0], pos[1], pos[2] + 0.005], true, 0.4),
                                &mut |t| t.grip(-1.0).map(|_| true),
                                &mut |t| t.go([pos[0], pos[1], pos[2] + up], true, 0.4),
                            ],
                            self,
                        )
                    }
                }
            }
            Plan::PlaceShelf { spot, psi } => {
                let z = 0.505;
                chain(
                    &mut [
                        &mut |t| t.transit([spot[0], Y_CLEAR], psi),
                        &mut |t| t.go([spot[0], Y_CLEAR, z], false, 1.0),
                        &mut |t| t.go([spot[0], spot[1], z], true, 0.5),
                        &mut |t| t.go([spot[0], spot[1], 0.47], true, 0.3),
                        &mut |t| t.grip(1.0).map(|_| true),
                        &mut |t| t.go([spot[0], spot[1], z], true, 0.4),
                        &mut |t| t.go([spot[0], Y_CLEAR, z], true, 0.6),
                    ],
                    self,
                )
            }
            Plan::PlaceDrawer { spot, psi } => chain(
                &mut [
                    &mut |t| t.transit(spot, psi),
                    &mut |t| t.go([spot[0], spot[1], 0.47], false, 1.0),
                    &mut |t| t.go([spot[0], spot[1], 0.345], true, 0.35),
                    &mut |t| t.grip(1.0).map(|_| true),
                    &mut |t| t.go([spot[0], spot[1], 0.47], true, 0.6),
                ],
                self,
            ),
            Plan::Stack { pos, psi, .. } => chain(
                &mut [
                    &mut |t| t.transit([pos[0], pos[1]], psi),
                    &mut |t| t.go([pos[0], pos[1], pos[2] + 0.09], false, 1.0),
                    // Down until the held block rests on the other (its centre 4 cm above the
                    // lower one's), then let go: a block dropped from above lands tilted and is
                    // flung off as the fingers open.
                    &mut |t| t.go([pos[0], pos[1], pos[2] + 0.042], true, 0.25),
                    &mut |t| t.grip(1.0).map(|_| true),
                    &mut |t| t.go([pos[0], pos[1], pos[2] + 0.12], true, 0.5),
                ],
                self,
            ),
            Plan::PutDown { spot, psi } => chain(
                &mut [
                    &mut |t| t.transit(spot, psi),
                    &mut |t| t.go([spot[0], spot[1], 0.52], false, 1.0),
                    &mut |t| t.go([spot[0], spot[1], 0.47], true, 0.3),
                    &mut |t| t.grip(1.0).map(|_| true),
                    &mut |t| t.go([spot[0], spot[1], 0.55], true, 0.6),
                ],
                self,
            ),
            Plan::Unstack { pos, psi, spot, .. } => {
                self.grip = 1.0;
                chain(
                    &mut [
                        &mut |t| t.transit([pos[0], pos[1]], psi),
                        &mut |t| t.go([pos[0], pos[1], pos[2] + 0.09], false, 1.0),
                        &mut |t| t.go([pos[0], pos[1], pos[2] + 0.005], true, 0.4),
                        &mut |t| t.grip(-1.0).map(|_| true),
                        &mut |t| t.go([pos[0], pos[1], pos[2] + 0.09], true, 0.4),
                        &mut |t| t.go([spot[0], spot[1], pos[2] + 0.09], true, 0.7),
                        &mut |t| t.go([spot[0], spot[1], 0.47], true, 0.3),
                        &mut |t| t.grip(1.0).map(|_| true),
                        &mut |t| t.go([spot[0], spot[1], 0.55], true, 0.6),
                    ],
                    self,
                )
            }
            Plan::Push { block, pos, dir, reach } => {
                let start = [pos[0] - dir * reach, pos[1], 0.47];
                self.grip = -1.0;
                chain(
                    &mut [
                        &mut |t| t.transit([start[0], start[1]], PUSH_YAW),
                        &mut |t| {
                            let z = 0.53 + t.jit(0.02);
                            t.go([start[0], start[1], z], false, 1.0)
                        },
                        &mut |t| t.go(start, true, 0.5),
                        &mut |t| t.go([start[0] + dir * PUSH_TRAVEL, start[1], start[2]], true, 0.35),
                        // The operator watches the block: one that slid sideways and fell short is
                        // followed, re-aimed at where it is now.
                        &mut |t| {
                            let now = t.env().info().block(block).pos;
                            let moved = (now[0] - pos[0]) * dir;
                            if moved >= PUSH_GOAL {
                                return Ok(true);
                            }
                            let (tcp, _) = t.env().tcp_pose_rot();
                            let more = (PUSH_GOAL + 0.01 - moved).min(PUSH_FOLLOW_MAX);
                            t.go([tcp[0] + dir * more, now[1], start[2]], true, 0.35)
                        },
                        &mut |t| {
                            let (tcp, _) = t.env().tcp_pose_rot();
                            t.go([tcp[0] - dir * 0.02, tcp[1], 0.54], true, 0.6)
                        },
                    ],
                    self,
                )
            }
            Plan::Rotate { pos, psi0, psi1, .. } => {
                self.grip = 1.0;
                chain(
                    &mut [
                        &mut |t| t.transit([pos[0], pos[1]], psi0),
                        &mut |t| t.go([pos[0], pos[1], pos[2] + 0.10], false, 1.0),
                        &mut |t| t.go([pos[0], pos[1], pos[2] + 0.005], true, 0.4),
                        &mut |t| t.grip(-1.0).map(|_| true),
                        &mut |t| t.go([pos[0], pos[1], pos[2] + 0.025], true, 0.4),
                        &mut |t| {
                            t.psi = psi1;
                            t.go([pos[0], pos[1], pos[2] + 0.025], true, 0.8)
                        },
                        &mut |t| t.go([pos[0], pos[1], pos[2] + 0.008], true, 0.3),
                        &mut |t| t.grip(1.0).map(|_| true),
                        &mut |t| t.go([pos[0], pos[1], pos[2] + 0.10], true, 0.6),
                    ],
                    self,
                )
            }
            Plan::PushIntoDrawer { pos, back, end_y, .. } => {
                let start = [pos[0], pos[1] + back, 0.47];
                self.grip = -1.0;
                chain(
                    &mut [
                        &mut |t| t.transit([start[0], start[1]], HOME_YAW),
                        &mut |t| t.go([start[0], start[1], 0.53], false, 1.0),
                        &mut |t| t.go(start, true, 0.5),
                        &mut |t| t.go([start[0], end_y, start[2]], true, 0.4),
                        &mut |t| t.go([start[0], end_y, 0.55], true, 0.6),
                    ],
                    self,
                )
            }
        }
    }
}

type Phase<'p, 'r, A> = &'p mut dyn FnMut(&mut Teleop<'r, A>) -> Result<bool, SimError>;

/// Runs phases in order, with occasional pauses between them; stops at the first that fails.
fn chain<'r, A: Actuator>(phases: &mut [Phase<'_, 'r, A>], t: &mut Teleop<'r, A>) -> Result<bool, SimError> {
    for (i, phase) in phases.iter_mut().enumerate() {
        if i > 0 {
            t.pause()?;
        }
        if !phase(t)? {
            return Ok(false);
        }
    }
    Ok(true)
}
