//! Fused CPU kernels behind candle's custom-op hooks, for the hot loops of an update. Each
//! does, element by element and in the same order, the f32 arithmetic of the candle ops it
//! replaces, so a run gives bit for bit the numbers it gave with the plain ops (a test holds
//! the fused layer equal to matmul + broadcast_add + relu, forward and backward).

use crate::learn::kernels::Kernels;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, InplaceOp2, InplaceOp3, Layout, Result, Shape, Tensor};

/// candle's affine op on one f32 (`Tensor * f64` is `affine(mul, 0)`, `+ f64` is `affine(1, add)`).
pub fn affine(x: f32, mul: f32, add: f32) -> f32 {
    x * mul + add
}

/// The contiguous f32 values of a CPU tensor's storage.
fn f32_values<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => candle_core::bail!("{what}: needs a contiguous f32 CPU tensor"),
    }
}

fn f32_values_mut<'a>(s: &'a mut CpuStorage, l: &Layout, what: &str) -> Result<&'a mut [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&mut v[a..b]),
        _ => candle_core::bail!("{what}: needs a contiguous f32 CPU tensor"),
    }
}

/// Runs `f` compiled for the widest vectors this CPU has (AVX-512, else AVX2) where the build
/// targets x86_64's baseline SSE2 only. For the element-wise loops below: each element's
/// arithmetic is the same IEEE operations at any vector width (Rust never fuses a multiply
/// and an add, nor reorders a sum), so the numbers are bit for bit the scalar loop's.
#[inline(always)]
fn vectorized<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        #[target_feature(enable = "avx2")]
        unsafe fn avx2<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        // SAFETY: each is called only where the CPU has its instructions.
        if std::arch::is_x86_feature_detected!("avx512f") {
            return unsafe { avx512(f) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return unsafe { avx2(f) };
        }
    }
    f()
}

/// dst[i] = f(dst[i], a[i]), in place.
pub struct Map2<F>(pub &'static str, pub F);

impl<F: Fn(f32, f32) -> f32> InplaceOp2 for Map2<F> {
    fn name(&self) -> &'static str {
        self.0
    }

    fn cpu_fwd(&self, dst: &mut CpuStorage, dl: &Layout, a: &CpuStorage, al: &Layout) -> Result<()> {
        let (dst, a) = (f32_values_mut(dst, dl, self.0)?, f32_values(a, al, self.0)?);
        if dst.len() != a.len() {
            candle_core::bail!("{}: {} vs {} elements", self.0, dst.len(), a.len());
        }
        vectorized(|| dst.iter_mut().zip(a).for_each(|(d, &a)| *d = (self.1)(*d, a)));
        Ok(())
    }
}

/// dst[i] = f(dst[i], a[i], b[i]), in place.
pub struct Map3<F>(pub &'static str, pub F);

impl<F: Fn(f32, f32, f32) -> f32> InplaceOp3 for Map3<F> {
    fn name(&self) -> &'static str {
        self.0
    }

    fn cpu_fwd(
        &self,
        dst: &mut CpuStorage,
        dl: &Layout,
        a: &CpuStorage,
        al: &Layout,
        b: &CpuStorage,
        bl: &Layout,
    ) -> Result<()> {
        let dst = f32_values_mut(dst, dl, self.0)?;
        let (a, b) = (f32_values(a, al, self.0)?, f32_values(b, bl, self.0)?);
        if dst.len() != a.len() || dst.len() != b.len() {
            candle_core::bail!("{}: {} vs {} vs {} elements", self.0, dst.len(), a.len(), b.len());
        }
        vectorized(|| dst.iter_mut().zip(a.iter().zip(b)).for_each(|(d, (&a, &b))| *d = (self.1)(*d, a, b)));
        Ok(())
    }
}

/// The strides (row, column) of a 2-D f32 CPU operand, and its values from its first element.
fn matrix<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<(&'a [f32], (usize, usize))> {
    let (CpuStorage::F32(v), [rs, cs]) = (s, l.stride()) else {
        candle_core::bail!("{what}: needs a 2-D f32 CPU tensor, got {:?}", l.dims())
    };
    Ok((&v[l.start_offset()..], (*rs, *cs)))
}

fn product(
    kernels: Kernels,
    mnk: (usize, usize, usize),
    a: (&[f32], (usize, usize)),
    b: (&[f32], (usize, usize)),
) -> Result<CpuStorage> {
    kernels.product(mnk, a.0, a.1, b.0, b.1).map(CpuStorage::F32).map_err(candle_core::Error::msg)
}

/// a·b for 2-D a [m, k] and b [k, n], on the run's kernels (`learn::kernels`): candle's
/// `a.matmul(&b)`, the same call and strides and so the same numbers on the same kernels, and
/// the same backward (grad·bᵀ, aᵀ·grad).
pub struct MatMul(pub Kernels);

/// `a·b` by `MatMul`.
pub fn matmul(kernels: Kernels, a: &Tensor, b: &Tensor) -> Result<Tensor> {
    a.apply_op2(b, MatMul(kernels))
}

