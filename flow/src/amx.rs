//! bf16 matrix products on Intel AMX (x86-64, Linux), for the decision's hidden layers:
//! C (rows x n, f32) = A (rows x k, bf16) B^T with B (n x k) packed once into AMX's
//! pair-interleaved ("VNNI") layout. Inputs are rounded to bf16 (8-bit mantissa), products
//! accumulate in f32. Used only where a policy's [`crate::par::Engine`] asks for it and
//! [`available`] says the CPU and the kernel allow it; the f32 path is the reference (the
//! tests compare the two sampling distributions).

/// f32 -> bf16, round to nearest even.
#[inline(always)]
pub(crate) fn to_bf16(x: f32) -> u16 {
    let b = x.to_bits();
    let round = ((b >> 16) & 1) + 0x7FFF;
    (b.wrapping_add(round) >> 16) as u16
}

/// Whether AMX bf16 tiles can be used by this process (asked once; on Linux this also
/// requests the tile-data permission from the kernel).
pub(crate) fn available() -> bool {
    static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *OK.get_or_init(imp::init)
}

/// Weights `w` (`n x k`, row-major, as in `nn.Linear`) packed for [`matmul_bt`]:
/// element (p, j, e) at `(p * n + j) * 2 + e` is bf16(w[j][2p + e]).
pub(crate) fn pack_weight(w: &[f32], n: usize, k: usize) -> Vec<u16> {
    assert!(k.is_multiple_of(2) && w.len() == n * k);
    let mut out = vec![0u16; n * k];
    for p in 0..k / 2 {
        for j in 0..n {
            out[(p * n + j) * 2] = to_bf16(w[j * k + 2 * p]);
            out[(p * n + j) * 2 + 1] = to_bf16(w[j * k + 2 * p + 1]);
        }
    }
    out
}

/// Shapes the kernel handles: rows, k and n multiples of 32.
pub(crate) fn fits(k: usize, n: usize) -> bool {
    k.is_multiple_of(32) && n.is_multiple_of(32) && k > 0 && n > 0
}

