//! Integration tests of the neural modules (tiny configs; libtorch CPU).

use burn::module::Module;
use burn::prelude::*;
use dtamp::data::features::ROBOT_FEATURES as ROBOT_OBS_DIM;
use dtamp::nn::config::{
    CandidateScore, NnConfig, ObsMode, PlanCondition, PlanSpace, PlannerConfig, Prediction, SamplerKind, UnetConfig,
};
use dtamp::nn::device::DeviceSpec;
use dtamp::nn::diffusion::planner::Planner;
use dtamp::nn::diffusion::unet::TemporalUnet;
use dtamp::nn::dtamp::{Dtamp, DtampBatch, dtamp_trainer, negatives, plan_support};
use dtamp::nn::grads::grad_sq_norm;
use dtamp::nn::models::dml::Dml;
use dtamp::nn::models::lmp::{Lmp, LmpBatch, lmp_trainer};
use dtamp::nn::models::perception::{Obs, Perception, spatial_softmax};
use dtamp::nn::rng::Noise;
use dtamp::nn::rng::gaussian_like;
use dtamp::nn::trainer::Trainer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One libtorch thread per test process: the tests run two at a time on two cores, and OpenMP
/// pools that oversubscribe the cores stall badly.
fn cpu() -> Device {
    static THREADS: std::sync::Once = std::sync::Once::new();
    THREADS.call_once(|| dtamp::nn::device::set_cpu_threads(1));
    DeviceSpec::Cpu.device()
}

fn train_device() -> Device {
    cpu().autodiff()
}

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().expect("f32 tensor")
}

/// Random observations/actions of a DTAMP batch for `cfg` (images or states in [−1, 1]).
fn dtamp_batch(cfg: &NnConfig, device: &Device, r: &mut ChaCha8Rng) -> DtampBatch {
    let (b, h, a) = (cfg.dtamp.batch_size, cfg.diffusion.horizon, cfg.actor.act_dim);
    let obs = match cfg.obs {
        ObsMode::Rgb => Obs::Rgb(gaussian_like([b, h, 3, cfg.image_size, cfg.image_size], device, r).clamp(-1.0, 1.0)),
        ObsMode::State => Obs::State(gaussian_like([b, h, cfg.state_dim], device, r).clamp(-1.0, 1.0)),
    };
    let delta: Vec<f32> = (0..b).map(|_| r.random_range(0.5..=1.0)).collect();
    DtampBatch {
        obs,
        target: None,
        actions: gaussian_like([b, h, a], device, r).tanh(),
        delta: Some(Tensor::from_data(TensorData::new(delta, [b]), device)),
    }
}

#[test]
fn parameter_counts_match_the_reference_at_paper_size() {
    let cfg = NnConfig::paper();
    let device = cpu();
    let dtamp = Dtamp::new(&cfg, &device);
    let lmp = Lmp::new(&cfg, &device);
    let counts = [
        ("perception (Hs 512)", dtamp.actor.perception.num_params(), 421_056),
        ("goal encoder", dtamp.actor.encoder.num_params(), 295_968),
        ("actor", dtamp.actor.num_params(), 1_023_216),
        ("critics (4 heads)", dtamp.critic.num_params(), 1_943_780),
        ("decoder", dtamp.decoder.as_ref().unwrap().num_params(), 3_640_755),
        ("U-Net", dtamp.planner.num_params(), 63_129_664),
        ("LMP recognition", lmp.recognition.num_params(), 4_203_744),
        ("LMP proposal", lmp.proposal.num_params(), 421_888),
        ("LMP decoder", lmp.decoder.num_params(), 38_622_069),
    ];
    for (name, got, want) in counts {
        assert_eq!(got, want, "{name}");
    }
}

#[test]
fn state_mode_has_identity_perception_and_no_decoder() {
    let mut cfg = NnConfig::paper();
    cfg.obs = ObsMode::State;
    cfg.validate().unwrap();
    let device = cpu();
    let d = Dtamp::new(&cfg, &device);
    assert!(d.decoder.is_none());
    assert_eq!(d.actor.perception.num_params(), 0);
    // Encoder 51 (the state features) → 512 → 512 → 32.
    assert_eq!(d.actor.encoder.num_params(), 51 * 512 + 512 + 512 * 512 + 512 + 512 * 32 + 32);
    let x = gaussian_like([2, 3, 51], &device, &mut rng(0));
    assert_eq!(to_vec(d.actor.embed(&Obs::State(x.clone()))), to_vec(x));
}

#[test]
fn spatial_softmax_returns_row_then_column_of_each_channel() {
    let device = cpu();
    // Channel 0 peaks at (row 0, col 2), channel 1 at (row 2, col 1) of a 3×3 map.
    let mut f = vec![0f32; 2 * 9];
    f[2] = 50.0;
    f[9 + 2 * 3 + 1] = 50.0;
    let out = to_vec(spatial_softmax(Tensor::from_data(TensorData::new(f, [1, 2, 3, 3]), &device)));
    let want = [-1.0, 1.0, 1.0, 0.0];
    for (o, w) in out.iter().zip(want) {
        assert!((o - w).abs() < 1e-4, "{out:?} vs {want:?}");
    }
}

#[test]
fn perception_output_is_unit_norm() {
    let cfg = NnConfig::tiny();
    let device = cpu();
    let p = Perception::new(&cfg, 16, &device);
    let x = gaussian_like([2, 3, 3, 16, 16], &device, &mut rng(1)).clamp(-1.0, 1.0);
    let e = p.forward(&Obs::Rgb(x));
    assert_eq!(e.dims(), [2, 3, cfg.perception.out_dim]);
    for n in to_vec(e.powi_scalar(2).sum_dim(2)) {
        assert!((n - 1.0).abs() < 1e-5, "{n}");
    }
}

#[test]
fn nearest_negatives_come_from_other_sequences() {
    let device = cpu();
    let mut r = rng(2);
    let (b, h, d) = (3, 4, 2);
    let g = gaussian_like([b, h, d], &device, &mut r);
    let neg = to_vec(negatives(&g, dtamp::nn::config::NegativeMode::Nearest, &mut r));
    let g = to_vec(g);
    for i in 0..b * h {
        let best = (0..b * h)
            .filter(|j| j / h != i / h)
            .min_by(|&j, &k| {
                let dj: f32 = (0..d).map(|c| (g[i * d + c] - g[j * d + c]).powi(2)).sum();
                let dk: f32 = (0..d).map(|c| (g[i * d + c] - g[k * d + c]).powi(2)).sum();
                dj.partial_cmp(&dk).unwrap()
            })
            .unwrap();
        assert_eq!(&neg[i * d..i * d + d], &g[best * d..best * d + d], "code {i}");
    }
}

