//! Optimal fixed-interval smoothing (Rauch-Tung-Striebel) of the feedback error-state filter
//! (NavLab paper section 3.2).
//!
//! The filter feeds every estimate back, so its error state is zero after each epoch and the
//! smoother works on corrections relative to the filtered trajectory. With `c_{k+1}` the
//! correction fed back at epoch k+1 (the error-state estimate of its updates), the smoothed
//! correction `ds_k = x_s(k) - x_f+(k)` follows from the standard RTS form
//! `x_s(k) = x_f+(k) + A_k (x_s(k+1) - x_f-(k+1))`, with `x_s(k+1) - x_f-(k+1) = a_{k+1}`
//! the smoothed correction carried back through the corrections of epoch k+1:
//!
//! `A_k = P+_k Phi_k^T (P-_{k+1})^-1`, `ds_k = A_k a_{k+1}`,
//! `Ps_k = P+_k + A_k (Pa_{k+1} - P-_{k+1}) A_k^T`, starting from `ds_N = 0`, `Ps_N = P+_N`.
//! The filter's `P+` is that of the error after its reset (the attitude error relative to
//! the corrected state, [`crate::filter::error_state`]), so each correction `c` of an epoch,
//! read from the last, carries `a` and its covariance `Pa` back with the reset's inverse
//! before `c` is added: `a <- G^-1 a + c`, `Pa <- G^-1 Pa G^-T` (the attitude block; `G^-1 a +
//! c` is `log(exp(a) exp(c))` of the attitudes to second order). Without resets (a linear
//! test system) this is `a_{k+1} = ds_{k+1} + c_{k+1}`.
//!
//! Storage: the forward pass appends its [`LogEntry`]s and the output points to a temporary
//! file (never the whole mission in RAM), each entry followed by its length so that the
//! backward pass reads the file from the end in chunks. The file is deleted when the
//! [`Smoother`] is dropped, also after an error. Outputs between epochs get the smoothed
//! correction interpolated between the epochs around them (epochs are at most one
//! propagation interval apart).

use std::fs::File;
use std::io::{self, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::Path;

use nalgebra::{DMatrix, DVector};

use crate::filter::estimator::Final;
use crate::filter::{Filter, LogEntry, StateLayout};
use crate::frames::{Rot, Vec3};
use crate::strapdown::NavState;

const TAG_START: u8 = 1;
const TAG_PROPAGATED: u8 = 2;
const TAG_CORRECTED: u8 = 3;
const TAG_OUTPUT: u8 = 4;
/// A correction whose covariance is after the attitude reset.
const TAG_CORRECTED_RESET: u8 = 5;

/// One smoothed output point.
#[derive(Clone, Debug, PartialEq)]
pub struct SmoothedPoint {
    /// Time [s].
    pub t: f64,
    /// Smoothed navigation state.
    pub nav: NavState,
    /// Smoothed IMU and sensor error states (navigation entries zero).
    pub est: DVector<f64>,
    /// Smoothed error covariance.
    pub p: DMatrix<f64>,
    /// Diagonal of the filter's covariance at the same point.
    pub p_filter_diag: DVector<f64>,
    /// The filtered navigation state at the point.
    pub filtered: NavState,
    /// The filter's flags at the point (see [`crate::filter::estimator::flags`]).
    pub flags: u32,
}

/// Statistics of a smoothing run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SmootherStats {
    /// Filter epochs (covariance propagations and corrections).
    pub epochs: u64,
    /// Output points.
    pub outputs: u64,
    /// Bytes of the temporary store.
    pub store_bytes: u64,
}