impl CustomOp2 for MatMul {
    fn name(&self) -> &'static str {
        "matmul"
    }

    fn cpu_fwd(&self, a: &CpuStorage, al: &Layout, b: &CpuStorage, bl: &Layout) -> Result<(CpuStorage, Shape)> {
        let ([m, k], [k2, n]) = (al.dims(), bl.dims()) else {
            candle_core::bail!("matmul: needs 2-D operands, got {:?} and {:?}", al.dims(), bl.dims())
        };
        if k != k2 {
            candle_core::bail!("matmul: [{m}, {k}] times [{k2}, {n}]");
        }
        let out = product(self.0, (*m, *n, *k), matrix(a, al, "matmul")?, matrix(b, bl, "matmul")?)?;
        Ok((out, Shape::from((*m, *n))))
    }

    fn bwd(&self, a: &Tensor, b: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        Ok((Some(matmul(self.0, grad, &b.t()?)?), Some(matmul(self.0, &a.t()?, grad)?)))
    }
}

/// x·Wᵀ for x of [rows, in] and W of [out, in] (PyTorch's layout), by the same GEMM call as
/// candle's `x.matmul(&w.t())`. Backward gives dW = gradᵀ·x directly in W's layout (candle
/// goes through xᵀ·grad and a strided transpose-add) and skips the gradient of an operand
/// that does not track one: a frozen critic's weights, a batch of states. On the run's kernels.
pub struct Linear(pub Kernels);

impl CustomOp2 for Linear {
    fn name(&self) -> &'static str {
        "linear"
    }

    fn cpu_fwd(&self, x: &CpuStorage, xl: &Layout, w: &CpuStorage, wl: &Layout) -> Result<(CpuStorage, Shape)> {
        let ([rows, fan_in], [fan_out, w_in]) = (xl.dims(), wl.dims()) else {
            candle_core::bail!("linear: needs [rows, in] and [out, in], got {:?} and {:?}", xl.dims(), wl.dims())
        };
        if fan_in != w_in {
            candle_core::bail!("linear: input of {fan_in} for weights of {w_in}");
        }
        // W read transposed at its own strides, as candle's matmul reads `w.t()`.
        let (w, (w_rs, w_cs)) = matrix(w, wl, "linear")?;
        let out = product(self.0, (*rows, *fan_out, *fan_in), matrix(x, xl, "linear")?, (w, (w_cs, w_rs)))?;
        Ok((out, Shape::from((*rows, *fan_out))))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad_x = x.track_op().then(|| matmul(self.0, grad, w)).transpose()?;
        let grad_w = w.track_op().then(|| matmul(self.0, &grad.t()?, x)).transpose()?;
        Ok((grad_x, grad_w))
    }
}

/// A linear layer's tail, `relu(h + b)` (or `h + b` for the output layer) with h = x·Wᵀ of
/// shape [rows, cols] and b of [cols], as one op: one pass forward and, backward, the mask and
/// the bias's row sum in two, where candle's broadcast_add + relu take about ten.
pub struct BiasAdd {
    pub relu: bool,
}

impl CustomOp2 for BiasAdd {
    fn name(&self) -> &'static str {
        "bias-add"
    }

    fn cpu_fwd(&self, h: &CpuStorage, hl: &Layout, b: &CpuStorage, bl: &Layout) -> Result<(CpuStorage, Shape)> {
        let (h, b) = (f32_values(h, hl, "bias-add")?, f32_values(b, bl, "bias-add")?);
        let cols = bias_cols(hl, b.len())?;
        let mut out = Vec::with_capacity(h.len());
        vectorized(|| {
            for row in h.chunks_exact(cols) {
                // relu as candle's: v.max(0)
                out.extend(row.iter().zip(b).map(|(&h, &b)| if self.relu { (h + b).max(0f32) } else { h + b }));
            }
        });
        Ok((CpuStorage::F32(out), hl.shape().clone()))
    }

    fn bwd(&self, h: &Tensor, b: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        // d(h + b)/dh is the identity; relu's derivative is 1 where h + b >= 0 (candle's ge).
        let grad_h = if self.relu { h.apply_op3_no_bwd(b, &grad, &ReluMask)? } else { grad };
        // A frozen bias (the critic's in the actor loss) needs no gradient, as in `Linear`.
        let grad_b = b.track_op().then(|| grad_h.apply_op1_no_bwd(&RowSum)).transpose()?;
        Ok((Some(grad_h), grad_b))
    }
}

fn bias_cols(hl: &Layout, cols: usize) -> Result<usize> {
    match hl.dims() {
        [_, c] if *c == cols => Ok(cols),
        dims => candle_core::bail!("bias-add: input {dims:?} with a bias of {cols}"),
    }
}

/// grad · 1[h + b >= 0], the ReLU backward of `BiasAdd`, multiplied as candle does.
struct ReluMask;

