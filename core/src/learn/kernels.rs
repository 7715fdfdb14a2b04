//! Which GEMM kernels the learner's matrix products run on.
//!
//! candle multiplies through the gemm crate, which picks its kernels once per process from the
//! CPU: AVX-512 where the CPU has it (we build gemm with its `x86-v4` kernels), else AVX2+FMA.
//! The two sum some products in different orders (those that reduce across lanes: gemv, the
//! small-output kernels), so the same seed gives different bits on the two kinds of CPU. The
//! learner's products therefore go through `Kernels::product`, with the kernels a run asked
//! for: `native` (gemm's own dispatch, the fastest this CPU has: the default) or `portable`
//! (AVX2+FMA, which every x86_64 CPU this project runs on has, and which every run made
//! before AVX-512 was switched on used: those runs reproduce under it, bit for bit, on any of
//! these machines).
//!
//! The k-NN search's product (`learn::knn`) always takes the native kernels: its answers are
//! exact whatever the kernels (candidates are re-measured), so only speed depends on them.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

/// Floating-point operations (2 m n k per product) of every `Kernels::product` this process
/// has run, on every thread: `acssil bench update` counts an update's work by differencing it.
static FLOPS: AtomicU64 = AtomicU64::new(0);

/// The running count behind `FLOPS`.
pub fn flops_so_far() -> u64 {
    FLOPS.load(Ordering::Relaxed)
}

/// The setting (`compute.kernels`): what a run asks for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KernelChoice {
    /// The fastest kernels this CPU has: AVX-512 where present.
    #[default]
    Native,
    /// AVX2+FMA on every x86_64 CPU: the same bits on every machine.
    Portable,
}

impl KernelChoice {
    pub fn name(self) -> &'static str {
        match self {
            KernelChoice::Native => "native",
            KernelChoice::Portable => "portable",
        }
    }
}

/// The kernels a run actually uses, resolved from a `KernelChoice` on this CPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernels {
    /// gemm's AVX-512F kernels (16 lanes).
    Avx512f,
    /// gemm's AVX2+FMA kernels (8 lanes): the portable path.
    Avx2Fma,
    /// Whatever gemm picks for this target (wasm32 SIMD, NEON, scalar): not x86_64.
    Generic,
}

