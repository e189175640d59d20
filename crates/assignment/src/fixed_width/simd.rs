//! The vector operations the fixed-width solver is written in ([`Simd`]), and their x86-64
//! implementations: [`Avx512`] (eight f64 lanes, comparisons into mask registers) and
//! [`Avx2`] (four f64 lanes, all-ones lanes as masks). Each backend type is a token: only its
//! `detect` makes one, so holding it proves the CPU has the instruction set. Its `solve`
//! picks the working width and enters the generic solver through a `#[target_feature]`
//! function; everything below that is `#[inline(always)]`, so it is compiled for that
//! instruction set (a call left out of line would run without it).
//!
//! Both backends compute the same f64 values lane by lane. Horizontal minima on AVX-512 are
//! taken on the bit patterns as integers (quicker than f64 minima and shuffles), which order
//! like the f64 values for non-negative ones; a negative lane, possible only by rounding at
//! a tight reduced cost, falls back to f64 minima.
//!
//! `unsafe` here, with its reason: every intrinsic runs behind a backend token, and the
//! only other `unsafe` operations are unaligned or masked loads and stores of one vector's
//! lanes of a slice whose bounds were checked (masked-off lanes are not accessed).

// Inlined into the `#[target_feature]` entry points, to be compiled for them.
#![allow(clippy::inline_always)]

use std::arch::x86_64::{
    __m256d, __m512d, __mmask8, _mm256_add_pd, _mm256_andnot_pd, _mm256_blendv_pd,
    _mm256_castpd_si256, _mm256_castsi256_pd, _mm256_cmp_pd, _mm256_cvtps_pd, _mm256_cvtsd_f64,
    _mm256_loadu_pd, _mm256_maskload_pd, _mm256_maskstore_pd, _mm256_min_pd, _mm256_movemask_pd,
    _mm256_permute2f128_pd, _mm256_permute_pd, _mm256_set1_epi64x, _mm256_set1_pd,
    _mm256_storeu_pd, _mm256_sub_pd, _mm512_add_pd, _mm512_castpd_si512, _mm512_castps512_ps256,
    _mm512_castsi512_pd, _mm512_castsi512_si128, _mm512_cmp_pd_mask, _mm512_cmpeq_epi64_mask,
    _mm512_cvtps_pd, _mm512_cvtsd_f64, _mm512_loadu_pd, _mm512_mask_blend_pd,
    _mm512_mask_cmp_pd_mask, _mm512_mask_min_pd, _mm512_mask_storeu_pd, _mm512_maskz_loadu_pd,
    _mm512_maskz_loadu_ps, _mm512_min_epi64, _mm512_min_pd, _mm512_permute_pd, _mm512_set1_epi64,
    _mm512_set1_pd, _mm512_setzero_si512, _mm512_shuffle_epi32, _mm512_shuffle_f64x2,
    _mm512_shuffle_i64x2, _mm512_storeu_pd, _mm512_sub_pd, _mm_cvtsi128_si64, _mm_loadu_si128,
    _mm_maskload_ps, _CMP_EQ_OQ, _CMP_GT_OQ, _CMP_LT_OQ,
};

use super::lockstep::{solve_fixed, take_next, Lane};
use super::{Batch, CostScalar, MAX_WIDTH};

/// The vector operations the solver is written in, for one instruction set. A value is
/// a token: only `detect` makes one, so holding it proves the CPU runs the methods.
pub(super) trait Simd: Copy {
    /// f64 lanes per vector.
    const WIDTH: usize;
    /// Every lane's bit, as the `*_bits` methods report lanes.
    const ALL: u32 = (1 << Self::WIDTH) - 1;
    /// `WIDTH` f64 lanes.
    type F: Copy;
    /// One flag per lane.
    type M: Copy;