impl CustomOp3 for ReluMask {
    fn name(&self) -> &'static str {
        "relu-mask"
    }

    fn cpu_fwd(
        &self,
        h: &CpuStorage,
        hl: &Layout,
        b: &CpuStorage,
        bl: &Layout,
        g: &CpuStorage,
        gl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (h, b, g) =
            (f32_values(h, hl, "relu-mask")?, f32_values(b, bl, "relu-mask")?, f32_values(g, gl, "relu-mask")?);
        let cols = bias_cols(hl, b.len())?;
        if g.len() != h.len() {
            candle_core::bail!("relu-mask: gradient of {} for {} values", g.len(), h.len());
        }
        let mut out = Vec::with_capacity(h.len());
        vectorized(|| {
            for (row, grad) in h.chunks_exact(cols).zip(g.chunks_exact(cols)) {
                out.extend(row.iter().zip(b).zip(grad).map(|((&h, &b), &g)| g * if h + b >= 0.0 { 1.0 } else { 0.0 }));
            }
        });
        Ok((CpuStorage::F32(out), hl.shape().clone()))
    }
}

/// Column sums of a [rows, cols] tensor, adding the rows in order from zero (candle's
/// reduce-sum order).
struct RowSum;

impl CustomOp1 for RowSum {
    fn name(&self) -> &'static str {
        "row-sum"
    }

    fn cpu_fwd(&self, g: &CpuStorage, gl: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = f32_values(g, gl, "row-sum")?;
        let [_, cols] = gl.dims() else { candle_core::bail!("row-sum: needs [rows, cols], got {:?}", gl.dims()) };
        let mut sum = vec![0f32; *cols];
        // Across columns only: each column still adds its rows in order.
        vectorized(|| {
            for row in g.chunks_exact(*cols) {
                sum.iter_mut().zip(row).for_each(|(s, &v)| *s += v);
            }
        });
        Ok((CpuStorage::F32(sum), Shape::from(*cols)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// The fused layer against candle's own ops: the same outputs and the same gradients for
    /// x, W and b, bit for bit, with some pre-activations exactly zero.
    #[test]
    fn linear_and_bias_add_equal_matmul_broadcast_add_relu_bit_for_bit() {
        let dev = Device::Cpu;
        let mut rng = crate::seed::Rng32::from_seed(5);
        let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal()).collect() };
        let (rows, fan_in, cols) = (128, 27, 256);
        let x = Var::from_vec(draw(rows * fan_in), (rows, fan_in), &dev).unwrap();
        let w = Var::from_vec(draw(cols * fan_in), (cols, fan_in), &dev).unwrap();
        let mut bias = draw(cols);
        // Column 0's bias cancels row 0's product, so h + b is exactly 0 there (relu's edge).
        let h0 = x.as_tensor().matmul(&w.as_tensor().t().unwrap()).unwrap().to_vec2::<f32>().unwrap()[0][0];
        bias[0] = -h0;
        let b = Var::from_vec(bias, cols, &dev).unwrap();
        let upstream = Tensor::from_vec(draw(rows * cols), (rows, cols), &dev).unwrap();
        for relu in [true, false] {
            let h = x.as_tensor().matmul(&w.as_tensor().t().unwrap()).unwrap();
            let fused = x
                .as_tensor()
                .apply_op2(
                    w.as_tensor(),
                    Linear(
                        crate::learn::kernels::Kernels::resolve(crate::learn::kernels::KernelChoice::Native).unwrap(),
                    ),
                )
                .unwrap()
                .apply_op2(b.as_tensor(), BiasAdd { relu })
                .unwrap();
            let mut plain = h.broadcast_add(b.as_tensor()).unwrap();
            if relu {
                plain = plain.relu().unwrap();
            }
            assert_eq!(fused.to_vec2::<f32>().unwrap(), plain.to_vec2::<f32>().unwrap());
            let gf = (&fused * &upstream).unwrap().sum_all().unwrap().backward().unwrap();
            let gp = (&plain * &upstream).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &w, &b] {
                let (f, p) = (gf.get(v).unwrap(), gp.get(v).unwrap());
                assert_eq!(
                    f.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                    p.flatten_all().unwrap().to_vec1::<f32>().unwrap()
                );
            }
        }
    }

    #[test]
    fn in_place_maps_update_every_element() {
        let dev = Device::Cpu;
        let t = Tensor::new(&[1f32, 2.0, 3.0], &dev).unwrap();
        let a = Tensor::new(&[10f32, 20.0, 30.0], &dev).unwrap();
        t.inplace_op2(&a, &Map2("add", |t, a| t + a)).unwrap();
        assert_eq!(t.to_vec1::<f32>().unwrap(), vec![11.0, 22.0, 33.0]);
        t.inplace_op3(&a, &a, &Map3("fma", |t, a, b| t - a * b)).unwrap();
        assert_eq!(t.to_vec1::<f32>().unwrap(), vec![-89.0, -378.0, -867.0]);
        let short = Tensor::new(&[1f32], &dev).unwrap();
        assert!(t.inplace_op2(&short, &Map2("add", |t, a| t + a)).is_err(), "shapes must agree");
    }
}
