//! Save and restore the dynamic state of a run: the fluid's populations and force fields, its
//! step count, and the host coupling's step bookkeeping and last forces, so that a restored
//! run continues bitwise (checkpoints of OpenMM and LAMMPS runs). The configuration (parameters,
//! walls) is not stored: the run is rebuilt with the same parameters, then the state loaded;
//! the shape and the MD/LB step ratio are checked.
//!
//! Format (little-endian): b"FLUCTLBS", u32 version, u64 nx ny nz, u64 steps, f64 × 19·nodes
//! populations, two optional f64 × 3·nodes force fields (u8 flag), then an optional host part.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

use crate::coupling::HostCoupling;
use crate::error::{Error, Result};
use crate::fluid::Fluid;

const MAGIC: &[u8; 8] = b"FLUCTLBS";

/// The I/O error of `path`, for `map_err`.
fn io_error(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.display().to_string(),
        source,
    }
}
const VERSION: u32 = 1;

/// The dynamic state of a fluid, as moved in and out by [`save`] and [`load`].
pub(crate) struct FluidState {
    pub shape: [usize; 3],
    pub steps: u64,
    pub populations: Vec<f64>,
    pub force_field: Option<Vec<f64>>,
    pub last_force_field: Option<Vec<f64>>,
}

/// The step bookkeeping of a host coupling.
pub(crate) struct HostState {
    pub k: u64,
    pub md_step: u64,
    pub substep: u64,
    pub last_step: Option<u64>,
    pub closed: bool,
    pub ids: Vec<u64>,
    pub forces: Vec<[f64; 3]>,
}

struct W<'a, T: Write> {
    w: T,
    path: &'a Path,
}

impl<T: Write> W<'_, T> {
    fn bytes(&mut self, b: &[u8]) -> Result<()> {
        self.w.write_all(b).map_err(io_error(self.path))
    }
    fn u64(&mut self, v: u64) -> Result<()> {
        self.bytes(&v.to_le_bytes())
    }
    fn f64s(&mut self, v: &[f64]) -> Result<()> {
        self.u64(v.len() as u64)?;
        let mut buf = Vec::with_capacity(8 * v.len());
        for x in v {
            buf.extend_from_slice(&x.to_le_bytes());
        }
        self.bytes(&buf)
    }
    fn opt_f64s(&mut self, v: Option<&[f64]>) -> Result<()> {
        match v {
            Some(v) => {
                self.bytes(&[1])?;
                self.f64s(v)
            }
            None => self.bytes(&[0]),
        }
    }
}

struct R<'a, T: Read> {
    r: T,
    path: &'a Path,
    /// Bytes read so far and the size of the file, for the "truncated" message.
    pos: u64,
    total: u64,
}

impl<T: Read> R<'_, T> {
    /// Refuse a read of `n` more bytes that the file does not hold (before allocating them).
    fn need(&self, n: u64) -> Result<()> {
        let end = self.pos.saturating_add(n);
        if end > self.total {
            return Err(Error::Io {
                path: self.path.display().to_string(),
                source: std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    format!(
                        "truncated: expected at least {end} bytes, the file has {}",
                        self.total
                    ),
                ),
            });
        }
        Ok(())
    }
    fn fill(&mut self, b: &mut [u8]) -> Result<()> {
        self.need(b.len() as u64)?;
        self.r.read_exact(b).map_err(io_error(self.path))?;
        self.pos += b.len() as u64;
        Ok(())
    }
    fn bytes<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut b = [0u8; N];
        self.fill(&mut b)?;
        Ok(b)
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.bytes()?))
    }
    fn flag(&mut self) -> Result<bool> {
        Ok(self.bytes::<1>()?[0] != 0)
    }
    fn f64s(&mut self, expect: usize) -> Result<Vec<f64>> {
        let n = self.u64()? as usize;
        if n != expect {
            return Err(self.bad(format!(
                "an array of {n} values where {expect} were expected"
            )));
        }
        self.need(8 * n as u64)?;
        let mut buf = vec![0u8; 8 * n];
        self.fill(&mut buf)?;
        Ok(buf
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect())
    }
    fn opt_f64s(&mut self, expect: usize) -> Result<Option<Vec<f64>>> {
        if self.flag()? {
            Ok(Some(self.f64s(expect)?))
        } else {
            Ok(None)
        }
    }
    fn bad(&self, what: String) -> Error {
        Error::param(
            "state file",
            self.path.display(),
            format!("not a state of this run: {what}"),
        )
    }
}