    /// `x` in every lane.
    fn splat(self, x: f64) -> Self::F;
    /// The row index `i` as an i64 bit pattern in every lane (blends keep it exact).
    fn splat_index(self, i: usize) -> Self::F;
    /// Lanes `k·WIDTH ..` of `a` (at least `WIDTH` of them).
    fn load(self, a: &[f64], k: usize) -> Self::F;
    /// Store into lanes `k·WIDTH ..` of `a`.
    fn store(self, a: &mut [f64], k: usize, x: Self::F);
    /// Store the lanes of `m` into lanes `k·WIDTH ..` of `a`.
    fn store_where(self, a: &mut [f64], k: usize, m: Self::M, x: Self::F);
    /// Lanes `k·WIDTH ..` of `src` widened, as far as `src` reaches; 0 past its end.
    fn load_f32(self, src: &[f32], k: usize) -> Self::F;
    /// Lanes `k·WIDTH ..` of `src`, as far as `src` reaches; 0 past its end.
    fn load_f64(self, src: &[f64], k: usize) -> Self::F;
    fn add(self, a: Self::F, b: Self::F) -> Self::F;
    fn sub(self, a: Self::F, b: Self::F) -> Self::F;
    fn min(self, a: Self::F, b: Self::F) -> Self::F;
    /// The lanes whose bit is set among the low `WIDTH` bits of `bits`.
    fn mask(self, bits: u32) -> Self::M;
    /// Lanes where `a < b`.
    fn lt(self, a: Self::F, b: Self::F) -> Self::M;
    /// Lanes not in `blocked` where `a < b`.
    fn lt_unless(self, blocked: Self::M, a: Self::F, b: Self::F) -> Self::M;
    /// `b` in the lanes of `m`, `a` elsewhere.
    fn select(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F;
    /// Bit per lane where `a < b`.
    fn lt_bits(self, a: Self::F, b: Self::F) -> u32;
    /// Bit per lane where `a > b`.
    fn gt_bits(self, a: Self::F, b: Self::F) -> u32;
    /// Bit per lane where `a == b`.
    fn eq_bits(self, a: Self::F, b: Self::F) -> u32;
    /// `min(a, b)` in the lanes not in `blocked`, `fallback` in those that are.
    fn min_unless(self, blocked: Self::M, a: Self::F, b: Self::F, fallback: Self::F) -> Self::F;
    /// The smallest lane of all `x` (no NaN, no −0), in every lane.
    fn min_all<const R: usize>(self, x: [Self::F; R]) -> Self::F;
    /// Lane 0.
    fn first(self, x: Self::F) -> f64;
    /// [`take_next`], out of line but compiled for this instruction set: inlined into
    /// the lockstep loop, it would push the lanes' sweeps out of registers.
    fn take_next<T: CostScalar, const N: usize, const R: usize>(
        self,
        lane: Lane<'_, '_, '_, T, Self, N, R>,
    ) -> bool;
}

/// AVX2 token: vectors of four f64, masks as all-ones lanes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Avx2(());

/// AVX-512F token: vectors of eight f64, masks in mask registers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Avx512(());

impl Avx2 {
    pub(super) fn detect() -> Option<Self> {
        std::arch::is_x86_feature_detected!("avx2").then_some(Self(()))
    }

    /// See `super::solve`: working widths 4, 8, 12, 16, 24 and 32.
    pub(super) fn solve<T: CostScalar>(
        self,
        scratch: &mut Vec<f64>,
        batch: Batch<'_, T>,
        declined: &mut Vec<usize>,
    ) {
        let run = match batch.rows.max(batch.cols) {
            0..=4 => Self::run::<T, 4, 1>,
            5..=8 => Self::run::<T, 8, 2>,
            9..=12 => Self::run::<T, 12, 3>,
            13..=16 => Self::run::<T, 16, 4>,
            17..=24 => Self::run::<T, 24, 6>,
            25..=MAX_WIDTH => Self::run::<T, 32, 8>,
            _ => {
                declined.extend(0..batch.costs.len() / (batch.rows * batch.cols));
                return;
            }
        };
        // SAFETY: `self` exists only where AVX2 was detected.
        unsafe { run(self, scratch, batch, declined) }
    }

    /// See [`Simd::take_next`].
    #[inline(never)]
    #[target_feature(enable = "avx2")]
    fn take_next_avx2<T: CostScalar, const N: usize, const R: usize>(
        lane: Lane<'_, '_, '_, T, Self, N, R>,
    ) -> bool {
        take_next(lane)
    }