#[test]
fn shuffled_negatives_roll_the_batch_and_permute_time() {
    let device = cpu();
    let (b, h, d) = (3, 5, 2);
    // Code of sequence i, frame k = (i, k).
    let v: Vec<f32> = (0..b).flat_map(|i| (0..h).flat_map(move |k| [i as f32, k as f32])).collect();
    let g = Tensor::<3>::from_data(TensorData::new(v, [b, h, d]), &device);
    let neg = to_vec(negatives(&g, dtamp::nn::config::NegativeMode::Shuffled, &mut rng(2)));
    let perm: Vec<f32> = (0..h).map(|k| neg[k * d + 1]).collect();
    let mut sorted = perm.clone();
    sorted.sort_by(f32::total_cmp);
    assert_eq!(sorted, (0..h).map(|k| k as f32).collect::<Vec<_>>(), "time axis is a permutation");
    for i in 0..b {
        for k in 0..h {
            let at = (i * h + k) * d;
            assert_eq!(neg[at], ((i + 1) % b) as f32, "sequence {i} takes sequence {}'s codes", (i + 1) % b);
            assert_eq!(neg[at + 1], perm[k], "one permutation shared by all sequences");
        }
    }
}

/// Squared gradient norms of the named parameter groups for one loss term.
fn group_norms(model: &Dtamp, loss: Tensor<1>) -> Vec<(&'static str, f64)> {
    let grads = loss.backward();
    vec![
        ("actor.perception", grad_sq_norm(&model.actor.perception, &grads)),
        ("actor.encoder", grad_sq_norm(&model.actor.encoder, &grads)),
        ("actor.head", grad_sq_norm(&model.actor.head, &grads)),
        ("critic.perception", grad_sq_norm(&model.critic.perception, &grads)),
        ("critic.encoder", grad_sq_norm(&model.critic.encoder, &grads)),
        ("critic.heads", grad_sq_norm(&model.critic.heads, &grads)),
        ("planner", grad_sq_norm(&model.planner, &grads)),
        ("decoder", grad_sq_norm(&model.decoder, &grads)),
    ]
}

const GROUPS: [&str; 8] = [
    "actor.perception",
    "actor.encoder",
    "actor.head",
    "critic.perception",
    "critic.encoder",
    "critic.heads",
    "planner",
    "decoder",
];

/// Asserts that each named loss term of `cfg`'s objective has gradients in exactly the listed
/// parameter groups; "gcbc" is the behaviour-cloning baseline's loss.
fn assert_destinations(cfg: &NnConfig, expect: &[(&str, &[&str])]) {
    let device = train_device();
    let model = Dtamp::new(cfg, &device);
    let batch = dtamp_batch(cfg, &device, &mut rng(3));
    let term = |name: &str| {
        if name == "gcbc" {
            return model.gcbc_loss(&batch, &mut rng(4)).unwrap();
        }
        let l = model.losses(&batch, 0, &mut rng(4)).unwrap();
        match name {
            "bc" => l.bc,
            "q" => l.q.expect("Q term after warm-up"),
            "critic" => l.critic,
            "diffusion" => l.diffusion,
            "decoder" => l.decoder.expect("rgb mode"),
            _ => unreachable!(),
        }
    };
    for (loss, reached) in expect {
        for (group, n) in group_norms(&model, term(loss)) {
            assert!(GROUPS.contains(&group));
            if reached.contains(&group) {
                assert!(n > 0.0, "{loss} must reach {group}");
            } else {
                assert_eq!(n, 0.0, "{loss} must not reach {group}");
            }
        }
    }
}

#[test]
fn gradients_reach_exactly_the_reference_destinations() {
    let cfg = NnConfig::tiny();
    assert_eq!(cfg.dtamp.warmup_updates, 0, "the Q term must be active");
    assert_destinations(
        &cfg,
        &[
            ("bc", &["actor.perception", "actor.encoder", "actor.head"]),
            ("q", &["actor.perception", "actor.encoder", "actor.head"]),
            ("critic", &["critic.perception", "critic.encoder", "critic.heads"]),
            ("diffusion", &["actor.perception", "actor.encoder", "critic.perception", "critic.encoder", "planner"]),
            ("decoder", &["actor.perception", "actor.encoder", "critic.perception", "critic.encoder", "decoder"]),
            ("gcbc", &["actor.perception", "actor.encoder", "actor.head"]),
        ],
    );
}

#[test]
fn without_gcil_the_milestone_encoders_learn_from_reconstruction_only() {
    let cfg = dtamp::config::Method::DtampNoGcil.networks(&NnConfig::tiny());
    assert!(!cfg.dtamp.gcil);
    assert_destinations(
        &cfg,
        &[
            // The state path still trains each side's perception; the goal codes are detached.
            ("bc", &["actor.perception", "actor.head"]),
            ("q", &["actor.perception", "actor.head"]),
            ("critic", &["critic.perception", "critic.heads"]),
            ("diffusion", &["planner"]),
            ("decoder", &["actor.perception", "actor.encoder", "critic.perception", "critic.encoder", "decoder"]),
        ],
    );
}

#[test]
fn dml_probabilities_over_the_bins_sum_to_one() {
    let device = cpu();
    let mut r = rng(5);
    for num_classes in [10usize, 256] {
        let (b, t, a, k) = (2, 3, 6, 5);
        let dml = Dml {
            means: gaussian_like([b, t, a, k], &device, &mut r).mul_scalar(0.7),
            log_scales: gaussian_like([b, t, a, k], &device, &mut r).mul_scalar(0.8).sub_scalar(2.0),
            logits: gaussian_like([b, t, a, k], &device, &mut r),
        };
        let mut total = vec![0f64; b * t * a];
        for j in 0..num_classes {
            let y = -1.0 + 2.0 * j as f32 / (num_classes - 1) as f32;
            let lp = dml.log_prob(Tensor::full([b, t, a], y, &device), num_classes, -7.0);
            for (acc, v) in total.iter_mut().zip(to_vec(lp)) {
                *acc += (v as f64).exp();
            }
        }
        for s in total {
            assert!((s - 1.0).abs() < 2e-3, "{num_classes} bins: Σ p = {s}");
        }
    }
}

#[test]
fn dml_mode_picks_the_likeliest_component_and_samples_follow_the_mixture() {
    let device = cpu();
    // One dim, two components: μ = (−0.6, 0.4), weights softmax(0, ln 3) = (0.25, 0.75), tiny scales.
    let t = |v: [f32; 2]| Tensor::<1>::from_floats(v, &device).reshape([1, 1, 1, 2]);
    let dml = Dml { means: t([-0.6, 0.4]), log_scales: t([-6.0, -6.0]), logits: t([0.0, 3f32.ln()]) };
    let mean = to_vec(dml.mean())[0];
    assert!((mean - (0.25 * -0.6 + 0.75 * 0.4)).abs() < 1e-6, "mixture mean {mean}");
    assert_eq!(to_vec(dml.mode()), vec![0.4], "the mode is the heavier component's μ");
    let mut r = rng(11);
    let draws: Vec<f32> = (0..2000).flat_map(|_| to_vec(dml.sample(-7.0, &mut Noise::Shared(&mut r)))).collect();
    let near = |m: f32| draws.iter().filter(|&&x| (x - m).abs() < 0.05).count() as f64 / draws.len() as f64;
    assert!((near(0.4) - 0.75).abs() < 0.04 && (near(-0.6) - 0.25).abs() < 0.04, "{} {}", near(0.4), near(-0.6));
    // Wide components are clipped to the action range.
    let wide = Dml { means: t([0.9, -0.9]), log_scales: t([1.0, 1.0]), logits: t([0.0, 0.0]) };
    let draws: Vec<f32> = (0..500).flat_map(|_| to_vec(wide.sample(-7.0, &mut Noise::Shared(&mut r)))).collect();
    assert!(draws.iter().all(|x| (-1.0..=1.0).contains(x)));
    assert!(draws.contains(&1.0) && draws.contains(&-1.0));
}

