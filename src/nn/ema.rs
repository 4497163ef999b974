//! An exponential moving average of a module's weights, θ̄ ← β θ̄ + (1 − β) θ after each update
//! (Diffuser's trainer keeps one of its U-Net, β = 0.995; the DTAMP reference keeps none). Used by
//! the planner-only stage (`train.planner_ema`) and `dtamp probe-planner --ema`.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;

/// Every float parameter of a module, flattened, in visiting order.
struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        self.0.push(p.val().detach().flatten::<1>(0, D - 1));
    }
}

/// Blends each float parameter with the next collected one of the online module.
struct Blend {
    online: std::vec::IntoIter<Tensor<1>>,
    decay: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let online = self.online.next().expect("the average and the online module have the same parameters");
        let decay = self.decay;
        p.map(|avg| {
            let shape = avg.shape();
            avg.detach().mul_scalar(decay) + online.reshape(shape).mul_scalar(1.0 - decay)
        })
    }
}

/// Updates between refreshes of the average (Diffuser's `update_ema_every`): a refresh costs about
/// as much as a third of a planner update, so it runs every 10th with β^10.
pub const EVERY: usize = 10;

/// The decay of the refresh after update `n` (counting from 1), or `None` when the average is not
/// refreshed then: β^EVERY for a per-update β, but no more than (1 + n)/(10 + n), so the first
/// updates are not averaged with the initial weights for long.
pub fn decay_at(decay: f64, n: usize) -> Option<f64> {
    n.is_multiple_of(EVERY).then(|| decay.powi(EVERY as i32).min((1.0 + n as f64) / (10.0 + n as f64)))
}

/// θ̄ ← β θ̄ + (1 − β) θ: `avg` moved toward `online` (a module of the same structure).
pub fn ema_update<M: Module>(avg: M, online: &M, decay: f64) -> M {
    let mut collect = Collect(Vec::new());
    online.visit(&mut collect);
    let mut blend = Blend { online: collect.0.into_iter(), decay };
    let out = avg.map(&mut blend);
    assert!(blend.online.next().is_none(), "the online module has more parameters than the average");
    out
}

/// A module's moving average, refreshed after each update on [`decay_at`]'s schedule.
pub struct Ema<M> {
    decay: f64,
    avg: Option<M>,
}

impl<M: Module> Ema<M> {
    /// An average with per-update decay β, starting from `avg`.
    pub fn new(decay: f64, avg: M) -> Self {
        Ema { decay, avg: Some(avg) }
    }

    /// After update `n` (counting from 1): folds `online` into the average when a refresh is due.
    pub fn refresh(&mut self, online: &M, n: usize) {
        if let Some(b) = decay_at(self.decay, n)
            && let Some(a) = self.avg.take()
        {
            self.avg = Some(ema_update(a, online, b));
        }
    }

    /// The averaged module.
    pub fn average(&self) -> &M {
        self.avg.as_ref().expect("the average is only taken inside `refresh`")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::device::DeviceSpec;
    use crate::nn::models::mlp::Mlp;

    fn params(m: &Mlp) -> Vec<f32> {
        let mut c = Collect(Vec::new());
        m.visit(&mut c);
        c.0.into_iter().flat_map(|t| t.into_data().try_to_vec::<f32>().unwrap()).collect()
    }

    #[test]
    fn the_average_moves_toward_the_online_weights_by_one_minus_beta() {
        let device = DeviceSpec::Cpu.device();
        let (a, b) = (Mlp::new(3, &[4], 2, true, &device), Mlp::new(3, &[4], 2, true, &device));
        let (pa, pb) = (params(&a), params(&b));
        assert_ne!(pa, pb);
        let avg = params(&ema_update(a, &b, 0.75));
        for ((x, y), z) in pa.iter().zip(&pb).zip(&avg) {
            assert!((z - (0.75 * x + 0.25 * y)).abs() < 1e-6, "{z} is not 0.75·{x} + 0.25·{y}");
        }
        assert_eq!(decay_at(0.995, 10), Some(11.0 / 20.0));
        assert_eq!(decay_at(0.995, 11), None);
        assert_eq!(decay_at(0.995, 10_000), Some(0.995f64.powi(10)));
    }

    #[test]
    fn the_holder_refreshes_only_every_tenth_update() {
        let device = DeviceSpec::Cpu.device();
        let (a, b) = (Mlp::new(3, &[4], 2, true, &device), Mlp::new(3, &[4], 2, true, &device));
        let (pa, pb) = (params(&a), params(&b));
        let mut ema = Ema::new(0.995, a);
        ema.refresh(&b, 9);
        assert_eq!(params(ema.average()), pa, "no refresh after update 9");
        ema.refresh(&b, 10);
        let w = 11.0 / 20.0;
        for ((x, y), z) in pa.iter().zip(&pb).zip(&params(ema.average())) {
            assert!((z - (w * x + (1.0 - w) * y)).abs() < 1e-6, "{z}: refreshed with β = 11/20 after update 10");
        }
    }
}