    #[target_feature(enable = "avx2")]
    fn run<T: CostScalar, const N: usize, const R: usize>(
        self,
        scratch: &mut Vec<f64>,
        batch: Batch<'_, T>,
        declined: &mut Vec<usize>,
    ) {
        solve_fixed::<T, Self, N, R>(self, scratch, batch, declined);
    }
}

impl Avx512 {
    pub(super) fn detect() -> Option<Self> {
        std::arch::is_x86_feature_detected!("avx512f").then_some(Self(()))
    }

    /// See `super::solve`: working widths 8, 16, 24 and 32.
    pub(super) fn solve<T: CostScalar>(
        self,
        scratch: &mut Vec<f64>,
        batch: Batch<'_, T>,
        declined: &mut Vec<usize>,
    ) {
        let run = match batch.rows.max(batch.cols) {
            0..=8 => Self::run::<T, 8, 1>,
            9..=16 => Self::run::<T, 16, 2>,
            17..=24 => Self::run::<T, 24, 3>,
            25..=MAX_WIDTH => Self::run::<T, 32, 4>,
            _ => {
                declined.extend(0..batch.costs.len() / (batch.rows * batch.cols));
                return;
            }
        };
        // SAFETY: `self` exists only where AVX-512F was detected.
        unsafe { run(self, scratch, batch, declined) }
    }

    /// [`Simd::min_all`] by f64 minima, for vectors with a negative lane. Out of line
    /// (and so with its own `target_feature`): kept inline, the compiler may compute
    /// it on every step and select.
    #[cold]
    #[inline(never)]
    #[target_feature(enable = "avx512f")]
    fn min_all_f64<const R: usize>(x: [__m512d; R]) -> __m512d {
        let y = min_tree(x, |a, b| _mm512_min_pd(a, b));
        let y = _mm512_min_pd(y, _mm512_shuffle_f64x2::<0b01_00_11_10>(y, y));
        let y = _mm512_min_pd(y, _mm512_shuffle_f64x2::<0b10_11_00_01>(y, y));
        _mm512_min_pd(y, _mm512_permute_pd::<0b0101_0101>(y))
    }

    /// See [`Simd::take_next`].
    #[inline(never)]
    #[target_feature(enable = "avx512f")]
    fn take_next_avx512<T: CostScalar, const N: usize, const R: usize>(
        lane: Lane<'_, '_, '_, T, Self, N, R>,
    ) -> bool {
        take_next(lane)
    }

    #[target_feature(enable = "avx512f")]
    fn run<T: CostScalar, const N: usize, const R: usize>(
        self,
        scratch: &mut Vec<f64>,
        batch: Batch<'_, T>,
        declined: &mut Vec<usize>,
    ) {
        solve_fixed::<T, Self, N, R>(self, scratch, batch, declined);
    }
}

// SAFETY, for every `unsafe` block in this impl: `self` exists only where AVX2 was
// detected; loads and stores touch exactly four lanes of a slice indexed with bounds
// checks.
impl Simd for Avx2 {
    const WIDTH: usize = 4;
    type F = __m256d;
    type M = __m256d;