#[test]
fn inpainted_endpoints_stay_exact_through_sampling() {
    let cfg = NnConfig::tiny();
    let device = cpu();
    let mut r = rng(6);
    let g0 = gaussian_like([3, cfg.goal_dim], &device, &mut r);
    let g1 = gaussian_like([3, cfg.goal_dim], &device, &mut r);
    for condition in [PlanCondition::Inpaint, PlanCondition::Concat, PlanCondition::Residual] {
        let mut cfg = cfg.clone();
        cfg.diffusion.condition = condition;
        let planner = Planner::from_config(&cfg, &device);
        for sampler in [SamplerKind::Ddpm, SamplerKind::Ddim, SamplerKind::PaperEq10] {
            for guidance in [false, true] {
                let opts = PlannerConfig { sampler, guidance, ddim_eta: 0.5, ..cfg.planner.clone() };
                let x = planner.sample(g0.clone(), g1.clone(), &opts, &mut Noise::Shared(&mut r)).unwrap();
                let h = cfg.diffusion.horizon;
                assert_eq!(x.dims(), [3, h, cfg.goal_dim]);
                assert_eq!(to_vec(x.clone().narrow(1, 0, 1)), to_vec(g0.clone()), "{condition:?} {sampler:?} row 0");
                assert_eq!(to_vec(x.narrow(1, h - 1, 1)), to_vec(g1.clone()), "{condition:?} {sampler:?} row H−1");
            }
        }
    }
}

#[test]
fn guidance_needs_a_delta_conditioned_unet() {
    let mut cfg = NnConfig::tiny();
    cfg.unet.delta_condition = false;
    let device = cpu();
    let planner = Planner::from_config(&cfg, &device);
    let g = Tensor::zeros([1, cfg.goal_dim], &device);
    let opts = PlannerConfig { guidance: true, ..cfg.planner.clone() };
    let err = planner.sample(g.clone(), g, &opts, &mut Noise::Shared(&mut rng(0))).unwrap_err().to_string();
    assert!(err.contains("delta_condition"), "{err}");
}

// ---------------------------------------------------------------------------------------------
// A planner trained on a synthetic family of 2-D paths.

const H: usize = 8;
const H_MAX: f32 = 0.8;

/// Path from (−1, y0) to (1, y1) bulging by h·sin(πu); longer paths (larger h) have larger Δ.
fn path(y0: f32, y1: f32, h: f32) -> Vec<[f32; 2]> {
    (0..H)
        .map(|k| {
            let u = k as f32 / (H - 1) as f32;
            [-1.0 + 2.0 * u, y0 + (y1 - y0) * u + h * (std::f32::consts::PI * u).sin()]
        })
        .collect()
}

fn delta_of(h: f32) -> f32 {
    0.5 + 0.5 * h / H_MAX
}

/// (B, H, 2) sequences and their Δ/Δ_max.
fn path_batch(b: usize, device: &Device, r: &mut ChaCha8Rng) -> (Tensor<3>, Tensor<1>) {
    let mut xs = Vec::with_capacity(b * H * 2);
    let mut ds = Vec::with_capacity(b);
    for _ in 0..b {
        let (y0, y1, h) = (r.random_range(-0.3..0.3), r.random_range(-0.3..0.3), r.random_range(0.0..H_MAX));
        xs.extend(path(y0, y1, h).into_iter().flatten());
        ds.push(delta_of(h));
    }
    (Tensor::from_data(TensorData::new(xs, [b, H, 2]), device), Tensor::from_data(TensorData::new(ds, [b]), device))
}

/// (RMS distance to the nearest family member with the same endpoints, mean path length).
fn path_stats(x: Tensor<3>) -> (f32, f32) {
    let [b, h, _] = x.dims();
    let v = to_vec(x);
    let (mut err, mut len) = (0f32, 0f32);
    for i in 0..b {
        let p: Vec<[f32; 2]> = (0..h).map(|k| [v[(i * h + k) * 2], v[(i * h + k) * 2 + 1]]).collect();
        let (y0, y1) = (p[0][1], p[h - 1][1]);
        let base = path(y0, y1, 0.0);
        let (mut num, mut den) = (0f32, 0f32);
        for k in 0..h {
            let s = (std::f32::consts::PI * k as f32 / (h - 1) as f32).sin();
            num += (p[k][1] - base[k][1]) * s;
            den += s * s;
        }
        let best = path(y0, y1, (num / den).clamp(0.0, H_MAX));
        err += (1..h - 1).map(|k| (p[k][0] - best[k][0]).powi(2) + (p[k][1] - best[k][1]).powi(2)).sum::<f32>()
            / (h - 2) as f32;
        len += p.windows(2).map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt()).sum::<f32>();
    }
    ((err / b as f32).sqrt(), len / b as f32)
}

#[test]
fn planner_learns_paths_and_guidance_shortens_them() {
    planner_learns_paths(Prediction::Epsilon);
}

/// The same with the network predicting x_0 (`diffusion.prediction = "x0"`): sampling converts its
/// x̂_0 to ε̂, so every sampler and the guidance work unchanged.
#[test]
fn x0_prediction_planner_learns_paths_and_guidance_shortens_them() {
    planner_learns_paths(Prediction::X0);
}

/// The same with the network predicting v = √ᾱ ε − √(1 − ᾱ) x_0 (`diffusion.prediction = "v"`).
#[test]
fn v_prediction_planner_learns_paths_and_guidance_shortens_them() {
    planner_learns_paths(Prediction::V);
}

/// The same with x_0 prediction on the deviation from the straight line between the endpoints,
/// which ε_θ reads as input channels (`diffusion.condition = "residual"`).
#[test]
fn residual_planner_learns_paths_and_guidance_shortens_them() {
    planner_learns_paths_with(Prediction::X0, PlanCondition::Residual);
}

/// The small Δ-conditioned U-Net of the synthetic planner tests.
fn path_unet(condition_dropout: f64) -> UnetConfig {
    UnetConfig { dim: 32, dim_mults: vec![1, 2], kernel: 5, groups: 8, delta_condition: true, condition_dropout }
}

/// Their sampler: 10 DDIM steps or DDPM-300, no guidance.
fn path_sampler(sampler: SamplerKind) -> PlannerConfig {
    PlannerConfig {
        sampler,
        noise_scale: 0.5,
        ddim_steps: 10,
        ddim_eta: 0.0,
        clip_x0: 1.6,
        guidance: false,
        guidance_beta: 0.5,
        delta_target: 0.5,
        candidates: 1,
        candidate_score: CandidateScore::Critic,
        length_quantile: None,
    }
}