impl Kernels {
    /// The kernels `choice` names on this CPU. `portable` needs AVX2 and FMA on x86_64; a CPU
    /// without them is refused with the reason rather than run on other kernels, which would
    /// not give the portable bits.
    pub fn resolve(choice: KernelChoice) -> Result<Kernels, String> {
        #[cfg(target_arch = "x86_64")]
        {
            let v3 = gemm_common::simd::V3::try_new().is_some();
            // What gemm's own dispatch checks before it takes its AVX-512 kernels.
            let v4 = std::arch::is_x86_feature_detected!("avx512f");
            match choice {
                KernelChoice::Native if v4 => Ok(Kernels::Avx512f),
                _ if v3 => Ok(Kernels::Avx2Fma),
                KernelChoice::Portable => Err("compute.kernels = \"portable\" needs a CPU with AVX2 and FMA; \
                                               this one lacks them (use \"native\")"
                    .into()),
                KernelChoice::Native => Ok(Kernels::Generic),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            // One path per target: portable and native are the same kernels here.
            let _ = choice;
            Ok(Kernels::Generic)
        }
    }

    /// The fastest kernels this CPU has.
    pub fn native() -> Kernels {
        Kernels::resolve(KernelChoice::Native).unwrap_or(Kernels::Generic)
    }

    /// The name run.json and `acssil bench` record.
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Avx512f => "avx512f",
            Kernels::Avx2Fma => "avx2-fma",
            Kernels::Generic => "generic",
        }
    }

    /// lhs[m×k] · rhs[k×n] into a new row-major [m×n], each operand read at its (row, column)
    /// strides from its first element: the call candle makes for a 2-D matmul, so the
    /// numbers are candle's on the same kernels. Refuses strides that reach outside a slice.
    pub fn product(
        self,
        (m, n, k): (usize, usize, usize),
        lhs: &[f32],
        (lhs_rs, lhs_cs): (usize, usize),
        rhs: &[f32],
        (rhs_rs, rhs_cs): (usize, usize),
    ) -> Result<Vec<f32>, String> {
        let reach = |rows: usize, cols: usize, rs: usize, cs: usize| {
            if rows == 0 || cols == 0 {
                Some(0)
            } else {
                (rows - 1).checked_mul(rs)?.checked_add((cols - 1).checked_mul(cs)?)?.checked_add(1)
            }
        };
        let fits = |r: Option<usize>, len: usize| r.is_some_and(|r| r <= len) && len <= isize::MAX as usize;
        if !fits(reach(m, k, lhs_rs, lhs_cs), lhs.len()) || !fits(reach(k, n, rhs_rs, rhs_cs), rhs.len()) {
            return Err(format!(
                "product: [{m}x{k}] at strides ({lhs_rs}, {lhs_cs}) of {} values times [{k}x{n}] at \
                 ({rhs_rs}, {rhs_cs}) of {} reaches outside its operands",
                lhs.len(),
                rhs.len()
            ));
        }
        let mut dst = vec![0f32; m.checked_mul(n).ok_or("product: output too large")?];
        if m == 0 || n == 0 {
            return Ok(dst);
        }
        FLOPS.fetch_add(2 * (m * n * k) as u64, Ordering::Relaxed);
        let (lhs_rs, lhs_cs, rhs_rs, rhs_cs) = (lhs_rs as isize, lhs_cs as isize, rhs_rs as isize, rhs_cs as isize);
        // SAFETY: every index read is within the slices (checked above), dst is m×n row-major,
        // and the AVX2 kernels are only called where `resolve` found AVX2 and FMA.
        unsafe {
            match self {
                // gemm's own dispatch takes AVX-512 wherever the CPU has it (the x86-v4
                // feature): there the portable kernels are called by hand.
                #[cfg(target_arch = "x86_64")]
                Kernels::Avx2Fma if std::arch::is_x86_feature_detected!("avx512f") => {
                    x86::avx2(m, n, k, &mut dst, lhs.as_ptr(), lhs_rs, lhs_cs, rhs.as_ptr(), rhs_rs, rhs_cs)
                }
                // Everywhere else the kernels asked for are the ones gemm's dispatch picks:
                // candle's own call, the same numbers as candle's matmul.
                _ => gemm::gemm(
                    m,
                    n,
                    k,
                    dst.as_mut_ptr(),
                    1,
                    n as isize,
                    false,
                    lhs.as_ptr(),
                    lhs_cs,
                    lhs_rs,
                    rhs.as_ptr(),
                    rhs_cs,
                    rhs_rs,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                ),
            }
        }
        Ok(dst)
    }
}

/// gemm's own driver (`gemm_basic_generic`) with its AVX2+FMA kernel table, instantiated as
/// gemm-f32 does for its run-time dispatch (`gemm_def!(f32, 2)`: 8 lanes, MR = MR_DIV_N
/// lanes), with the arguments candle passes: alpha 0, beta 1, no conjugation, one thread.
/// (The same instantiation of the AVX-512 table ran at a third of gemm's own AVX-512 speed,
/// 71 against 269 GFLOP/s at 1024-cube on a Zen 5 core, for reasons not found; the AVX2 one
/// runs as fast as gemm's and gives its bits, which `trainer/tests/kernels.rs` holds.)
#[cfg(target_arch = "x86_64")]
mod x86 {
    use gemm_common::gemm::gemm_basic_generic;
    use gemm_common::simd::V3;
    use gemm_f32::microkernel::fma::f32 as table;

    const LANES: usize = 8;

