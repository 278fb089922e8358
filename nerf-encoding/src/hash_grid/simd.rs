//! AVX-512 level passes for `f32` grids of 2-feature entries (the `fast` preset's shape),
//! chosen at run time; everything else takes the portable passes of the parent module.
//!
//! Eight points make a vector: their cells, fractions, corner indices and trilinear weights
//! are computed lane-wise with the scalar code's operations in its order (the f64 products
//! and differences, the f32 weights), so both give the same bits. The encode gathers the
//! eight points' entries of one corner with one instruction (an entry of two f32 is 8
//! bytes); the backward keeps the scalar scatter-add, in the scalar order, since points of a
//! block often share an entry.

use super::Level;

/// Whether this CPU runs the AVX-512 passes.
pub(super) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// [`super::encode_level`] for `f = 2` on `f32`; the caller checked [`available`].
pub(super) fn encode_level_f2(
    level: &Level,
    l: usize,
    units: &[[f64; 3]],
    params: &[f32],
    out: &mut [f32],
    width: usize,
) {
    let full = units.len() / 8 * 8;
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the caller checked that the CPU has AVX-512F and AVX2 ([`available`]).
    unsafe {
        x86::encode(
            level,
            l,
            &units[..full],
            params,
            &mut out[..full * width],
            width,
        );
    }
    let tail = &units[full..];
    if !tail.is_empty() {
        super::encode_level(2, level, l, tail, params, &mut out[full * width..], width);
    }
}

