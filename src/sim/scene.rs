//! The CALVIN-scene-D-like MJCF model and the named handles into it, resolved once at load so
//! the hot loop never looks names up.

use super::math::Vec3;
use mujoco_rs::prelude::*;
use std::sync::Arc;

/// The scene description (assets/calvin_scene_d.xml), embedded in the binary.
pub const SCENE_XML: &str = include_str!("../../assets/calvin_scene_d.xml");

/// The 7 arm joints, in kinematic order.
pub const ARM_JOINTS: [&str; 7] =
    ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4", "panda_joint5", "panda_joint6", "panda_joint7"];

/// The arm bodies whose joints are `ARM_JOINTS`, in the same order.
pub const ARM_BODIES: [&str; 7] =
    ["panda_link1", "panda_link2", "panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7"];

/// CALVIN's home posture of the Panda (radians).
pub const HOME_JOINTS: [f64; 7] =
    [-1.21779206, 1.03987646, 2.11978261, -2.34205014, -0.87015947, 1.64119353, 0.55344866];

/// Finger opening per finger when the gripper is open (m); the width is twice this.
pub const FINGER_OPEN: f64 = 0.04;

/// The three movable blocks, in the scene-D order used by `scene_obs` (red, blue, pink).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Block {
    Red,
    Blue,
    Pink,
}

impl Block {
    pub const ALL: [Block; 3] = [Block::Red, Block::Blue, Block::Pink];

    pub fn name(self) -> &'static str {
        match self {
            Block::Red => "red",
            Block::Blue => "blue",
            Block::Pink => "pink",
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }
}

/// The links of CALVIN's table multibody, as the task oracle names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TableLink {
    Base,
    Button,
    Switch,
    Slide,
    Drawer,
    Led,
    Light,
    Plank,
}

/// What a MuJoCo body is, for grouping contacts the way CALVIN's oracle does: (body, link).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Part {
    Plane,
    Robot,
    Table(TableLink),
    Block(Block),
}

/// A block's handles and size.
#[derive(Debug, Clone)]
pub struct BlockIds {
    pub body: usize,
    pub geom: usize,
    pub qpos_adr: usize,
    pub dof_adr: usize,
    /// Half extents (m).
    pub half_size: Vec3,
}

/// Every handle the environment needs, resolved once.
#[derive(Debug, Clone)]
pub struct SceneIds {
    pub arm_qpos: [usize; 7],
    pub arm_dof: [usize; 7],
    pub arm_bodies: [usize; 7],
    pub finger_qpos: [usize; 2],
    pub finger_dof: [usize; 2],
    pub arm_act: [usize; 7],
    pub gripper_act: usize,
    pub hand_body: usize,
    pub base_body: usize,
    pub tcp_site: usize,
    pub slide_qpos: usize,
    pub drawer_qpos: usize,
    pub button_qpos: usize,
    pub switch_qpos: usize,
    pub blocks: [BlockIds; 3],
    pub led_geom: usize,
    pub bulb_geom: usize,
    /// Handles the scripted teleoperator aims at.
    pub drawer_handle_geom: usize,
    pub slide_handle_geom: usize,
    pub switch_geom: usize,
    pub button_geom: usize,
    pub static_cam: usize,
    pub gripper_cam: usize,
    /// `Part` of every body, indexed by body id.
    pub body_part: Vec<Part>,
    /// Arm joint limits (lower, upper), rad.
    pub arm_limits: [(f64, f64); 7],
}

/// A loaded scene: the shared model (`Send + Sync`) and its handles.
pub struct Scene {
    pub model: Arc<MjModel>,
    pub ids: SceneIds,
}

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("MuJoCo could not compile the scene: {0}")]
    Compile(String),
    #[error("the scene has no {kind} named `{name}`")]
    Missing { kind: &'static str, name: String },
}

