//! faer's Cholesky factorisations of the banded `K_y`, beside the
//! hand-written [`super::Band`], chosen by `[planner] kkt_factor`: the
//! dense in-place LLT of `K_y` copied into an n × n matrix, or faer's
//! sparse LLT (simplicial or supernodal) of its band pattern with the
//! symbolic analysis done once (identity ordering: a band Cholesky has no
//! fill outside the band).
//! Both read the band [`super::kkt::KktWorkspace`] assembled and use the
//! band's dynamic regularisation; nothing allocates per factorisation.
//! The planner README's table says which one is the default and why.

use super::band::{Band, REG_DELTA, REG_EPS};
use super::QpError;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt;
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky,
    SymbolicCholeskyRaw, SymmetricOrdering,
};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, MatRef, Par, Side};
use serde::{Deserialize, Serialize};

/// Which Cholesky factors the condensed QP's `K_y` (`[planner] kkt_factor`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KktFactor {
    /// The hand-written banded Cholesky ([`super::Band`]).
    #[default]
    Band,
    /// faer's dense in-place LLT of `K_y` (`Par::Seq`).
    FaerDense,
    /// faer's sparse simplicial LLT of `K_y`'s band pattern, analysed once.
    FaerSimplicial,
    /// faer's sparse supernodal LLT of `K_y`'s band pattern, analysed once.
    FaerSupernodal,
}

fn regularisation() -> LltRegularization<f64> {
    LltRegularization {
        dynamic_regularization_delta: REG_DELTA,
        dynamic_regularization_epsilon: REG_EPS,
    }
}

/// A band matrix and its Cholesky factorisation of one [`KktFactor`]: the
/// interior point's `K_y` (`KktWorkspace`), and what `tandem-bench kkt`
/// times on its own. Same calls as [`Band`], whichever factors it.
pub struct BandSystem {
    band: Band,
    faer: Option<FaerFactor>,
}

impl BandSystem {
    /// An n × n band of lower bandwidth `bw`, factored by `kind`.
    pub fn new(kind: KktFactor, n: usize, bw: usize) -> Result<Self, QpError> {
        Ok(Self {
            band: Band::new(n, bw),
            faer: FaerFactor::new(kind, n, bw)?,
        })
    }

    /// An n × n band of lower bandwidth `bw`, factored by [`Band`] itself.
    pub fn hand_written(n: usize, bw: usize) -> Self {
        Self {
            band: Band::new(n, bw),
            faer: None,
        }
    }

    /// Lower bandwidth.
    pub fn bw(&self) -> usize {
        self.band.bw()
    }

    /// Column stride of the band storage ([`Band::ld`]).
    #[inline]
    pub fn ld(&self) -> usize {
        self.band.ld()
    }

    /// Sets the matrix to zero ([`Band::clear`]).
    pub fn clear(&mut self) {
        self.band.clear();
    }

    /// The band storage, for assembly ([`Band::data_mut`]).
    #[inline]
    pub fn data_mut(&mut self) -> &mut [f64] {
        self.band.data_mut()
    }

    /// `K[i, j] += v` ([`Band::add`]).
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        self.band.add(i, j, v);
    }

    /// Factors the assembled matrix (in place for [`KktFactor::Band`]).
    pub fn factor(&mut self) -> Result<(), QpError> {
        match &mut self.faer {
            None => self.band.factor(),
            Some(f) => f.factor(self.band.data()),
        }
    }

    /// Solves `K x = b` in place with the last factor.
    pub fn solve(&mut self, b: &mut [f64]) {
        match &mut self.faer {
            None => self.band.solve(b),
            Some(f) => f.solve(b),
        }
    }

    /// What factors it: `band`, `faer dense`, `faer sparse simplicial` or
    /// `faer sparse supernodal`.
    pub fn name(&self) -> &'static str {
        match &self.faer {
            None => "band",
            Some(FaerFactor::Dense(_)) => "faer dense",
            Some(FaerFactor::Sparse(s)) if s.supernodal() => "faer sparse supernodal",
            Some(FaerFactor::Sparse(_)) => "faer sparse simplicial",
        }
    }
}

/// `K_y` factored by faer.
enum FaerFactor {
    Dense(DenseLlt),
    Sparse(Box<SparseLlt>),
}

