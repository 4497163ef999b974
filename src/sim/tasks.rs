//! The task oracle: CALVIN's 34 tasks as predicates `f(start_info, end_info)` over two scene
//! snapshots (`SceneInfo`), with the reference's rules and thresholds (calvin-reference §4; world
//! units, not scaled).
//!
//! (Design notes: docs/design.md, "Module notes", `sim/tasks.rs`.)

use super::math::{self, Mat3, Vec3};
use super::scene::{Block, Part, TableLink};

/// Contacts closer than this (m) count as touching.
pub const CONTACT_TOLERANCE: f64 = 0.001;

/// A set of `Part`s as a bit mask.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct PartSet(pub u16);

impl PartSet {
    pub const EMPTY: PartSet = PartSet(0);

    pub fn bit(p: Part) -> u16 {
        let i = match p {
            Part::Plane => 0,
            Part::Robot => 1,
            Part::Table(l) => 2 + l as u16,
            Part::Block(b) => 10 + b as u16,
        };
        1 << i
    }

    pub fn of(parts: &[Part]) -> PartSet {
        PartSet(parts.iter().fold(0, |acc, &p| acc | PartSet::bit(p)))
    }

    pub fn insert(&mut self, p: Part) {
        self.0 |= PartSet::bit(p);
    }

    pub fn contains(self, p: Part) -> bool {
        self.0 & PartSet::bit(p) != 0
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    pub fn len(self) -> u32 {
        self.0.count_ones()
    }

    pub fn without(self, p: Part) -> PartSet {
        PartSet(self.0 & !PartSet::bit(p))
    }

    pub fn is_subset(self, other: PartSet) -> bool {
        self.0 & !other.0 == 0
    }

    const BLOCKS: u16 = 0b111 << 10;

    /// Whether any block is in the set.
    pub fn has_block(self) -> bool {
        self.0 & Self::BLOCKS != 0
    }

    /// Whether every member is a block.
    pub fn only_blocks(self) -> bool {
        self.0 & !Self::BLOCKS == 0
    }

    /// The single member, if the set has exactly one.
    pub fn single(self) -> Option<Part> {
        if self.len() != 1 {
            return None;
        }
        let i = self.0.trailing_zeros() as u16;
        Some(match i {
            0 => Part::Plane,
            1 => Part::Robot,
            2..=9 => Part::Table(TABLE_LINKS[(i - 2) as usize]),
            _ => Part::Block(Block::ALL[(i - 10) as usize]),
        })
    }
}

const TABLE_LINKS: [TableLink; 8] = [
    TableLink::Base,
    TableLink::Button,
    TableLink::Switch,
    TableLink::Slide,
    TableLink::Drawer,
    TableLink::Led,
    TableLink::Light,
    TableLink::Plank,
];

/// What the oracle knows about one block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockInfo {
    pub pos: Vec3,
    pub rot: Mat3,
    pub lin_vel: Vec3,
    pub ang_vel: Vec3,
    pub contacts: PartSet,
}

/// CALVIN's "info dict" for one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneInfo {
    pub blocks: [BlockInfo; 3],
    /// What the robot touches.
    pub robot_contacts: PartSet,
    /// Sliding door joint (m); increasing = left.
    pub slide: f64,
    /// Drawer joint (m); increasing = open.
    pub drawer: f64,
    pub led: bool,
    pub bulb: bool,
}

