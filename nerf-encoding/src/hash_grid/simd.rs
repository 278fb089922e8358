//! SIMD level passes for `f32` grids of 2-feature entries (the `fast` preset's shape), on
//! AVX-512 or AVX2, chosen at run time; everything else takes the portable passes of the
//! parent module.
//!
//! Eight points make a vector: their cells, fractions, corner indices and trilinear weights
//! are computed lane-wise with the scalar code's operations in its order (the f64 products
//! and differences, the f32 weights), so every path gives the same bits. On AVX-512 the
//! encode gathers the eight points' entries of one corner in one instruction (an entry of
//! two f32 is 8 bytes); on AVX2 it loads them one by one, which measured faster here than
//! two gathers of four (AMD EPYC, Zen 3: 12.4 against 13.8 ms for 40,960 samples, the
//! portable pass 15.4). The backward keeps the scalar scatter-add, in the scalar order, since
//! points of a block often share an entry.

use super::Level;

/// The widest instruction set this CPU runs the passes with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Isa {
    Avx512,
    Avx2,
}

/// The instruction set of this CPU's SIMD passes, if it has one.
pub(super) fn isa() -> Option<Isa> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
        {
            return Some(Isa::Avx512);
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Some(Isa::Avx2);
        }
    }
    None
}

/// Whether this CPU runs the SIMD passes.
pub(super) fn available() -> bool {
    isa().is_some()
}

/// Whether the AVX2 passes hold `level`: they convert cells with signed 32-bit lanes.
fn avx2_holds(level: &Level) -> bool {
    level.resolution <= i32::MAX as u32
}

/// [`super::encode_level`] for `f = 2` on `f32`, by the CPU's [`isa`] (the portable pass
/// without one).
pub(super) fn encode_level_f2(
    level: &Level,
    l: usize,
    units: &[[f64; 3]],
    params: &[f32],
    out: &mut [f32],
    width: usize,
) {
    encode_level_f2_with(isa(), level, l, units, params, out, width);
}

/// [`encode_level_f2`] with the instruction set given (`None`: the portable pass); `isa`
/// must be one the CPU runs.
fn encode_level_f2_with(
    isa: Option<Isa>,
    level: &Level,
    l: usize,
    units: &[[f64; 3]],
    params: &[f32],
    out: &mut [f32],
    width: usize,
) {
    let isa = isa.filter(|&i| i == Isa::Avx512 || avx2_holds(level));
    let full = if isa.is_some() {
        units.len() / 8 * 8
    } else {
        0
    };
    #[cfg(target_arch = "x86_64")]
    {
        let (units, out) = (&units[..full], &mut out[..full * width]);
        match isa {
            // SAFETY: the CPU has AVX-512F and AVX2 ([`isa`]).
            Some(Isa::Avx512) => unsafe { x86::encode(level, l, units, params, out, width) },
            // SAFETY: the CPU has AVX2 ([`isa`]), and the level's cells fit in i32.
            Some(Isa::Avx2) => unsafe { x86::encode_avx2(level, l, units, params, out, width) },
            None => {}
        }
    }
    let tail = &units[full..];
    if !tail.is_empty() {
        super::encode_level(2, level, l, tail, params, &mut out[full * width..], width);
    }
}

/// [`super::scatter_level`] for `f = 2` on `f32`, by the CPU's [`isa`] (the portable pass
/// without one).
pub(super) fn scatter_level_f2(
    l: usize,
    level: &Level,
    units: &[[f64; 3]],
    g: &[f32],
    width: usize,
    table: &mut [f32],
) {
    scatter_level_f2_with(isa(), l, level, units, g, width, table);
}