/// Errors of the smoother.
#[derive(Debug, thiserror::Error)]
pub enum SmootherError {
    /// I/O on the temporary store.
    #[error("smoother store: {0}")]
    Io(#[from] io::Error),
    /// A priori covariance not positive definite.
    #[error("at t = {t_s} s the a priori covariance is not positive definite")]
    NotPositiveDefinite {
        /// Time [s].
        t_s: f64,
    },
    /// The store is inconsistent.
    #[error("smoother store is corrupt: {0}")]
    Corrupt(&'static str),
}

/// Appends entries to the temporary store during the forward pass, then runs the backward
/// pass.
#[derive(Debug)]
pub struct Smoother {
    n: usize,
    file: BufWriter<File>,
    _tmp: tempfile::TempPath,
    bytes: u64,
    epochs: u64,
    outputs: u64,
}

fn put_f64s(buf: &mut Vec<u8>, xs: &[f64]) {
    for x in xs {
        buf.extend_from_slice(&x.to_le_bytes());
    }
}

fn put_upper(buf: &mut Vec<u8>, p: &DMatrix<f64>) {
    for i in 0..p.nrows() {
        for j in i..p.ncols() {
            buf.extend_from_slice(&p[(i, j)].to_le_bytes());
        }
    }
}

fn nav_f64s(s: &NavState) -> Vec<f64> {
    let mut v = Vec::with_capacity(23);
    v.extend_from_slice(s.c_el.matrix().as_slice());
    v.push(s.h);
    v.extend_from_slice(s.v_eb_l.vector().as_slice());
    v.extend_from_slice(s.c_lb.matrix().as_slice());
    v
}

impl Smoother {
    /// A smoother for `n` states with initial covariance `p0` at `t0`; the store is created in
    /// `dir` (the system's temporary directory if `None`).
    pub fn new(
        n: usize,
        t0: f64,
        p0: &DMatrix<f64>,
        dir: Option<&Path>,
    ) -> Result<Self, SmootherError> {
        let tmp = match dir {
            Some(d) => tempfile::Builder::new()
                .prefix("aidnav-smoother-")
                .tempfile_in(d)?,
            None => tempfile::Builder::new()
                .prefix("aidnav-smoother-")
                .tempfile()?,
        };
        let (file, path) = tmp.into_parts();
        let mut me = Self {
            n,
            file: BufWriter::with_capacity(1 << 20, file),
            _tmp: path,
            bytes: 0,
            epochs: 0,
            outputs: 0,
        };
        let mut buf = Vec::new();
        put_upper(&mut buf, p0);
        me.append(TAG_START, t0, &buf)?;
        Ok(me)
    }

    fn append(&mut self, tag: u8, t: f64, payload: &[u8]) -> Result<(), SmootherError> {
        let len = (1 + 8 + payload.len()) as u32;
        self.file.write_all(&[tag])?;
        self.file.write_all(&t.to_le_bytes())?;
        self.file.write_all(payload)?;
        self.file.write_all(&len.to_le_bytes())?;
        self.file.write_all(&[tag])?;
        self.bytes += len as u64 + 5;
        Ok(())
    }

    /// Record the filter's log entries (in order).
    pub fn record(&mut self, entries: Vec<LogEntry>) -> Result<(), SmootherError> {
        for e in &entries {
            self.record_entry(e)?;
        }
        Ok(())
    }

    /// Record one log entry.
    pub fn record_entry(&mut self, e: &LogEntry) -> Result<(), SmootherError> {
        let mut buf = Vec::new();
        match e {
            LogEntry::Propagated { t, phi, p_minus } => {
                put_f64s(&mut buf, phi.as_slice());
                put_upper(&mut buf, p_minus);
                self.append(TAG_PROPAGATED, *t, &buf)?;
            }
            LogEntry::Corrected {
                t,
                dx,
                p_plus,
                reset,
            } => {
                put_f64s(&mut buf, dx.as_slice());
                put_upper(&mut buf, p_plus);
                let tag = if *reset {
                    TAG_CORRECTED_RESET
                } else {
                    TAG_CORRECTED
                };
                self.append(tag, *t, &buf)?;
            }
        }
        self.epochs += 1;
        Ok(())
    }

    /// Take one item of the estimator's final stream: log entries and output points are
    /// stored, the rest is not the smoother's.
    pub fn push(&mut self, item: Final) -> Result<(), SmootherError> {
        match item {
            Final::Log(e) => self.record_entry(&e),
            Final::Output {
                nav,
                est,
                p_diag,
                flags,
            } => self.output_point(&nav, &est, &p_diag, flags),
            Final::Measurement(_) => Ok(()),
        }
    }

    /// Record an output point: the filter's state there, its estimates, the diagonal of its
    /// (propagated) covariance and its flags.
    pub fn output_point(
        &mut self,
        nav: &NavState,
        est: &DVector<f64>,
        p_diag: &DVector<f64>,
        flags: u32,
    ) -> Result<(), SmootherError> {
        let mut buf = Vec::new();
        put_f64s(&mut buf, &nav_f64s(nav));
        put_f64s(&mut buf, est.as_slice());
        put_f64s(&mut buf, p_diag.as_slice());
        put_f64s(&mut buf, &[f64::from(flags)]);
        self.append(TAG_OUTPUT, nav.t, &buf)?;
        self.outputs += 1;
        Ok(())
    }

    /// Run the backward pass. `filter` is the filter at the end of the forward pass (its
    /// corrections give the output states). Smoothed points go to `sink` in **reverse** time
    /// order.
    pub fn finish(
        self,
        filter: &Filter,
        sink: impl FnMut(SmoothedPoint) -> Result<(), SmootherError>,
    ) -> Result<SmootherStats, SmootherError> {
        self.finish_with(filter.layout(), filter.covariance(), sink)
    }

    /// [`Smoother::finish`] from what it needs of the filter: the state layout (to apply the
    /// smoothed corrections) and the covariance after the last correction, `p_end` (`Ps_N`).
    pub fn finish_with(
        mut self,
        layout: &StateLayout,
        p_end: &DMatrix<f64>,
        mut sink: impl FnMut(SmoothedPoint) -> Result<(), SmootherError>,
    ) -> Result<SmootherStats, SmootherError> {
        self.file.flush()?;
        let stats = SmootherStats {
            epochs: self.epochs,
            outputs: self.outputs,
            store_bytes: self.bytes,
        };
        let n = self.n;
        let file = self.file.get_ref().try_clone()?;
        let mut rd = BackwardReader::new(file)?;
        let mut bw = Backward {
            layout,
            ahead: DVector::zeros(n),
            // The filtered covariance at the end has no correction after it: Ps_N = P+_N.
            ps_ahead: p_end.clone(),
            pending: None,
            waiting: Vec::new(),
        };
        while let Some((tag, t, payload)) = rd.prev()? {
            let mut f = F64s { b: &payload, i: 0 };
            match tag {
                TAG_OUTPUT => {
                    let nav = f.nav(t)?;
                    let est = DVector::from_vec(f.take(n)?);
                    let pf = DVector::from_vec(f.take(n)?);
                    let flags = f.take(1)?[0] as u32;
                    if bw.pending.is_some() {
                        bw.waiting.push((t, nav, est, pf, flags));
                    } else {
                        // At an epoch, before some of its corrections (those read already).
                        let ps = bw.ps_ahead.clone();
                        sink(point(layout, t, &nav, &est, &bw.ahead, ps, pf, flags))?;
                    }
                }
                TAG_CORRECTED | TAG_CORRECTED_RESET => {
                    let dx = DVector::from_vec(f.take(n)?);
                    // The last correction of an epoch (the first one read) has its P+.
                    bw.resolve(&f.upper(n)?, t, &mut sink)?;
                    bw.before_correction(&dx, tag == TAG_CORRECTED_RESET);
                }
                TAG_PROPAGATED => {
                    let phi = DMatrix::from_vec(n, n, f.take(n * n)?);
                    let p_minus = f.upper(n)?;
                    // If the epoch at t had no correction, P+ = P-.
                    bw.resolve(&p_minus, t, &mut sink)?;
                    bw.pending = Some((phi, p_minus, t));
                }
                TAG_START => {
                    bw.resolve(&f.upper(n)?, t, &mut sink)?;
                    if !bw.waiting.is_empty() {
                        return Err(SmootherError::Corrupt("outputs before the start"));
                    }
                }
                _ => return Err(SmootherError::Corrupt("unknown entry")),
            }
        }
        Ok(stats)
    }
}

/// An output point waiting for the epoch before it: time, filtered state, estimates, filter
/// covariance diagonal, flags.
type Waiting = (f64, NavState, DVector<f64>, DVector<f64>, u32);

/// The state of the backward pass.
struct Backward<'f> {
    layout: &'f StateLayout,
    /// Smoothed correction (and its covariance) of the epoch after the one being read,
    /// relative to the filter's state there before the corrections read so far: `ds_{k+1}`
    /// carried back through each of them (`ds_{k+1} + c_{k+1}` without resets).
    ahead: DVector<f64>,
    ps_ahead: DMatrix<f64>,
    /// A transition whose earlier epoch is not yet resolved: (Phi, P- of the later epoch, its t).
    pending: Option<(DMatrix<f64>, DMatrix<f64>, f64)>,
    /// Outputs between the earlier epoch and `pending`'s, waiting for that epoch.
    waiting: Vec<Waiting>,
}

impl Backward<'_> {
    /// The earlier epoch of `pending` is at `t_k` with covariance `p_plus`: one RTS step, then
    /// the waiting outputs, interpolated between `ds_k` and `ahead`. Nothing to do
    /// without a pending transition.
    fn resolve(
        &mut self,
        p_plus: &DMatrix<f64>,
        t_k: f64,
        sink: &mut impl FnMut(SmoothedPoint) -> Result<(), SmootherError>,
    ) -> Result<(), SmootherError> {
        let Some((phi, p_minus, t_next)) = self.pending.take() else {
            return Ok(());
        };
        let end = std::mem::replace(&mut self.ahead, DVector::zeros(0));
        let (ds_k, ps_k) = rts_step(p_plus, &phi, &p_minus, &end, &self.ps_ahead)
            .ok_or(SmootherError::NotPositiveDefinite { t_s: t_next })?;
        for (t, nav, est, pf, flags) in self.waiting.drain(..) {
            let w = if t_next > t_k {
                ((t - t_k) / (t_next - t_k)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let ds = &ds_k * (1.0 - w) + &end * w;
            let ps = &ps_k * (1.0 - w) + &self.ps_ahead * w;
            sink(point(self.layout, t, &nav, &est, &ds, ps, pf, flags))?;
        }
        self.ahead = ds_k;
        self.ps_ahead = ps_k;
        Ok(())
    }

    /// Carry `ahead` back through the correction `dx` read (from after it to before it): the
    /// reset's inverse on the attitude (with `reset`), then the correction added.
    fn before_correction(&mut self, dx: &DVector<f64>, reset: bool) {
        if reset {
            let att = self.layout.att;
            let g = crate::filter::error_state::attitude_reset(&att.get(dx));
            // G is I + [c x] / 2, invertible for any c (its eigenvalues are 1 and 1 +- i|c|/2).
            let g_inv = g.try_inverse().expect("I + [c x]/2 is invertible");
            let back = g_inv * att.get(&self.ahead);
            att.set(&mut self.ahead, &back);
            att.transform_cov(&mut self.ps_ahead, &g_inv);
        }
        self.ahead += dx;
    }
}

/// One RTS step for the feedback filter: from the smoothed correction of the next epoch plus
/// its fed-back corrections (`ahead`, the module doc's `a_{k+1}`), the smoothed correction and
/// covariance at epoch k. `None` if `p_minus` is not positive definite.
pub fn rts_step(
    p_plus: &DMatrix<f64>,
    phi: &DMatrix<f64>,
    p_minus: &DMatrix<f64>,
    ahead: &DVector<f64>,
    ps_next: &DMatrix<f64>,
) -> Option<(DVector<f64>, DMatrix<f64>)> {
    let chol = p_minus.clone().cholesky()?;
    // A = P+ Phi^T P-^-1 with P- = L L^T: X = L^-1 Phi P+, A = X^T L^-1 (the triangular
    // inverse once, then matrix products; a solve column by column cost twice the whole step).
    let l_inv = lower_inverse(&chol.unpack());
    let x = &l_inv * (phi * p_plus);
    let a = x.transpose() * &l_inv;
    let ds = &a * ahead;
    let mut ps = p_plus + &a * (ps_next - p_minus) * a.transpose();
    let t = ps.transpose();
    ps = (&ps + t) * 0.5;
    Some((ds, ps))
}

/// The inverse of a lower-triangular matrix with a nonzero diagonal (forward substitution on
/// the identity, one column at a time; the inverse is lower-triangular too).
fn lower_inverse(l: &DMatrix<f64>) -> DMatrix<f64> {
    let n = l.nrows();
    let mut inv = DMatrix::zeros(n, n);
    for j in 0..n {
        inv[(j, j)] = 1.0 / l[(j, j)];
        for i in j + 1..n {
            let mut s = 0.0;
            for k in j..i {
                s += l[(i, k)] * inv[(k, j)];
            }
            inv[(i, j)] = -s / l[(i, i)];
        }
    }
    inv
}

#[allow(clippy::too_many_arguments)]
fn point(
    layout: &StateLayout,
    t: f64,
    nav: &NavState,
    est: &DVector<f64>,
    ds: &DVector<f64>,
    p: DMatrix<f64>,
    p_filter_diag: DVector<f64>,
    flags: u32,
) -> SmoothedPoint {
    // The smoothed correction applied with the filter's own convention (error_state::inject).
    let (s_nav, s_est) = crate::filter::engine::corrected(layout, nav, est, ds);
    SmoothedPoint {
        t,
        nav: s_nav,
        est: s_est,
        p,
        p_filter_diag,
        filtered: *nav,
        flags,
    }
}

struct F64s<'a> {
    b: &'a [u8],
    i: usize,
}

impl F64s<'_> {
    fn take(&mut self, k: usize) -> Result<Vec<f64>, SmootherError> {
        let end = self.i + 8 * k;
        if end > self.b.len() {
            return Err(SmootherError::Corrupt("short entry"));
        }
        let v = self.b[self.i..end]
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8")))
            .collect();
        self.i = end;
        Ok(v)
    }
    fn upper(&mut self, n: usize) -> Result<DMatrix<f64>, SmootherError> {
        let v = self.take(n * (n + 1) / 2)?;
        let mut p = DMatrix::zeros(n, n);
        let mut k = 0;
        for i in 0..n {
            for j in i..n {
                p[(i, j)] = v[k];
                p[(j, i)] = v[k];
                k += 1;
            }
        }
        Ok(p)
    }
    fn nav(&mut self, t: f64) -> Result<NavState, SmootherError> {
        let v = self.take(22)?;
        fn rot<A: crate::frames::Frame, X: crate::frames::Frame>(
            v: &[f64],
        ) -> Result<Rot<A, X>, SmootherError> {
            Rot::try_from_matrix(nalgebra::Matrix3::from_column_slice(v), 1e-6).ok_or(
                SmootherError::Corrupt("a stored attitude is not a rotation"),
            )
        }
        Ok(NavState {
            t,
            c_el: rot(&v[0..9])?,
            h: v[9],
            v_eb_l: Vec3::new(v[10], v[11], v[12]),
            c_lb: rot(&v[13..22])?,
        })
    }
}

