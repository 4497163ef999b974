//! Task oracle: for every one of the 34 tasks a constructed positive and a near-miss negative,
//! plus contact grouping in the real simulator.

use dtamp::config::Config;
use dtamp::sim::math::{self, IDENTITY};
use dtamp::sim::tasks::{BlockInfo, PartSet, SceneInfo, TASKS, TaskSet, completed_tasks, completed_tasks_in, task_id};
use dtamp::sim::{Block, Env, Part, Scene, TableLink};

const BASE: Part = Part::Table(TableLink::Base);
const PLANK: Part = Part::Table(TableLink::Plank);
const DRAWER: Part = Part::Table(TableLink::Drawer);

fn block(x: f64, y: f64, on: &[Part]) -> BlockInfo {
    BlockInfo { pos: [x, y, 0.46], rot: IDENTITY, lin_vel: [0.0; 3], ang_vel: [0.0; 3], contacts: PartSet::of(on) }
}

/// Three blocks resting on the table, robot touching nothing, everything closed and off.
fn base() -> SceneInfo {
    SceneInfo {
        blocks: [block(0.05, -0.12, &[BASE]), block(0.20, -0.12, &[BASE]), block(0.10, -0.05, &[BASE])],
        robot_contacts: PartSet::EMPTY,
        slide: 0.0,
        drawer: 0.0,
        led: false,
        bulb: false,
    }
}

/// Asserts that exactly `name` holds for `pos` and that it does not hold for `neg`.
fn check(name: &str, s: &SceneInfo, pos: &SceneInfo, neg: &SceneInfo) {
    let id = task_id(name).unwrap();
    let got = completed_tasks(s, pos);
    assert!(got.contains(id), "{name}: positive not recognised; got {:?}", got.names());
    assert!(!completed_tasks(s, neg).contains(id), "{name}: near-miss negative accepted");
}

fn red() -> usize {
    Block::Red.index()
}

#[test]
fn doors() {
    let s = base();
    let mut p = base();
    let mut n = base();
    p.drawer = 0.13;
    n.drawer = 0.11;
    check("open_drawer", &s, &p, &n);
    let (mut s2, mut p2, mut n2) = (base(), base(), base());
    s2.drawer = 0.2;
    p2.drawer = 0.07;
    n2.drawer = 0.09;
    check("close_drawer", &s2, &p2, &n2);
    p.slide = 0.16;
    n.slide = 0.14;
    check("move_slider_left", &s, &p, &n);
    s2.slide = 0.28;
    p2.slide = 0.12;
    n2.slide = 0.14;
    check("move_slider_right", &s2, &p2, &n2);
}

#[test]
fn lights() {
    let s = base();
    let mut p = base();
    p.led = true;
    let n = base();
    check("turn_on_led", &s, &p, &n);
    check("turn_off_led", &p, &s, &p);
    let mut p = base();
    p.bulb = true;
    check("turn_on_lightbulb", &s, &p, &n);
    check("turn_off_lightbulb", &p, &s, &p);
    // Turning on from an already-on state is not "turn on".
    assert!(!completed_tasks(&p, &p).contains(task_id("turn_on_lightbulb").unwrap()));
}

#[test]
fn rotations() {
    for (b, bname) in Block::ALL.iter().map(|b| (b.index(), b.name())) {
        for (dir, deg) in [("left", 70.0f64), ("right", -70.0)] {
            let s = base();
            let mut p = base();
            p.blocks[b].rot = math::euler_to_mat([0.0, 0.0, deg.to_radians()]);
            p.blocks[b].pos[0] += 0.03;
            let mut n = p;
            n.blocks[b].rot = math::euler_to_mat([0.0, 0.0, (deg.signum() * 55.0).to_radians()]);
            check(&format!("rotate_{bname}_block_{dir}"), &s, &p, &n);
            // Held in the air by the robot only: not a rotation.
            let mut held = p;
            held.blocks[b].contacts = PartSet::of(&[Part::Robot]);
            assert!(!completed_tasks(&s, &held).contains(task_id(&format!("rotate_{bname}_block_{dir}")).unwrap()));
            // Tilted more than 30° about x: not a rotation.
            let mut tilted = p;
            tilted.blocks[b].rot = math::euler_to_mat([0.6, 0.0, deg.to_radians()]);
            assert!(!completed_tasks(&s, &tilted).contains(task_id(&format!("rotate_{bname}_block_{dir}")).unwrap()));
        }
    }
}

#[test]
fn pushes() {
    for (b, bname) in Block::ALL.iter().map(|b| (b.index(), b.name())) {
        for (dir, dx) in [("right", 1.0f64), ("left", -1.0)] {
            let s = base();
            let mut p = base();
            p.blocks[b].pos[0] += 0.11 * dx;
            p.blocks[b].contacts = PartSet::of(&[BASE, Part::Robot]);
            let mut n = p;
            n.blocks[b].pos[0] = s.blocks[b].pos[0] + 0.09 * dx;
            check(&format!("push_{bname}_block_{dir}"), &s, &p, &n);
            // Lifted off the table (no non-robot contact at the end): not a push.
            let mut lifted = p;
            lifted.blocks[b].contacts = PartSet::of(&[Part::Robot]);
            assert!(!completed_tasks(&s, &lifted).contains(task_id(&format!("push_{bname}_block_{dir}")).unwrap()));
        }
    }
}

