//! SGD with momentum, L2 weight decay and a staircase learning-rate schedule.
//!
//! Update (PyTorch's `torch.optim.SGD`, and TF's MomentumOptimizer with an L2 regulariser):
//! `g = ∇θ + λ·θ`, `v ← μ·v + g` (v = g on the first step), `θ ← θ − lr·v`.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use candle_nn::VarMap;
use std::collections::BTreeMap;

/// Optimiser hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SgdConfig {
    /// Base learning rate (paper: 0.001).
    pub learning_rate: f64,
    /// Momentum μ (paper: 0.9).
    pub momentum: f64,
    /// L2 weight decay λ (PoseCNN `WEIGHT_REG`: 1e-4).
    pub weight_decay: f64,
    /// The rate is multiplied by `lr_gamma` every `lr_step` steps (PoseCNN: 0.1 every 80 000).
    pub lr_step: u64,
    /// Staircase factor.
    pub lr_gamma: f64,
}

impl SgdConfig {
    /// PoseCNN's TF schedule: lr 0.001, momentum 0.9, decay 1e-4, ×0.1 every 80 000 steps.
    pub fn posecnn() -> Self {
        Self {
            learning_rate: 1e-3,
            momentum: 0.9,
            weight_decay: 1e-4,
            lr_step: 80_000,
            lr_gamma: 0.1,
        }
    }

    /// The learning rate in effect at `step` (0-based).
    pub fn learning_rate_at(&self, step: u64) -> f64 {
        let stairs = step.checked_div(self.lr_step).unwrap_or(0);
        self.learning_rate * self.lr_gamma.powi(stairs.min(i32::MAX as u64) as i32)
    }
}

/// The variables of `varmap` whose names are not under any of `frozen_prefixes`, sorted by name.
///
/// A prefix matches a whole dotted component path: `features.2` freezes `features.2.weight`
/// but not `features.21.weight`.
pub fn trainable_vars(varmap: &VarMap, frozen_prefixes: &[&str]) -> Vec<(String, Var)> {
    let frozen = |name: &str| {
        frozen_prefixes.iter().any(|p| {
            name == *p
                || name
                    .strip_prefix(p)
                    .is_some_and(|rest| rest.starts_with('.'))
        })
    };
    let data = varmap.data().lock();
    let mut vars: Vec<(String, Var)> = match data {
        Ok(map) => map
            .iter()
            .filter(|(n, _)| !frozen(n))
            .map(|(n, v)| (n.clone(), v.clone()))
            .collect(),
        Err(poisoned) => {
            let map = poisoned.into_inner();
            map.iter()
                .filter(|(n, _)| !frozen(n))
                .map(|(n, v)| (n.clone(), v.clone()))
                .collect()
        }
    };
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// Momentum SGD over named variables; its state (velocities and step) can be checkpointed.
#[derive(Debug)]
pub struct SgdMomentum {
    vars: Vec<(String, Var)>,
    velocity: BTreeMap<String, Tensor>,
    config: SgdConfig,
    step: u64,
}

impl SgdMomentum {
    /// An optimiser over `vars` (e.g. from [`trainable_vars`]) at step 0.
    pub fn new(vars: Vec<(String, Var)>, config: SgdConfig) -> Self {
        Self {
            vars,
            velocity: BTreeMap::new(),
            config,
            step: 0,
        }
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &SgdConfig {
        &self.config
    }

    /// Steps taken so far.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// The learning rate the next step will use.
    pub fn current_learning_rate(&self) -> f64 {
        self.config.learning_rate_at(self.step)
    }

    /// The momentum buffers by variable name (absent until a variable first gets a gradient).
    pub fn velocity(&self) -> &BTreeMap<String, Tensor> {
        &self.velocity
    }

    /// Restores the step counter and momentum buffers, e.g. from a checkpoint.
    pub fn restore_state(&mut self, step: u64, velocity: BTreeMap<String, Tensor>) {
        self.step = step;
        self.velocity = velocity;
    }

    /// One update from `grads`; variables without a gradient are left alone.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        let lr = self.current_learning_rate();
        for (name, var) in &self.vars {
            let Some(grad) = grads.get(var.as_tensor()) else {
                continue;
            };
            let grad = (grad + (var.as_tensor() * self.config.weight_decay)?)?;
            let v = match self.velocity.get(name) {
                Some(v) => ((v * self.config.momentum)? + grad)?,
                None => grad,
            };
            var.set(&(var.as_tensor() - (&v * lr)?)?)?;
            self.velocity.insert(name.clone(), v.detach());
        }
        self.step += 1;
        Ok(())
    }

    /// `loss.backward()` followed by [`SgdMomentum::step`].
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }
}