/// Write the state of `fluid` (and of `host`, if given) to `path`.
pub fn save(path: &Path, fluid: &Fluid, host: Option<&HostCoupling>) -> Result<()> {
    let file = File::create(path).map_err(io_error(path))?;
    save_to(BufWriter::new(file), path, fluid, host)
}

/// The state as bytes (for a host's own restart file: LAMMPS `write_restart`).
pub fn to_bytes(fluid: &Fluid, host: Option<&HostCoupling>) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    save_to(&mut buf, Path::new("<memory>"), fluid, host)?;
    Ok(buf)
}

/// Restore a state from bytes of [`to_bytes`]; as [`load`].
pub fn from_bytes(bytes: &[u8], fluid: &mut Fluid, host: Option<&mut HostCoupling>) -> Result<()> {
    let total = bytes.len() as u64;
    load_from(bytes, total, Path::new("<restart data>"), fluid, host)
}

fn save_to(w: impl Write, path: &Path, fluid: &Fluid, host: Option<&HostCoupling>) -> Result<()> {
    let mut w = W { w, path };
    let s = fluid.state();
    w.bytes(MAGIC)?;
    w.bytes(&VERSION.to_le_bytes())?;
    for n in s.shape {
        w.u64(n as u64)?;
    }
    w.u64(s.steps)?;
    w.f64s(&s.populations)?;
    w.opt_f64s(s.force_field.as_deref())?;
    w.opt_f64s(s.last_force_field.as_deref())?;
    match host {
        None => w.bytes(&[0])?,
        Some(h) => {
            let hs = h.state();
            w.bytes(&[1])?;
            for v in [hs.k, hs.md_step, hs.substep] {
                w.u64(v)?;
            }
            w.bytes(&[hs.last_step.is_some() as u8, hs.closed as u8])?;
            w.u64(hs.last_step.unwrap_or(0))?;
            w.u64(hs.ids.len() as u64)?;
            for id in &hs.ids {
                w.u64(*id)?;
            }
            let flat: Vec<f64> = hs.forces.iter().flatten().copied().collect();
            w.f64s(&flat)?;
        }
    }
    w.w.flush().map_err(io_error(path))
}

/// Restore a state written by [`save`] into `fluid` (and `host`), which must have been built
/// with the same shape (and the same τ/Δt). Nothing is changed if the file does not fit.
pub fn load(path: &Path, fluid: &mut Fluid, host: Option<&mut HostCoupling>) -> Result<()> {
    let file = File::open(path).map_err(io_error(path))?;
    let total = file.metadata().map_err(io_error(path))?.len();
    load_from(BufReader::new(file), total, path, fluid, host)
}

fn load_from(
    r: impl Read,
    total: u64,
    path: &Path,
    fluid: &mut Fluid,
    host: Option<&mut HostCoupling>,
) -> Result<()> {
    let mut r = R {
        r,
        path,
        pos: 0,
        total,
    };
    if &r.bytes::<8>()? != MAGIC || u32::from_le_bytes(r.bytes()?) != VERSION {
        return Err(r.bad("no fluctlb state header (version 1)".into()));
    }
    let shape = [r.u64()? as usize, r.u64()? as usize, r.u64()? as usize];
    if shape != fluid.shape() {
        return Err(r.bad(format!(
            "shape {shape:?}, the fluid has {:?}",
            fluid.shape()
        )));
    }
    let nodes = shape.iter().product::<usize>();
    let steps = r.u64()?;
    let populations = r.f64s(19 * nodes)?;
    let force_field = r.opt_f64s(3 * nodes)?;
    let last_force_field = r.opt_f64s(3 * nodes)?;
    let host_state = if r.flag()? {
        let (k, md_step, substep) = (r.u64()?, r.u64()?, r.u64()?);
        let [has_last, closed] = r.bytes::<2>()?;
        let last = r.u64()?;
        let n = r.u64()? as usize;
        r.need((n as u64).saturating_mul(8 * 4))?; // ids and 3 forces each
        let ids = (0..n).map(|_| r.u64()).collect::<Result<Vec<_>>>()?;
        let flat = r.f64s(3 * n)?;
        Some(HostState {
            k,
            md_step,
            substep,
            last_step: (has_last != 0).then_some(last),
            closed: closed != 0,
            ids,
            forces: flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        })
    } else {
        None
    };
    match (host, host_state) {
        (Some(h), Some(hs)) => h.set_state(hs).map_err(|e| r.bad(e))?,
        (Some(_), None) => return Err(r.bad("it holds no coupling state".into())),
        (None, _) => {}
    }
    fluid.set_state(FluidState {
        shape,
        steps,
        populations,
        force_field,
        last_force_field,
    });
    Ok(())
}
