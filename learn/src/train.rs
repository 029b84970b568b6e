//! Behavior cloning, eq. (8): `π* = argmin Σ_j 1/H_j Σ_h ‖π(s_jh) − a_jh‖²`, by Adam on
//! random minibatches (each pair weighted by its demonstration's `N / (M H_j)`, see
//! [`crate::dataset::Samples::w`]), on the CPU with candle. Everything random (the
//! weights' initialisation, the minibatches) is drawn from one seed: the same data and
//! seed give the same policy.

use crate::dataset::{InputSpec, Samples};
use crate::features::ACTION_LEN;
use crate::policy::{Layer, Norm, Policy};
use anyhow::{Result, bail};
use candle_core::{Device, Tensor, Var};
use candle_nn::Optimizer;
use dexlink_common::rng::Rng;

/// Training settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    pub steps: usize,
    pub batch: usize,
    /// Adam's learning rate (decayed by a cosine to a tenth of it over the steps).
    pub lr: f64,
    pub seed: u64,
    /// Validation loss every this many steps (and at the end).
    pub eval_every: usize,
    /// Gaussian noise added to each normalised input of a minibatch, standard deviation:
    /// the policy meets states a little off the demonstrations' (its own errors) and should
    /// answer them as their neighbours; 0 for none.
    pub input_noise: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            hidden: vec![256, 256],
            steps: 6000,
            batch: 256,
            lr: 1e-3,
            seed: 1,
            eval_every: 500,
            input_noise: 0.0,
        }
    }
}

/// What training measured: eq. (8)'s loss in normalised units.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct TrainReport {
    /// (step, minibatch loss averaged since the last point, validation loss).
    pub curve: Vec<(usize, f64, f64)>,
    pub final_train_loss: f64,
    pub final_validation_loss: f64,
    pub train_pairs: usize,
    pub validation_pairs: usize,
    pub wall_s: f64,
}

/// Normalised tensors of a sample set.
struct Set {
    x: Tensor,
    y: Tensor,
    w: Tensor,
    n: usize,
}

fn tensors(s: &Samples, xn: &Norm, yn: &Norm) -> Result<Set> {
    let mut x = s.x.clone();
    xn.apply(&mut x);
    let mut y = s.y.clone();
    yn.apply(&mut y);
    let n = s.len();
    Ok(Set {
        x: Tensor::from_vec(x, (n, s.d), &Device::Cpu)?,
        y: Tensor::from_vec(y, (n, ACTION_LEN), &Device::Cpu)?,
        w: Tensor::from_vec(s.w.clone(), (n, 1), &Device::Cpu)?,
        n,
    })
}

/// Eq. (8) on a batch: the weighted mean over pairs of the squared error's sum over the
/// action.
fn loss(layers: &[Layer], x: &Tensor, y: &Tensor, w: &Tensor) -> candle_core::Result<Tensor> {
    let e = (Policy::forward(layers, x)? - y)?.sqr()?.sum_keepdim(1)?;
    (e * w)?.mean_all()
}