/// Reads a store of `[tag][t][payload][len u32][tag]` entries from the end, in chunks.
struct BackwardReader {
    file: File,
    /// File offset of `buf[0]`.
    start: u64,
    buf: Vec<u8>,
}

const CHUNK: u64 = 4 << 20;

impl BackwardReader {
    fn new(mut file: File) -> io::Result<Self> {
        let len = file.seek(SeekFrom::End(0))?;
        Ok(Self {
            file,
            start: len,
            buf: Vec::new(),
        })
    }

    /// Make sure the last `need` bytes before the current end are in the buffer.
    fn fill(&mut self, need: usize) -> io::Result<bool> {
        while self.buf.len() < need {
            if self.start == 0 {
                return Ok(false);
            }
            let take = CHUNK.min(self.start);
            let new_start = self.start - take;
            let mut chunk = vec![0u8; take as usize];
            self.file.seek(SeekFrom::Start(new_start))?;
            self.file.read_exact(&mut chunk)?;
            chunk.extend_from_slice(&self.buf);
            self.buf = chunk;
            self.start = new_start;
        }
        Ok(true)
    }

    fn prev(&mut self) -> Result<Option<(u8, f64, Vec<u8>)>, SmootherError> {
        if self.buf.is_empty() && self.start == 0 {
            return Ok(None);
        }
        if !self.fill(5)? {
            return Err(SmootherError::Corrupt("truncated trailer"));
        }
        let l = self.buf.len();
        let tag = self.buf[l - 1];
        let len = u32::from_le_bytes(self.buf[l - 5..l - 1].try_into().expect("4")) as usize;
        if !self.fill(len + 5)? {
            return Err(SmootherError::Corrupt("truncated entry"));
        }
        let l = self.buf.len();
        let entry = &self.buf[l - 5 - len..l - 5];
        if entry[0] != tag {
            return Err(SmootherError::Corrupt("tag mismatch"));
        }
        let t = f64::from_le_bytes(entry[1..9].try_into().expect("8"));
        let payload = entry[9..].to_vec();
        self.buf.truncate(l - 5 - len);
        Ok(Some((tag, t, payload)))
    }
}