/// [`scatter_level_f2`] with the instruction set given, as [`encode_level_f2_with`].
fn scatter_level_f2_with(
    isa: Option<Isa>,
    l: usize,
    level: &Level,
    units: &[[f64; 3]],
    g: &[f32],
    width: usize,
    table: &mut [f32],
) {
    let isa = isa.filter(|&i| i == Isa::Avx512 || avx2_holds(level));
    let full = if isa.is_some() {
        units.len() / 8 * 8
    } else {
        0
    };
    #[cfg(target_arch = "x86_64")]
    {
        let (units, g) = (&units[..full], &g[..full * width]);
        match isa {
            // SAFETY: as in `encode_level_f2_with`.
            Some(Isa::Avx512) => unsafe { x86::scatter(l, level, units, g, width, table) },
            // SAFETY: as in `encode_level_f2_with`.
            Some(Isa::Avx2) => unsafe { x86::scatter_avx2(l, level, units, g, width, table) },
            None => {}
        }
    }
    let tail = &units[full..];
    if !tail.is_empty() {
        super::scatter_level(2, l, level, tail, &g[full * width..], width, table);
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::{
        __m128, __m128i, __m256, __m256i, _mm_setr_epi32, _mm256_add_epi32, _mm256_and_si256,
        _mm256_castsi256_si128, _mm256_cvtepi32_pd, _mm256_cvtpd_ps, _mm256_cvttpd_epi32,
        _mm256_extracti128_si256, _mm256_i32gather_pd, _mm256_min_epu32, _mm256_mul_pd,
        _mm256_mul_ps, _mm256_mullo_epi32, _mm256_set_m128, _mm256_set_m128i, _mm256_set1_epi32,
        _mm256_set1_pd, _mm256_set1_ps, _mm256_setr_epi32, _mm256_storeu_ps, _mm256_storeu_si256,
        _mm256_sub_pd, _mm256_sub_ps, _mm256_xor_si256, _mm512_add_ps, _mm512_castps256_ps512,
        _mm512_castsi512_ps, _mm512_cvtepu32_pd, _mm512_cvtpd_ps, _mm512_cvttpd_epu32,
        _mm512_i32gather_epi64, _mm512_i32gather_pd, _mm512_mul_pd, _mm512_mul_ps,
        _mm512_permutexvar_ps, _mm512_set1_pd, _mm512_setr_epi32, _mm512_setzero_ps,
        _mm512_storeu_ps, _mm512_sub_pd,
    };

    use super::super::HASH_PRIMES;
    use super::Level;

    /// Eight points' corner indices (`idx[k]`, corner `k` as in the scalar code) and weights,
    /// the cells and fractions from AVX-512's eight f64 lanes. `units` holds exactly eight
    /// points.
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
        indices_and_weights(level, cell, frac)
    }

    /// [`corners8`] on AVX2: the f64 lanes in two halves of four. The level's resolution
    /// fits in i32 (the conversions are signed).
    #[target_feature(enable = "avx2")]
    fn corners8_avx2(level: &Level, units: &[[f64; 3]]) -> ([__m256i; 8], [__m256; 8]) {
        debug_assert_eq!(units.len(), 8);
        debug_assert!(level.resolution <= i32::MAX as u32);
        let n = level.resolution;
        let scale = _mm256_set1_pd(f64::from(n));
        let top = _mm256_set1_epi32(n.saturating_sub(1) as i32);
        let stride = _mm_setr_epi32(0, 3, 6, 9);
        let base = units.as_ptr().cast::<f64>();
        let mut cell = [top; 3];
        let mut frac = [_mm256_set1_ps(0.0); 3];
        for i in 0..3 {
            // SAFETY: lane j of the low half reads units[j][i], of the high half
            // units[4 + j][i], inside the eight points.
            let (lo, hi) = unsafe {
                (
                    _mm256_i32gather_pd::<8>(base.add(i), stride),
                    _mm256_i32gather_pd::<8>(base.add(12 + i), stride),
                )
            };
            let (pos_lo, pos_hi) = (_mm256_mul_pd(lo, scale), _mm256_mul_pd(hi, scale));
            // `pos` lies in [0, n] with n < 2^31: the signed truncation is the floor.
            let c = _mm256_min_epu32(
                _mm256_set_m128i(_mm256_cvttpd_epi32(pos_hi), _mm256_cvttpd_epi32(pos_lo)),
                top,
            );
            cell[i] = c;
            let (c_lo, c_hi): (__m128i, __m128i) =
                (_mm256_castsi256_si128(c), _mm256_extracti128_si256::<1>(c));
            let (f_lo, f_hi): (__m128, __m128) = (
                _mm256_cvtpd_ps(_mm256_sub_pd(pos_lo, _mm256_cvtepi32_pd(c_lo))),
                _mm256_cvtpd_ps(_mm256_sub_pd(pos_hi, _mm256_cvtepi32_pd(c_hi))),
            );
            frac[i] = _mm256_set_m128(f_hi, f_lo);
        }
        indices_and_weights(level, cell, frac)
    }

    /// The corner indices and trilinear weights of eight points from their cells and
    /// fractions (AVX2 integer and f32 arithmetic, the scalar code's operations).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn indices_and_weights(
        level: &Level,
        cell: [__m256i; 3],
        frac: [__m256; 3],
    ) -> ([__m256i; 8], [__m256; 8]) {
        let n = level.resolution;
        let mut idx = [cell[0]; 8];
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
        scatter_blocks(l, units, g, width, table, |block| corners8(level, block));
    }

    /// The encode of whole blocks of eight points on AVX2: the corners and weights
    /// lane-wise, the entries loaded and summed point by point in the scalar order.
    ///
    /// # Safety
    /// The CPU has AVX2; the level's resolution fits in i32; the rest as in [`encode`].
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn encode_avx2(
        level: &Level,
        l: usize,
        units: &[[f64; 3]],
        params: &[f32],
        out: &mut [f32],
        width: usize,
    ) {
        assert!(params.len() >= level.size * 2 && width >= 2 * (l + 1));
        let mut idx = [[0u32; 8]; 8];
        let mut w = [[0.0f32; 8]; 8];
        for (block, rows) in units.chunks_exact(8).zip(out.chunks_exact_mut(8 * width)) {
            let (vi, vw) = corners8_avx2(level, block);
            store8(vi, vw, &mut idx, &mut w);
            super::super::gather_block(2, l, &idx, &w, params, rows, width);
        }
    }

    /// [`scatter`] on AVX2.
    ///
    /// # Safety
    /// The CPU has AVX2; the level's resolution fits in i32; the rest as in [`scatter`].
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn scatter_avx2(
        l: usize,
        level: &Level,
        units: &[[f64; 3]],
        g: &[f32],
        width: usize,
        table: &mut [f32],
    ) {
        scatter_blocks(l, units, g, width, table, |block| {
            corners8_avx2(level, block)
        });
    }

    /// The scalar scatter-add of blocks of eight points (`units`, a multiple of 8) from their
    /// vector corners and weights (`corners` of a block).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn scatter_blocks(
        l: usize,
        units: &[[f64; 3]],
        g: &[f32],
        width: usize,
        table: &mut [f32],
        corners: impl Fn(&[[f64; 3]]) -> ([__m256i; 8], [__m256; 8]),
    ) {
        let mut idx = [[0u32; 8]; 8];
        let mut w = [[0.0f32; 8]; 8];
        for (block, rows) in units.chunks_exact(8).zip(g.chunks_exact(8 * width)) {
            let (vi, vw) = corners(block);
            store8(vi, vw, &mut idx, &mut w);
            super::super::scatter_block(2, l, &idx, &w, rows, width, table);
        }
    }

    /// Vector corners and weights into arrays (`idx[k][j]`: corner `k` of point `j`).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn store8(vi: [__m256i; 8], vw: [__m256; 8], idx: &mut [[u32; 8]; 8], w: &mut [[f32; 8]; 8]) {
        for k in 0..8 {
            // SAFETY: each destination holds 8 lanes of 4 bytes.
            unsafe {
                _mm256_storeu_si256(idx[k].as_mut_ptr().cast(), vi[k]);
                _mm256_storeu_ps(w[k].as_mut_ptr(), vw[k]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// Every instruction set this CPU has (AVX-512 and AVX2 on an AVX-512 machine) gives the
    /// portable passes' bits: dense and hashed levels, whole blocks and a tail, points on the
    /// unit cube's faces and corners, rows whose gradient is zero.
    #[test]
    fn every_instruction_set_gives_the_portable_bits() {
        let isas = match isa() {
            Some(Isa::Avx512) => vec![Isa::Avx512, Isa::Avx2],
            Some(Isa::Avx2) => vec![Isa::Avx2],
            None => {
                eprintln!("skipped: this CPU has neither AVX-512 nor AVX2");
                return;
            }
        };
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let level = |resolution: u32, size: usize, dense: bool| Level {
            resolution,
            size,
            dense,
            offset: 0,
        };
        let levels = [
            level(1, 8, true),
            level(16, 17 * 17 * 17, true),
            level(512, 1 << 14, false),
            level(2048, 1 << 19, false),
        ];
        let (l, width) = (2, 8);
        for level in levels {
            let n = 8 * 6 + 5;
            let units: Vec<[f64; 3]> = (0..n)
                .map(|i| match i % 9 {
                    0 => [1.0, 0.0, 1.0],
                    1 => [0.0, 1.0, 0.5],
                    _ => std::array::from_fn(|_| rng.random::<f64>()),
                })
                .collect();
            let params: Vec<f32> = (0..level.size * 2)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let g: Vec<f32> = (0..n * width)
                .map(|i| {
                    if (i / width) % 4 == 3 {
                        0.0
                    } else {
                        rng.random_range(-1.0..1.0)
                    }
                })
                .collect();
            let mut want = vec![0.5f32; n * width];
            super::super::encode_level(2, &level, l, &units, &params, &mut want, width);
            let mut want_table = vec![0.25f32; level.size * 2];
            super::super::scatter_level(2, l, &level, &units, &g, width, &mut want_table);
            for &isa in &isas {
                let mut got = vec![0.5f32; n * width];
                encode_level_f2_with(Some(isa), &level, l, &units, &params, &mut got, width);
                assert_eq!(bits(&got), bits(&want), "{isa:?} encode, {level:?}");
                let mut table = vec![0.25f32; level.size * 2];
                scatter_level_f2_with(Some(isa), l, &level, &units, &g, width, &mut table);
                assert_eq!(
                    bits(&table),
                    bits(&want_table),
                    "{isa:?} scatter, {level:?}"
                );
            }
        }
    }
}
