//! A training run's state between two steps, as bytes: enough to continue bit for bit where
//! the run stopped. Step, Gaussians, Adam moments, per-view exposure transforms and their Adam
//! state, densification statistics, the 3D filter's variances (recomputed only at
//! densification), the rest of the epoch's view order, the RNG's position, the densification
//! log, the progress accumulators, the initial measurements and the seconds spent so far.
//!
//! The format is little-endian: magic, version, a fingerprint of the run's settings and views,
//! then the fields in the order of [`Checkpoint`]. Reading checks every length against the
//! bytes left before allocating, so damaged bytes are an error, never a panic or a huge
//! allocation. Integrity (checksums) is the caller's: the builder stores checkpoints as
//! checksummed cache entries.

use plumb_gaussians::Gaussians;

use crate::adam::Adam;
use crate::densify::{DensifyReport, DensifyStats};
use crate::exposure::Exposure;

const MAGIC: [u8; 8] = *b"PLUMBGSC";
const VERSION: u32 = 1;

/// Why bytes are not a usable checkpoint.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CheckpointError {
    #[error("not a training checkpoint (bad magic)")]
    Magic,
    #[error("checkpoint format version {0}, this build reads {VERSION}")]
    Version(u32),
    #[error("checkpoint truncated or malformed at byte {0}")]
    Truncated(usize),
    #[error("checkpoint inconsistent: {0}")]
    Inconsistent(String),
    #[error("checkpoint of another run (other settings or views)")]
    OtherRun,
}

/// The loop's measurements before the first step, carried over a resume.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitMeasures {
    pub heldout_psnr: f64,
    pub heldout_depth_l1: f64,
    pub gaussians: usize,
    pub seconds: f64,
}

/// Everything the loop needs to continue after step `step`.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// Hash of the settings and views the run trained with ([`crate::train::Trainer`] checks it).
    pub fingerprint: u64,
    /// Steps done.
    pub step: usize,
    pub gaussians: Gaussians,
    pub adam: Adam,
    pub exposure: Vec<Exposure>,
    pub stats: DensifyStats,
    /// The 3D filter's variance per Gaussian (empty when the filter is off).
    pub filter_var: Vec<f32>,
    /// Views left in the current epoch (popped from the back).
    pub order: Vec<usize>,
    /// `ChaCha8Rng::get_word_pos` of the run's generator (seeded from the options' seed).
    pub rng_word_pos: u128,
    pub densify_log: Vec<(usize, DensifyReport)>,
    /// Loss, PSNR and step count since the last progress line.
    pub acc: (f64, f64, usize),
    pub init: InitMeasures,
    pub train_seconds: f64,
}

struct Writer(Vec<u8>);