fn planner_learns_paths(prediction: Prediction) {
    planner_learns_paths_with(prediction, PlanCondition::Inpaint)
}

fn planner_learns_paths_with(prediction: Prediction, condition: PlanCondition) {
    let unet = path_unet(0.2);
    let device = train_device();
    let mut r = rng(7);
    let planner = Planner::conditioned(&unet, 2, H, 300, 0.008, condition, &device).with_prediction(prediction);
    let mut trainer = Trainer::new(planner, 2e-3, 1e-8, 0.0);
    for _ in 0..300 {
        let (x, d) = path_batch(64, &device, &mut r);
        let loss = trainer.model.loss(x, Some(d), &mut r).unwrap();
        trainer.apply(loss);
    }
    let planner = trainer.model.valid();
    let eval = cpu();
    let (x, _) = path_batch(64, &eval, &mut rng(8));
    let g0 = x.clone().narrow(1, 0, 1).squeeze_dim::<2>(1);
    let g1 = x.narrow(1, H - 1, 1).squeeze_dim::<2>(1);
    // x̂_0 clipping: with the cosine schedule's β_{N−1} = 0.999 the first reverse step multiplies
    // errors of ε̂ by 1/√α_{N−1} ≈ 32, which a briefly trained ε_θ does not survive unclipped.
    let base = path_sampler(SamplerKind::Ddpm);
    let stats = |opts: &PlannerConfig| {
        path_stats(planner.sample(g0.clone(), g1.clone(), opts, &mut Noise::Shared(&mut rng(9))).unwrap())
    };
    let (ddpm_err, ddpm_len) = stats(&base);
    let (ddim_err, ddim_len) = stats(&PlannerConfig { sampler: SamplerKind::Ddim, ..base.clone() });
    let (short_err, short_len) = stats(&PlannerConfig { guidance: true, ..base.clone() });
    let (_, long_len) = stats(&PlannerConfig {
        sampler: SamplerKind::Ddim,
        guidance: true,
        guidance_beta: 1.0,
        delta_target: 1.0,
        ..base.clone()
    });
    eprintln!(
        "{prediction:?} {condition:?}: DDPM-300 err {ddpm_err:.3} len {ddpm_len:.3}; DDIM-10 err {ddim_err:.3} len {ddim_len:.3}; \
         DDPM guided Δ=0.5: err {short_err:.3} len {short_len:.3}; DDIM guided Δ=1: len {long_len:.3}"
    );
    // Straight paths have length ≈ 2.0; the family spans ≈ 2.0 … 2.9. An untrained ε_θ gives errors ≫ 1.
    // The weights' initialisation is unseeded (libtorch's generator is shared by the tests running in
    // parallel), so errors vary from run to run: 0.02–0.05 for DDPM with and without guidance
    // (one CI run: 0.052 guided), more for DDIM-10, which runs 1/30 of the chain.
    assert!(ddpm_err < 0.08, "DDPM samples are {ddpm_err} away from the data");
    assert!(ddim_err < 0.15, "DDIM-10 samples are {ddim_err} away from the data");
    assert!(short_err < 0.08, "guided samples are {short_err} away from the data");
    assert!(short_len < ddpm_len - 0.05, "guidance toward small Δ: {short_len} vs unguided {ddpm_len}");
    assert!(long_len > ddpm_len + 0.05, "guidance toward large Δ: {long_len} vs unguided {ddpm_len}");
    // On the straight line's deviation the same budget lands ≈ 5× closer (0.006 against 0.033 inpainted).
    if condition == PlanCondition::Residual {
        assert!(ddpm_err < 0.02, "residual DDPM samples are {ddpm_err} away from the data");
    }
}

/// Goal-padded straight walks of step 0.2 in a random direction that reach their goal after
/// k ∈ 1 … H−1 intervals and hold it: k is readable from the endpoints' distance. (B, H, 2) and each k.
fn walk_batch(b: usize, device: &Device, r: &mut ChaCha8Rng) -> (Tensor<3>, Vec<usize>) {
    let mut xs = Vec::with_capacity(b * H * 2);
    let mut ks = Vec::with_capacity(b);
    for _ in 0..b {
        let k = r.random_range(1..H);
        let (x0, y0, a) =
            (r.random_range(-0.5..0.5), r.random_range(-0.5..0.5), r.random_range(0.0..std::f32::consts::TAU));
        for j in 0..H {
            let t = 0.2 * j.min(k) as f32;
            xs.extend([x0 + t * a.cos(), y0 + t * a.sin()]);
        }
        ks.push(k);
    }
    (Tensor::from_data(TensorData::new(xs, [b, H, 2]), device), ks)
}

/// `diffusion.length_condition`: the length head learns k from the endpoints, and plans conditioned
/// on its k̂ reach the goal at row k̂ and hold it.
#[test]
fn a_length_conditioned_planner_reaches_the_goal_at_the_planned_row() {
    let unet = path_unet(0.1);
    let device = train_device();
    let mut r = rng(11);
    let planner = Planner::conditioned(&unet, 2, H, 300, 0.008, PlanCondition::Residual, &device)
        .with_prediction(Prediction::X0)
        .with_length_head(2, &device);
    assert!(planner.is_length_conditioned());
    let mut trainer = Trainer::new(planner, 2e-3, 1e-8, 0.0);
    let (mut first, mut last) = (0.0, 0.0);
    for step in 0..300 {
        let (x, ks) = walk_batch(64, &device, &mut r);
        let cond: Vec<f32> = ks.iter().map(|&k| k as f32 / (H - 1) as f32).collect();
        let cond = Tensor::from_data(TensorData::new(cond, [ks.len()]), &device);
        let length = trainer.model.length_loss(x.clone(), &ks).unwrap();
        let v = length.clone().into_scalar::<f32>();
        if step == 0 {
            first = v;
        }
        last = v;
        let loss = trainer.model.loss(x, Some(cond), &mut r).unwrap() + length;
        trainer.apply(loss);
    }
    assert!(last < 0.5 * first, "the length head's cross-entropy fell only {first} → {last}");
    let planner = trainer.model.valid();
    let eval = cpu();
    let (x, ks) = walk_batch(64, &eval, &mut rng(12));
    let g0 = x.clone().narrow(1, 0, 1).squeeze_dim::<2>(1);
    let g1 = x.narrow(1, H - 1, 1).squeeze_dim::<2>(1);
    let k_hat = to_vec(planner.planned_length(g0.clone(), g1.clone(), None).unwrap());
    let right = k_hat.iter().zip(&ks).filter(|(a, b)| (**a - **b as f32).abs() < 0.5).count();
    assert!(right >= 48, "the length head is right on {right} of 64 walks");
    // The mode has probability ≥ 1/(H−1) > 5 %, so the 5 % quantile never lies above it, nor the 95 % below.
    let low = to_vec(planner.planned_length(g0.clone(), g1.clone(), Some(0.05)).unwrap());
    let high = to_vec(planner.planned_length(g0.clone(), g1.clone(), Some(0.95)).unwrap());
    assert!(low.iter().zip(&k_hat).zip(&high).all(|((l, m), h)| l <= m && m <= h), "{low:?} {k_hat:?} {high:?}");
    assert!(low.iter().zip(&high).any(|(l, h)| l < h), "some heads are unsure: the quantiles differ");
    let opts = path_sampler(SamplerKind::Ddim);
    let plan = to_vec(planner.sample(g0, g1, &opts, &mut Noise::Shared(&mut rng(13))).unwrap());
    // The first planned row within 0.1 of the goal, against the head's k̂.
    let mut off = 0.0;
    for (i, &k) in k_hat.iter().enumerate() {
        let p = |j: usize| [plan[(i * H + j) * 2], plan[(i * H + j) * 2 + 1]];
        let goal = p(H - 1);
        let arrives =
            (1..H).find(|&j| ((p(j)[0] - goal[0]).powi(2) + (p(j)[1] - goal[1]).powi(2)).sqrt() < 0.1).unwrap();
        off += (arrives as f32 - k).abs() / 64.0;
    }
    assert!(off < 0.5, "plans reach their goal {off} rows from the planned row on average");
}

