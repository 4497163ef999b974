//! The teleoperator's symbolic view of the scene (drawer open?, door left?, lights, where each block
//! is), read from the oracle's `SceneInfo`, and the geometry helpers the skills share.

use crate::sim::math;
use crate::sim::tasks::{PartSet, SceneInfo};
use crate::sim::{Block, Part, TableLink};

/// Where a block is, as the teleoperator sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Loc {
    Table,
    Shelf,
    Drawer,
    OnBlock(Block),
    Held,
    /// Tipped over, on the floor, wedged: not something the scripts handle.
    Lost,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Symbolic {
    pub drawer_open: bool,
    pub drawer_closed: bool,
    /// Door at its left end (q > 0.2): the right half of the shelf is open.
    pub slider_left: bool,
    /// Door at its right end (q < 0.08): the left half of the shelf is open.
    pub slider_right: bool,
    pub led: bool,
    pub bulb: bool,
    pub blocks: [Loc; 3],
}

/// Drawer joint above which the drawer counts as open for placing and pushing into it.
pub const DRAWER_OPEN_Q: f64 = 0.15;

impl Symbolic {
    pub fn from_info(info: &SceneInfo) -> Symbolic {
        let blocks = std::array::from_fn(|k| locate(info, Block::ALL[k]));
        Symbolic {
            drawer_open: info.drawer > DRAWER_OPEN_Q,
            drawer_closed: info.drawer < 0.02,
            slider_left: info.slide > 0.2,
            slider_right: info.slide < 0.08,
            led: info.led,
            bulb: info.bulb,
            blocks,
        }
    }

    pub fn loc(&self, b: Block) -> Loc {
        self.blocks[b.index()]
    }

    pub fn held(&self) -> Option<Block> {
        Block::ALL.into_iter().find(|&b| self.loc(b) == Loc::Held)
    }

    /// Whether some block rests on `b`.
    pub fn covered(&self, b: Block) -> bool {
        self.blocks.contains(&Loc::OnBlock(b))
    }
}

fn locate(info: &SceneInfo, b: Block) -> Loc {
    let bi = info.block(b);
    let c = bi.contacts;
    if info.robot_contacts.contains(Part::Block(b)) && c == PartSet::of(&[Part::Robot]) {
        return Loc::Held;
    }
    // Upright: the block's z axis points up.
    if bi.rot[2][2] < 0.95 {
        return Loc::Lost;
    }
    let on_blocks: Vec<Block> = Block::ALL.into_iter().filter(|&o| o != b && c.contains(Part::Block(o))).collect();
    if let Some(&under) = on_blocks.iter().find(|&&o| info.block(o).pos[2] < bi.pos[2] - 0.03) {
        return Loc::OnBlock(under);
    }
    if c.contains(Part::Table(TableLink::Drawer)) {
        return Loc::Drawer;
    }
    if c.contains(Part::Table(TableLink::Plank)) {
        return Loc::Shelf;
    }
    if c.contains(Part::Table(TableLink::Base)) && bi.pos[1] < 0.0 && (bi.pos[2] - 0.46).abs() < 0.01 {
        return Loc::Table;
    }
    Loc::Lost
}

/// Yaw of a block (rotation about world z).
pub fn block_yaw(info: &SceneInfo, b: Block) -> f64 {
    let r = &info.block(b).rot;
    r[1][0].atan2(r[0][0])
}

/// Gripper yaw in CALVIN Euler at the home pose (fingers open along world x).
pub const HOME_YAW: f64 = 1.5001;

/// The gripper yaw ψ that closes the fingers across a block's short side, chosen among the block's
/// symmetric options to be closest to `prefer`. With the gripper pointing down (roll π, pitch 0) the
/// finger axis points at angle ψ − π/2; it must be parallel to the block's local y axis (yaw + π/2),
/// so ψ ≡ yaw (mod π). A cube may also be taken across its other side (mod π/2).
pub fn grasp_yaw(block_yaw: f64, cube: bool, prefer: f64) -> f64 {
    let period = if cube { std::f64::consts::FRAC_PI_2 } else { std::f64::consts::PI };
    let k = ((prefer - block_yaw) / period).round();
    block_yaw + k * period
}

/// Half extents (x, y) in the world of a block's footprint at `yaw`.
pub fn footprint_half(half: [f64; 3], yaw: f64) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [half[0] * c.abs() + half[1] * s.abs(), half[0] * s.abs() + half[1] * c.abs()]
}

/// Half extents (x, y) in the world of the hand's footprint (0.16 m along the finger axis, 0.05 m
/// across) at gripper yaw ψ.
pub fn hand_half(psi: f64) -> [f64; 2] {
    footprint_half([0.025, 0.08, 0.0], psi)
}

/// Horizontal distance between two points.
pub fn dist_xy(a: [f64; 3], b: [f64; 3]) -> f64 {
    math::norm([a[0] - b[0], a[1] - b[1], 0.0])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grasp_yaw_is_congruent_and_close() {
        for yaw in [-3.0, -1.0, 0.0, 0.7, 2.5] {
            let psi = grasp_yaw(yaw, false, HOME_YAW);
            assert!((psi - HOME_YAW).abs() <= std::f64::consts::FRAC_PI_2 + 1e-9);
            assert!((math::wrap_to_pi(2.0 * (psi - yaw))).abs() < 1e-9);
            let psi = grasp_yaw(yaw, true, HOME_YAW);
            assert!((psi - HOME_YAW).abs() <= std::f64::consts::FRAC_PI_4 + 1e-9);
        }
    }
}
