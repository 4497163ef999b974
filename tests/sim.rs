//! Foundation tests: real MuJoCo physics and real OSMesa pixels.

use dtamp::config::Config;
use dtamp::play::motion::{Waypoint, hold, move_to};
use dtamp::sim::env::{ACTION_DIM, BLOCK_REST_Z, SCENE_OBS_DIM};
use dtamp::sim::{Block, Camera, Env, Scene, SimError, math};
use std::sync::Arc;

fn setup() -> (Config, Arc<Scene>) {
    let cfg = Config::default_cpu();
    let scene = Scene::load(cfg.render.static_size.max(cfg.render.gripper_size)).expect("scene loads");
    (cfg, scene)
}

fn scale(cfg: &Config) -> (f64, f64) {
    (cfg.sim.max_rel_pos, cfg.sim.max_rel_orn)
}

/// CALVIN's neutral robot_obs (calvin-reference §2.4).
const CALVIN_NEUTRAL: [f64; 15] = [
    0.02586889,
    -0.2313129,
    0.5712808,
    3.09045411,
    -0.02908596,
    1.50013585,
    0.07999963,
    -1.21779124,
    1.03987629,
    2.11978254,
    -2.34205014,
    -0.87015899,
    1.64119093,
    0.55344928,
    1.0,
];

fn home_euler(env: &Env) -> [f64; 3] {
    let o = env.robot_obs();
    [o[3], o[4], o[5]]
}

#[test]
fn home_pose_matches_calvin_and_fk_matches_mujoco() {
    let (cfg, scene) = setup();
    let mut env = Env::new(scene, &cfg.sim);
    env.reset(3);
    let o = env.robot_obs();
    for k in 0..15 {
        assert!((o[k] - CALVIN_NEUTRAL[k]).abs() < 2e-4, "robot_obs[{k}] = {} vs CALVIN {}", o[k], CALVIN_NEUTRAL[k]);
    }
    for t in 0..60 {
        env.step(&dtamp::bench::sim::wander_action(t)).unwrap();
        let fk = env.kinematics().fk(&env.arm_joints());
        let (site, rot) = env.tcp_pose_rot();
        assert!(math::norm(math::sub(fk.tcp_pos, site)) < 1e-9, "FK {:?} vs MuJoCo {:?}", fk.tcp_pos, site);
        assert!(math::norm(math::rotation_error(&fk.tcp_rot, &rot)) < 1e-9);
    }
}

#[test]
fn same_seed_same_actions_give_identical_states() {
    let (cfg, scene) = setup();
    let run = |seed: u64| {
        let mut env = Env::new(Arc::clone(&scene), &cfg.sim);
        env.reset(seed);
        for t in 0..90 {
            env.step(&dtamp::bench::sim::wander_action(t)).unwrap();
        }
        (env.state(), env.robot_obs(), env.scene_obs())
    };
    let a = run(11);
    let b = run(11);
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
    assert_eq!(a.2, b.2);
    let c = run(12);
    assert_ne!(a.2, c.2, "a different seed places the blocks differently");
}

#[test]
fn reset_to_round_trips_observations_and_images() {
    let (cfg, scene) = setup();
    let mut env = Env::with_renderer(scene, &cfg.sim, &cfg.render).unwrap();
    env.reset(5);
    for t in 0..40 {
        env.step(&dtamp::bench::sim::wander_action(t)).unwrap();
    }
    let snap = env.state();
    let (ro, so) = (env.robot_obs(), env.scene_obs());
    let mut img_a = env.new_images().unwrap();
    env.render_images(&mut img_a).unwrap();
    let mut cont_a = Vec::new();
    for t in 40..70 {
        env.step(&dtamp::bench::sim::wander_action(t)).unwrap();
        cont_a.push(env.robot_obs());
    }
    // Through the flat form, as the HDF5 store keeps it.
    let flat = snap.to_flat();
    let back = dtamp::sim::SimState::from_flat(&flat, env.physics_state_len()).unwrap();
    env.reset(99);
    env.reset_to(&back).unwrap();
    assert_eq!(env.robot_obs(), ro);
    assert_eq!(env.scene_obs(), so);
    let mut img_b = env.new_images().unwrap();
    env.render_images(&mut img_b).unwrap();
    assert_eq!(img_a, img_b, "images after reset_to are identical");
    for (k, t) in (40..70).enumerate() {
        env.step(&dtamp::bench::sim::wander_action(t)).unwrap();
        assert_eq!(env.robot_obs(), cont_a[k], "replay diverged at step {t}");
    }
}