/// Lines collected in reverse order on disk, written out forward.
#[derive(Debug)]
pub struct ReverseLines {
    file: BufWriter<File>,
    _tmp: tempfile::TempPath,
}

impl ReverseLines {
    /// A new store in `dir` (or the temporary directory).
    pub fn new(dir: Option<&Path>) -> io::Result<Self> {
        let tmp = match dir {
            Some(d) => tempfile::Builder::new()
                .prefix("aidnav-rows-")
                .tempfile_in(d)?,
            None => tempfile::Builder::new().prefix("aidnav-rows-").tempfile()?,
        };
        let (file, path) = tmp.into_parts();
        Ok(Self {
            file: BufWriter::with_capacity(1 << 20, file),
            _tmp: path,
        })
    }
    /// Add the line that comes before all lines added so far.
    pub fn push(&mut self, line: &[u8]) -> io::Result<()> {
        self.file.write_all(&[TAG_OUTPUT])?;
        self.file.write_all(&0f64.to_le_bytes())?;
        self.file.write_all(line)?;
        self.file
            .write_all(&((1 + 8 + line.len()) as u32).to_le_bytes())?;
        self.file.write_all(&[TAG_OUTPUT])?;
        Ok(())
    }
    /// Write all lines in forward order.
    pub fn write_forward<W: Write>(mut self, out: &mut W) -> Result<(), SmootherError> {
        self.file.flush()?;
        let mut rd = BackwardReader::new(self.file.get_ref().try_clone()?)?;
        while let Some((_, _, line)) = rd.prev()? {
            out.write_all(&line)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The triangular inverse against the identity, on the Cholesky factor of a covariance
    /// whose sigmas differ by 1e8 (as position and bias variances do): `L L^-1 = I` to
    /// rounding relative to the scales of each entry (`s_i / s_j` for entry `(i, j)`), and
    /// the inverse lower-triangular.
    #[test]
    fn lower_inverse_inverts() {
        let n = 9;
        let b = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f64 / 11.0 - 0.4);
        let scale = DMatrix::from_diagonal(&DVector::from_fn(n, |i, _| 10f64.powi(i as i32 - 4)));
        let p = &scale * (&b * b.transpose() + DMatrix::identity(n, n)) * &scale;
        let l = p.cholesky().unwrap().unpack();
        let inv = lower_inverse(&l);
        let r = &l * &inv - DMatrix::identity(n, n);
        let s = |i: usize| 10f64.powi(i as i32 - 4);
        let e = (0..n)
            .flat_map(|i| (0..n).map(move |j| (i, j)))
            .map(|(i, j)| r[(i, j)].abs() * s(j) / s(i))
            .fold(0.0, f64::max);
        assert!(e < 1e-13, "{e}");
        for j in 1..n {
            for i in 0..j {
                assert_eq!(inv[(i, j)], 0.0);
            }
        }
    }
}