    #[inline(always)]
    fn splat(self, x: f64) -> __m256d {
        unsafe { _mm256_set1_pd(x) }
    }
    #[inline(always)]
    fn splat_index(self, i: usize) -> __m256d {
        unsafe { _mm256_castsi256_pd(_mm256_set1_epi64x(i as i64)) }
    }
    #[inline(always)]
    fn load(self, a: &[f64], k: usize) -> __m256d {
        unsafe { _mm256_loadu_pd(a[4 * k..][..4].as_ptr()) }
    }
    #[inline(always)]
    fn store(self, a: &mut [f64], k: usize, x: __m256d) {
        unsafe { _mm256_storeu_pd(a[4 * k..][..4].as_mut_ptr(), x) }
    }
    #[inline(always)]
    fn store_where(self, a: &mut [f64], k: usize, m: __m256d, x: __m256d) {
        unsafe { _mm256_maskstore_pd(a[4 * k..][..4].as_mut_ptr(), _mm256_castpd_si256(m), x) }
    }
    #[inline(always)]
    fn load_f32(self, src: &[f32], k: usize) -> __m256d {
        let rest = src.get(4 * k..).unwrap_or_default();
        let first = &F32_PREFIX_MASKS[rest.len().min(4)];
        // Masked-off lanes are not read.
        unsafe {
            let mask = _mm_loadu_si128(first.as_ptr().cast());
            _mm256_cvtps_pd(_mm_maskload_ps(rest.as_ptr(), mask))
        }
    }
    #[inline(always)]
    fn load_f64(self, src: &[f64], k: usize) -> __m256d {
        let rest = src.get(4 * k..).unwrap_or_default();
        let mask = self.mask((1 << rest.len().min(4)) - 1);
        // Masked-off lanes are not read.
        unsafe { _mm256_maskload_pd(rest.as_ptr(), _mm256_castpd_si256(mask)) }
    }
    #[inline(always)]
    fn add(self, a: __m256d, b: __m256d) -> __m256d {
        unsafe { _mm256_add_pd(a, b) }
    }
    #[inline(always)]
    fn sub(self, a: __m256d, b: __m256d) -> __m256d {
        unsafe { _mm256_sub_pd(a, b) }
    }
    #[inline(always)]
    fn min(self, a: __m256d, b: __m256d) -> __m256d {
        unsafe { _mm256_min_pd(a, b) }
    }
    #[inline(always)]
    fn mask(self, bits: u32) -> __m256d {
        self.load(&LANE_MASKS[(bits & 0b1111) as usize], 0)
    }
    #[inline(always)]
    fn lt(self, a: __m256d, b: __m256d) -> __m256d {
        unsafe { _mm256_cmp_pd::<_CMP_LT_OQ>(a, b) }
    }
    #[inline(always)]
    fn lt_unless(self, blocked: __m256d, a: __m256d, b: __m256d) -> __m256d {
        unsafe { _mm256_andnot_pd(blocked, self.lt(a, b)) }
    }
    #[inline(always)]
    fn select(self, m: __m256d, a: __m256d, b: __m256d) -> __m256d {
        unsafe { _mm256_blendv_pd(a, b, m) }
    }
    #[inline(always)]
    fn lt_bits(self, a: __m256d, b: __m256d) -> u32 {
        unsafe { _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(a, b)) as u32 }
    }
    #[inline(always)]
    fn gt_bits(self, a: __m256d, b: __m256d) -> u32 {
        unsafe { _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(a, b)) as u32 }
    }
    #[inline(always)]
    fn eq_bits(self, a: __m256d, b: __m256d) -> u32 {
        unsafe { _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_EQ_OQ>(a, b)) as u32 }
    }
    #[inline(always)]
    fn min_unless(self, blocked: __m256d, a: __m256d, b: __m256d, fallback: __m256d) -> __m256d {
        self.select(blocked, self.min(a, b), fallback)
    }
    #[inline(always)]
    fn min_all<const R: usize>(self, x: [__m256d; R]) -> __m256d {
        let x = min_tree(x, |a, b| self.min(a, b));
        unsafe {
            let x = _mm256_min_pd(x, _mm256_permute2f128_pd::<1>(x, x));
            _mm256_min_pd(x, _mm256_permute_pd::<0b0101>(x))
        }
    }
    #[inline(always)]
    fn first(self, x: __m256d) -> f64 {
        unsafe { _mm256_cvtsd_f64(x) }
    }
    #[inline(always)]
    fn take_next<T: CostScalar, const N: usize, const R: usize>(
        self,
        lane: Lane<'_, '_, '_, T, Self, N, R>,
    ) -> bool {
        // SAFETY: `self` exists only where AVX2 was detected.
        unsafe { Self::take_next_avx2(lane) }
    }
}

/// Four-lane f32 masks by how many leading lanes are set.
static F32_PREFIX_MASKS: [[i32; 4]; 5] = [
    [0, 0, 0, 0],
    [-1, 0, 0, 0],
    [-1, -1, 0, 0],
    [-1, -1, -1, 0],
    [-1, -1, -1, -1],
];

/// AVX2 lane masks by 4-bit pattern: all bits set in the lanes whose bit is set.
static LANE_MASKS: [[f64; 4]; 16] = {
    let mut table = [[0.0; 4]; 16];
    let mut bits = 0;
    while bits < 16 {
        let mut lane = 0;
        while lane < 4 {
            if bits & (1 << lane) != 0 {
                table[bits][lane] = f64::from_bits(u64::MAX);
            }
            lane += 1;
        }
        bits += 1;
    }
    table
};