#[test]
fn relative_action_moves_tcp_by_the_commanded_amount() {
    let (cfg, scene) = setup();
    let mut env = Env::new(scene, &cfg.sim);
    env.reset(0);
    // Tolerance: 5 mm after the arm has settled (position control with gravity compensation).
    for (axis, sign) in [(0usize, 1.0), (1, -1.0), (2, 1.0), (2, -1.0)] {
        let (p0, _) = env.tcp_pose_rot();
        let mut a = [0.0; ACTION_DIM];
        a[axis] = sign;
        a[6] = 1.0;
        for _ in 0..5 {
            env.step(&a).unwrap();
        }
        hold(&mut env, 1.0, 15).unwrap();
        let (p1, _) = env.tcp_pose_rot();
        let d = math::sub(p1, p0);
        let want = 5.0 * cfg.sim.max_rel_pos * sign;
        assert!((d[axis] - want).abs() < 0.005, "axis {axis}: moved {:?}, want {want}", d);
        for k in (0..3).filter(|&k| k != axis) {
            assert!(d[k].abs() < 0.005, "axis {axis}: off-axis drift {:?}", d);
        }
    }
    // Orientation: +yaw by 6 × 0.05 rad.
    let e0 = home_euler(&env);
    for _ in 0..6 {
        env.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]).unwrap();
    }
    hold(&mut env, 1.0, 15).unwrap();
    let e1 = home_euler(&env);
    assert!((math::wrap_to_pi(e1[2] - e0[2]) - 0.3).abs() < 0.02, "yaw {e0:?} -> {e1:?}");
}

#[test]
fn gripper_opens_and_closes() {
    let (cfg, scene) = setup();
    let mut env = Env::new(scene, &cfg.sim);
    env.reset(0);
    assert!((env.gripper_width() - 0.08).abs() < 1e-3, "starts open");
    hold(&mut env, -1.0, 15).unwrap();
    assert!(env.gripper_width() < 0.002, "closed: {}", env.gripper_width());
    assert_eq!(env.robot_obs()[14], -1.0);
    hold(&mut env, 1.0, 15).unwrap();
    assert!(env.gripper_width() > 0.078, "open again: {}", env.gripper_width());
    assert_eq!(env.robot_obs()[14], 1.0);
}

#[test]
fn pulling_the_drawer_handle_opens_the_drawer_and_changes_the_image() {
    let (cfg, scene) = setup();
    let mut env = Env::with_renderer(scene, &cfg.sim, &cfg.render).unwrap();
    env.reset(0);
    let e = home_euler(&env);
    let mut before = env.new_images().unwrap();
    env.render_images(&mut before).unwrap();
    let s = scale(&cfg);
    // Behind the handle bar (between it and the drawer face), fingers closed, then pull toward -y.
    for (p, speed) in [([0.18, -0.212, 0.46], 1.0), ([0.18, -0.212, 0.352], 0.5), ([0.18, -0.40, 0.352], 0.4)] {
        move_to(&mut env, &Waypoint { pos: p, euler: e, gripper: -1.0 }, speed, 0.01, 150, s).unwrap();
    }
    let drawer = env.scene_obs()[1];
    assert!(drawer > 0.15, "drawer opened to {drawer}");
    let mut after = env.new_images().unwrap();
    env.render_images(&mut after).unwrap();
    let changed = before.rgb_static.iter().zip(&after.rgb_static).filter(|(a, b)| a != b).count();
    assert!(changed > 500, "static image changed in {changed} bytes");
}

