//! Single-threaded matrix products for the MLP step, and the switch that keeps them on one
//! thread.
//!
//! Why: a PPO minibatch step is ~90 % matrix products. candle 0.11's CPU matmul (the `gemm`
//! crate) splits every product over `RAYON_NUM_THREADS` threads, which scales badly at our
//! sizes (a 4096-row step: 220 ms on 1 thread, 162 ms on 2, on a 2-core AVX2 EPYC). So the
//! learner splits a minibatch's rows over threads itself (`warl_learner::ppo`), each thread
//! running its products here on its own ([`single_threaded`]): `gemm` with no parallelism.
//! The workspace enables `gemm`'s `x86-v4` feature, so on AVX-512 CPUs it runs its AVX-512
//! kernels (chosen at run time; AVX2/FMA elsewhere). A hand-written AVX-512 kernel lived here
//! until `warl bench ppo` measured it 1.36x slower than `gemm`'s (4096 rows: 215 vs 158 ms on
//! one thread, 112 vs 82 ms on two, Xeon @ 2.6 GHz with AVX-512). Outside
//! [`single_threaded`], and with `RAYON_NUM_THREADS` > 1, [`matmul`] is candle's
//! multi-threaded matmul. Results are checked against candle in the tests.

use std::cell::Cell;

use candle_core::{Storage, Tensor};

use crate::error::{PolicyError, Result};

thread_local! {
    /// Set by [`single_threaded`]: this thread's products use no other thread.
    static SINGLE: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with every matrix product of this thread on this thread alone. The learner's
/// row-split workers and the actors' batched inference run in here, so that two of them never
/// share (and wait on) rayon's global pool.
pub fn single_threaded<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SINGLE.with(|s| s.set(self.0));
        }
    }
    let _restore = Restore(SINGLE.with(|s| s.replace(true)));
    f()
}

/// `a @ b` for 2-D f32 CPU tensors of any strides: on this thread alone inside
/// [`single_threaded`], else candle's matmul.
///
/// Batch-invariant: row i of the product is the same to the bit whatever the number of rows
/// (see [`SMALL_PRODUCT`]), so a deterministic eval does not depend on how many robots share
/// its batch.
pub fn matmul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let (m, n) = (a.dim(0)?, b.dim(1)?);
    if m > 0 && n > 0 && (m == 1 || m * n <= SMALL_PRODUCT) {
        // Zero rows up to just past gemm's small-product and one-row paths, then cut back.
        let rows = (SMALL_PRODUCT / n + 1).max(2);
        let padded = a.pad_with_zeros(0, 0, rows - m)?;
        return Ok(product(&padded, b)?.narrow(0, 0, m)?);
    }
    product(a, b)
}

/// gemm 0.19 computes a product with at most this many outputs (m x n) by another kernel,
/// one that sums each dot product in a different order (gemm-common's `gemm_basic_generic`,
/// `m * n <= 16 * 16`), and a one-row product by its gemv. Measured: pi_j's 12-wide output
/// layer gave other bits for batches of 1-21 rows than for 22 or more. [`matmul`] pads such
/// products past both.
pub const SMALL_PRODUCT: usize = 16 * 16;

fn product(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    if SINGLE.with(|s| s.get()) {
        matmul_gemm_serial(a, b)
    } else {
        Ok(a.matmul(b)?)
    }
}

/// `gemm` (candle's own kernel crate) with no parallelism, whatever `RAYON_NUM_THREADS` says.
fn matmul_gemm_serial(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let (m, k) = a.dims2()?;
    let (k2, n) = b.dims2()?;
    if k != k2 || a.dtype() != candle_core::DType::F32 || b.dtype() != candle_core::DType::F32 {
        return Ok(a.matmul(b)?);
    }
    let (sa, la) = a.storage_and_layout();
    let (sb, lb) = b.storage_and_layout();
    let (Storage::Cpu(ca), Storage::Cpu(cb)) = (&*sa, &*sb) else {
        return Ok(a.matmul(b)?);
    };
    let (da, db) = (ca.as_slice::<f32>()?, cb.as_slice::<f32>()?);
    // Bounds-check both views before handing raw pointers to the kernel.
    let va = View::new(da, la.start_offset(), m.max(1), k.max(1), la.stride())?;
    let vb = View::new(db, lb.start_offset(), k.max(1), n.max(1), lb.stride())?;
    let mut c = vec![0.0f32; m * n];
    if m > 0 && n > 0 && k > 0 {
        // SAFETY: both views are in bounds for m x k and k x n at their strides (checked
        // above); `c` is a contiguous m x n row-major buffer; read_dst = false so alpha and
        // c's contents are ignored.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                false,
                va.data.as_ptr().add(va.off),
                va.cs as isize,
                va.rs as isize,
                vb.data.as_ptr().add(vb.off),
                vb.cs as isize,
                vb.rs as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
    drop((sa, sb));
    Ok(Tensor::from_vec(c, (m, n), a.device())?)
}

/// A strided matrix view: element (i, j) at `off + i * rs + j * cs`.
struct View<'a> {
    data: &'a [f32],
    off: usize,
    rs: usize,
    cs: usize,
}

impl<'a> View<'a> {
    fn new(
        data: &'a [f32],
        off: usize,
        rows: usize,
        cols: usize,
        stride: &[usize],
    ) -> Result<Self> {
        let (rs, cs) = (stride[0], stride[1]);
        let last = off + (rows - 1) * rs + (cols - 1) * cs;
        if last >= data.len() {
            return Err(PolicyError::InvalidInput(
                "matmul view out of bounds".into(),
            ));
        }
        Ok(Self { data, off, rs, cs })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// The serial `gemm` path (every CPU) and the thread-local switch.
    #[test]
    fn serial_gemm_matches_candle_and_the_switch_is_scoped() {
        let d = Device::Cpu;
        for (m, k, n) in [(37, 45, 50), (200, 400, 33), (1, 227, 512), (64, 1, 40)] {
            let a = Tensor::randn(0f32, 1.0, (m, k), &d).unwrap();
            let b = Tensor::randn(0f32, 1.0, (n, k), &d).unwrap().t().unwrap();
            let want: Vec<f32> = a
                .matmul(&b)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            let scale = want.iter().fold(1.0f32, |s, x| s.max(x.abs()));
            let got: Vec<f32> = single_threaded(|| matmul(&a, &b))
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            let serial: Vec<f32> = matmul_gemm_serial(&a, &b)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            for ((g, s), w) in got.iter().zip(&serial).zip(&want) {
                assert!((g - w).abs() <= 1e-5 * scale, "{m}x{k}x{n}: {g} vs {w}");
                assert!((s - w).abs() <= 1e-5 * scale, "{m}x{k}x{n}: {s} vs {w}");
            }
        }
        assert!(!SINGLE.with(|s| s.get()));
        single_threaded(|| {
            assert!(SINGLE.with(|s| s.get()));
            single_threaded(|| ());
            assert!(
                SINGLE.with(|s| s.get()),
                "a nested scope restores, not clears"
            );
        });
        assert!(!SINGLE.with(|s| s.get()), "the switch ends with its scope");
    }
}
