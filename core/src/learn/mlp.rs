//! The actor and critic networks on candle: 4 linear layers (3 hidden of 256, ReLU), PyTorch's
//! default initialisation drawn from our own seeded RNG, Polyak targets.

use candle_core::{DType, Device, Result, Tensor, Var};

use crate::learn::kernels::Kernels;
use crate::learn::ops::{affine, BiasAdd, Linear, Map2, Map3};
use crate::seed::Rng32;

/// A multilayer perceptron: Linear-ReLU-...-Linear. Weights are [out, in] as in PyTorch.
#[derive(Debug)]
pub struct Mlp {
    pub layers: Vec<(Var, Var)>,
    /// The kernels every product of this net runs on (`compute.kernels`).
    pub kernels: Kernels,
}

impl Mlp {
    /// Layer sizes, e.g. [22, 256, 256, 256, 5]. Weights and biases ~ U(±1/sqrt(fan_in)).
    pub fn new(sizes: &[usize], kernels: Kernels, rng: &mut Rng32, device: &Device) -> Result<Mlp> {
        let mut layers = vec![];
        for w in sizes.windows(2) {
            let (fan_in, fan_out) = (w[0], w[1]);
            let bound = 1.0 / (fan_in as f32).sqrt();
            let draw = |n: usize, rng: &mut Rng32| -> Vec<f32> { (0..n).map(|_| rng.uniform(-bound, bound)).collect() };
            let weight = Tensor::from_vec(draw(fan_in * fan_out, rng), (fan_out, fan_in), device)?;
            let bias = Tensor::from_vec(draw(fan_out, rng), fan_out, device)?;
            layers.push((Var::from_tensor(&weight)?, Var::from_tensor(&bias)?));
        }
        Ok(Mlp { layers, kernels })
    }

    /// An independent copy (the target network at start).
    pub fn duplicate(&self) -> Result<Mlp> {
        let copy = |v: &Var| Var::from_tensor(&v.as_tensor().copy()?);
        let layers = self.layers.iter().map(|(w, b)| Ok((copy(w)?, copy(b)?))).collect::<Result<_>>()?;
        Ok(Mlp { layers, kernels: self.kernels })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_with(x, |t| t.clone())
    }

    /// The forward pass with the parameters cut from the graph: gradients reach `x` but no
    /// parameter (the actor's loss needs dQ/da, never the critic's own gradients).
    pub fn forward_frozen(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_with(x, |t| t.detach())
    }

    /// Linear-Tanh-...-Linear (AMP's discriminator).
    pub fn forward_tanh(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_tanh_with(x, |t| t.clone())
    }

    pub fn forward_tanh_frozen(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_tanh_with(x, |t| t.detach())
    }

    fn forward_tanh_with(&self, x: &Tensor, param: impl Fn(&Tensor) -> Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h
                .apply_op2(&param(w.as_tensor()), Linear(self.kernels))?
                .apply_op2(&param(b.as_tensor()), BiasAdd { relu: false })?;
            if i < last {
                h = h.tanh()?;
            }
        }
        Ok(h)
    }

    fn forward_with(&self, x: &Tensor, param: impl Fn(&Tensor) -> Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h
                .apply_op2(&param(w.as_tensor()), Linear(self.kernels))?
                .apply_op2(&param(b.as_tensor()), BiasAdd { relu: i < last })?;
        }
        Ok(h)
    }

    pub fn vars(&self) -> Vec<Var> {
        self.layers.iter().flat_map(|(w, b)| [w.clone(), b.clone()]).collect()
    }

    /// target <- (1 - tau) target + tau source, for every parameter, in place.
    pub fn polyak_from(&self, source: &Mlp, tau: f64) -> Result<()> {
        let (keep, take) = ((1.0 - tau) as f32, tau as f32);
        for (t, s) in self.vars().iter().zip(source.vars()) {
            t.as_tensor()
                .inplace_op2(s.as_tensor(), &Map2("polyak", |t, s| affine(t, keep, 0.0) + affine(s, take, 0.0)))?;
        }
        Ok(())
    }

    /// Parameters as flat f32 vectors, in `vars()` order.
    pub fn to_vecs(&self) -> Result<Vec<Vec<f32>>> {
        self.vars().iter().map(|v| v.as_tensor().flatten_all()?.to_vec1::<f32>()).collect()
    }

    /// Overwrites every parameter from flat vectors in `vars()` order.
    pub fn load_vecs(&self, values: &[Vec<f32>]) -> Result<()> {
        for (v, x) in self.vars().iter().zip(values) {
            v.set(&Tensor::from_slice(x, v.shape(), v.device())?)?;
        }
        Ok(())
    }

    /// Parameter shapes in `vars()` order.
    pub fn shapes(&self) -> Vec<Vec<usize>> {
        self.vars().iter().map(|v| v.dims().to_vec()).collect()
    }
}