// SAFETY, for every `unsafe` block in this impl: `self` exists only where AVX-512F was
// detected; loads and stores touch exactly eight lanes of a slice indexed with bounds
// checks.
impl Simd for Avx512 {
    const WIDTH: usize = 8;
    type F = __m512d;
    type M = __mmask8;

    #[inline(always)]
    fn splat(self, x: f64) -> __m512d {
        unsafe { _mm512_set1_pd(x) }
    }
    #[inline(always)]
    fn splat_index(self, i: usize) -> __m512d {
        unsafe { _mm512_castsi512_pd(_mm512_set1_epi64(i as i64)) }
    }
    #[inline(always)]
    fn load(self, a: &[f64], k: usize) -> __m512d {
        unsafe { _mm512_loadu_pd(a[8 * k..][..8].as_ptr()) }
    }
    #[inline(always)]
    fn store(self, a: &mut [f64], k: usize, x: __m512d) {
        unsafe { _mm512_storeu_pd(a[8 * k..][..8].as_mut_ptr(), x) }
    }
    #[inline(always)]
    fn store_where(self, a: &mut [f64], k: usize, m: __mmask8, x: __m512d) {
        unsafe { _mm512_mask_storeu_pd(a[8 * k..][..8].as_mut_ptr(), m, x) }
    }
    #[inline(always)]
    fn load_f32(self, src: &[f32], k: usize) -> __m512d {
        let rest = src.get(8 * k..).unwrap_or_default();
        let mask = (1_u16 << rest.len().min(8)) - 1;
        // Masked-off lanes are not read.
        unsafe {
            _mm512_cvtps_pd(_mm512_castps512_ps256(_mm512_maskz_loadu_ps(
                mask,
                rest.as_ptr(),
            )))
        }
    }
    #[inline(always)]
    fn load_f64(self, src: &[f64], k: usize) -> __m512d {
        let rest = src.get(8 * k..).unwrap_or_default();
        let mask = ((1_u16 << rest.len().min(8)) - 1) as __mmask8;
        // Masked-off lanes are not read.
        unsafe { _mm512_maskz_loadu_pd(mask, rest.as_ptr()) }
    }
    #[inline(always)]
    fn add(self, a: __m512d, b: __m512d) -> __m512d {
        unsafe { _mm512_add_pd(a, b) }
    }
    #[inline(always)]
    fn sub(self, a: __m512d, b: __m512d) -> __m512d {
        unsafe { _mm512_sub_pd(a, b) }
    }
    #[inline(always)]
    fn min(self, a: __m512d, b: __m512d) -> __m512d {
        unsafe { _mm512_min_pd(a, b) }
    }
    #[inline(always)]
    fn mask(self, bits: u32) -> __mmask8 {
        bits as __mmask8
    }
    #[inline(always)]
    fn lt(self, a: __m512d, b: __m512d) -> __mmask8 {
        unsafe { _mm512_cmp_pd_mask::<_CMP_LT_OQ>(a, b) }
    }
    #[inline(always)]
    fn lt_unless(self, blocked: __mmask8, a: __m512d, b: __m512d) -> __mmask8 {
        unsafe { _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(!blocked, a, b) }
    }
    #[inline(always)]
    fn select(self, m: __mmask8, a: __m512d, b: __m512d) -> __m512d {
        unsafe { _mm512_mask_blend_pd(m, a, b) }
    }
    #[inline(always)]
    fn lt_bits(self, a: __m512d, b: __m512d) -> u32 {
        u32::from(self.lt(a, b))
    }
    #[inline(always)]
    fn gt_bits(self, a: __m512d, b: __m512d) -> u32 {
        u32::from(unsafe { _mm512_cmp_pd_mask::<_CMP_GT_OQ>(a, b) })
    }
    #[inline(always)]
    fn eq_bits(self, a: __m512d, b: __m512d) -> u32 {
        // Bit equality: the same as f64 equality without NaN and −0, and faster.
        u32::from(unsafe {
            _mm512_cmpeq_epi64_mask(_mm512_castpd_si512(a), _mm512_castpd_si512(b))
        })
    }
    #[inline(always)]
    fn min_unless(self, blocked: __mmask8, a: __m512d, b: __m512d, fallback: __m512d) -> __m512d {
        unsafe { _mm512_mask_min_pd(fallback, !blocked, a, b) }
    }
    #[inline(always)]
    fn min_all<const R: usize>(self, x: [__m512d; R]) -> __m512d {
        // Non-negative f64 (+0 to +inf) order as their bit patterns do as signed
        // integers, and integer minima and shuffles are quicker. A negative f64 is a
        // negative integer, so a negative result means some lane is negative (rare:
        // rounding at a tight reduced cost); then the f64 minimum is taken.
        let lowest = unsafe {
            let mut bits = [_mm512_setzero_si512(); R];
            for (b, &x) in bits.iter_mut().zip(&x) {
                *b = _mm512_castpd_si512(x);
            }
            let y = min_tree(bits, |a, b| _mm512_min_epi64(a, b));
            // Swap the 256-bit halves, then the 128-bit quarters, then neighbours.
            let y = _mm512_min_epi64(y, _mm512_shuffle_i64x2::<0b01_00_11_10>(y, y));
            let y = _mm512_min_epi64(y, _mm512_shuffle_i64x2::<0b10_11_00_01>(y, y));
            _mm512_min_epi64(y, _mm512_shuffle_epi32::<0b01_00_11_10>(y))
        };
        if unsafe { _mm_cvtsi128_si64(_mm512_castsi512_si128(lowest)) } < 0 {
            return unsafe { Self::min_all_f64(x) };
        }
        unsafe { _mm512_castsi512_pd(lowest) }
    }
    #[inline(always)]
    fn first(self, x: __m512d) -> f64 {
        unsafe { _mm512_cvtsd_f64(x) }
    }
    #[inline(always)]
    fn take_next<T: CostScalar, const N: usize, const R: usize>(
        self,
        lane: Lane<'_, '_, '_, T, Self, N, R>,
    ) -> bool {
        // SAFETY: `self` exists only where AVX-512F was detected.
        unsafe { Self::take_next_avx512(lane) }
    }
}