/// Train a policy on `train`, reporting `val`'s loss; `progress(step, loss)` after each
/// step.
#[allow(clippy::too_many_lines)] // the training loop of eq. (8) in one place; to split
pub fn train(
    train: &Samples,
    val: &Samples,
    spec: &InputSpec,
    cfg: &TrainConfig,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<(Policy, TrainReport)> {
    if train.is_empty() || val.is_empty() {
        bail!("training needs pairs on both sides of the split");
    }
    if train.d != spec.input_len() || val.d != train.d {
        bail!("the samples do not have the input the spec makes");
    }
    let t0 = std::time::Instant::now();
    let x_norm = Norm::of(&train.x, train.d, &train.w);
    let y_norm = Norm::of(&train.y, ACTION_LEN, &train.w);
    let tr = tensors(train, &x_norm, &y_norm)?;
    let va = tensors(val, &x_norm, &y_norm)?;
    let mut rng = Rng::new(cfg.seed);
    // PyTorch's default initialisation: U(−1/√fan_in, 1/√fan_in) for weights and biases
    let mut vars = Vec::new();
    let mut widths = vec![train.d];
    widths.extend(&cfg.hidden);
    widths.push(ACTION_LEN);
    let mut pairs = Vec::new();
    for k in 0..widths.len() - 1 {
        let (i, o) = (widths[k], widths[k + 1]);
        let b = 1.0 / (i as f64).sqrt();
        let mut u = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|_| ((2.0 * rng.uniform() - 1.0) * b) as f32)
                .collect()
        };
        let w = Var::from_tensor(&Tensor::from_vec(u(o * i), (o, i), &Device::Cpu)?)?;
        let bias = Var::from_tensor(&Tensor::from_vec(u(o), o, &Device::Cpu)?)?;
        vars.push(w.clone());
        vars.push(bias.clone());
        pairs.push((w, bias));
    }
    let layers = |p: &[(Var, Var)]| -> Vec<Layer> {
        p.iter()
            .map(|(w, b)| Layer {
                weight: w.as_tensor().clone(),
                bias: b.as_tensor().clone(),
            })
            .collect()
    };
    let mut opt = candle_nn::AdamW::new(
        vars,
        candle_nn::ParamsAdamW {
            lr: cfg.lr,
            weight_decay: 0.0,
            ..Default::default()
        },
    )?;
    let mut report = TrainReport {
        train_pairs: tr.n,
        validation_pairs: va.n,
        ..TrainReport::default()
    };
    let (mut acc, mut acc_n) = (0.0, 0usize);
    let mut idx = vec![0u32; cfg.batch];
    for step in 1..=cfg.steps {
        let frac = (step - 1) as f64 / cfg.steps.max(1) as f64;
        opt.set_learning_rate(
            cfg.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * frac).cos())),
        );
        for i in idx.iter_mut() {
            *i = (rng.next_u64() % tr.n as u64) as u32;
        }
        let ix = Tensor::from_slice(&idx, cfg.batch, &Device::Cpu)?;
        let (mut x, y, w) = (
            tr.x.index_select(&ix, 0)?,
            tr.y.index_select(&ix, 0)?,
            tr.w.index_select(&ix, 0)?,
        );
        if cfg.input_noise > 0.0 {
            let noise: Vec<f32> = (0..cfg.batch * train.d)
                .map(|_| (cfg.input_noise * rng.normal()) as f32)
                .collect();
            x = (x + Tensor::from_vec(noise, (cfg.batch, train.d), &Device::Cpu)?)?;
        }
        let l = loss(&layers(&pairs), &x, &y, &w)?;
        opt.backward_step(&l)?;
        let lv = l.to_scalar::<f32>()? as f64;
        if !lv.is_finite() {
            bail!("the training loss is not finite at step {step}");
        }
        acc += lv;
        acc_n += 1;
        progress(step, lv);
        if step % cfg.eval_every == 0 || step == cfg.steps {
            let v = loss(&layers(&pairs), &va.x, &va.y, &va.w)?.to_scalar::<f32>()? as f64;
            report.curve.push((step, acc / acc_n as f64, v));
            (acc, acc_n) = (0.0, 0);
        }
    }
    let ls = layers(&pairs);
    report.final_train_loss = loss(&ls, &tr.x, &tr.y, &tr.w)?.to_scalar::<f32>()? as f64;
    report.final_validation_loss = report.curve.last().map_or(f64::NAN, |c| c.2);
    report.wall_s = t0.elapsed().as_secs_f64();
    // detach the trained weights from the optimiser's variables
    let layers = ls
        .into_iter()
        .map(|l| {
            Ok(Layer {
                weight: l.weight.copy()?.detach(),
                bias: l.bias.copy()?.detach(),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((
        Policy {
            layers,
            x_norm,
            y_norm,
            lags: spec.lags.clone(),
            clock: spec.clock,
        },
        report,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::FRAME_LEN;

    fn spec() -> InputSpec {
        InputSpec {
            lags: vec![0],
            from_s: 0.0,
            clock: false,
        }
    }

    /// Pairs whose action is a fixed nonlinear function of the state.
    fn toy(n: usize, seed: u64) -> Samples {
        let mut rng = Rng::new(seed);
        let mut s = Samples {
            d: FRAME_LEN,
            ..Samples::default()
        };
        for _ in 0..n {
            let x: Vec<f32> = (0..FRAME_LEN).map(|_| rng.normal() as f32).collect();
            for k in 0..ACTION_LEN {
                s.y.push((x[k] * x[k + 1]).tanh() + 0.5 * x[k + 9]);
            }
            s.x.extend(x);
            s.w.push(1.0);
            s.demo.push(0);
        }
        s
    }

    #[test]
    fn training_fits_what_it_can_and_is_seeded() {
        let (tr, va) = (toy(2000, 1), toy(400, 2));
        let cfg = TrainConfig {
            hidden: vec![64, 64],
            steps: 600,
            batch: 128,
            lr: 3e-3,
            seed: 5,
            eval_every: 100,
            input_noise: 0.0,
        };
        let (p, r) = train(&tr, &va, &spec(), &cfg, &mut |_, _| {}).unwrap();
        let first = r.curve[0].2;
        // an untrained network's loss is about 1 per output in normalised units (9 here)
        assert!(
            r.final_validation_loss < 0.3 * first,
            "validation {first} -> {}",
            r.final_validation_loss
        );
        let (p2, r2) = train(&tr, &va, &spec(), &cfg, &mut |_, _| {}).unwrap();
        assert_eq!(r.final_validation_loss, r2.final_validation_loss);
        let x = &va.x[..FRAME_LEN];
        assert_eq!(p.act(x).unwrap(), p2.act(x).unwrap());
    }

    #[test]
    fn a_saved_policy_loads_and_acts_the_same() {
        let (tr, va) = (toy(300, 3), toy(100, 4));
        let cfg = TrainConfig {
            hidden: vec![16],
            steps: 20,
            batch: 32,
            eval_every: 10,
            ..TrainConfig::default()
        };
        let (p, _) = train(&tr, &va, &spec(), &cfg, &mut |_, _| {}).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.safetensors");
        p.save(&f).unwrap();
        let q = Policy::load(&f).unwrap();
        assert_eq!((q.lags.clone(), q.clock), (vec![0], false));
        let x = &va.x[..FRAME_LEN];
        assert_eq!(p.act(x).unwrap(), q.act(x).unwrap());
        assert!(p.act(&x[1..]).is_err(), "a short input is refused");
        std::fs::write(&f, b"garbage").unwrap();
        assert!(Policy::load(&f).is_err());
        assert!(Policy::load(&dir.path().join("missing")).is_err());
    }
}