/// C = A B^T: `a` is `rows x k` bf16 row-major, `b` from [`pack_weight`] (`n x k`), `c` is
/// `rows x n` f32 row-major. Requires [`available`], `rows`, `k`, `n` multiples of 32.
pub(crate) fn matmul_bt(rows: usize, k: usize, n: usize, a: &[u16], b: &[u16], c: &mut [f32]) {
    assert!(available(), "AMX not available");
    assert!(rows.is_multiple_of(32) && fits(k, n), "AMX shapes must be multiples of 32");
    assert!(a.len() >= rows * k && b.len() >= n * k && c.len() >= rows * n, "AMX buffers too short");
    imp::matmul_bt(rows, k, n, a, b, c);
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[allow(unsafe_code)]
mod imp {
    use std::arch::asm;

    pub(super) fn init() -> bool {
        // CPUID.(7,0):EDX bit 24 = AMX-TILE, bit 22 = AMX-BF16.
        let r = std::arch::x86_64::__cpuid_count(7, 0);
        if r.edx & (1 << 24) == 0 || r.edx & (1 << 22) == 0 {
            return false;
        }
        // arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA): ask Linux to enable the
        // tile data state for this process; 0 on success.
        let ret: i64;
        // SAFETY: a plain syscall with integer arguments; it clobbers rcx and r11.
        unsafe {
            asm!("syscall", inlateout("rax") 158i64 => ret, in("rdi") 0x1023i64, in("rsi") 18i64,
                 lateout("rcx") _, lateout("r11") _, options(nostack));
        }
        ret == 0
    }

    pub(super) fn matmul_bt(rows: usize, k: usize, n: usize, a: &[u16], b: &[u16], c: &mut [f32]) {
        // Palette 1; tmm0-3: C tiles 16 x 16 f32; tmm4-5: A tiles 16 x 32 bf16;
        // tmm6-7: B tiles 16 pair-rows x 16 columns. Every tile row is 64 bytes.
        let mut cfg = [0u8; 64];
        cfg[0] = 1;
        for t in 0..8 {
            cfg[16 + 2 * t] = 64;
            cfg[48 + t] = 16;
        }
        let (sa, sb, sc) = (k * 2, n * 4, n * 4); // row strides in bytes
        let (pa, pb, pc) = (a.as_ptr() as usize, b.as_ptr() as usize, c.as_mut_ptr() as usize);
        // SAFETY: the caller checked rows, k, n (multiples of 32) against the buffer
        // lengths; every tile load/store below reads/writes 16 rows of 64 bytes inside
        // rows x k (A), k/2 x 2n (B) and rows x n (C). The tile configuration is loaded
        // on this thread before use and released after; nothing else uses tile registers.
        unsafe {
            asm!("ldtilecfg [{0}]", in(reg) cfg.as_ptr(), options(nostack));
            for r in (0..rows).step_by(32) {
                for cb in (0..n).step_by(32) {
                    asm!("tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3", options(nostack));
                    for kc in (0..k).step_by(32) {
                        let a0 = pa + r * sa + kc * 2;
                        let a1 = a0 + 16 * sa;
                        // Pair-row kc/2, column cb: byte offset ((kc/2) * n + cb) * 4.
                        let b0 = pb + ((kc / 2) * n + cb) * 4;
                        let b1 = b0 + 64;
                        asm!(
                            "tileloadd tmm4, [{a0} + {sa}*1]",
                            "tileloadd tmm5, [{a1} + {sa}*1]",
                            "tileloadd tmm6, [{b0} + {sb}*1]",
                            "tileloadd tmm7, [{b1} + {sb}*1]",
                            "tdpbf16ps tmm0, tmm4, tmm6",
                            "tdpbf16ps tmm1, tmm4, tmm7",
                            "tdpbf16ps tmm2, tmm5, tmm6",
                            "tdpbf16ps tmm3, tmm5, tmm7",
                            a0 = in(reg) a0, a1 = in(reg) a1, b0 = in(reg) b0, b1 = in(reg) b1,
                            sa = in(reg) sa, sb = in(reg) sb, options(nostack, readonly),
                        );
                    }
                    let c0 = pc + r * sc + cb * 4;
                    asm!(
                        "tilestored [{c0} + {sc}*1], tmm0",
                        "tilestored [{c1} + {sc}*1], tmm1",
                        "tilestored [{c2} + {sc}*1], tmm2",
                        "tilestored [{c3} + {sc}*1], tmm3",
                        c0 = in(reg) c0, c1 = in(reg) c0 + 64, c2 = in(reg) c0 + 16 * sc, c3 = in(reg) c0 + 16 * sc + 64,
                        sc = in(reg) sc, options(nostack),
                    );
                }
            }
            asm!("tilerelease", options(nostack));
        }
    }
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
mod imp {
    pub(super) fn init() -> bool {
        false
    }
    pub(super) fn matmul_bt(_: usize, _: usize, _: usize, _: &[u16], _: &[u16], _: &mut [f32]) {
        unreachable!("AMX is only used where available() is true")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_f32_product_within_bf16_rounding() {
        if !available() {
            eprintln!("no AMX here: skipped");
            return;
        }
        let (rows, k, n) = (64, 96, 64);
        let a: Vec<f32> = (0..rows * k).map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0).collect();
        let w: Vec<f32> = (0..n * k).map(|i| ((i * 104729) % 89) as f32 / 44.0 - 1.0).collect();
        let ab: Vec<u16> = a.iter().map(|&x| to_bf16(x)).collect();
        let mut c = vec![0.0f32; rows * n];
        matmul_bt(rows, k, n, &ab, &pack_weight(&w, n, k), &mut c);
        let bf = |x: u16| f32::from_bits((x as u32) << 16);
        for r in 0..rows {
            for j in 0..n {
                // Exact product of the bf16-rounded inputs, in f64.
                let s: f64 = (0..k).map(|q| bf(to_bf16(a[r * k + q])) as f64 * bf(to_bf16(w[j * k + q])) as f64).sum();
                assert!((c[r * n + j] as f64 - s).abs() < 1e-3 * (1.0 + s.abs()), "{r} {j}: {} vs {s}", c[r * n + j]);
            }
        }
        assert_eq!(to_bf16(1.0), 0x3f80);
        assert_eq!(to_bf16(-2.0), 0xc000);
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// Prints the time of one 1024 x 256 x 256 bf16 product (run with --ignored --nocapture).
    #[test]
    #[ignore]
    fn amx_1024x256x256() {
        if !available() {
            return;
        }
        let (rows, k, n) = (1024, 256, 256);
        let a = vec![0x3f80u16; rows * k];
        let b = pack_weight(&vec![0.5f32; n * k], n, k);
        let mut c = vec![0.0f32; rows * n];
        let x = vec![0.3f32; rows * k];
        let mut best = (f64::MAX, f64::MAX);
        let mut xb = Vec::new();
        for _ in 0..50 {
            let t = std::time::Instant::now();
            matmul_bt(rows, k, n, &a, &b, &mut c);
            let t1 = std::time::Instant::now();
            xb.clear();
            pulp::Arch::new().dispatch(|| xb.extend(x.iter().map(|&v| to_bf16(v))));
            best = (best.0.min((t1 - t).as_secs_f64()), best.1.min(t1.elapsed().as_secs_f64()));
        }
        eprintln!("AMX product {:.1} us ({:.0} GFLOP/s), bf16 conversion {:.1} us", best.0 * 1e6, 2.0 * (rows * k * n) as f64 / best.0 / 1e9, best.1 * 1e6);
    }
}