// ---------------------------------------------------------------------------------------------

#[test]
fn save_then_load_gives_bit_identical_outputs() {
    let cfg = NnConfig::tiny();
    let device = cpu();
    let dir = std::env::temp_dir().join(format!("dtamp-nn-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let obs = Obs::Rgb(gaussian_like([2, 1, 3, 16, 16], &device, &mut rng(10)).clamp(-1.0, 1.0));
    let run = |m: &Dtamp| {
        let g = m.encode(&obs).squeeze_dim::<2>(1);
        let g0 = g.clone().narrow(0, 0, 1);
        let g1 = g.clone().narrow(0, 1, 1);
        let plan = m.plan(g0, g1, &cfg.planner, &mut Noise::Shared(&mut rng(11))).unwrap();
        let z = m.act(&obs.narrow_time(0, 1), g.clone());
        [to_vec(g), to_vec(plan), to_vec(z)].concat()
    };
    let a = Dtamp::new(&cfg, &device);
    let before = run(&a);
    a.clone().save_file(dir.join("dtamp.bpk")).unwrap();
    let fresh = Dtamp::new(&cfg, &device);
    assert_ne!(run(&fresh), before, "a fresh model must differ, or the test cannot fail");
    let loaded = fresh.load_file(dir.join("dtamp.bpk"));
    assert_eq!(run(&loaded), before);

    let lmp = Lmp::new(&cfg, &device);
    let acts = gaussian_like([2, 4, 7], &device, &mut rng(12)).tanh();
    let frames = Obs::Rgb(gaussian_like([2, 4, 3, 16, 16], &device, &mut rng(13)).clamp(-1.0, 1.0));
    let proprio = cfg.skill_decoder_proprio().then(|| gaussian_like([2, 1, ROBOT_OBS_DIM], &device, &mut rng(27)));
    let run_lmp = |m: &Lmp| {
        let z = m.skill_mean(&frames, acts.clone());
        let (a, _) = m.decoder.step(&frames.narrow_time(0, 1), proprio.as_ref(), z.clone(), None);
        [to_vec(z), to_vec(a)].concat()
    };
    let before = run_lmp(&lmp);
    lmp.clone().save_file(dir.join("lmp.bpk")).unwrap();
    let loaded = Lmp::new(&cfg, &device).load_file(dir.join("lmp.bpk"));
    assert_eq!(run_lmp(&loaded), before);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn training_resumes_exactly_from_a_checkpoint() {
    let cfg = NnConfig::tiny();
    let device = train_device();
    let dir = std::env::temp_dir().join(format!("dtamp-nn-resume-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let batch = dtamp_batch(&cfg, &device, &mut rng(30));
    let mut a = dtamp_trainer(Dtamp::new(&cfg, &device));
    for s in 0..2 {
        a.step(&batch, &mut rng(31 + s)).unwrap();
    }
    a.model.clone().save_file(dir.join("model.bpk")).unwrap();
    a.save_optimizer(&dir.join("optim.bpk")).unwrap();
    let mut b = dtamp_trainer(Dtamp::new(&cfg, &device).load_file(dir.join("model.bpk")))
        .load_optimizer(&dir.join("optim.bpk"))
        .unwrap();
    b.updates = a.updates;
    let va = a.step(&batch, &mut rng(40)).unwrap();
    let vb = b.step(&batch, &mut rng(40)).unwrap();
    assert_eq!(va, vb);
    let probe = |m: &Dtamp| to_vec(m.valid().encode(&batch.obs.narrow_time(0, 1)).without_autodiff());
    assert_eq!(probe(&a.model), probe(&b.model), "the resumed Adam step must equal the original");
    std::fs::remove_dir_all(&dir).ok();
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn dtamp_loss_falls_in_state_mode() {
    let mut cfg = NnConfig::tiny();
    cfg.obs = ObsMode::State;
    cfg.dtamp.negatives = dtamp::nn::config::NegativeMode::Shuffled; // as the D4RL code
    cfg.validate().unwrap();
    let device = train_device();
    let batch = dtamp_batch(&cfg, &device, &mut rng(14));
    let mut trainer = dtamp_trainer(Dtamp::new(&cfg, &device));
    let mut r = rng(15);
    let values: Vec<_> = (0..60).map(|_| trainer.step(&batch, &mut r).unwrap()).collect();
    let series = |k: &str| values.iter().map(|v| v.get(k).unwrap()).collect::<Vec<f64>>();
    for (term, factor) in [("total", 0.8), ("bc", 0.5), ("critic", 0.92)] {
        let s = series(term);
        let (first, last) = (mean(&s[..3]), mean(&s[57..]));
        eprintln!("{term}: {first:.4} → {last:.4}");
        assert!(last < factor * first, "DTAMP `{term}` loss {first:.4} → {last:.4}");
    }
    assert_eq!(trainer.updates, 60);
}

struct Flat(Vec<f32>);

impl burn::module::ModuleVisitor for Flat {
    fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
        self.0.extend(to_vec(p.val()));
    }
}

/// All float parameters of a module, concatenated.
fn flat_params<M: Module>(m: &M) -> Vec<f32> {
    let mut f = Flat(Vec::new());
    m.visit(&mut f);
    f.0
}

fn max_change(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn planner_lr_steps_the_unet_at_its_own_rate() {
    let mut cfg = NnConfig::tiny();
    cfg.obs = ObsMode::State;
    cfg.dtamp.lr = 1e-4;
    cfg.dtamp.planner_lr = Some(1e-2);
    cfg.validate().unwrap();
    let device = train_device();
    let batch = dtamp_batch(&cfg, &device, &mut rng(30));
    let mut trainer = dtamp_trainer(Dtamp::new(&cfg, &device));
    let (p0, a0) = (flat_params(&trainer.model.planner), flat_params(&trainer.model.actor));
    trainer.step(&batch, &mut rng(31)).unwrap();
    let dp = max_change(&p0, &flat_params(&trainer.model.planner));
    let da = max_change(&a0, &flat_params(&trainer.model.actor));
    // Adam's first step moves every parameter that has a gradient by ≈ its learning rate.
    assert!((5e-3..2e-2).contains(&dp), "the U-Net moved by {dp} (planner_lr 1e-2)");
    assert!((5e-5..2e-4).contains(&da), "the actor moved by {da} (lr 1e-4)");
    cfg.dtamp.planner_lr = Some(0.0);
    assert!(cfg.validate().unwrap_err().to_string().contains("dtamp.planner_lr"));
}

#[test]
fn dtamp_rgb_update_runs_and_nan_names_the_term() {
    let cfg = NnConfig::tiny();
    let device = train_device();
    let mut batch = dtamp_batch(&cfg, &device, &mut rng(16));
    let mut trainer = dtamp_trainer(Dtamp::new(&cfg, &device));
    let v = trainer.step(&batch, &mut rng(17)).unwrap();
    for term in ["actor", "bc", "q", "critic", "diffusion", "decoder", "total"] {
        assert!(v.get(term).is_some_and(f64::is_finite), "{term} in {v}");
    }
    batch.actions = batch.actions.clone().mul_scalar(f32::NAN);
    let err = trainer.step(&batch, &mut rng(18)).unwrap_err().to_string();
    assert!(err.contains("loss term `actor`"), "{err}");
    assert_eq!(trainer.updates, 1, "a NaN update must not be applied");
}

fn lmp_batch(cfg: &NnConfig, device: &Device, r: &mut ChaCha8Rng) -> LmpBatch {
    let (b, t, s) = (cfg.lmp.batch_size, cfg.lmp.window, cfg.image_size);
    let frames = gaussian_like([b, t + 1, 3, s, s], device, r).clamp(-1.0, 1.0);
    let mut actions = to_vec(gaussian_like([b, t, cfg.lmp.action_dim], device, r).mul_scalar(0.5).clamp(-1.0, 1.0));
    for (i, a) in actions.iter_mut().enumerate() {
        if i % cfg.lmp.action_dim == cfg.lmp.action_dim - 1 {
            *a = if *a > 0.0 { 1.0 } else { -1.0 };
        }
    }
    LmpBatch {
        obs: Obs::Rgb(frames.clone().narrow(1, 0, t)),
        actions: Tensor::from_data(TensorData::new(actions, [b, t, cfg.lmp.action_dim]), device),
        goal: Obs::Rgb(frames.narrow(1, t, 1)),
        proprio: cfg.skill_decoder_proprio().then(|| gaussian_like([b, t, ROBOT_OBS_DIM], device, r).tanh()),
        mask: None,
    }
}

#[test]
fn lmp_loss_falls() {
    let cfg = NnConfig::tiny();
    let device = train_device();
    let batch = lmp_batch(&cfg, &device, &mut rng(19));
    let mut trainer = lmp_trainer(Lmp::new(&cfg, &device), 1e-8);
    let mut r = rng(20);
    let values: Vec<_> = (0..60).map(|_| trainer.step(&batch, &mut r).unwrap()).collect();
    for term in ["total", "nll"] {
        let s: Vec<f64> = values.iter().map(|v| v.get(term).unwrap()).collect();
        let (first, last) = (mean(&s[..3]), mean(&s[57..]));
        eprintln!("LMP {term}: {first:.4} → {last:.4}");
        assert!(last < first - 0.4, "LMP `{term}` loss {first:.4} → {last:.4}");
    }
}

fn with_proprio(mut cfg: NnConfig) -> NnConfig {
    cfg.lmp.decoder_proprio = true;
    cfg
}

#[test]
fn lmp_with_proprioception_learns_and_reads_it() {
    let cfg = with_proprio(NnConfig::tiny());
    cfg.validate().unwrap();
    let device = train_device();
    let batch = lmp_batch(&cfg, &device, &mut rng(23));
    let mut trainer = lmp_trainer(Lmp::new(&cfg, &device), 1e-8);
    let mut r = rng(24);
    let nll: Vec<f64> = (0..60).map(|_| trainer.step(&batch, &mut r).unwrap().get("nll").unwrap()).collect();
    let (first, last) = (mean(&nll[..3]), mean(&nll[57..]));
    assert!(last < first - 0.4, "LMP nll with proprioception {first:.4} → {last:.4}");
    // The actions depend on the proprioception: the same frames and z with other robot_obs differ.
    let lmp = &trainer.model;
    let frames = batch.obs.narrow_time(0, 1);
    let z = gaussian_like([cfg.lmp.batch_size, cfg.lmp.skill_dim], &device, &mut rng(25)).tanh();
    let p = batch.proprio.clone().unwrap().narrow(1, 0, 1);
    let (a, _) = lmp.decoder.step(&frames, Some(&p), z.clone(), None);
    let (b, _) = lmp.decoder.step(&frames, Some(&p.neg()), z, None);
    let diff: f32 = to_vec(a).iter().zip(to_vec(b)).map(|(x, y)| (x - y).abs()).sum();
    assert!(diff > 1e-3, "skill decoder ignores its proprioception input (Σ|Δa| = {diff})");
    // A batch without the robot_obs is refused with the key named, before any update.
    let err = trainer.step(&LmpBatch { proprio: None, ..batch }, &mut r).unwrap_err().to_string();
    assert!(err.contains("lmp.decoder_proprio"), "{err}");
    // State observations already hold robot_obs: there the switch changes nothing.
    let state = with_proprio(NnConfig::state());
    assert!(!state.skill_decoder_proprio());
    assert_eq!(Lmp::new(&state, &device).num_params(), Lmp::new(&NnConfig::state(), &device).num_params());
}

#[test]
fn the_mse_decoder_loss_regresses_the_mixture_mean_onto_the_actions() {
    // `lmp.eef_loss = "mse"`: the reported nll's end-effector term is (μ̄ − a)² / 2σ², and training
    // on it pulls the mixture mean (the `mean` action rule) onto the recorded actions.
    let mut cfg = NnConfig::tiny();
    cfg.lmp.eef_loss = dtamp::nn::config::EefLoss::Mse;
    cfg.lmp.lr = 1e-3; // the state variant's rate
    let device = train_device();
    let batch = lmp_batch(&cfg, &device, &mut rng(31));
    let eef = cfg.lmp.action_dim - 1;
    let mean_error = |lmp: &Lmp| -> f32 {
        let z = lmp.skill_mean(&batch.obs, batch.actions.clone());
        let (dist, _) = lmp.decoder.forward(&batch.obs, batch.proprio.as_ref(), z, None);
        to_vec((dist.eef.mean() - batch.actions.clone().narrow(2, 0, eef)).powi_scalar(2).mean())[0]
    };
    let mut trainer = lmp_trainer(Lmp::new(&cfg, &device), 1e-8);
    let before = mean_error(&trainer.model);
    let mut r = rng(32);
    let nll: Vec<f64> = (0..60).map(|_| trainer.step(&batch, &mut r).unwrap().get("nll").unwrap()).collect();
    let after = mean_error(&trainer.model);
    assert!(after < 0.85 * before, "mixture-mean error {before:.4} → {after:.4}");
    let sigma = dtamp::nn::config::MSE_SIGMA as f32;
    assert!(nll[0] as f32 > before / (2.0 * sigma * sigma) * 0.5, "nll {} vs the Gaussian term of {before}", nll[0]);
    // The reference's likelihood on the same batch is another loss.
    cfg.lmp.eef_loss = dtamp::nn::config::EefLoss::Dml;
    let mut dml = lmp_trainer(Lmp::new(&cfg, &device), 1e-8);
    let first = dml.step(&batch, &mut rng(32)).unwrap().get("nll").unwrap();
    assert!((first - nll[0]).abs() > 1e-3, "dml {first} and mse {} losses coincide", nll[0]);
}

#[test]
fn the_padding_mask_leaves_padded_steps_out_of_the_likelihood() {
    let device = cpu();
    let lp = Tensor::<2>::from_data(
        TensorData::new(vec![-1.0f32, -2.0, -3.0, -4.0, -5.0, -6.0, -7.0, -8.0], [2, 4]),
        &device,
    );
    let mask =
        Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0], [2, 4]), &device);
    let masked = to_vec(dtamp::nn::models::lmp::step_nll(lp.clone(), Some(&mask)))[0];
    assert!((masked - (1.0 + 2.0 + 5.0 + 6.0 + 7.0 + 8.0) / 6.0).abs() < 1e-6, "{masked}");
    let all = to_vec(dtamp::nn::models::lmp::step_nll(lp, None))[0];
    assert!((all - 4.5).abs() < 1e-6, "the reference averages every step: {all}");
    // The batcher builds the mask from the windows' lengths.
    let mut nn = NnConfig::tiny();
    nn.obs = ObsMode::State;
    nn.lmp.mask_padding = true;
    // The sampler writes every state feature; a 51-feature network reads each frame's leading 51.
    let d = dtamp::data::features::STATE_DIM;
    assert_eq!(nn.state_dim, dtamp::data::features::BASE_STATE_DIM);
    let raw = dtamp::data::sampler::LmpBatch {
        b: 2,
        t: 4,
        obs: (0..2 * 4 * d).map(|i| i as f32).collect(),
        goal: vec![0.0; 2 * d],
        actions: vec![0.0; 2 * 4 * 7],
        proprio: vec![0.0; 2 * 4 * nn.proprio_dim],
        len: vec![2, 4],
    };
    let t = dtamp::data::batch::lmp_tensors(raw, &nn, &device);
    assert_eq!(to_vec(t.mask.expect("mask_padding")), vec![1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
    let Obs::State(x) = &t.obs else { panic!("state observations") };
    assert_eq!(x.dims(), [2, 4, nn.state_dim]);
    let want: Vec<f32> = (0..8).flat_map(|f| (0..nn.state_dim).map(move |k| (f * d + k) as f32)).collect();
    assert_eq!(to_vec(x.clone()), want, "the leading features of every frame");
}

#[test]
fn skill_decoder_steps_match_the_full_window() {
    for cfg in [NnConfig::tiny(), with_proprio(NnConfig::tiny())] {
        let device = cpu();
        let lmp = Lmp::new(&cfg, &device);
        let frames = Obs::Rgb(gaussian_like([2, 5, 3, 16, 16], &device, &mut rng(21)).clamp(-1.0, 1.0));
        let proprio = cfg.skill_decoder_proprio().then(|| gaussian_like([2, 5, ROBOT_OBS_DIM], &device, &mut rng(26)));
        let z = gaussian_like([2, cfg.lmp.skill_dim], &device, &mut rng(22)).tanh();
        let (dist, _) = lmp.decoder.forward(&frames, proprio.as_ref(), z.clone(), None);
        let full = to_vec(dist.deterministic().narrow(1, 4, 1));
        let mut state = None;
        let mut last = vec![];
        for t in 0..5 {
            let p = proprio.as_ref().map(|p| p.clone().narrow(1, t, 1));
            let (a, s) = lmp.decoder.step(&frames.narrow_time(t, 1), p.as_ref(), z.clone(), state.as_ref());
            state = Some(s);
            last = to_vec(a);
        }
        for (x, y) in full.iter().zip(&last) {
            assert!((x - y).abs() < 1e-5, "{full:?} vs {last:?}");
        }
    }
}

#[test]
fn unet_output_has_the_input_shape() {
    let cfg = NnConfig::tiny();
    let device = cpu();
    let unet = TemporalUnet::new(&cfg.unet, 5, &device);
    let x = gaussian_like([3, cfg.diffusion.horizon, 5], &device, &mut rng(23));
    let y = unet.forward(x, Tensor::full([3], 7.0, &device), None);
    assert_eq!(y.dims(), [3, cfg.diffusion.horizon, 5]);
}

/// The tiny networks on states, planning in state space with the residual condition (validated).
fn state_space_tiny() -> NnConfig {
    let mut cfg = NnConfig::tiny();
    cfg.obs = ObsMode::State;
    cfg.diffusion.space = PlanSpace::State;
    cfg.diffusion.condition = PlanCondition::Residual;
    cfg.validate().unwrap();
    cfg
}

#[test]
fn a_state_space_planner_plans_normalised_states_and_hands_back_their_codes() {
    let cfg = state_space_tiny();
    assert_eq!(cfg.plan_dim(), cfg.state_dim);
    let device = cpu();
    let d = Dtamp::new(&cfg, &device);
    let (s, h) = (cfg.state_dim, cfg.diffusion.horizon);
    let x0 = gaussian_like([2, s], &device, &mut rng(21)).clamp(-1.0, 1.0);
    let xg = gaussian_like([2, s], &device, &mut rng(22)).clamp(-1.0, 1.0);
    // The planner's rows are states: its raw sample starts and ends at the given states.
    let raw = d.planner.sample(x0.clone(), xg.clone(), &cfg.planner, &mut Noise::Shared(&mut rng(23))).unwrap();
    assert_eq!(raw.dims(), [2, h, s]);
    let plan = d.plan(x0, xg.clone(), &cfg.planner, &mut Noise::Shared(&mut rng(23))).unwrap();
    assert_eq!(plan.dims(), [2, h - 1, cfg.goal_dim], "the agent gets milestone codes");
    // Each milestone is the code of the planned state; the last is g(s_goal) itself.
    let codes = d.encode(&Obs::State(raw.narrow(1, 1, h - 1)));
    let gap = max_change(&to_vec(plan.clone()), &to_vec(codes));
    assert!(gap < 1e-5, "milestones are not the planned states' codes: {gap}");
    let goal = to_vec(d.encode(&Obs::State(xg.unsqueeze_dim(1))));
    let last = to_vec(plan.narrow(1, h - 2, 1));
    assert!(max_change(&goal, &last) < 1e-5, "the last milestone is not g_goal");
    // The joint stage trains the planner on the batch's states.
    let mut trainer = dtamp_trainer(Dtamp::new(&cfg, &train_device()));
    let batch = dtamp_batch(&cfg, &train_device(), &mut rng(24));
    assert!(trainer.step(&batch, &mut rng(25)).unwrap().get("diffusion").unwrap().is_finite());
    // Images have no state to plan in.
    let mut rgb = NnConfig::tiny();
    rgb.diffusion.space = PlanSpace::State;
    let err = rgb.validate().unwrap_err().to_string();
    assert!(err.contains("diffusion.space"), "{err}");
}

#[test]
fn best_of_n_plans_keeps_each_pairs_most_reachable_candidate() {
    let cfg = state_space_tiny();
    let device = cpu();
    let d = Dtamp::new(&cfg, &device);
    let (b, s, h) = (3, cfg.state_dim, cfg.diffusion.horizon);
    let x0 = gaussian_like([b, s], &device, &mut rng(31)).clamp(-1.0, 1.0);
    let xg = gaussian_like([b, s], &device, &mut rng(32)).clamp(-1.0, 1.0);
    // The candidates a best-of-4 plan draws, one after another from the same noise.
    let mut noise_rng = rng(33);
    let candidates: Vec<Tensor<3>> = (0..4)
        .map(|_| d.planner.sample(x0.clone(), xg.clone(), &cfg.planner, &mut Noise::Shared(&mut noise_rng)).unwrap())
        .collect();
    let scores: Vec<Vec<f32>> = candidates.iter().map(|c| to_vec(d.plan_feasibility(c.clone()))).collect();
    let opts = PlannerConfig { candidates: 4, ..cfg.planner.clone() };
    let plan = d.plan(x0.clone(), xg.clone(), &opts, &mut Noise::Shared(&mut rng(33))).unwrap();
    assert_eq!(plan.dims(), [b, h - 1, cfg.goal_dim]);
    for i in 0..b {
        let best = (0..4).max_by(|&j, &k| scores[j][i].total_cmp(&scores[k][i])).unwrap();
        let want = to_vec(d.encode(&Obs::State(candidates[best].clone().narrow(0, i, 1).narrow(1, 1, h - 1))));
        let got = to_vec(plan.clone().narrow(0, i, 1));
        assert!(max_change(&want, &got) < 1e-5, "pair {i}: not its best candidate {best} (scores {scores:?})");
    }
    // A code-space planner has no states for the critic to score: refused with the key named.
    let mut code = cfg.clone();
    code.diffusion.space = PlanSpace::Code;
    code.planner.candidates = 2;
    let err = code.validate().unwrap_err().to_string();
    assert!(err.contains("planner.candidates"), "{err}");
    let dc = Dtamp::new(&NnConfig { diffusion: code.diffusion.clone(), ..cfg.clone() }, &device);
    let g0 = gaussian_like([b, cfg.goal_dim], &device, &mut rng(34));
    let err = dc.plan(g0.clone(), g0, &opts, &mut Noise::Shared(&mut rng(35))).unwrap_err().to_string();
    assert!(err.contains("planner.candidates"), "{err}");
    // The candidates differ, so the choice is a real one.
    assert!(scores.iter().any(|c| c != &scores[0]), "every candidate scored alike: {scores:?}");
}

#[test]
fn a_plans_support_is_its_least_supported_rows_distance_to_the_data() {
    let device = cpu();
    let t3 = |v: Vec<f32>, b, h| Tensor::<3>::from_data(TensorData::new(v, [b, h, 2]), &device);
    let bank = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.0, 1.0, 1.0], [2, 2]), &device);
    // Pair 0: every row after the start on a bank state; pair 1: its second row 0.5 off (0, 0)
    // in y and its third 2 off (1, 1) in x. The start row (9, 9) is not scored.
    let plans = t3(vec![9.0, 9.0, 0.0, 0.0, 1.0, 1.0, 9.0, 9.0, 0.0, 0.5, 3.0, 1.0], 2, 3);
    let s = to_vec(plan_support(plans, &bank));
    assert!((s[0] - 0.0).abs() < 1e-5 && (s[1] + 4.0).abs() < 1e-5, "support {s:?}");
    // Best of 3 by support keeps, for every pair, the candidate whose worst row lies nearest the data.
    let cfg = state_space_tiny();
    let d = Dtamp::new(&cfg, &device);
    let (b, c, h) = (2, cfg.state_dim, cfg.diffusion.horizon);
    let x0 = gaussian_like([b, c], &device, &mut rng(41)).clamp(-1.0, 1.0);
    let bank = gaussian_like([64, c], &device, &mut rng(42)).clamp(-1.0, 1.0);
    let mut noise_rng = rng(43);
    let candidates: Vec<Tensor<3>> = (0..3)
        .map(|_| d.planner.sample(x0.clone(), x0.clone(), &cfg.planner, &mut Noise::Shared(&mut noise_rng)).unwrap())
        .collect();
    let scores: Vec<Vec<f32>> = candidates.iter().map(|p| to_vec(plan_support(p.clone(), &bank))).collect();
    let opts = PlannerConfig { candidates: 3, candidate_score: CandidateScore::Support, ..cfg.planner.clone() };
    let plan = d.milestones_of(
        d.sample_plan(x0.clone(), x0.clone(), &opts, &mut Noise::Shared(&mut rng(43)), Some(&bank)).unwrap(),
    );
    for i in 0..b {
        let best = (0..3).max_by(|&j, &k| scores[j][i].total_cmp(&scores[k][i])).unwrap();
        let want = to_vec(d.encode(&Obs::State(candidates[best].clone().narrow(0, i, 1).narrow(1, 1, h - 1))));
        assert!(max_change(&want, &to_vec(plan.clone().narrow(0, i, 1))) < 1e-5, "pair {i}: not candidate {best}");
    }
    // Without the training states there is nothing to score against.
    let err = d.plan(x0.clone(), x0, &opts, &mut Noise::Shared(&mut rng(44))).unwrap_err().to_string();
    assert!(err.contains("candidate_score"), "{err}");
}

#[test]
fn loss_weights_scale_the_weighted_dimensions_of_the_diffusion_loss() {
    let nn = NnConfig::state();
    let dev = cpu();
    let p = Planner::from_config(&nn, &dev);
    let c = nn.plan_dim();
    let g = gaussian_like([4, nn.diffusion.horizon, c], &dev, &mut rng(5)).clamp(-1.0, 1.0);
    let delta = Some(Tensor::<1>::ones([4], &dev));
    let loss = |p: &Planner| {
        p.loss_at(g.clone(), delta.clone(), &[5, 50, 150, 250], &mut rng(7)).unwrap().into_scalar::<f32>()
    };
    let base = loss(&p);
    let doubled = loss(&p.clone().with_loss_weights(c, &[(0, c, 2.0)]));
    assert!((doubled - 2.0 * base).abs() < 1e-4 * base.max(1e-3), "{doubled} against 2 × {base}");
    let hand = loss(&p.clone().with_loss_weights(c, &[(0, 3, 5.0)]));
    assert!(hand > base && hand < 5.0 * base, "three dimensions of {c} weighted 5: {hand} against {base}");
}
