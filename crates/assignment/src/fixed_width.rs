//! The fixed-width solver: a vectorised solver for small assignment problems (at most
//! [`MAX_WIDTH`] columns after transposition), the sizes the enumerate stream and the
//! success rate produce.
//!
//! It runs the general solver's shortest-augmenting-path method on fixed-width stack
//! arrays (`lockstep`), written once over a small vector trait (`simd::Simd`: load, add, min,
//! compare, blend, horizontal minimum) with two x86-64 backends picked at runtime
//! ([`Backend::detect`]): AVX-512F, eight f64 lanes with mask registers (working widths
//! 8, 16, 24, 32), else AVX2, four f64 lanes (widths 4, 8, 12, 16, 24, 32). Both compute
//! the same f64 values lane by lane and break ties by the lowest column, so they return
//! the same pairs. Costs are widened to f64, as everywhere.
//!
//! It reports no errors: a matrix holding NaN or a non-forbidding infinity, or with no
//! feasible assignment, is handed back (declined) to the general solver, which names the
//! problem; so is everything on a CPU without AVX2 (or not x86-64). On ties the chosen
//! optimum may differ from the general path's, never the total cost.
//!
//! `unsafe` is confined to `simd`, with its reason in that module's doc.

use super::{CostScalar, Objective};

#[cfg(target_arch = "x86_64")]
mod lockstep;
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)] // intrinsics behind runtime detection; reason in the module doc
mod simd;

/// Widest working matrix (columns, after transposing so rows ≤ columns) solved here.
pub(super) const MAX_WIDTH: usize = 32;

/// Same-shaped matrices to solve, and where their pairs go.
pub(super) struct Batch<'a, T> {
    /// `[count, rows, cols]`, row-major; `rows, cols ≥ 1`.
    pub costs: &'a [T],
    pub rows: usize,
    pub cols: usize,
    pub objective: Objective,
    /// `[count, min(rows, cols)]` each.
    pub out_rows: &'a mut [usize],
    pub out_cols: &'a mut [usize],
}

/// The instruction set the fixed-width solver runs on. Only detection makes one, so a
/// backend naming AVX2 or AVX-512 proves the CPU has it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Backend(Isa);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512(simd::Avx512),
    #[cfg(target_arch = "x86_64")]
    Avx2(simd::Avx2),
    /// No vector backend: every matrix is declined.
    None,
}

impl Backend {
    /// The best backend this CPU runs: AVX-512F, else AVX2, else none.
    pub(super) fn detect() -> Self {
        Self::available().next().unwrap_or(Self(Isa::None))
    }

    /// Every backend this CPU runs, best first; the last one declines every matrix.
    pub(super) fn available() -> impl Iterator<Item = Self> {
        #[cfg(target_arch = "x86_64")]
        let vector = [
            simd::Avx512::detect().map(Isa::Avx512),
            simd::Avx2::detect().map(Isa::Avx2),
        ];
        #[cfg(not(target_arch = "x86_64"))]
        let vector: [Option<Isa>; 0] = [];
        vector.into_iter().flatten().chain([Isa::None]).map(Self)
    }
}

impl Default for Backend {
    fn default() -> Self {
        Self::detect()
    }
}

/// Solve the matrices of `batch`, appending to `declined` (ascending) the indices of those
/// not solved here: too wide, an invalid entry, infeasible, or no vector backend; the
/// general solver takes them. `scratch` holds the working matrices (grown on first use,
/// contents irrelevant).
pub(super) fn solve<T: CostScalar>(
    backend: Backend,
    scratch: &mut Vec<f64>,
    batch: Batch<'_, T>,
    declined: &mut Vec<usize>,
) {
    match backend.0 {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512(simd) => simd.solve(scratch, batch, declined),
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2(simd) => simd.solve(scratch, batch, declined),
        Isa::None => {
            let _ = scratch;
            declined.extend(0..batch.costs.len() / (batch.rows * batch.cols));
        }
    }
}