#[test]
fn pressing_the_button_toggles_the_led_and_back() {
    let (cfg, scene) = setup();
    let mut env = Env::new(scene, &cfg.sim);
    env.reset(0);
    let e = home_euler(&env);
    let s = scale(&cfg);
    let press = |env: &mut Env| {
        for (p, speed) in [([-0.12, -0.12, 0.53], 1.0), ([-0.12, -0.12, 0.455], 0.4), ([-0.12, -0.12, 0.53], 1.0)] {
            move_to(env, &Waypoint { pos: p, euler: e, gripper: -1.0 }, speed, 0.006, 120, s).unwrap();
        }
    };
    assert!(!env.logic().led);
    press(&mut env);
    assert!(env.logic().led, "first press turns the LED on");
    assert_eq!(env.scene_obs()[5], 1.0);
    assert!(env.scene_obs()[2] < 0.005, "button springs back: {}", env.scene_obs()[2]);
    press(&mut env);
    assert!(!env.logic().led, "second press turns it off");
}

#[test]
fn moving_the_switch_up_turns_the_bulb_on() {
    let (cfg, scene) = setup();
    let mut env = Env::with_renderer(scene, &cfg.sim, &cfg.render).unwrap();
    env.reset(0);
    let e = home_euler(&env);
    let s = scale(&cfg);
    let mut off = env.new_images().unwrap();
    env.render_images(&mut off).unwrap();
    // Open fingers straddle the knob from the front, close on it, slide it up the incline.
    // The gripper tilted forward reaches the switch comfortably (as the play skill does).
    let e = dtamp::play::teleop::gripper_euler(e[2], 0.4);
    let k = env.geom_pos(env.scene().ids.switch_geom);
    let z = k[2] - 0.0025;
    let steps = [([k[0], k[1] - 0.1, z], 1.0, 1.0), ([k[0], k[1], z], 0.5, 1.0), ([k[0], k[1], z], 0.5, -1.0)];
    for (p, speed, g) in steps {
        move_to(&mut env, &Waypoint { pos: p, euler: e, gripper: g }, speed, 0.01, 120, s).unwrap();
    }
    hold(&mut env, -1.0, 8).unwrap();
    let top = [k[0], k[1] + 0.5 * 0.085, z + 0.866 * 0.085];
    move_to(&mut env, &Waypoint { pos: top, euler: e, gripper: -1.0 }, 0.4, 0.01, 150, s).unwrap();
    let sw = env.scene_obs()[3];
    assert!(sw > 0.06, "switch moved to {sw}");
    assert!(env.logic().bulb, "bulb is on");
    // Let go and move out of the camera's way, then look.
    let back = [k[0], k[1] - 0.12, top[2]];
    move_to(&mut env, &Waypoint { pos: back, euler: e, gripper: 1.0 }, 0.6, 0.01, 100, s).unwrap();
    move_to(&mut env, &Waypoint { pos: [0.0, -0.25, 0.58], euler: e, gripper: 1.0 }, 1.0, 0.02, 100, s).unwrap();
    assert!(env.logic().bulb, "the bulb stays on (the switch stays up)");
    let mut on = env.new_images().unwrap();
    env.render_images(&mut on).unwrap();
    // Yellow pixels (bulb on) appear in the static image.
    let yellow = |img: &[u8]| img.chunks(3).filter(|p| p[0] > 200 && p[1] > 200 && p[2] < 60).count();
    assert!(yellow(&on.rgb_static) > yellow(&off.rgb_static) + 3, "bulb renders yellow");
}