impl Writer {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn usize(&mut self, v: usize) {
        self.u64(v as u64);
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32s(&mut self, v: &[f32]) {
        self.usize(v.len());
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    fn gaussians(&mut self, g: &Gaussians) {
        self.u8(g.sh_degree);
        self.usize(g.len());
        self.f32s(g.positions.as_flattened());
        self.f32s(g.rotations.as_flattened());
        self.f32s(g.log_scales.as_flattened());
        self.f32s(&g.opacity_logits);
        self.f32s(g.sh.as_flattened());
    }
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], CheckpointError> {
        let end = self.at.checked_add(n).filter(|e| *e <= self.b.len()).ok_or(CheckpointError::Truncated(self.at))?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], CheckpointError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8, CheckpointError> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, CheckpointError> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64, CheckpointError> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    fn f64(&mut self) -> Result<f64, CheckpointError> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    /// A count of items of `item_bytes` each that must fit in the bytes left.
    fn len(&mut self, item_bytes: usize) -> Result<usize, CheckpointError> {
        let at = self.at;
        let n = usize::try_from(self.u64()?).map_err(|_| CheckpointError::Truncated(at))?;
        if n.checked_mul(item_bytes).is_none_or(|b| b > self.b.len() - self.at) {
            return Err(CheckpointError::Truncated(at));
        }
        Ok(n)
    }
    fn usize(&mut self) -> Result<usize, CheckpointError> {
        let at = self.at;
        usize::try_from(self.u64()?).map_err(|_| CheckpointError::Truncated(at))
    }
    fn f32s(&mut self) -> Result<Vec<f32>, CheckpointError> {
        let n = self.len(4)?;
        Ok(self.take(n * 4)?.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
    fn rows<const N: usize>(&mut self, what: &str, rows: usize) -> Result<Vec<[f32; N]>, CheckpointError> {
        let flat = self.f32s()?;
        if rows.checked_mul(N) != Some(flat.len()) {
            return Err(CheckpointError::Inconsistent(format!("{what}: {} values for {rows} rows of {N}", flat.len())));
        }
        Ok(flat.chunks_exact(N).map(|c| std::array::from_fn(|i| c[i])).collect())
    }
    fn gaussians(&mut self, what: &str) -> Result<Gaussians, CheckpointError> {
        let degree = self.u8()?;
        let mut g = Gaussians::new(degree).map_err(|e| CheckpointError::Inconsistent(format!("{what}: {e}")))?;
        // At least position, rotation, scale, opacity and one SH coefficient per Gaussian.
        let n = self.len(14 * 4)?;
        g.positions = self.rows(what, n)?;
        g.rotations = self.rows(what, n)?;
        g.log_scales = self.rows(what, n)?;
        g.opacity_logits = self.f32s()?;
        if g.opacity_logits.len() != n {
            return Err(CheckpointError::Inconsistent(format!("{what}: {} opacities for {n} Gaussians", g.opacity_logits.len())));
        }
        let coeffs = n.checked_mul(g.coeffs()).ok_or(CheckpointError::Truncated(self.at))?;
        g.sh = self.rows(what, coeffs)?;
        Ok(g)
    }
}

impl Checkpoint {
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer(Vec::with_capacity(64 + self.gaussians.len() * 3 * (14 + 3 * self.gaussians.coeffs()) * 4));
        w.0.extend_from_slice(&MAGIC);
        w.u32(VERSION);
        w.u64(self.fingerprint);
        w.usize(self.step);
        w.gaussians(&self.gaussians);
        w.gaussians(&self.adam.m);
        w.gaussians(&self.adam.v);
        w.u64(self.adam.step);
        w.usize(self.exposure.len());
        for e in &self.exposure {
            let (m, v, step) = e.state();
            w.f32s(&e.affine);
            w.f32s(m);
            w.f32s(v);
            w.u32(step as u32);
        }
        w.f32s(&self.stats.accum);
        w.usize(self.stats.count.len());
        for c in &self.stats.count {
            w.u32(*c);
        }
        w.f32s(&self.filter_var);
        w.usize(self.order.len());
        for i in &self.order {
            w.usize(*i);
        }
        w.0.extend_from_slice(&self.rng_word_pos.to_le_bytes());
        w.usize(self.densify_log.len());
        for (it, r) in &self.densify_log {
            for v in [*it, r.cloned, r.split, r.pruned, r.capped] {
                w.usize(v);
            }
        }
        w.f64(self.acc.0);
        w.f64(self.acc.1);
        w.usize(self.acc.2);
        w.f64(self.init.heldout_psnr);
        w.f64(self.init.heldout_depth_l1);
        w.usize(self.init.gaussians);
        w.f64(self.init.seconds);
        w.f64(self.train_seconds);
        w.0
    }

    /// Parses bytes of [`Checkpoint::to_bytes`]; the tables' shapes are checked against each
    /// other (the views and options against the run's by the trainer).
    pub fn from_bytes(b: &[u8]) -> Result<Self, CheckpointError> {
        let mut r = Reader { b, at: 0 };
        if r.take(8).ok() != Some(&MAGIC[..]) {
            return Err(CheckpointError::Magic);
        }
        let version = r.u32()?;
        if version != VERSION {
            return Err(CheckpointError::Version(version));
        }
        let fingerprint = r.u64()?;
        let step = r.usize()?;
        let gaussians = r.gaussians("gaussians")?;
        let m = r.gaussians("adam.m")?;
        let v = r.gaussians("adam.v")?;
        let adam = Adam { m, v, step: r.u64()? };
        let n_exposure = r.len(4 * 12 * 3 + 4)?;
        let mut exposure = Vec::with_capacity(n_exposure);
        for _ in 0..n_exposure {
            let fixed = |r: &mut Reader| -> Result<[f32; 12], CheckpointError> {
                let v = r.f32s()?;
                v.try_into().map_err(|v: Vec<f32>| CheckpointError::Inconsistent(format!("exposure: {} values, 12 expected", v.len())))
            };
            let (affine, m, v) = (fixed(&mut r)?, fixed(&mut r)?, fixed(&mut r)?);
            exposure.push(Exposure::from_state(affine, m, v, r.u32()? as i32));
        }
        let accum = r.f32s()?;
        let n_count = r.len(4)?;
        let count = (0..n_count).map(|_| r.u32()).collect::<Result<Vec<_>, _>>()?;
        let stats = DensifyStats { accum, count };
        let filter_var = r.f32s()?;
        let n_order = r.len(8)?;
        let order = (0..n_order).map(|_| r.usize()).collect::<Result<Vec<_>, _>>()?;
        let rng_word_pos = u128::from_le_bytes(r.array()?);
        let n_log = r.len(5 * 8)?;
        let mut densify_log = Vec::with_capacity(n_log);
        for _ in 0..n_log {
            let it = r.usize()?;
            densify_log.push((it, DensifyReport { cloned: r.usize()?, split: r.usize()?, pruned: r.usize()?, capped: r.usize()? }));
        }
        let acc = (r.f64()?, r.f64()?, r.usize()?);
        let init = InitMeasures { heldout_psnr: r.f64()?, heldout_depth_l1: r.f64()?, gaussians: r.usize()?, seconds: r.f64()? };
        let train_seconds = r.f64()?;
        if r.at != b.len() {
            return Err(CheckpointError::Inconsistent(format!("{} bytes after the end", b.len() - r.at)));
        }
        let ck = Self { fingerprint, step, gaussians, adam, exposure, stats, filter_var, order, rng_word_pos, densify_log, acc, init, train_seconds };
        ck.check_shapes()?;
        Ok(ck)
    }

    fn check_shapes(&self) -> Result<(), CheckpointError> {
        let n = self.gaussians.len();
        let bad = |what: &str| Err(CheckpointError::Inconsistent(what.to_string()));
        let same_shape = |t: &Gaussians| t.len() == n && t.sh_degree == self.gaussians.sh_degree;
        if !same_shape(&self.adam.m) || !same_shape(&self.adam.v) {
            return bad("Adam moments and Gaussians differ in shape");
        }
        if self.stats.accum.len() != n || self.stats.count.len() != n {
            return bad("densification statistics and Gaussians differ in count");
        }
        if !self.filter_var.is_empty() && self.filter_var.len() != n {
            return bad("3D filter variances and Gaussians differ in count");
        }
        if self.order.iter().any(|&i| i >= self.exposure.len()) {
            return bad("view order names a view that does not exist");
        }
        if !self.gaussians.positions.iter().flatten().chain(self.gaussians.sh.iter().flatten()).all(|v| v.is_finite()) {
            return bad("non-finite Gaussian parameters");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plumb_render::synthetic::random_cloud;

    fn sample() -> Checkpoint {
        let g = random_cloud(20, 3, 0.5, (2.0, 3.0), (0.05, 0.1), 2);
        let mut adam = Adam::new(&g);
        adam.m.positions[3] = [0.5, -1.0, 2.0];
        adam.step = 17;
        let mut e = Exposure::identity();
        e.backward(&[[0.2, 0.4, 0.6]], &[[0.1, -0.2, 0.3]], 1e-3, Default::default());
        Checkpoint {
            fingerprint: 0xfeed,
            step: 17,
            stats: DensifyStats { accum: vec![0.25; 20], count: vec![3; 20] },
            gaussians: g,
            adam,
            exposure: vec![e, Exposure::identity()],
            filter_var: vec![1e-4; 20],
            order: vec![1, 0],
            rng_word_pos: 123_456_789_012_345,
            densify_log: vec![(10, DensifyReport { cloned: 1, split: 2, pruned: 3, capped: 4 })],
            acc: (0.5, 21.0, 2),
            init: InitMeasures { heldout_psnr: 18.0, heldout_depth_l1: 0.05, gaussians: 20, seconds: 1.5 },
            train_seconds: 3.25,
        }
    }

    /// Bytes round trip exactly; every truncation and a wrong magic or version are errors,
    /// never a panic.
    #[test]
    fn round_trip_and_damage_are_errors() {
        let ck = sample();
        let bytes = ck.to_bytes();
        assert_eq!(Checkpoint::from_bytes(&bytes).unwrap(), ck);
        for n in (0..bytes.len()).step_by(7) {
            assert!(Checkpoint::from_bytes(&bytes[..n]).is_err(), "truncated at {n} accepted");
        }
        let mut b = bytes.clone();
        b[0] ^= 1;
        assert_eq!(Checkpoint::from_bytes(&b), Err(CheckpointError::Magic));
        let mut b = bytes.clone();
        b[8] = 9;
        assert_eq!(Checkpoint::from_bytes(&b), Err(CheckpointError::Version(9)));
        // A length field blown up to 2^63 is refused before allocating.
        let mut b = bytes.clone();
        b[8 + 4 + 8 + 8 + 1 + 7] = 0x80;
        assert!(Checkpoint::from_bytes(&b).is_err());
        let mut b = bytes;
        b.push(0);
        assert!(matches!(Checkpoint::from_bytes(&b), Err(CheckpointError::Inconsistent(_))));
    }
}
