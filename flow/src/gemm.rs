//! Safe wrapper over the `gemm` crates' f32 kernel (`gemm-f32`: AVX2/AVX-512, optional rayon threading):
//! C = alpha * A B + beta * C, with arbitrary (non-negative) row/column strides, bounds
//! checked up front. `threads` > 1 lets the kernel split one product across rayon workers.

/// A strided matrix view: `rows x cols`, element (r, c) at `r * rs + c * cs`.
#[derive(Clone, Copy)]
pub(crate) struct Mat<'a> {
    pub data: &'a [f32],
    pub rs: usize,
    pub cs: usize,
}

fn max_index(rows: usize, cols: usize, rs: usize, cs: usize) -> usize {
    (rows - 1) * rs + (cols - 1) * cs
}

/// C (m x n, row-major, contiguous) = alpha * A (m x k) * B (k x n) + beta * C, one thread.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(m: usize, k: usize, n: usize, alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32]) {
    gemm_par(m, k, n, alpha, a, b, beta, c, 1)
}

/// [`gemm`] on up to `threads` threads (rayon).
///
/// Panics if a view is too short for its shape and strides: these are internal
/// invariants, every caller sizes its buffers from the network shapes.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_par(m: usize, k: usize, n: usize, alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32], threads: usize) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(c.len() >= m * n, "gemm: C too short");
    if k == 0 {
        for x in &mut c[..m * n] {
            *x *= beta;
        }
        return;
    }
    assert!(max_index(m, k, a.rs, a.cs) < a.data.len(), "gemm: A too short");
    assert!(max_index(k, n, b.rs, b.cs) < b.data.len(), "gemm: B too short");
    let isz = |x: usize| x as isize;
    let par = if threads > 1 { gemm_common::Parallelism::Rayon(threads) } else { gemm_common::Parallelism::None };
    // The f32 kernel of the `gemm` crate, called as `gemm::gemm` calls it for a row-major C:
    // the kernel prefers a column-major destination, so it computes C^T = B^T A^T (the
    // operands swapped, every stride transposed). `gemm` itself would also build its c32,
    // c64 and f64 kernels, which nothing here uses.
    // SAFETY: the asserts above guarantee every index the kernel touches,
    // (m-1)*rs + (k-1)*cs etc., lies inside the borrowed slices; C is a unique
    // borrow, so it does not alias A or B. The kernel computes dst = alpha_dst * dst +
    // beta_prod * lhs rhs, reading dst only when `read_dst`.
    #[allow(unsafe_code)]
    unsafe {
        gemm_f32::gemm::f32::get_gemm_fn()(
            n,
            m,
            k,
            c.as_mut_ptr(),
            isz(n),
            1,
            beta != 0.0,
            b.data.as_ptr(),
            isz(b.rs),
            isz(b.cs),
            a.data.as_ptr(),
            isz(a.rs),
            isz(a.cs),
            beta,
            alpha,
            false,
            false,
            false,
            par,
        );
    }
}

/// Sum of a[i] * b[i] with 16 independent lanes (vectorises without fast-math).
#[inline]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let (ac, bc) = (a.chunks_exact(16), b.chunks_exact(16));
    let (ar, br) = (ac.remainder(), bc.remainder());
    for (x, y) in ac.zip(bc) {
        for l in 0..16 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_naive_product_with_strides_and_accumulation() {
        let (m, k, n) = (37, 19, 45);
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 7919) % 13) as f32 * 0.1 - 0.6).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 104729) % 17) as f32 * 0.05 - 0.4).collect();
        for threads in [1, 2] {
            // A row-major, B given transposed (n x k storage viewed with rs 1, cs k).
            let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            let mut c: Vec<f32> = vec![0.5; m * n];
            gemm_par(m, k, n, 2.0, Mat { data: &a, rs: k, cs: 1 }, Mat { data: &bt, rs: 1, cs: k }, 1.0, &mut c, threads);
            for r in 0..m {
                for j in 0..n {
                    let s: f32 = (0..k).map(|q| a[r * k + q] * b[q * n + j]).sum();
                    assert!((c[r * n + j] - (0.5 + 2.0 * s)).abs() < 1e-4, "{r} {j}");
                }
            }
        }
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// Prints GFLOP/s of the three product shapes of a 256-wide layer on 2300 rows.
    #[test]
    #[ignore]
    fn layer_shapes() {
        let (n, i, o) = (2300, 256, 256);
        let x = vec![0.5f32; n * i];
        let w = vec![0.25f32; o * i];
        let d = vec![0.1f32; n * o];
        let mut y = vec![0.0f32; n * o];
        let mut gw = vec![0.0f32; o * i];
        let mut dp = vec![0.0f32; n * i];
        let time = |f: &mut dyn FnMut()| {
            let mut best = f64::MAX;
            for _ in 0..20 {
                let t = std::time::Instant::now();
                f();
                best = best.min(t.elapsed().as_secs_f64());
            }
            2.0 * (n * i * o) as f64 / best / 1e9
        };
        let fwd = time(&mut || gemm(n, i, o, 1.0, Mat { data: &x, rs: i, cs: 1 }, Mat { data: &w, rs: 1, cs: i }, 0.0, &mut y));
        let dw = time(&mut || gemm(o, n, i, 1.0, Mat { data: &d, rs: 1, cs: o }, Mat { data: &x, rs: i, cs: 1 }, 1.0, &mut gw));
        let dwt = time(&mut || gemm(i, n, o, 1.0, Mat { data: &x, rs: 1, cs: i }, Mat { data: &d, rs: o, cs: 1 }, 1.0, &mut gw));
        let dx = time(&mut || gemm(n, o, i, 1.0, Mat { data: &d, rs: o, cs: 1 }, Mat { data: &w, rs: i, cs: 1 }, 0.0, &mut dp));
        eprintln!("GFLOP/s forward {fwd:.1}, dW {dw:.1}, dW^T {dwt:.1}, dX {dx:.1}");
        let i = 20;
        let x0 = vec![0.5f32; n * i];
        let mut gw0 = vec![0.0f32; o * i];
        let t = std::time::Instant::now();
        for _ in 0..20 {
            gemm(o, n, i, 1.0, Mat { data: &d, rs: 1, cs: o }, Mat { data: &x0, rs: i, cs: 1 }, 1.0, &mut gw0);
        }
        let dw0 = t.elapsed().as_secs_f64() / 20.0;
        let t = std::time::Instant::now();
        for _ in 0..20 {
            gemm(i, n, o, 1.0, Mat { data: &x0, rs: 1, cs: i }, Mat { data: &d, rs: o, cs: 1 }, 1.0, &mut gw0);
        }
        let dw0t = t.elapsed().as_secs_f64() / 20.0;
        eprintln!("dW0 (256 x 2300 x 20): {:.2} ms, as dW0^T: {:.2} ms", dw0 * 1e3, dw0t * 1e3);
    }
}
