use dtamp::config::Config;
use dtamp::sim::{Env, Scene, math};
fn main() {
    let cfg = Config::default_cpu();
    let scene = Scene::load(200).unwrap();
    let mut env = Env::new(scene.clone(), &cfg);
    env.reset(0);
    let ro = env.robot_obs();
    println!("robot_obs {:?}", ro);
    let fk = env.kinematics().fk(&env.arm_joints());
    println!("fk tcp {:?} vs site {:?}", fk.tcp_pos, env.tcp_pose_rot().0);
    let (_, r) = env.tcp_pose_rot();
    println!("hand x {:?} y {:?} z {:?}", math::column(&r,0), math::column(&r,1), math::column(&r,2));
    let p0 = env.tcp_pose_rot().0;
    for _ in 0..10 { env.step(&[1.0,0.0,0.0,0.0,0.0,0.0,1.0]).unwrap(); }
    let p1 = env.tcp_pose_rot().0;
    for _ in 0..15 { env.step(&[0.0;7]).unwrap(); }
    let p2 = env.tcp_pose_rot().0;
    println!("dx after 10 steps {:?}, settled {:?}", math::sub(p1,p0), math::sub(p2,p0));
    for _ in 0..10 { env.step(&[0.0,0.0,0.0,0.0,0.0,0.0,-1.0]).unwrap(); }
    println!("width closed {}", env.gripper_width());
    for _ in 0..10 { env.step(&[0.0,0.0,0.0,0.0,0.0,0.0,1.0]).unwrap(); }
    println!("width open {}", env.gripper_width());
    // reachability probes via absolute moves
    for target in [[0.30,0.08,0.52],[0.30,0.10,0.57],[-0.12,-0.12,0.47],[0.18,-0.23,0.35],[-0.25,0.09,0.47],[0.05,0.09,0.47],[0.3,-0.1,0.47],[0.3,-0.4,0.33]] {
        let e = ro[3..6].to_vec();
        for _ in 0..60 { env.step_absolute(&[target[0],target[1],target[2],e[0],e[1],e[2],1.0]).unwrap(); }
        let p = env.tcp_pose_rot().0;
        println!("target {:?} reached {:?} err {:.4}", target, p, math::norm(math::sub(p,target)));
    }
}