impl FaerFactor {
    /// The factorisation `kind` of an n × n band of lower bandwidth `bw`;
    /// `None` for [`KktFactor::Band`].
    fn new(kind: KktFactor, n: usize, bw: usize) -> Result<Option<Self>, QpError> {
        Ok(match kind {
            KktFactor::Band => None,
            KktFactor::FaerDense => Some(Self::Dense(DenseLlt::new(n, bw))),
            KktFactor::FaerSimplicial => {
                Some(Self::Sparse(Box::new(SparseLlt::new(n, bw, false)?)))
            }
            KktFactor::FaerSupernodal => Some(Self::Sparse(Box::new(SparseLlt::new(n, bw, true)?))),
        })
    }

    /// Factors the band (`K[i, j]` at `j * (bw + 1) + i − j`, `i ≥ j`).
    fn factor(&mut self, band: &[f64]) -> Result<(), QpError> {
        match self {
            Self::Dense(d) => d.factor(band),
            Self::Sparse(s) => s.factor(band),
        }
    }

    /// Solves `K_y x = b` in place with the last factor.
    fn solve(&mut self, b: &mut [f64]) {
        match self {
            Self::Dense(d) => d.solve(b),
            Self::Sparse(s) => s.solve(b),
        }
    }
}

/// The band copied into a dense column-major n × n lower triangle.
struct DenseLlt {
    n: usize,
    bw: usize,
    k: Vec<f64>,
    mem: MemBuffer,
}

impl DenseLlt {
    fn new(n: usize, bw: usize) -> Self {
        let req = llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default())
            .or(llt::solve::solve_in_place_scratch::<f64>(n, 1, Par::Seq));
        Self {
            n,
            bw,
            k: vec![0.0; n * n],
            mem: MemBuffer::new(req),
        }
    }

    fn factor(&mut self, band: &[f64]) -> Result<(), QpError> {
        let (n, ld) = (self.n, self.bw + 1);
        for j in 0..n {
            let col = &mut self.k[j * n..(j + 1) * n];
            let len = ld.min(n - j);
            col[j..j + len].copy_from_slice(&band[j * ld..j * ld + len]);
            col[j + len..].iter_mut().for_each(|v| *v = 0.0);
        }
        let stack = MemStack::new(&mut self.mem);
        let kmat = MatMut::from_column_major_slice_mut(&mut self.k, n, n);
        llt::factor::cholesky_in_place(kmat, regularisation(), Par::Seq, stack, Default::default())
            .map(|_| ())
            .map_err(|_| QpError::Factorisation)
    }

    fn solve(&mut self, b: &mut [f64]) {
        let n = self.n;
        let stack = MemStack::new(&mut self.mem);
        let l = MatRef::from_column_major_slice(&self.k, n, n);
        let rhs = MatMut::from_column_major_slice_mut(&mut b[..n], n, 1);
        llt::solve::solve_in_place(l, rhs, Par::Seq, stack);
    }
}

/// faer's sparse LLT on the band pattern, simplicial or supernodal, handed
/// the upper triangle: the one the simplicial factorisation reads without
/// a transpose. (The supernodal one, handed a lower triangle, panicked
/// inside faer 0.24.4 on these bands; handed the upper one, it transposes
/// it per call, which its time includes.)
struct SparseLlt {
    n: usize,
    bw: usize,
    symbolic: SymbolicCholesky<usize>,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    values: Vec<f64>,
    l_values: Vec<f64>,
    mem: MemBuffer,
}

/// The CSC pattern of the upper triangle of an n × n band.
fn upper_band_pattern(n: usize, bw: usize) -> (Vec<usize>, Vec<usize>) {
    let mut col_ptr = Vec::with_capacity(n + 1);
    let mut row_idx = Vec::with_capacity(n * (bw + 1));
    col_ptr.push(0);
    for j in 0..n {
        row_idx.extend(j.saturating_sub(bw)..j + 1);
        col_ptr.push(row_idx.len());
    }
    (col_ptr, row_idx)
}

