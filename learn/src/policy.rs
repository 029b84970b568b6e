//! The trained policy: an MLP `π(s)` (ReLU hidden layers, linear output) between the
//! dataset's normalisation of its input and of its output, saved as one safetensors file.
//!
//! The file's tensors (f32 unless said), named so a PyTorch `nn.Sequential` of `Linear` and
//! `ReLU` loads the layers (`safetensors.torch.load_file`):
//! `layers.{k}.weight` (`out × in`), `layers.{k}.bias`; `norm.x_mean`, `norm.x_std` (input),
//! `norm.y_mean`, `norm.y_std` (output); `config.lags` (i64: the input's frames, ticks back),
//! `config.clock` (i64, 1: the phase clock follows the frames) and `config.frame_len` (i64). The action is `y = y_mean + y_std · net((x − x_mean) /
//! x_std)`: the joint angle commands, rad.

use crate::features::{ACTION_LEN, FRAME_LEN};
use anyhow::{Context, Result, bail};
use candle_core::{DType, Device, Module, Tensor};
use std::collections::HashMap;
use std::path::Path;

/// Mean and standard deviation of each column (a std below 1e-6 counts as 1: a constant
/// column).
#[derive(Clone, Debug)]
pub struct Norm {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Norm {
    /// The statistics of the `rows × d` matrix `v`, each row weighted by `w`.
    pub fn of(v: &[f32], d: usize, w: &[f32]) -> Norm {
        let n = v.len() / d;
        let sw: f64 = w.iter().map(|x| *x as f64).sum();
        let mut mean = vec![0f64; d];
        for r in 0..n {
            for c in 0..d {
                mean[c] += w[r] as f64 * v[r * d + c] as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= sw);
        let mut var = vec![0f64; d];
        for r in 0..n {
            for c in 0..d {
                let e = v[r * d + c] as f64 - mean[c];
                var[c] += w[r] as f64 * e * e;
            }
        }
        Norm {
            mean: mean.iter().map(|m| *m as f32).collect(),
            std: var
                .iter()
                .map(|s| {
                    let s = (s / sw).sqrt() as f32;
                    if s < 1e-6 { 1.0 } else { s }
                })
                .collect(),
        }
    }

    /// `(v − mean) / std`, in place, for rows of length `mean.len()`.
    pub fn apply(&self, v: &mut [f32]) {
        let d = self.mean.len();
        for (k, x) in v.iter_mut().enumerate() {
            *x = (*x - self.mean[k % d]) / self.std[k % d];
        }
    }
}

/// One dense layer.
#[derive(Clone, Debug)]
pub struct Layer {
    pub weight: Tensor,
    pub bias: Tensor,
}

/// The network and its normalisation.
#[derive(Clone, Debug)]
pub struct Policy {
    pub layers: Vec<Layer>,
    pub x_norm: Norm,
    pub y_norm: Norm,
    /// The input's frames, ticks back from the current one.
    pub lags: Vec<usize>,
    /// Whether the phase clock follows them (see `dataset::InputSpec::clock`).
    pub clock: bool,
}

impl Policy {
    /// The network on a batch of normalised inputs (`b × d`), normalised outputs.
    pub fn forward(layers: &[Layer], x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        for (k, l) in layers.iter().enumerate() {
            h = candle_nn::Linear::new(l.weight.clone(), Some(l.bias.clone())).forward(&h)?;
            if k + 1 < layers.len() {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    pub fn input_len(&self) -> usize {
        self.lags.len() * FRAME_LEN + usize::from(self.clock)
    }

    /// The action for one input (the stacked frames, see [`crate::features::stack`]): the
    /// joint angle commands (abduction, MCP, PIP of thumb, index, middle), rad.
    pub fn act(&self, input: &[f32]) -> Result<[f32; ACTION_LEN]> {
        if input.len() != self.input_len() {
            bail!(
                "the policy takes {} inputs, got {}",
                self.input_len(),
                input.len()
            );
        }
        let mut x = input.to_vec();
        self.x_norm.apply(&mut x);
        let t = Tensor::from_vec(x, (1, self.input_len()), &Device::Cpu)?;
        let y = Policy::forward(&self.layers, &t)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let mut out = [0f32; ACTION_LEN];
        for k in 0..ACTION_LEN {
            out[k] = self.y_norm.mean[k] + self.y_norm.std[k] * y[k];
        }
        Ok(out)
    }

    /// Write the policy as safetensors (see the module's documentation for the names).
    pub fn save(&self, path: &Path) -> Result<()> {
        let dev = Device::Cpu;
        let mut m: HashMap<String, Tensor> = HashMap::new();
        for (k, l) in self.layers.iter().enumerate() {
            m.insert(format!("layers.{}.weight", 2 * k), l.weight.clone());
            m.insert(format!("layers.{}.bias", 2 * k), l.bias.clone());
        }
        let v = |x: &[f32]| Tensor::from_vec(x.to_vec(), x.len(), &dev);
        m.insert("norm.x_mean".into(), v(&self.x_norm.mean)?);
        m.insert("norm.x_std".into(), v(&self.x_norm.std)?);
        m.insert("norm.y_mean".into(), v(&self.y_norm.mean)?);
        m.insert("norm.y_std".into(), v(&self.y_norm.std)?);
        let lags: Vec<i64> = self.lags.iter().map(|l| *l as i64).collect();
        m.insert(
            "config.lags".into(),
            Tensor::from_vec(lags, self.lags.len(), &dev)?,
        );
        m.insert(
            "config.clock".into(),
            Tensor::from_vec(vec![i64::from(self.clock)], 1, &dev)?,
        );
        m.insert(
            "config.frame_len".into(),
            Tensor::from_vec(vec![FRAME_LEN as i64], 1, &dev)?,
        );
        candle_core::safetensors::save(&m, path)
            .with_context(|| format!("writing {}", path.display()))
    }

    /// Read a policy [`Policy::save`] wrote; a file of another layout is refused.
    pub fn load(path: &Path) -> Result<Policy> {
        let mut m = candle_core::safetensors::load(path, &Device::Cpu)
            .with_context(|| format!("reading the policy {}", path.display()))?;
        let mut take = |name: &str| {
            m.remove(name)
                .with_context(|| format!("{}: no tensor {name}", path.display()))
        };
        let frame_len = take("config.frame_len")?
            .to_dtype(DType::I64)?
            .to_vec1::<i64>()?;
        if frame_len != [FRAME_LEN as i64] {
            bail!(
                "{}: made for a state frame of {frame_len:?} values, this build's is {FRAME_LEN}",
                path.display()
            );
        }
        let lags: Vec<usize> = take("config.lags")?
            .to_dtype(DType::I64)?
            .to_vec1::<i64>()?
            .into_iter()
            .map(|l| usize::try_from(l).context("a negative lag"))
            .collect::<Result<_>>()?;
        let clock = take("config.clock")?
            .to_dtype(DType::I64)?
            .to_vec1::<i64>()?
            == [1];
        let vec = |t: Tensor| -> Result<Vec<f32>> { Ok(t.to_dtype(DType::F32)?.to_vec1()?) };
        let x_norm = Norm {
            mean: vec(take("norm.x_mean")?)?,
            std: vec(take("norm.x_std")?)?,
        };
        let y_norm = Norm {
            mean: vec(take("norm.y_mean")?)?,
            std: vec(take("norm.y_std")?)?,
        };
        let mut layers = Vec::new();
        let mut k = 0;
        loop {
            let (Ok(weight), Ok(bias)) = (
                take(&format!("layers.{k}.weight")),
                take(&format!("layers.{k}.bias")),
            ) else {
                break;
            };
            layers.push(Layer {
                weight: weight.to_dtype(DType::F32)?,
                bias: bias.to_dtype(DType::F32)?,
            });
            k += 2;
        }
        let d = lags.len() * FRAME_LEN + usize::from(clock);
        let mut width = d;
        for (i, l) in layers.iter().enumerate() {
            let (o, inp) = l.weight.dims2()?;
            if inp != width || l.bias.dims1()? != o {
                bail!(
                    "{}: layer {i} does not fit the one before it",
                    path.display()
                );
            }
            width = o;
        }
        if layers.is_empty()
            || width != ACTION_LEN
            || x_norm.mean.len() != d
            || x_norm.std.len() != d
            || y_norm.mean.len() != ACTION_LEN
            || y_norm.std.len() != ACTION_LEN
        {
            bail!("{}: not a dexlink policy of this layout", path.display());
        }
        Ok(Policy {
            layers,
            x_norm,
            y_norm,
            lags,
            clock,
        })
    }
}