/// Appends `vars` as `prefix.0`, `prefix.1`, ... (the names checkpoints store them under).
pub fn add_named(named: &mut Vec<(String, Var)>, prefix: &str, vars: Vec<Var>) {
    named.extend(vars.into_iter().enumerate().map(|(i, v)| (format!("{prefix}.{i}"), v)));
}

/// Adam (Kingma & Ba), the same update as candle-nn's AdamW with no weight decay; written
/// here because exact resume needs the moments, which candle-nn keeps private.
#[derive(Debug)]
pub struct Adam {
    pub vars: Vec<Var>,
    pub m: Vec<Var>,
    pub v: Vec<Var>,
    pub t: u64,
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Adam {
    pub fn new(vars: Vec<Var>, lr: f64) -> Result<Adam> {
        let zeros = |v: &Var| Var::zeros(v.shape(), DType::F32, v.device());
        let m = vars.iter().map(zeros).collect::<Result<_>>()?;
        let v = vars.iter().map(zeros).collect::<Result<_>>()?;
        Ok(Adam { vars, m, v, t: 0, lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 })
    }

    /// One Adam step, in place: three fused passes per parameter instead of a dozen tensor
    /// ops. Each f32 operation is the one candle's ops did, in the same order, so the numbers
    /// are bit for bit those of `t * b1 + g * (1 - b1)` etc. written with tensors.
    pub fn step(&mut self, grads: &candle_core::backprop::GradStore) -> Result<()> {
        self.t += 1;
        let scale_m = (1.0 / (1.0 - self.beta1.powi(self.t as i32))) as f32;
        let scale_v = (1.0 / (1.0 - self.beta2.powi(self.t as i32))) as f32;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let (one_b1, one_b2) = ((1.0 - self.beta1) as f32, (1.0 - self.beta2) as f32);
        let (eps, lr) = (self.eps as f32, self.lr as f32);
        for ((theta, m), v) in self.vars.iter().zip(&self.m).zip(&self.v) {
            let Some(g) = grads.get(theta) else { continue };
            let g = g.contiguous()?;
            m.as_tensor().inplace_op2(&g, &Map2("adam.m", |m, g| affine(m, b1, 0.0) + affine(g, one_b1, 0.0)))?;
            v.as_tensor().inplace_op2(&g, &Map2("adam.v", |v, g| affine(v, b2, 0.0) + affine(g * g, one_b2, 0.0)))?;
            let update = |theta: f32, m: f32, v: f32| {
                let step = affine(m, scale_m, 0.0) / affine(affine(v, scale_v, 0.0).sqrt(), 1.0, eps);
                theta - affine(step, lr, 0.0)
            };
            theta.as_tensor().inplace_op3(m.as_tensor(), v.as_tensor(), &Map3("adam.theta", update))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn init_bounds_shapes_and_seed() {
        let dev = Device::Cpu;
        let a = Mlp::new(&[4, 8, 2], Kernels::Generic, &mut Rng32::from_seed(1), &dev).unwrap();
        let b = Mlp::new(&[4, 8, 2], Kernels::Generic, &mut Rng32::from_seed(1), &dev).unwrap();
        assert_eq!(a.shapes(), vec![vec![8, 4], vec![8], vec![2, 8], vec![2]]);
        assert_eq!(a.to_vecs().unwrap(), b.to_vecs().unwrap());
        let w0 = &a.to_vecs().unwrap()[0];
        assert!(w0.iter().all(|w| w.abs() <= 0.5), "1/sqrt(4)");
        assert!(w0.iter().any(|w| w.abs() > 0.3));
    }

    #[test]
    fn polyak_worked_numbers() {
        let dev = Device::Cpu;
        let src = Mlp::new(&[1, 1], Kernels::Generic, &mut Rng32::from_seed(1), &dev).unwrap();
        let tgt = Mlp::new(&[1, 1], Kernels::Generic, &mut Rng32::from_seed(2), &dev).unwrap();
        src.load_vecs(&[vec![1.0], vec![2.0]]).unwrap();
        tgt.load_vecs(&[vec![0.0], vec![4.0]]).unwrap();
        tgt.polyak_from(&src, 0.25).unwrap();
        assert_eq!(tgt.to_vecs().unwrap(), vec![vec![0.25], vec![3.5]]);
    }

    /// The fused in-place Adam and Polyak give bit for bit what the same formulas written with
    /// candle tensor ops give, over several steps with random gradients.
    #[test]
    fn fused_adam_and_polyak_equal_the_tensor_formulas() {
        let dev = Device::Cpu;
        let net = Mlp::new(&[3, 4, 2], Kernels::Generic, &mut Rng32::from_seed(4), &dev).unwrap();
        let target = net.duplicate().unwrap();
        let mut opt = Adam::new(net.vars(), 1e-3).unwrap();
        let mut params = net.to_vecs().unwrap();
        let mut target_params = params.clone();
        let (mut m, mut v): (Vec<Tensor>, Vec<Tensor>) =
            net.vars().iter().map(|p| (p.zeros_like().unwrap(), p.zeros_like().unwrap())).unzip();
        let mut rng = Rng32::from_seed(9);
        for t in 1..=5 {
            let x = Tensor::from_vec((0..6).map(|_| rng.normal()).collect::<Vec<f32>>(), (2, 3), &dev).unwrap();
            let grads = net.forward(&x).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
            let (scale_m, scale_v) = (1.0 / (1.0 - 0.9f64.powi(t)), 1.0 / (1.0 - 0.999f64.powi(t)));
            for (i, var) in net.vars().iter().enumerate() {
                let g = grads.get(var).unwrap();
                let theta = Tensor::from_slice(&params[i], var.shape(), &dev).unwrap();
                m[i] = ((&m[i] * 0.9).unwrap() + (g * (1.0 - 0.9)).unwrap()).unwrap();
                v[i] = ((&v[i] * 0.999).unwrap() + (g.sqr().unwrap() * (1.0 - 0.999)).unwrap()).unwrap();
                let step = ((&m[i] * scale_m).unwrap() / ((&v[i] * scale_v).unwrap().sqrt().unwrap() + 1e-8).unwrap())
                    .unwrap();
                params[i] = (theta - (step * 1e-3).unwrap()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                let tp = Tensor::from_slice(&target_params[i], var.shape(), &dev).unwrap();
                let sp = Tensor::from_slice(&params[i], var.shape(), &dev).unwrap();
                let next = ((tp * (1.0 - 0.005)).unwrap() + (sp * 0.005).unwrap()).unwrap();
                target_params[i] = next.flatten_all().unwrap().to_vec1().unwrap();
            }
            opt.step(&grads).unwrap();
            target.polyak_from(&net, 0.005).unwrap();
            assert_eq!(net.to_vecs().unwrap(), params, "Adam, step {t}");
            assert_eq!(target.to_vecs().unwrap(), target_params, "Polyak, step {t}");
        }
    }

    #[test]
    fn adam_first_step_moves_by_lr() {
        // With bias correction the first Adam step is lr * sign(g) (up to eps).
        let dev = Device::Cpu;
        let net = Mlp::new(&[1, 1], Kernels::Generic, &mut Rng32::from_seed(3), &dev).unwrap();
        net.load_vecs(&[vec![1.0], vec![0.0]]).unwrap();
        let mut opt = Adam::new(net.vars(), 0.1).unwrap();
        let x = Tensor::new(&[[2.0f32]], &dev).unwrap();
        let loss = net.forward(&x).unwrap().sqr().unwrap().sum_all().unwrap();
        opt.step(&loss.backward().unwrap()).unwrap();
        let p = net.to_vecs().unwrap();
        assert!((p[0][0] - 0.9).abs() < 1e-6 && (p[1][0] + 0.1).abs() < 1e-6, "{p:?}");
    }
}