/// Lane-wise minimum of `R` vectors by `min`, as a balanced tree.
#[inline(always)]
fn min_tree<X: Copy, const R: usize>(mut x: [X; R], min: impl Fn(X, X) -> X) -> X {
    let mut width = R;
    while width > 1 {
        let half = width.div_ceil(2);
        for k in 0..width / 2 {
            x[k] = min(x[k], x[k + half]);
        }
        width = half;
    }
    x[0]
}

#[cfg(test)]
mod tests {
    use super::{Avx2, Avx512, Simd};

    /// `min_all` of `R` vectors against the scalar minimum, with every lane set.
    fn check_min_all<S: Simd, const R: usize>(simd: S, values: &[f64]) {
        let width = S::WIDTH * R;
        for start in 0..values.len() {
            let lanes: Vec<f64> = (0..width)
                .map(|i| values[(start + i) % values.len()])
                .collect();
            let x: [S::F; R] = std::array::from_fn(|k| simd.load(&lanes, k));
            let mut out = vec![0.0; S::WIDTH];
            simd.store(&mut out, 0, simd.min_all(x));
            let want = lanes.iter().copied().fold(f64::INFINITY, f64::min);
            assert!(
                out.iter().all(|m| m.to_bits() == want.to_bits()),
                "{lanes:?}: {out:?}"
            );
        }
    }

    fn check_backend<S: Simd>(simd: S) {
        // Non-negative (integer minima on AVX-512), then with negative lanes (the f64
        // fallback), tiny and huge magnitudes, zeros and infinities.
        let non_negative = [3.5, 0.0, f64::INFINITY, 1e-300, 7.25, 2.0, 1e300, 0.5, 9.0];
        let mixed = [
            3.5,
            -1e-17,
            f64::INFINITY,
            -2.0,
            0.0,
            1e-300,
            -1e300,
            0.25,
            4.0,
        ];
        for values in [&non_negative[..], &mixed[..]] {
            check_min_all::<S, 1>(simd, values);
            check_min_all::<S, 2>(simd, values);
            check_min_all::<S, 3>(simd, values);
        }
    }

    #[test]
    fn horizontal_minimum_on_every_backend() {
        if let Some(simd) = Avx512::detect() {
            check_backend(simd);
        }
        if let Some(simd) = Avx2::detect() {
            check_backend(simd);
        }
    }
}