#[test]
fn images_are_real_pictures_and_cameras_differ() {
    let (cfg, scene) = setup();
    let mut env = Env::with_renderer(scene, &cfg.sim, &cfg.render).unwrap();
    env.reset(2);
    let mut img = env.new_images().unwrap();
    env.render_images(&mut img).unwrap();
    assert_eq!(img.rgb_static.len(), 200 * 200 * 3);
    assert_eq!(img.rgb_gripper.len(), 84 * 84 * 3);
    for px in [&img.rgb_static, &img.rgb_gripper] {
        let mean = px.iter().map(|&v| v as f64).sum::<f64>() / px.len() as f64;
        let var = px.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / px.len() as f64;
        assert!(var > 100.0, "image is not constant (variance {var})");
    }
    // Downsample the static image to the gripper size and compare: the views differ.
    let mut small = vec![0u8; 84 * 84 * 3];
    env.render(Camera::Gripper, &mut small).unwrap();
    assert_eq!(small, img.rgb_gripper, "rendering is deterministic");
    let diff: f64 = (0..84 * 84 * 3)
        .map(|i| {
            let (y, x, c) = (i / (84 * 3), (i / 3) % 84, i % 3);
            let s = img.rgb_static[((y * 200 / 84) * 200 + x * 200 / 84) * 3 + c] as f64;
            (s - img.rgb_gripper[i] as f64).abs()
        })
        .sum::<f64>()
        / (84.0 * 84.0 * 3.0);
    assert!(diff > 10.0, "the two cameras show different pictures (mean abs diff {diff})");
    // Red, blue and pink blocks are visible in the static camera.
    let count = |f: &dyn Fn(&[u8]) -> bool| img.rgb_static.chunks(3).filter(|p| f(p)).count();
    assert!(count(&|p| p[0] > 150 && p[1] < 60 && p[2] > 150) > 5, "pink block visible");
}

#[test]
fn bad_actions_are_rejected_and_leave_the_state_untouched() {
    let (cfg, scene) = setup();
    let mut env = Env::new(scene, &cfg.sim);
    env.reset(1);
    let before = env.state();
    for bad in [
        vec![0.0; 6],
        vec![0.0; 8],
        vec![f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        vec![0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0, 1.0],
    ] {
        let err = env.step(&bad).unwrap_err();
        assert!(matches!(err, SimError::BadAction { .. }), "{err}");
        assert!(!err.to_string().is_empty());
        assert!(env.step_absolute(&bad).is_err());
        assert_eq!(env.state(), before, "state untouched after {bad:?}");
    }
    // Out-of-range values are clipped to [-1, 1]: 5.0 behaves exactly like 1.0.
    let mut twin = Env::new(Arc::clone(env.scene()), &cfg.sim);
    twin.reset(1);
    env.step(&[5.0, -3.0, 0.0, 0.0, 0.0, 9.0, 0.7]).unwrap();
    twin.step(&[1.0, -1.0, 0.0, 0.0, 0.0, 1.0, 1.0]).unwrap();
    assert_eq!(env.state(), twin.state());
    // A corrupt snapshot is rejected.
    let mut s = env.state();
    s.physics.pop();
    assert!(env.reset_to(&s).is_err());
}

#[test]
fn reset_places_blocks_on_surfaces_without_overlap() {
    let (cfg, scene) = setup();
    let mut env = Env::new(scene, &cfg.sim);
    let mut surfaces_seen = std::collections::BTreeSet::new();
    for seed in 0..12 {
        env.reset(seed);
        let so = env.scene_obs();
        assert_eq!(so.len(), SCENE_OBS_DIM);
        assert!(so[..4].iter().all(|q| q.abs() < 1e-3), "joints at rest: {:?}", &so[..4]);
        assert_eq!(&so[4..6], &[0.0, 0.0]);
        for b in Block::ALL {
            let p = env.block_pos(b);
            assert!((p[2] - BLOCK_REST_Z).abs() < 0.004, "seed {seed}: {b:?} rests at z {}", p[2]);
            surfaces_seen.insert(if p[1] < 0.0 {
                "table"
            } else if p[0] < -0.13 {
                "left"
            } else {
                "right"
            });
        }
        let ps: Vec<_> = Block::ALL.iter().map(|&b| env.block_pos(b)).collect();
        for i in 0..3 {
            for j in (i + 1)..3 {
                let d = ((ps[i][0] - ps[j][0]).powi(2) + (ps[i][1] - ps[j][1]).powi(2)).sqrt();
                assert!(d > 0.035, "seed {seed}: blocks {i},{j} overlap ({d})");
            }
        }
    }
    assert_eq!(surfaces_seen.len(), 3, "all three surfaces are used: {surfaces_seen:?}");
}
