//! Safe wrapper over `matrixmultiply::sgemm`: C = alpha * A B + beta * C,
//! with arbitrary (non-negative) row/column strides, bounds checked up front.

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

/// C (m x n, row-major, contiguous) = alpha * A (m x k) * B (k x n) + beta * C.
///
/// Panics if a view is too short for its shape and strides: these are internal
/// invariants, every caller sizes its buffers from the network shapes.
pub(crate) fn gemm(m: usize, k: usize, n: usize, alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32]) {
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
    // SAFETY: the asserts above guarantee every index sgemm touches,
    // (m-1)*rs + (k-1)*cs etc., lies inside the borrowed slices; C is a unique
    // borrow, so it does not alias A or B.
    #[allow(unsafe_code)]
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            alpha,
            a.data.as_ptr(),
            isz(a.rs),
            isz(a.cs),
            b.data.as_ptr(),
            isz(b.rs),
            isz(b.cs),
            beta,
            c.as_mut_ptr(),
            isz(n),
            1,
        );
    }
}