impl SparseLlt {
    fn new(n: usize, bw: usize, supernodal: bool) -> Result<Self, QpError> {
        let (col_ptr, row_idx) = upper_band_pattern(n, bw);
        let threshold = if supernodal {
            SupernodalThreshold::FORCE_SUPERNODAL
        } else {
            SupernodalThreshold::FORCE_SIMPLICIAL
        };
        let pattern = SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx);
        let symbolic = factorize_symbolic_cholesky(
            pattern,
            Side::Upper,
            SymmetricOrdering::Identity,
            CholeskySymbolicParams {
                supernodal_flop_ratio_threshold: threshold,
                ..Default::default()
            },
        )
        .map_err(|_| QpError::Factorisation)?;
        let req = symbolic
            .factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default())
            .or(symbolic.solve_in_place_scratch::<f64>(1, Par::Seq))
            .or(StackReq::empty());
        Ok(Self {
            n,
            bw,
            l_values: vec![0.0; symbolic.len_val()],
            values: vec![0.0; row_idx.len()],
            symbolic,
            col_ptr,
            row_idx,
            mem: MemBuffer::new(req),
        })
    }

    /// Whether faer chose its supernodal factorisation for this band.
    fn supernodal(&self) -> bool {
        matches!(self.symbolic.raw(), SymbolicCholeskyRaw::Supernodal(_))
    }

    fn factor(&mut self, band: &[f64]) -> Result<(), QpError> {
        let ld = self.bw + 1;
        for j in 0..self.n {
            let (start, end) = (self.col_ptr[j], self.col_ptr[j + 1]);
            for p in start..end {
                // K[i, j] = K[j, i], i ≤ j, stored in the band's column i.
                let i = self.row_idx[p];
                self.values[p] = band[i * ld + (j - i)];
            }
        }
        let pattern = SymbolicSparseColMatRef::new_checked(
            self.n,
            self.n,
            &self.col_ptr,
            None,
            &self.row_idx,
        );
        let a = SparseColMatRef::new(pattern, &self.values);
        let stack = MemStack::new(&mut self.mem);
        self.symbolic
            .factorize_numeric_llt(
                &mut self.l_values,
                a,
                Side::Upper,
                regularisation(),
                Par::Seq,
                stack,
                Default::default(),
            )
            .map(|_| ())
            .map_err(|_| QpError::Factorisation)
    }

    fn solve(&mut self, b: &mut [f64]) {
        let n = self.n;
        let stack = MemStack::new(&mut self.mem);
        let l = LltRef::new(&self.symbolic, &self.l_values);
        let rhs = MatMut::from_column_major_slice_mut(&mut b[..n], n, 1);
        l.solve_in_place_with_conj(Conj::No, rhs, Par::Seq, stack);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A diagonally dominant SPD band with distinct entries.
    fn fill(b: &mut BandSystem, n: usize, bw: usize) {
        b.clear();
        for j in 0..n {
            b.add(j, j, 4.0 + bw as f64 + (j % 7) as f64 * 0.3);
            for t in 1..=bw.min(n - 1 - j) {
                b.add(j + t, j, 0.5 / t as f64 + 0.01 * j as f64 / n as f64);
            }
        }
    }

    #[test]
    fn faer_factorisations_solve_the_band_as_the_hand_written_one_does() {
        for (n, bw) in [(80, 9), (120, 13), (160, 17), (240, 25), (640, 65), (30, 7)] {
            let rhs: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let mut reference = BandSystem::new(KktFactor::Band, n, bw).unwrap();
            fill(&mut reference, n, bw);
            reference.factor().unwrap();
            let mut want = rhs.clone();
            reference.solve(&mut want);
            for kind in [
                KktFactor::FaerDense,
                KktFactor::FaerSimplicial,
                KktFactor::FaerSupernodal,
            ] {
                let mut f = BandSystem::new(kind, n, bw).unwrap();
                // Twice: the second factorisation reuses the first's storage.
                for _ in 0..2 {
                    fill(&mut f, n, bw);
                    f.factor().unwrap();
                    let mut got = rhs.clone();
                    f.solve(&mut got);
                    let err = got
                        .iter()
                        .zip(&want)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    let name = f.name();
                    assert!(err < 1e-12, "{name} n {n} bw {bw}: max difference {err:e}");
                }
            }
        }
    }

    #[test]
    fn each_kkt_factor_names_what_factors_the_band() {
        let name = |k| BandSystem::new(k, 80, 9).unwrap().name();
        assert_eq!(name(KktFactor::Band), "band");
        assert_eq!(name(KktFactor::FaerDense), "faer dense");
        assert_eq!(name(KktFactor::FaerSimplicial), "faer sparse simplicial");
        assert_eq!(name(KktFactor::FaerSupernodal), "faer sparse supernodal");
    }

    #[test]
    fn kkt_factor_names_parse_as_the_config_writes_them() {
        #[derive(Deserialize)]
        struct K {
            k: KktFactor,
        }
        for (s, want) in [
            ("band", KktFactor::Band),
            ("faer-dense", KktFactor::FaerDense),
            ("faer-simplicial", KktFactor::FaerSimplicial),
            ("faer-supernodal", KktFactor::FaerSupernodal),
        ] {
            let k: K = toml::from_str(&format!("k = \"{s}\"")).unwrap();
            assert_eq!(k.k, want);
        }
        assert!(toml::from_str::<K>("k = \"cholmod\"").is_err());
    }
}