impl SceneInfo {
    pub fn block(&self, b: Block) -> &BlockInfo {
        &self.blocks[b.index()]
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Door {
    Slide,
    Drawer,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Light {
    Led,
    Bulb,
}

/// A task's predicate and parameters (calvin-reference §4 "Base predicates").
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Predicate {
    /// z rotation target in degrees: +60 = left, −60 = right.
    Rotate(Block, f64),
    /// Δx threshold: +0.1 = right, −0.1 = left.
    Push(Block, f64),
    /// Joint displacement threshold (positive: must exceed, negative: must fall below).
    MoveDoor(Door, f64),
    /// Δz threshold and the table link the block starts on.
    Lift(Block, f64, TableLink),
    Place(TableLink),
    Stack,
    Unstack,
    Toggle(Light, bool, bool),
    PushIntoDrawer,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Task {
    pub id: usize,
    pub name: &'static str,
    pub predicate: Predicate,
}

use Block::{Blue, Pink, Red};
use Predicate::*;

macro_rules! tasks {
    ($($name:literal => $pred:expr),* $(,)?) => {{
        let list = [$($pred),*];
        let names = [$($name),*];
        let mut out = [Task { id: 0, name: "", predicate: Stack }; 34];
        let mut i = 0;
        while i < 34 {
            out[i] = Task { id: i, name: names[i], predicate: list[i] };
            i += 1;
        }
        out
    }};
}

/// The 34 tasks in CALVIN's yaml order (task id = index).
pub const TASKS: [Task; 34] = tasks! {
    "rotate_red_block_right" => Rotate(Red, -60.0),
    "rotate_red_block_left" => Rotate(Red, 60.0),
    "rotate_blue_block_right" => Rotate(Blue, -60.0),
    "rotate_blue_block_left" => Rotate(Blue, 60.0),
    "rotate_pink_block_right" => Rotate(Pink, -60.0),
    "rotate_pink_block_left" => Rotate(Pink, 60.0),
    "push_red_block_right" => Push(Red, 0.1),
    "push_red_block_left" => Push(Red, -0.1),
    "push_blue_block_right" => Push(Blue, 0.1),
    "push_blue_block_left" => Push(Blue, -0.1),
    "push_pink_block_right" => Push(Pink, 0.1),
    "push_pink_block_left" => Push(Pink, -0.1),
    "move_slider_left" => MoveDoor(Door::Slide, 0.15),
    "move_slider_right" => MoveDoor(Door::Slide, -0.15),
    "open_drawer" => MoveDoor(Door::Drawer, 0.12),
    "close_drawer" => MoveDoor(Door::Drawer, -0.12),
    "lift_red_block_table" => Lift(Red, 0.05, TableLink::Base),
    "lift_red_block_slider" => Lift(Red, 0.03, TableLink::Plank),
    "lift_red_block_drawer" => Lift(Red, 0.05, TableLink::Drawer),
    "lift_blue_block_table" => Lift(Blue, 0.05, TableLink::Base),
    "lift_blue_block_slider" => Lift(Blue, 0.03, TableLink::Plank),
    "lift_blue_block_drawer" => Lift(Blue, 0.05, TableLink::Drawer),
    "lift_pink_block_table" => Lift(Pink, 0.05, TableLink::Base),
    "lift_pink_block_slider" => Lift(Pink, 0.03, TableLink::Plank),
    "lift_pink_block_drawer" => Lift(Pink, 0.05, TableLink::Drawer),
    "place_in_slider" => Place(TableLink::Plank),
    "place_in_drawer" => Place(TableLink::Drawer),
    "stack_block" => Stack,
    "unstack_block" => Unstack,
    "turn_on_lightbulb" => Toggle(Light::Bulb, false, true),
    "turn_off_lightbulb" => Toggle(Light::Bulb, true, false),
    "turn_on_led" => Toggle(Light::Led, false, true),
    "turn_off_led" => Toggle(Light::Led, true, false),
    "push_into_drawer" => PushIntoDrawer,
};

/// A set of task ids as a bit mask (34 tasks fit in a u64).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TaskSet(pub u64);

impl TaskSet {
    pub const ALL: TaskSet = TaskSet((1u64 << 34) - 1);

    pub fn insert(&mut self, id: usize) {
        self.0 |= 1 << id;
    }

    pub fn contains(self, id: usize) -> bool {
        self.0 & (1 << id) != 0
    }

    pub fn len(self) -> u32 {
        self.0.count_ones()
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    pub fn ids(self) -> impl Iterator<Item = usize> {
        (0..34).filter(move |&i| self.contains(i))
    }

    pub fn names(self) -> Vec<&'static str> {
        self.ids().map(|i| TASKS[i].name).collect()
    }

    pub fn from_ids(ids: &[usize]) -> TaskSet {
        let mut s = TaskSet::default();
        for &i in ids {
            s.insert(i);
        }
        s
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
#[error("unknown task `{name}`; the 34 tasks are: {}", TASKS.iter().map(|t| t.name).collect::<Vec<_>>().join(", "))]
pub struct UnknownTask {
    pub name: String,
}

/// Task id by name.
pub fn task_id(name: &str) -> Result<usize, UnknownTask> {
    TASKS.iter().position(|t| t.name == name).ok_or_else(|| UnknownTask { name: name.to_string() })
}

/// Parses a set of task names.
pub fn task_set(names: &[&str]) -> Result<TaskSet, UnknownTask> {
    let mut s = TaskSet::default();
    for n in names {
        s.insert(task_id(n)?);
    }
    Ok(s)
}

/// `get_task_info(start, end)`: every task that holds between the two snapshots.
pub fn completed_tasks(start: &SceneInfo, end: &SceneInfo) -> TaskSet {
    completed_tasks_in(start, end, TaskSet::ALL)
}

/// `get_task_info_for_set(start, end, set)`: the tasks of `set` that hold.
pub fn completed_tasks_in(start: &SceneInfo, end: &SceneInfo, set: TaskSet) -> TaskSet {
    let mut out = TaskSet::default();
    for id in set.ids() {
        if holds(&TASKS[id].predicate, start, end) {
            out.insert(id);
        }
    }
    out
}

/// Whether one predicate holds between `s` and `e`.
pub fn holds(p: &Predicate, s: &SceneInfo, e: &SceneInfo) -> bool {
    match *p {
        Rotate(b, zdeg) => rotated(s.block(b), e.block(b), zdeg),
        Push(b, dx) => pushed(s.block(b), e.block(b), dx),
        MoveDoor(door, th) => {
            let (q0, q1) = match door {
                Door::Slide => (s.slide, e.slide),
                Door::Drawer => (s.drawer, e.drawer),
            };
            if th > 0.0 { q1 - q0 > th } else { q1 - q0 < th }
        }
        Lift(b, dz, link) => lifted(s.block(b), e.block(b), dz, link),
        Place(link) => placed(s, e, link),
        Stack => Block::ALL.iter().any(|&b| stacked(s.block(b), e.block(b))),
        Unstack => Block::ALL.iter().any(|&b| unstacked(s.block(b), e.block(b))),
        Toggle(light, from, to) => {
            let (a, z) = match light {
                Light::Led => (s.led, e.led),
                Light::Bulb => (s.bulb, e.bulb),
            };
            a == from && z == to
        }
        PushIntoDrawer => Block::ALL.iter().any(|&b| {
            s.block(b).contacts == PartSet::of(&[Part::Table(TableLink::Base)])
                && e.block(b).contacts.contains(Part::Table(TableLink::Drawer))
        }),
    }
}

fn rotated(s: &BlockInfo, e: &BlockInfo, zdeg: f64) -> bool {
    if math::norm(math::sub(e.pos, s.pos)) > 0.1 {
        return false;
    }
    if e.contacts.without(Part::Robot).is_empty() {
        return false;
    }
    let r = math::mat_mul(&e.rot, &math::transpose(&s.rot));
    let eul = math::mat_to_euler(&r).map(f64::to_degrees);
    if eul[0].abs() >= 30.0 || eul[1].abs() >= 30.0 {
        return false;
    }
    if zdeg > 0.0 { eul[2] > zdeg && eul[2] < 180.0 } else { eul[2] < zdeg && eul[2] > -180.0 }
}

fn pushed(s: &BlockInfo, e: &BlockInfo, dx: f64) -> bool {
    let cs = s.contacts.without(Part::Robot);
    let ce = e.contacts.without(Part::Robot);
    if cs.is_empty() || ce.is_empty() || !cs.is_subset(ce) {
        return false;
    }
    let d = e.pos[0] - s.pos[0];
    if dx > 0.0 { d > dx } else { d < dx }
}

fn lifted(s: &BlockInfo, e: &BlockInfo, dz: f64, link: TableLink) -> bool {
    e.pos[2] - s.pos[2] > dz && e.contacts == PartSet::of(&[Part::Robot]) && s.contacts.contains(Part::Table(link))
}

fn placed(s: &SceneInfo, e: &SceneInfo, link: TableLink) -> bool {
    let Some(Part::Block(b)) = s.robot_contacts.single() else {
        return false;
    };
    s.block(b).contacts == PartSet::of(&[Part::Robot])
        && !e.robot_contacts.contains(Part::Block(b))
        && e.block(b).contacts.contains(Part::Table(link))
}

fn slow(v: &Vec3, w: &Vec3) -> bool {
    v.iter().chain(w.iter()).all(|x| x.abs() < 1.0)
}

fn stacked(s: &BlockInfo, e: &BlockInfo) -> bool {
    !s.contacts.has_block() && e.contacts.has_block() && e.contacts.only_blocks() && slow(&e.lin_vel, &e.ang_vel)
}

fn unstacked(s: &BlockInfo, e: &BlockInfo) -> bool {
    s.contacts.has_block() && s.contacts.only_blocks() && slow(&s.lin_vel, &s.ang_vel) && !e.contacts.has_block()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_ids() {
        assert_eq!(TASKS.len(), 34);
        for (i, t) in TASKS.iter().enumerate() {
            assert_eq!(t.id, i);
            assert_eq!(task_id(t.name), Ok(i));
        }
        assert_eq!(task_id("open_drawer"), Ok(14));
        assert_eq!(task_id("push_into_drawer"), Ok(33));
        let err = task_id("open_the_drawer").unwrap_err().to_string();
        assert!(err.contains("open_the_drawer") && err.contains("open_drawer"));
    }

    #[test]
    fn part_set_ops() {
        let s = PartSet::of(&[Part::Robot, Part::Block(Block::Pink)]);
        assert!(s.contains(Part::Robot) && s.has_block() && !s.only_blocks());
        assert_eq!(s.without(Part::Robot).single(), Some(Part::Block(Block::Pink)));
        assert_eq!(PartSet::of(&[Part::Table(TableLink::Plank)]).single(), Some(Part::Table(TableLink::Plank)));
        assert!(PartSet::of(&[Part::Plane]).is_subset(PartSet::of(&[Part::Plane, Part::Robot])));
    }
}