    #[allow(clippy::too_many_arguments)]
    pub unsafe fn avx2(
        m: usize,
        n: usize,
        k: usize,
        dst: &mut [f32],
        lhs: *const f32,
        lhs_rs: isize,
        lhs_cs: isize,
        rhs: *const f32,
        rhs_rs: isize,
        rhs_cs: isize,
    ) {
        let simd = V3::try_new().expect("resolved on a CPU with AVX2 and FMA");
        gemm_basic_generic::<
            _,
            f32,
            LANES,
            { table::MR_DIV_N * LANES },
            { table::NR },
            { table::MR_DIV_N },
            { table::H_M },
            { table::H_N },
        >(
            simd,
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs,
            lhs_cs,
            lhs_rs,
            rhs,
            rhs_cs,
            rhs_rs,
            0.0,
            1.0,
            false,
            false,
            false,
            |a, b, c| a * b + c,
            &table::UKR,
            &table::H_UKR,
            false,
            gemm_common::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn draw(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = crate::seed::Rng32::from_seed(seed);
        (0..n).map(|_| rng.normal()).collect()
    }

    /// Every resolvable path agrees with a plain triple loop to float tolerance, on the
    /// shapes an update uses (the horizontal kernels below 16x16 outputs, gemv, the packed
    /// path) and on a transposed operand.
    #[test]
    fn every_path_multiplies() {
        let mut paths = vec![Kernels::Generic];
        paths.extend(Kernels::resolve(KernelChoice::Native));
        paths.extend(Kernels::resolve(KernelChoice::Portable));
        for (m, n, k) in [(128, 256, 256), (128, 1, 256), (4, 3, 5), (16, 5, 32), (256, 256, 128), (1, 7, 2)] {
            let (a, b) = (draw(m * k, 1), draw(k * n, 2));
            let mut want = vec![0f64; m * n];
            for i in 0..m {
                for j in 0..n {
                    want[i * n + j] = (0..k).map(|p| a[i * k + p] as f64 * b[j * k + p] as f64).sum();
                }
            }
            for path in &paths {
                // b is stored [n, k] and read transposed, as a Linear layer reads its weights.
                let got = path.product((m, n, k), &a, (k, 1), &b, (1, k)).unwrap();
                for (g, w) in got.iter().zip(&want) {
                    assert!((*g as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()), "{path:?} {m}x{n}x{k}: {g} vs {w}");
                }
            }
        }
    }

    #[test]
    fn strides_outside_an_operand_are_refused() {
        let a = vec![1f32; 6];
        let err = Kernels::Generic.product((2, 2, 3), &a, (3, 1), &a, (1, 4)).unwrap_err();
        assert!(err.contains("outside"), "{err}");
        // [3x2] read transposed from 6 values reaches the last one exactly.
        assert_eq!(Kernels::Generic.product((2, 2, 3), &a, (3, 1), &a, (1, 3)).unwrap(), vec![3.0; 4]);
        assert!(Kernels::Generic.product((2, 2, 3), &a, (3, 1), &a, (1, 3)).is_ok());
        assert!(Kernels::Generic.product((3, 2, 3), &a, (3, 1), &a, (2, 1)).is_err());
        assert!(Kernels::Generic.product((2, 2, 3), &a, (usize::MAX, 1), &a, (2, 1)).is_err());
    }

    /// The portable path is the one every run made before the AVX-512 kernels used: gemm's
    /// own dispatch on a CPU without AVX-512. On such a CPU the two agree bit for bit. On an
    /// AVX-512 CPU they differ where the kernels reduce across lanes (a critic's one-output
    /// layer, products under 16x16 outputs); the packed path sums each output over k in order
    /// on both, so a hidden layer's product is the same bits either way.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn native_is_avx512_where_the_cpu_has_it_and_differs_from_portable_there() {
        let native = Kernels::resolve(KernelChoice::Native).unwrap();
        let portable = Kernels::resolve(KernelChoice::Portable).unwrap();
        assert_eq!(portable, Kernels::Avx2Fma);
        let avx512 = std::arch::is_x86_feature_detected!("avx512f");
        assert_eq!(native, if avx512 { Kernels::Avx512f } else { Kernels::Avx2Fma });
        let differs = |(m, n, k): (usize, usize, usize)| {
            let (a, b) = (draw(m * k, 3), draw(k * n, 4));
            let p = portable.product((m, n, k), &a, (k, 1), &b, (1, k)).unwrap();
            p != native.product((m, n, k), &a, (k, 1), &b, (1, k)).unwrap()
        };
        assert!(!differs((128, 256, 256)));
        assert_eq!(differs((128, 1, 256)), avx512, "the critic's output layer");
        assert_eq!(differs((4, 3, 256)), avx512, "a horizontal-kernel product");
    }
}