#[test]
fn lifts() {
    for (b, bname) in Block::ALL.iter().map(|b| (b.index(), b.name())) {
        for (surface, link, dz) in [("table", BASE, 0.05), ("slider", PLANK, 0.03), ("drawer", DRAWER, 0.05)] {
            let mut s = base();
            s.blocks[b].contacts = PartSet::of(&[link]);
            let mut p = s;
            p.blocks[b].pos[2] += dz + 0.01;
            p.blocks[b].contacts = PartSet::of(&[Part::Robot]);
            p.robot_contacts = PartSet::of(&[Part::Block(Block::ALL[b])]);
            let mut n = p;
            n.blocks[b].pos[2] = s.blocks[b].pos[2] + dz - 0.01;
            let name = format!("lift_{bname}_block_{surface}");
            check(&name, &s, &p, &n);
            // Still touching the surface: not lifted.
            let mut touching = p;
            touching.blocks[b].contacts = PartSet::of(&[Part::Robot, link]);
            assert!(!completed_tasks(&s, &touching).contains(task_id(&name).unwrap()));
        }
    }
}

#[test]
fn places() {
    for (name, link) in [("place_in_slider", PLANK), ("place_in_drawer", DRAWER)] {
        let mut s = base();
        s.robot_contacts = PartSet::of(&[Part::Block(Block::Red)]);
        s.blocks[red()].contacts = PartSet::of(&[Part::Robot]);
        s.blocks[red()].pos[2] = 0.55;
        let mut p = base();
        p.blocks[red()].contacts = PartSet::of(&[link]);
        let mut n = p;
        n.robot_contacts = PartSet::of(&[Part::Block(Block::Red)]); // not released yet
        check(name, &s, &p, &n);
        // Placed on the wrong surface.
        let mut wrong = p;
        wrong.blocks[red()].contacts = PartSet::of(&[BASE]);
        assert!(!completed_tasks(&s, &wrong).contains(task_id(name).unwrap()));
    }
}

#[test]
fn stack_and_unstack() {
    let s = base();
    let mut p = base();
    p.blocks[red()].contacts = PartSet::of(&[Part::Block(Block::Blue)]);
    p.blocks[Block::Blue.index()].contacts = PartSet::of(&[BASE, Part::Block(Block::Red)]);
    let mut n = p;
    n.blocks[red()].lin_vel = [0.0, 0.0, -1.2]; // still falling
    check("stack_block", &s, &p, &n);
    // Stacked while the robot still holds it: not a stack.
    let mut held = p;
    held.blocks[red()].contacts = PartSet::of(&[Part::Block(Block::Blue), Part::Robot]);
    assert!(!completed_tasks(&s, &held).contains(task_id("stack_block").unwrap()));
    let mut n2 = s;
    n2.blocks[red()].contacts = PartSet::of(&[Part::Robot, Part::Block(Block::Blue)]);
    check("unstack_block", &p, &s, &n2);
}

#[test]
fn push_into_drawer() {
    let s = base();
    let mut p = base();
    p.drawer = 0.2;
    p.blocks[red()].contacts = PartSet::of(&[DRAWER]);
    let mut n = p;
    n.blocks[red()].contacts = PartSet::of(&[Part::Robot]);
    check("push_into_drawer", &s, &p, &n);
    // Starting in the robot's hand is not a push into the drawer.
    let mut s2 = base();
    s2.blocks[red()].contacts = PartSet::of(&[Part::Robot]);
    assert!(!completed_tasks(&s2, &p).contains(task_id("push_into_drawer").unwrap()));
}

#[test]
fn every_task_has_a_test_and_sets_filter() {
    let s = base();
    let mut e = base();
    e.drawer = 0.2;
    e.led = true;
    let all = completed_tasks(&s, &e);
    assert_eq!(all.names(), vec!["open_drawer", "turn_on_led"]);
    let only = completed_tasks_in(&s, &e, TaskSet::from_ids(&[task_id("turn_on_led").unwrap()]));
    assert_eq!(only.names(), vec!["turn_on_led"]);
    assert_eq!(TASKS.len(), 34);
}

#[test]
fn real_contacts_are_grouped_by_body_and_link() {
    let cfg = Config::default_cpu();
    let scene = Scene::load(200).unwrap();
    let mut env = Env::new(scene, &cfg.sim);
    let mut seen_plank = false;
    for seed in 0..8 {
        env.reset(seed);
        let info = env.info();
        for b in Block::ALL {
            let bi = info.block(b);
            let on_shelf = bi.pos[1] > 0.02;
            let want = if on_shelf { PLANK } else { BASE };
            seen_plank |= on_shelf;
            assert_eq!(bi.contacts, PartSet::of(&[want]), "seed {seed} {b:?} at {:?}", bi.pos);
        }
        assert!(info.robot_contacts.is_empty());
        // Nothing happens between a state and itself.
        assert!(completed_tasks(&info, &info).is_empty(), "{:?}", completed_tasks(&info, &info).names());
    }
    assert!(seen_plank);
}