/// [`super::scatter_level`] for `f = 2` on `f32`; the caller checked [`available`].
pub(super) fn scatter_level_f2(
    l: usize,
    level: &Level,
    units: &[[f64; 3]],
    g: &[f32],
    width: usize,
    table: &mut [f32],
) {
    let full = units.len() / 8 * 8;
    #[cfg(target_arch = "x86_64")]
    // SAFETY: as in `encode_level_f2`.
    unsafe {
        x86::scatter(l, level, &units[..full], &g[..full * width], width, table);
    }
    let tail = &units[full..];
    if !tail.is_empty() {
        super::scatter_level(2, l, level, tail, &g[full * width..], width, table);
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::{
        __m256, __m256i, _mm256_add_epi32, _mm256_and_si256, _mm256_min_epu32, _mm256_mul_ps,
        _mm256_mullo_epi32, _mm256_set1_epi32, _mm256_set1_ps, _mm256_setr_epi32, _mm256_storeu_ps,
        _mm256_storeu_si256, _mm256_sub_ps, _mm256_xor_si256, _mm512_add_ps,
        _mm512_castps256_ps512, _mm512_castsi512_ps, _mm512_cvtepu32_pd, _mm512_cvtpd_ps,
        _mm512_cvttpd_epu32, _mm512_i32gather_epi64, _mm512_i32gather_pd, _mm512_mul_pd,
        _mm512_mul_ps, _mm512_permutexvar_ps, _mm512_set1_pd, _mm512_setr_epi32, _mm512_setzero_ps,
        _mm512_storeu_ps, _mm512_sub_pd,
    };

    use super::super::HASH_PRIMES;
    use super::Level;

    /// Eight points' corner indices (`idx[k]`, corner `k` as in the scalar code) and weights.
    /// `units` holds exactly eight points.
    #[target_feature(enable = "avx2,avx512f")]
    fn corners8(level: &Level, units: &[[f64; 3]]) -> ([__m256i; 8], [__m256; 8]) {
        debug_assert_eq!(units.len(), 8);
        let n = level.resolution;
        let scale = _mm512_set1_pd(f64::from(n));
        let top = _mm256_set1_epi32(n.saturating_sub(1) as i32);
        let stride = _mm256_setr_epi32(0, 3, 6, 9, 12, 15, 18, 21);
        let base = units.as_ptr().cast::<f64>();
        let mut cell = [top; 3];
        let mut frac = [_mm256_set1_ps(0.0); 3];
        for i in 0..3 {
            // SAFETY: lane j reads units[j][i], inside the eight points.
            let u = unsafe { _mm512_i32gather_pd::<8>(stride, base.add(i)) };
            let pos = _mm512_mul_pd(u, scale);
            // `u` lies in [0, 1], so the truncation is the floor, as `pos as u32` is.
            let c = _mm256_min_epu32(_mm512_cvttpd_epu32(pos), top);
            cell[i] = c;
            frac[i] = _mm512_cvtpd_ps(_mm512_sub_pd(pos, _mm512_cvtepu32_pd(c)));
        }
        let mut idx = [top; 8];
        if level.dense {
            let side = n + 1;
            let s1 = _mm256_set1_epi32(side as i32);
            let base = _mm256_add_epi32(
                cell[0],
                _mm256_mullo_epi32(
                    s1,
                    _mm256_add_epi32(cell[1], _mm256_mullo_epi32(s1, cell[2])),
                ),
            );
            for (k, corner) in idx.iter_mut().enumerate() {
                let k = k as u32;
                let step = (k & 1) + ((k >> 1) & 1) * side + (k >> 2) * side * side;
                *corner = _mm256_add_epi32(base, _mm256_set1_epi32(step as i32));
            }
        } else {
            let one = _mm256_set1_epi32(1);
            let hashed = |i: usize| {
                let p = _mm256_set1_epi32(HASH_PRIMES[i] as i32);
                [
                    _mm256_mullo_epi32(cell[i], p),
                    _mm256_mullo_epi32(_mm256_add_epi32(cell[i], one), p),
                ]
            };
            let (hx, hy, hz) = (hashed(0), hashed(1), hashed(2));
            let mask = _mm256_set1_epi32((level.size - 1) as i32);
            for (k, corner) in idx.iter_mut().enumerate() {
                let h = _mm256_xor_si256(_mm256_xor_si256(hx[k & 1], hy[(k >> 1) & 1]), hz[k >> 2]);
                *corner = _mm256_and_si256(h, mask);
            }
        }
        let one = _mm256_set1_ps(1.0);
        let (x1, y1, z1) = (frac[0], frac[1], frac[2]);
        let (x0, y0, z0) = (
            _mm256_sub_ps(one, x1),
            _mm256_sub_ps(one, y1),
            _mm256_sub_ps(one, z1),
        );
        let m = |a, b, c| _mm256_mul_ps(_mm256_mul_ps(a, b), c);
        let w = [
            m(x0, y0, z0),
            m(x1, y0, z0),
            m(x0, y1, z0),
            m(x1, y1, z0),
            m(x0, y0, z1),
            m(x1, y0, z1),
            m(x0, y1, z1),
            m(x1, y1, z1),
        ];
        (idx, w)
    }

    /// The encode of whole blocks of eight points.
    ///
    /// # Safety
    /// The CPU has AVX-512F and AVX2; `units.len()` is a multiple of 8, `out` holds
    /// `units.len()` rows of `width >= 2 (l + 1)`, and `params` is the level's table
    /// (`level.size` entries of two).
    #[target_feature(enable = "avx2,avx512f")]
    pub(super) unsafe fn encode(
        level: &Level,
        l: usize,
        units: &[[f64; 3]],
        params: &[f32],
        out: &mut [f32],
        width: usize,
    ) {
        assert!(params.len() >= level.size * 2 && width >= 2 * (l + 1));
        let dup = _mm512_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7);
        let table = params.as_ptr().cast::<i64>();
        let mut lanes = [0.0f32; 16];
        for (block, rows) in units.chunks_exact(8).zip(out.chunks_exact_mut(8 * width)) {
            let (idx, w) = corners8(level, block);
            let mut acc = _mm512_setzero_ps();
            for k in 0..8 {
                // SAFETY: every index is below `level.size` (dense: the last corner of the
                // last cell; hashed: masked), and entry `i` is the 8 bytes at `params[2 i]`.
                let e = unsafe { _mm512_i32gather_epi64::<8>(idx[k], table) };
                let wk = _mm512_permutexvar_ps(dup, _mm512_castps256_ps512(w[k]));
                acc = _mm512_add_ps(acc, _mm512_mul_ps(wk, _mm512_castsi512_ps(e)));
            }
            // SAFETY: `lanes` holds 16 f32.
            unsafe { _mm512_storeu_ps(lanes.as_mut_ptr(), acc) };
            for (j, row) in rows.chunks_exact_mut(width).enumerate() {
                row[2 * l..2 * l + 2].copy_from_slice(&lanes[2 * j..2 * j + 2]);
            }
        }
    }

    /// The scatter-add of whole blocks of eight points, point by point and corner by corner
    /// as the scalar pass adds.
    ///
    /// # Safety
    /// The CPU has AVX-512F and AVX2; `units.len()` is a multiple of 8 and `g` holds as many
    /// rows of `width`.
    #[target_feature(enable = "avx2,avx512f")]
    pub(super) unsafe fn scatter(
        l: usize,
        level: &Level,
        units: &[[f64; 3]],
        g: &[f32],
        width: usize,
        table: &mut [f32],
    ) {
        let mut idx = [[0u32; 8]; 8];
        let mut w = [[0.0f32; 8]; 8];
        for (block, rows) in units.chunks_exact(8).zip(g.chunks_exact(8 * width)) {
            let (vi, vw) = corners8(level, block);
            for k in 0..8 {
                // SAFETY: each destination holds 8 lanes of 4 bytes.
                unsafe {
                    _mm256_storeu_si256(idx[k].as_mut_ptr().cast(), vi[k]);
                    _mm256_storeu_ps(w[k].as_mut_ptr(), vw[k]);
                }
            }
            super::super::scatter_block(2, l, &idx, &w, rows, width, table);
        }
    }
}