impl Scene {
    /// Compiles the embedded scene with an offscreen buffer large enough for `max_image_size`.
    pub fn load(max_image_size: u32) -> Result<Arc<Scene>, SceneError> {
        let size = max_image_size.max(16);
        let xml = SCENE_XML.replacen(
            r#"<global offwidth="200" offheight="200"/>"#,
            &format!(r#"<global offwidth="{size}" offheight="{size}"/>"#),
            1,
        );
        let model = MjModel::from_xml_string(&xml).map_err(|e| SceneError::Compile(e.to_string()))?;
        let ids = SceneIds::resolve(&model)?;
        Ok(Arc::new(Scene { model: Arc::new(model), ids }))
    }

    pub fn timestep(&self) -> f64 {
        self.model.ffi().opt.timestep
    }
}

fn id(model: &MjModel, kind: MjtObjBase, kind_name: &'static str, name: &str) -> Result<usize, SceneError> {
    model.name_to_id(kind, name).ok_or_else(|| SceneError::Missing { kind: kind_name, name: name.to_string() })
}

impl SceneIds {
    fn resolve(m: &MjModel) -> Result<SceneIds, SceneError> {
        let joint = |n: &str| id(m, MjtObjBase::mjOBJ_JOINT, "joint", n);
        let body = |n: &str| id(m, MjtObjBase::mjOBJ_BODY, "body", n);
        let geom = |n: &str| id(m, MjtObjBase::mjOBJ_GEOM, "geom", n);
        let act = |n: &str| id(m, MjtObjBase::mjOBJ_ACTUATOR, "actuator", n);
        let cam = |n: &str| id(m, MjtObjBase::mjOBJ_CAMERA, "camera", n);
        let qadr = |j: usize| m.jnt_qposadr()[j] as usize;
        let dadr = |j: usize| m.jnt_dofadr()[j] as usize;

        let mut arm_qpos = [0; 7];
        let mut arm_dof = [0; 7];
        let mut arm_bodies = [0; 7];
        let mut arm_act = [0; 7];
        let mut arm_limits = [(0.0, 0.0); 7];
        for k in 0..7 {
            let j = joint(ARM_JOINTS[k])?;
            arm_qpos[k] = qadr(j);
            arm_dof[k] = dadr(j);
            arm_bodies[k] = body(ARM_BODIES[k])?;
            arm_act[k] = act(&format!("act_joint{}", k + 1))?;
            let r = m.jnt_range()[j];
            arm_limits[k] = (r[0], r[1]);
        }
        let f1 = joint("panda_finger_joint1")?;
        let f2 = joint("panda_finger_joint2")?;

        let mut blocks = Vec::with_capacity(3);
        for b in Block::ALL {
            let name = format!("block_{}", b.name());
            let g = geom(&name)?;
            let j = joint(&format!("{}_joint", b.name()))?;
            let s = m.geom_size()[g];
            blocks.push(BlockIds { body: body(&name)?, geom: g, qpos_adr: qadr(j), dof_adr: dadr(j), half_size: s });
        }
        let blocks: [BlockIds; 3] = blocks.try_into().expect("three blocks");

        // Group bodies the way CALVIN's oracle sees them.
        let table_links = [
            ("table", TableLink::Base),
            ("button_link", TableLink::Button),
            ("switch_link", TableLink::Switch),
            ("slide_link", TableLink::Slide),
            ("drawer_link", TableLink::Drawer),
            ("led_link", TableLink::Led),
            ("light_link", TableLink::Light),
            ("plank_link", TableLink::Plank),
        ];
        let robot_root = body("panda_link0")?;
        let nbody = m.ffi().nbody as usize;
        let parents = m.body_parentid();
        let mut body_part = vec![Part::Plane; nbody];
        for (b, part) in body_part.iter_mut().enumerate() {
            // Walk up to find whether the body belongs to the robot's subtree.
            let mut cur = b;
            let mut in_robot = false;
            while cur != 0 {
                if cur == robot_root {
                    in_robot = true;
                    break;
                }
                cur = parents[cur] as usize;
            }
            if in_robot {
                *part = Part::Robot;
            }
        }
        for (name, link) in table_links {
            body_part[body(name)?] = Part::Table(link);
        }
        for (k, b) in Block::ALL.iter().enumerate() {
            body_part[blocks[k].body] = Part::Block(*b);
        }

        Ok(SceneIds {
            arm_qpos,
            arm_dof,
            arm_bodies,
            finger_qpos: [qadr(f1), qadr(f2)],
            finger_dof: [dadr(f1), dadr(f2)],
            arm_act,
            gripper_act: act("act_gripper")?,
            hand_body: body("panda_hand")?,
            base_body: robot_root,
            tcp_site: id(m, MjtObjBase::mjOBJ_SITE, "site", "tcp")?,
            slide_qpos: qadr(joint("base__slide")?),
            drawer_qpos: qadr(joint("base__drawer")?),
            button_qpos: qadr(joint("base__button")?),
            switch_qpos: qadr(joint("base__switch")?),
            blocks,
            led_geom: geom("led")?,
            bulb_geom: geom("bulb")?,
            drawer_handle_geom: geom("drawer_handle")?,
            slide_handle_geom: geom("slide_handle")?,
            switch_geom: geom("switch")?,
            button_geom: geom("button")?,
            static_cam: cam("static")?,
            gripper_cam: cam("gripper")?,
            body_part,
            arm_limits,
        })
    }
}
