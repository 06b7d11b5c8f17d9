//! Save and restore the dynamic state of a run: the fluid's populations and force fields, its
//! step count and wall momentum, and the host coupling's step bookkeeping and last forces, so
//! that a restored run continues bitwise (checkpoints of OpenMM and LAMMPS runs). The run is
//! rebuilt with the same parameters, then the state loaded; the file carries the fluid's
//! parameters and walls, and a state is refused, changing nothing, where any of them differs.
//!
//! Format version 2 (little-endian): b"FLUCTLBS", u32 version, u64 total length in bytes, the
//! parameters (u64 nx ny nz; f64 agrid, tau, density, viscosity, bulk viscosity, kT; u64 seed;
//! f64 × 3 force density; u8 ghost modes, u8 noise; per face u8 flag + f64 × 3 velocity; u64
//! solid-node count and FNV-1a hash of the mask), u64 steps, f64 × 3 boundary momentum, the
//! populations (u64 count + f64 × 19·nodes), two optional force fields (u8 flag, u64 count +
//! f64 × 3·nodes), a part tag (u8: 0 none; 1 a host coupling: u64 τ/Δt, MD step, substep, u8
//! has-last-step, u8 closed, u64 last step, u64 n, u64 × n ids, f64 × 3n forces; 2 a native MD
//! system: u64 τ/Δt, MD step, substep, steps, f64 × 3 wall momentum, u64 n, u64 × n ids, u64 × n
//! types, f64 × n masses, f64 × 3n each of positions, unwrapped positions, velocities, forces
//! and solvent forces), and a FNV-1a 64 checksum of everything before it.
//! Version 3, written for fluids of f32 precision only (f64 fluids still write version 2, byte
//! for byte as before), adds a u8 precision (1 = f32) after the noise byte; its populations are
//! the stored f32 deviations δ_i = n_i − w_i ρ₀ (exact in f64), so that a restart is bitwise.
//! A state is refused by a fluid of the other precision.
//! Populations are post-collision, node-major in global node order x + nx (y + ny z)
//! (19 per node); force fields node-major too (3 per node). Files are written atomically.
//! Post- rather than pre-collision: the pre-collision form is a streaming of the stored values
//! that is not invertible bitwise at a moving wall ((n* + δ) − δ ≠ n* in floating point), so a
//! run restarted from it would not continue bitwise. Both are layout- and decomposition-free.
//!
//! A fluid split over subdomains saves and loads the same file, collectively. Save: rank 0
//! gathers every rank's solid mask (for the header's count and hash of the global mask) and
//! block, places the blocks by their offsets and writes. Load: rank 0 reads and checks the file
//! against the whole lattice and sends each rank its block, or its refusal to all (rank 0
//! reads, not every rank: one reader, one copy of the whole state in memory, no shared file
//! system needed, and one verdict by construction). The file is the undivided run's byte for
//! byte except the boundary momentum: each block counts its own walls' and solids' share, and
//! the file holds their sum in rank order (the undivided sum to round-off; it does not enter
//! the dynamics); a loaded state gives it to rank 0 (the others start from zero), so a save
//! right after a load writes the file loaded, on any split. A host coupling's part holds the
//! counters every rank shares and every rank's last forces, merged in increasing id; loaded,
//! the records go to rank 0 (each on one rank, as after a call; `last_forces_in` finds them
//! wherever their particles are).

use std::borrow::Cow;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::comm::{self, Transport};
use crate::coupling::host::HostState;
use crate::coupling::HostCoupling;
use crate::error::{Error, Result};
use crate::fluid::{Fluid, FluidState, GhostModes, Precision};
use crate::lattice::subdomain::Subdomain;
use crate::lattice::Block;
use crate::rng::NoiseKind;

const MAGIC: &[u8; 8] = b"FLUCTLBS";
const VERSION: u32 = 2;
/// The version with a precision byte, written for f32 fluids.
const VERSION_PRECISION: u32 = 3;
/// Magic, version and total length.
const PREFIX: usize = 8 + 4 + 8;

/// The I/O error of `path`, for `map_err`.
fn io_error(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The state of a native MD system ([`crate::System`]) besides its fluid: its counters and
/// particle arrays (the force field, bonds and external forces are configuration, rebuilt by
/// the user like the fluid's parameters).
pub(crate) struct ParticleRecord {
    /// τ/Δt, the MD step and its substep in the LB step (the coupling's counters).
    pub k: u64,
    pub md_step: u64,
    pub substep: u64,
    /// MD steps done and the momentum the reflecting walls took up.
    pub steps: u64,
    pub wall_momentum: [f64; 3],
    pub ids: Vec<u64>,
    pub types: Vec<u64>,
    pub mass: Vec<f64>,
    pub positions: Vec<[f64; 3]>,
    pub unwrapped: Vec<[f64; 3]>,
    pub velocities: Vec<[f64; 3]>,
    pub forces: Vec<[f64; 3]>,
    pub solvent_forces: Vec<[f64; 3]>,
}

/// What follows the fluid in a state file (u8 tag: 0 nothing, 1 a host coupling's step
/// bookkeeping, 2 a native MD system).
enum Part<'a> {
    None,
    Host(HostState),
    Particles(&'a ParticleRecord),
}

/// The part read back, checked but not yet applied.
enum ReadPart {
    None,
    Host(HostState),
    Particles(ParticleRecord),
}

/// FNV-1a, 64 bit.
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The number of solid nodes of a mask (one byte per node, 1 solid) and its FNV-1a hash, 0
/// without solid nodes (an empty mask and an all-fluid mask are the same geometry).
fn mask_stats(mask: &[u8]) -> (u64, u64) {
    let count = mask.iter().filter(|&&s| s != 0).count() as u64;
    (count, if count > 0 { fnv1a(mask) } else { 0 })
}

/// The parameters a state belongs to, as stored in the file.
#[derive(PartialEq)]
struct Header {
    shape: [u64; 3],
    agrid: f64,
    tau: f64,
    density: f64,
    viscosity: f64,
    bulk_viscosity: f64,
    kt: f64,
    seed: u64,
    force_density: [f64; 3],
    ghost_modes: u8,
    noise: u8,
    /// 0 f64, 1 f32.
    precision: u8,
    faces: [Option<[f64; 3]>; 6],
    solid_count: u64,
    solid_hash: u64,
}

impl Header {
    fn of(fluid: &Fluid) -> Header {
        let p = fluid.params();
        let mask: Vec<u8> = fluid.walls().solid.iter().map(|&s| s as u8).collect();
        let (solid_count, solid_hash) = mask_stats(&mask);
        Header {
            shape: fluid.shape().map(|n| n as u64),
            agrid: p.agrid,
            tau: p.tau,
            density: p.density,
            viscosity: p.viscosity,
            bulk_viscosity: p.bulk_viscosity.unwrap_or(p.viscosity),
            kt: p.kt,
            seed: p.seed,
            force_density: p.force_density,
            ghost_modes: match p.ghost_modes {
                GhostModes::Zero => 0,
                GhostModes::Trt => 1,
            },
            noise: match p.noise {
                NoiseKind::Gaussian => 0,
                NoiseKind::Uniform => 1,
            },
            precision: match fluid.precision() {
                Precision::F64 => 0,
                Precision::F32 => 1,
            },
            faces: fluid.walls().faces,
            solid_count,
            solid_hash,
        }
    }

    /// The first difference between a checkpoint's header (`self`) and the fluid's, as
    /// "checkpoint has X, this fluid has Y".
    fn difference(&self, fluid: &Header) -> Option<String> {
        let f = |a: f64, b: f64, name: &str| {
            (a.to_bits() != b.to_bits()).then(|| format!("{name} = {a}, this fluid {name} = {b}"))
        };
        let face = |v: Option<[f64; 3]>| match v {
            None => "no wall".to_string(),
            Some(u) => format!("a wall moving at {u:?}"),
        };
        let names = ["zero", "trt"];
        let noises = ["gaussian", "uniform"];
        let name = |t: &[&str], i: u8| t.get(i as usize).copied().unwrap_or("?").to_string();
        let what = if self.shape != fluid.shape {
            Some(format!(
                "shape {:?}, the fluid has {:?}",
                self.shape, fluid.shape
            ))
        } else if let Some(d) = f(self.agrid, fluid.agrid, "agrid")
            .or_else(|| f(self.tau, fluid.tau, "tau"))
            .or_else(|| f(self.density, fluid.density, "density"))
            .or_else(|| f(self.viscosity, fluid.viscosity, "viscosity"))
            .or_else(|| f(self.bulk_viscosity, fluid.bulk_viscosity, "bulk_viscosity"))
            .or_else(|| f(self.kt, fluid.kt, "kT"))
        {
            Some(d)
        } else if self.seed != fluid.seed {
            Some(format!(
                "seed = {}, this fluid seed = {}",
                self.seed, fluid.seed
            ))
        } else if let Some(d) = (0..3).find_map(|a| {
            let n = format!("force_density[{}]", ["x", "y", "z"][a]);
            f(self.force_density[a], fluid.force_density[a], &n)
        }) {
            Some(d)
        } else if self.ghost_modes != fluid.ghost_modes {
            Some(format!(
                "ghost_modes = {}, this fluid ghost_modes = {}",
                name(&names, self.ghost_modes),
                name(&names, fluid.ghost_modes)
            ))
        } else if self.noise != fluid.noise {
            Some(format!(
                "noise = {}, this fluid noise = {}",
                name(&noises, self.noise),
                name(&noises, fluid.noise)
            ))
        } else if self.precision != fluid.precision {
            let names = ["f64", "f32"];
            Some(format!(
                "precision = {}, this fluid precision = {} (states do not convert between \
                 precisions)",
                name(&names, self.precision),
                name(&names, fluid.precision)
            ))
        } else if let Some(i) = (0..6).find(|&i| {
            self.faces[i].map(|u| u.map(f64::to_bits))
                != fluid.faces[i].map(|u| u.map(f64::to_bits))
        }) {
            let n = crate::fluid::boundaries::Face::ALL[i].name();
            Some(format!(
                "{} at face {n}, this fluid has {}",
                face(self.faces[i]),
                face(fluid.faces[i])
            ))
        } else if (self.solid_count, self.solid_hash) != (fluid.solid_count, fluid.solid_hash) {
            Some(format!(
                "a solid mask of {} nodes (hash {:016x}), this fluid has {} (hash {:016x})",
                self.solid_count, self.solid_hash, fluid.solid_count, fluid.solid_hash
            ))
        } else {
            None
        };
        what.map(|w| format!("checkpoint has {w}"))
    }
}

/// Little-endian writer into memory.
#[derive(Default)]
struct W(Vec<u8>);

impl W {
    fn bytes(&mut self, b: &[u8]) {
        self.0.extend_from_slice(b);
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f64s(&mut self, v: &[f64]) {
        self.u64(v.len() as u64);
        self.0.reserve(8 * v.len());
        for x in v {
            self.f64(*x);
        }
    }
    fn opt_f64s(&mut self, v: Option<&[f64]>) {
        match v {
            Some(v) => {
                self.bytes(&[1]);
                self.f64s(v)
            }
            None => self.bytes(&[0]),
        }
    }
}

/// Little-endian reader of a verified byte slice (structure errors are real inconsistencies).
struct R<'a> {
    b: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl R<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        if n > self.b.len() - self.pos {
            return Err(bad(
                self.path,
                format!("a record runs past the end at byte {}", self.pos),
            ));
        }
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_bits(self.u64()?))
    }
    fn f64s(&mut self, expect: usize) -> Result<Vec<f64>> {
        let n = self.u64()?;
        if n != expect as u64 {
            return Err(bad(
                self.path,
                format!("an array of {n} values where {expect} were expected"),
            ));
        }
        Ok(self
            .take(8 * expect)?
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect())
    }
    /// A particle count whose `words_each` u64 words per particle (and more) must still follow.
    fn count(&mut self, words_each: u64) -> Result<usize> {
        let n = self.u64()?;
        if n > (self.b.len() - self.pos) as u64 / (8 * words_each) {
            return Err(bad(self.path, format!("{n} particles in a shorter record")));
        }
        Ok(n as usize)
    }
    /// A string of u64 length and UTF-8 bytes.
    fn text(&mut self) -> Result<String> {
        let n = usize::try_from(self.u64()?).unwrap_or(usize::MAX);
        Ok(String::from_utf8_lossy(self.take(n)?).into_owned())
    }
    fn u64s(&mut self, n: usize) -> Result<Vec<u64>> {
        (0..n).map(|_| self.u64()).collect()
    }
    fn vec3s(&mut self, n: usize) -> Result<Vec<[f64; 3]>> {
        let flat = self.f64s(3 * n)?;
        Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
    }
    fn opt_f64s(&mut self, expect: usize) -> Result<Option<Vec<f64>>> {
        match self.u8()? {
            0 => Ok(None),
            _ => Ok(Some(self.f64s(expect)?)),
        }
    }
}

fn bad(path: &Path, what: String) -> Error {
    Error::param(
        "state file",
        path.display(),
        format!("not a state of this run: {what}"),
    )
}

fn truncated(path: &Path, what: String) -> Error {
    Error::Io {
        path: path.display().to_string(),
        source: std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            format!("truncated: {what}"),
        ),
    }
}

/// The path of the temporary file a save of `path` writes first (same directory).
fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp-{}", std::process::id()));
    path.with_file_name(name)
}

/// Write `bytes` to `path` atomically: a temporary file in the same directory, fsync, rename
/// over `path`, fsync of the directory. `stop_after` (tests only) simulates a kill after that
/// many bytes: the temporary file is left half written and `path` untouched.
fn write_atomic(path: &Path, bytes: &[u8], stop_after: Option<usize>) -> Result<()> {
    let tmp = temp_path(path);
    let write = || -> std::io::Result<()> {
        let mut file = File::create(&tmp)?;
        if let Some(n) = stop_after {
            file.write_all(&bytes[..n.min(bytes.len())])?;
            return Err(std::io::Error::other("save interrupted (test hook)"));
        }
        file.write_all(bytes)?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)
    };
    if let Err(e) = write() {
        if stop_after.is_none() {
            let _ = std::fs::remove_file(&tmp);
        }
        return Err(io_error(path)(e));
    }
    // The rename is durable once the directory is; best effort (not every platform can).
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Write the state of `fluid` (and of `host`, if given) to `path`, atomically: a kill or an
/// error during the save leaves a previous file at `path` as it was.
///
/// A fluid split over subdomains is saved collectively: every rank calls it (rank 0's `path`
/// is the one written); rank 0 gathers the blocks and writes the file of the whole lattice
/// (see [`to_bytes`]). The call fails on every rank if it fails on one, with rank 0's message
/// where its write failed. With a host coupling, every rank passes its own.
pub fn save(path: &Path, fluid: &Fluid, host: Option<&HostCoupling>) -> Result<()> {
    save_with(path, fluid, host, None)
}

/// A save killed after `bytes` bytes of the temporary file, for tests of [`save`] (of a split
/// fluid: rank 0's write is killed, and every rank fails).
#[doc(hidden)]
pub fn save_interrupted(
    path: &Path,
    fluid: &Fluid,
    host: Option<&HostCoupling>,
    bytes: usize,
) -> Result<()> {
    save_with(path, fluid, host, Some(bytes))
}

fn save_with(
    path: &Path,
    fluid: &Fluid,
    host: Option<&HostCoupling>,
    stop_after: Option<usize>,
) -> Result<()> {
    if !fluid.subdomain().is_split() {
        let bytes = write_state(&Header::of(fluid), &fluid.state(), part_of(host));
        return write_atomic(path, &bytes, stop_after);
    }
    let bytes = split_bytes(fluid, host)?;
    let comm = fluid.comm();
    let written = match comm.rank() {
        0 => write_atomic(path, &bytes, stop_after),
        _ => Ok(()),
    };
    root_verdict(comm, written)
}

/// The state as bytes (for a host's own restart file: LAMMPS `write_restart`): those of
/// [`save`]'s file.
///
/// Of a split fluid, collective: rank 0 gets the bytes of the whole lattice's state, every
/// other rank an empty `Vec` (the host writes rank 0's, as LAMMPS does its global fix data).
/// They are the bytes the undivided run writes at the same step, up to the boundary momentum,
/// which each block sums for itself (see the module doc); so a state saved on some number of
/// ranks restarts on any other.
pub fn to_bytes(fluid: &Fluid, host: Option<&HostCoupling>) -> Result<Vec<u8>> {
    if fluid.subdomain().is_split() {
        return split_bytes(fluid, host);
    }
    Ok(write_state(
        &Header::of(fluid),
        &fluid.state(),
        part_of(host),
    ))
}

fn part_of(host: Option<&HostCoupling>) -> Part<'_> {
    host.map_or(Part::None, |h| Part::Host(h.state()))
}

/// Write the state of a native MD system: its `fluid` and the particle record, atomically.
pub(crate) fn save_particles(path: &Path, fluid: &Fluid, rec: &ParticleRecord) -> Result<()> {
    whole_with(fluid, "particles")?;
    let bytes = write_state(&Header::of(fluid), &fluid.state(), Part::Particles(rec));
    write_atomic(path, &bytes, None)
}

/// A checkpoint of a fluid split over subdomains holds no native MD system (it runs on one
/// rank): refused with `what`, a part that goes with the fluid.
fn whole_with(fluid: &Fluid, what: &str) -> Result<()> {
    let sub = fluid.subdomain();
    if sub.is_split() {
        return Err(Error::param(
            format!("checkpoint of a split fluid with {what}"),
            format!("subdomain {} of {:?}", sub.rank, sub.parts),
            "is not supported yet: save and load a split fluid alone, or whole (undivided) \
             fluids with it",
        ));
    }
    Ok(())
}

/// Every rank of a split fluid passes its host coupling, or none does: else every rank fails
/// (none left waiting for the others). Collective.
fn same_part(fluid: &Fluid, host: bool) -> Result<()> {
    let h = f64::from(u8::from(host));
    let mut v = [h, -h];
    fluid.comm().all_reduce(&mut v, comm::Reduce::Max)?;
    if v[0] != -v[1] {
        return Err(Error::param(
            "checkpoint of a split fluid with a host coupling",
            format!("passed by some ranks only (this rank: {host})"),
            "every rank passes its host coupling, or none does",
        ));
    }
    Ok(())
}

/// Message tags of the collective save and load (each over `all_to_all`: it and the next).
const MASK_TAG: u32 = 400;
const GATHER_TAG: u32 = 402;
const SCATTER_TAG: u32 = 404;
const VERDICT_TAG: u32 = 406;
const HOST_TAG: u32 = 408;

/// The block of `rank` in the decomposition of `sub` (x fastest over the grid of parts).
fn block_of(sub: &Subdomain, rank: usize) -> Block {
    let p = sub.parts;
    let c = [rank % p[0], (rank / p[0]) % p[1], rank / (p[0] * p[1])];
    Block {
        global: sub.block.global,
        offset: std::array::from_fn(|a| sub.cuts[a][c[a]]),
        shape: std::array::from_fn(|a| sub.cuts[a][c[a] + 1] - sub.cuts[a][c[a]]),
    }
}

/// The solid mask of this block, one byte per node (empty: no solid node), for
/// [`global_header`].
fn mask_bytes(fluid: &Fluid) -> Vec<u8> {
    fluid.walls().solid.iter().map(|&s| u8::from(s)).collect()
}

/// The header of the whole lattice of a split `fluid`, on rank 0, from every rank's
/// [`mask_bytes`] (rank order): the global shape, and the count and hash of the global mask.
fn global_header(fluid: &Fluid, masks: &[Vec<u8>]) -> Result<Header> {
    let sub = fluid.subdomain();
    let global = sub.block.global;
    let mut mask = vec![0u8; global.iter().product()];
    for (r, m) in masks.iter().enumerate() {
        let b = block_of(sub, r);
        if m.is_empty() {
            continue;
        }
        if m.len() != b.len() {
            return Err(Error::Internal(format!(
                "checkpoint of a split fluid: rank {r} has a solid mask of {} nodes, its block {}",
                m.len(),
                b.len()
            )));
        }
        for z in 0..b.shape[2] {
            for y in 0..b.shape[1] {
                for x in 0..b.shape[0] {
                    mask[b.global_index(x, y, z) as usize] = m[b.node(x, y, z)];
                }
            }
        }
    }
    let mut h = Header::of(fluid);
    h.shape = global.map(|n| n as u64);
    (h.solid_count, h.solid_hash) = mask_stats(&mask);
    Ok(h)
}

/// Append the arrays and counters of a fluid state (no shape: the reader knows it).
fn put_state(w: &mut W, s: &FluidState) {
    w.u64(s.steps);
    for v in s.boundary_momentum {
        w.f64(v);
    }
    w.f64s(&s.populations);
    w.opt_f64s(s.force_field.as_deref());
    w.opt_f64s(s.last_force_field.as_deref());
}

/// Read a state of [`put_state`] of a block of `shape`.
fn get_state(r: &mut R, shape: [usize; 3]) -> Result<FluidState> {
    let nodes = shape.iter().product::<usize>();
    Ok(FluidState {
        shape,
        steps: r.u64()?,
        boundary_momentum: [r.f64()?, r.f64()?, r.f64()?],
        populations: r.f64s(19 * nodes)?,
        force_field: r.opt_f64s(3 * nodes)?,
        last_force_field: r.opt_f64s(3 * nodes)?,
    })
}

/// The file of a split fluid's state on rank 0 (empty elsewhere), that of the whole lattice:
/// every rank's block gathered at rank 0 and placed by its offset, the header of the global
/// lattice (its solid mask gathered). The boundary momentum, which every block counts for its
/// own walls and solid nodes, is their sum in rank order (of those not zero; the undivided
/// run's to round-off, not bitwise: it sums over the nodes in another order); a state loaded
/// into a split fluid gives its momentum to rank 0, so that a save right after writes the same
/// Append a host coupling's state: u64 τ/Δt, MD step, substep, u8 has-last-step, u8 closed,
/// u64 last step, u64 n, u64 × n ids, f64 × 3n forces.
fn put_host(w: &mut W, hs: &HostState) {
    for v in [hs.k, hs.md_step, hs.substep] {
        w.u64(v);
    }
    w.bytes(&[hs.last_step.is_some() as u8, hs.closed as u8]);
    w.u64(hs.last_step.unwrap_or(0));
    w.u64(hs.ids.len() as u64);
    for id in &hs.ids {
        w.u64(*id);
    }
    let flat: Vec<f64> = hs.forces.iter().flatten().copied().collect();
    w.f64s(&flat);
}

/// Read a host state of [`put_host`].
fn get_host(r: &mut R, path: &Path) -> Result<HostState> {
    let (k, md_step, substep) = (r.u64()?, r.u64()?, r.u64()?);
    let (has_last, closed) = (r.u8()?, r.u8()?);
    let last = r.u64()?;
    let n = r.count(1)?;
    let ids = r.u64s(n)?;
    let forces = r.vec3s(n)?;
    counters_ok(path, k, md_step, substep)?;
    Ok(HostState {
        k,
        md_step,
        substep,
        last_step: (has_last != 0).then_some(last),
        closed: closed != 0,
        ids,
        forces,
    })
}

/// The host states of every rank of a split fluid (gathered in rank order) as one: the
/// counters, which every rank must share, and every rank's (id, force) records in increasing
/// id (one per id), so that the file knows no decomposition.
fn merge_hosts(states: Vec<Vec<u8>>) -> Result<HostState> {
    let path = Path::new("<gathered host states>");
    let mut all: Option<HostState> = None;
    let mut records: Vec<(u64, [f64; 3])> = Vec::new();
    for (rank, bytes) in states.iter().enumerate() {
        let mut r = R {
            b: bytes,
            pos: 0,
            path,
        };
        let hs = get_host(&mut r, path)?;
        records.extend(hs.ids.iter().copied().zip(hs.forces.iter().copied()));
        let counters = |h: &HostState| (h.k, h.md_step, h.substep, h.last_step, h.closed);
        match &all {
            Some(first) if counters(first) != counters(&hs) => {
                return Err(Error::Internal(format!(
                    "checkpoint of a split fluid: the host coupling of rank {rank} is at \
                     (tau/dt, MD step, substep, last step, closed) {:?}, rank 0's at {:?}",
                    counters(&hs),
                    counters(first)
                )))
            }
            Some(_) => {}
            None => all = Some(hs),
        }
    }
    records.sort_by_key(|&(id, _)| id);
    records.dedup_by_key(|&mut (id, _)| id);
    let mut hs = all.ok_or_else(|| Error::Internal("no host state gathered".into()))?;
    (hs.ids, hs.forces) = records.into_iter().unzip();
    Ok(hs)
}

/// bytes. Collective; fails on every rank if it does on one.
fn split_bytes(fluid: &Fluid, host: Option<&HostCoupling>) -> Result<Vec<u8>> {
    same_part(fluid, host.is_some())?;
    let (sub, comm) = (fluid.subdomain(), fluid.comm());
    let hosts = match host {
        Some(h) => {
            let mut w = W::default();
            put_host(&mut w, &h.state());
            Some(comm::gather(comm, w.0, 0, HOST_TAG)?)
        }
        None => None,
    };
    let masks = comm::gather(comm, mask_bytes(fluid), 0, MASK_TAG)?;
    let mut w = W::default();
    for n in sub.block.offset.iter().chain(&sub.block.shape) {
        w.u64(*n as u64);
    }
    put_state(&mut w, &fluid.state());
    let blocks = comm::gather(comm, w.0, 0, GATHER_TAG)?;
    let bytes = match comm.rank() {
        0 => global_header(fluid, &masks).and_then(|h| {
            let whole = assemble(sub, blocks)?;
            let part = match hosts {
                Some(states) => Part::Host(merge_hosts(states)?),
                None => Part::None,
            };
            Ok(write_state(&h, &whole, part))
        }),
        _ => Ok(Vec::new()),
    };
    root_verdict(comm, bytes)
}

/// The state of the whole lattice from the gathered blocks of [`split_bytes`] (rank order).
fn assemble(sub: &Subdomain, blocks: Vec<Vec<u8>>) -> Result<FluidState> {
    let path = Path::new("<gathered blocks>");
    let mut whole = FluidState::empty(sub.block.global, 0, [0.0; 3]);
    for (rank, bytes) in blocks.into_iter().enumerate() {
        let b = block_of(sub, rank);
        let mut r = R {
            b: &bytes,
            pos: 0,
            path,
        };
        let at = [r.u64()?, r.u64()?, r.u64()?, r.u64()?, r.u64()?, r.u64()?];
        let part = get_state(&mut r, b.shape)?;
        let steps = if rank == 0 { part.steps } else { whole.steps };
        if at.map(|n| n as usize) != [b.offset, b.shape].concat()[..] || part.steps != steps {
            return Err(Error::Internal(format!(
                "checkpoint of a split fluid: rank {rank} holds block at {:?} of shape {:?} \
                 after {} steps, the decomposition's is at {:?} of shape {:?} (rank 0 after {} \
                 steps)",
                &at[..3],
                &at[3..],
                part.steps,
                b.offset,
                b.shape,
                steps
            )));
        }
        whole.steps = steps;
        for (m, v) in whole
            .boundary_momentum
            .iter_mut()
            .zip(part.boundary_momentum)
        {
            if rank == 0 || v != 0.0 {
                *m += v;
            }
        }
        whole.paste(&b, &part);
    }
    Ok(whole)
}

/// Rank 0's verdict on every rank: its error (rebuilt on the other ranks, the same variant and
/// message), or, where rank 0 succeeded, each rank's own result, an error on every rank if it
/// is one on any ([`comm::agree`]). Collective.
fn root_verdict<T>(comm: &dyn Transport, r: Result<T>) -> Result<T> {
    let msg = match (&r, comm.rank()) {
        (Err(e), 0) => encode_error(e),
        _ => Vec::new(),
    };
    let got = comm::scatter(comm, vec![msg; comm.size()], 0, VERDICT_TAG)?;
    if !got.is_empty() {
        return match r {
            Err(e) if comm.rank() == 0 => Err(e),
            _ => Err(decode_error(&got)),
        };
    }
    comm::agree(comm, r)
}

/// The kinds of I/O error an error of another rank keeps ([`encode_error`]; others: `Other`).
const IO_KINDS: [std::io::ErrorKind; 12] = {
    use std::io::ErrorKind::*;
    [
        Other,
        NotFound,
        PermissionDenied,
        AlreadyExists,
        UnexpectedEof,
        InvalidData,
        InvalidInput,
        Interrupted,
        WriteZero,
        StorageFull,
        ReadOnlyFilesystem,
        IsADirectory,
    ]
};

/// An error as bytes (never empty), for [`decode_error`] on another rank.
fn encode_error(e: &Error) -> Vec<u8> {
    let mut w = W::default();
    let text = |w: &mut W, t: &str| {
        w.u64(t.len() as u64);
        w.bytes(t.as_bytes());
    };
    w.bytes(&[e.code() as u8]);
    match e {
        Error::InvalidParameter { name, value, valid } => {
            for t in [name, value, valid] {
                text(&mut w, t);
            }
        }
        Error::Unstable { step, reason } => {
            w.u64(*step);
            text(&mut w, reason);
        }
        Error::Config(t) | Error::Internal(t) => text(&mut w, t),
        Error::Io { path, source } => {
            let kind = IO_KINDS.iter().position(|&k| k == source.kind());
            w.bytes(&[kind.unwrap_or(0) as u8]);
            text(&mut w, path);
            text(&mut w, &source.to_string());
        }
    }
    w.0
}

/// The error of [`encode_error`]: the same variant, and the same message.
fn decode_error(b: &[u8]) -> Error {
    let mut r = R {
        b,
        pos: 0,
        path: Path::new("<error of rank 0>"),
    };
    let decode = |r: &mut R| -> Result<Error> {
        Ok(match r.u8()? {
            1 => Error::InvalidParameter {
                name: r.text()?,
                value: r.text()?,
                valid: r.text()?,
            },
            2 => Error::Unstable {
                step: r.u64()?,
                reason: r.text()?,
            },
            3 => Error::Config(r.text()?),
            4 => {
                let kind = IO_KINDS.get(r.u8()? as usize).copied();
                let path = r.text()?;
                let kind = kind.unwrap_or(std::io::ErrorKind::Other);
                Error::Io {
                    path,
                    source: std::io::Error::new(kind, r.text()?),
                }
            }
            _ => Error::Internal(r.text()?),
        })
    };
    decode(&mut r).unwrap_or_else(|e| {
        Error::Internal(format!(
            "an error of rank 0 that did not arrive whole ({e})"
        ))
    })
}

/// The file of state `s` (of the whole lattice) with header `h`.
fn write_state(h: &Header, s: &FluidState, part: Part) -> Vec<u8> {
    let mut w = W::default();
    let version = if h.precision == 0 {
        VERSION
    } else {
        VERSION_PRECISION
    };
    w.bytes(MAGIC);
    w.bytes(&version.to_le_bytes());
    w.u64(0); // total length, patched below
    for n in h.shape {
        w.u64(n);
    }
    for v in [
        h.agrid,
        h.tau,
        h.density,
        h.viscosity,
        h.bulk_viscosity,
        h.kt,
    ] {
        w.f64(v);
    }
    w.u64(h.seed);
    for v in h.force_density {
        w.f64(v);
    }
    w.bytes(&[h.ghost_modes, h.noise]);
    if version == VERSION_PRECISION {
        w.bytes(&[h.precision]);
    }
    for face in h.faces {
        w.bytes(&[face.is_some() as u8]);
        for v in face.unwrap_or([0.0; 3]) {
            w.f64(v);
        }
    }
    w.u64(h.solid_count);
    w.u64(h.solid_hash);
    put_state(&mut w, s);
    match part {
        Part::None => w.bytes(&[0]),
        Part::Host(hs) => {
            w.bytes(&[1]);
            put_host(&mut w, &hs);
        }
        Part::Particles(p) => {
            w.bytes(&[2]);
            for v in [p.k, p.md_step, p.substep, p.steps] {
                w.u64(v);
            }
            for v in p.wall_momentum {
                w.f64(v);
            }
            w.u64(p.ids.len() as u64);
            for v in p.ids.iter().chain(&p.types) {
                w.u64(*v);
            }
            w.f64s(&p.mass);
            for a in [
                &p.positions,
                &p.unwrapped,
                &p.velocities,
                &p.forces,
                &p.solvent_forces,
            ] {
                let flat: Vec<f64> = a.iter().flatten().copied().collect();
                w.f64s(&flat);
            }
        }
    }
    let total = (w.0.len() + 8) as u64;
    w.0[12..20].copy_from_slice(&total.to_le_bytes());
    let sum = fnv1a(&w.0);
    w.u64(sum);
    w.0
}

/// Restore a state from bytes of [`to_bytes`]; as [`load`]. Into a split fluid, collective:
/// rank 0's `bytes` are read (those of the other ranks are not: they may be empty, or the
/// same bytes, as LAMMPS's `read_restart` gives every rank).
pub fn from_bytes(bytes: &[u8], fluid: &mut Fluid, host: Option<&mut HostCoupling>) -> Result<()> {
    let path = Path::new("<restart data>");
    if fluid.subdomain().is_split() {
        return load_split(fluid, host, path, || Ok(Cow::Borrowed(bytes)));
    }
    load_from(bytes, path, fluid, host)
}

/// Restore a state written by [`save`] into `fluid` (and `host`), which must have been built
/// with the same parameters, walls and solid mask (and the same τ/Δt). Refused, with nothing
/// changed, if the file is truncated, corrupted, followed by other bytes, of another format
/// version, or does not fit.
///
/// Into a split fluid, collective (every rank calls it): rank 0 reads its `path` (no shared
/// file system needed, one reader, one copy of the whole state in memory), checks it against
/// the whole lattice and sends each rank its block; a refusal reaches every rank with rank 0's
/// message, and changes no rank's state. The state may have been saved on any number of ranks.
pub fn load(path: &Path, fluid: &mut Fluid, host: Option<&mut HostCoupling>) -> Result<()> {
    if fluid.subdomain().is_split() {
        return load_split(fluid, host, path, || {
            std::fs::read(path).map(Cow::Owned).map_err(io_error(path))
        });
    }
    let bytes = std::fs::read(path).map_err(io_error(path))?;
    load_from(&bytes, path, fluid, host)
}

/// [`load`] into a split fluid; `read` gives rank 0 the bytes. Collective.
fn load_split<'a>(
    fluid: &mut Fluid,
    host: Option<&mut HostCoupling>,
    path: &Path,
    read: impl FnOnce() -> Result<Cow<'a, [u8]>>,
) -> Result<()> {
    same_part(fluid, host.is_some())?;
    let (sub, comm) = (fluid.subdomain(), fluid.comm());
    let masks = comm::gather(comm, mask_bytes(fluid), 0, MASK_TAG)?;
    let n = comm.size();
    // Rank 0: each rank's block (tag 0), or the refusal for all (tag 1).
    let send = match comm.rank() {
        0 => {
            let blocks = global_header(fluid, &masks).and_then(|h| {
                let (whole, part) = read_state(&read()?, path, &h)?;
                // The host coupling's counters go to every rank, the last forces of every
                // particle to rank 0 alone: each record on one rank, as after a call, so that
                // sums over the ranks' records count each once (the owed kick of the total
                // momentum) and `last_forces_in` finds each wherever its particle is now.
                let hs = match (host.is_some(), part) {
                    (true, ReadPart::Host(hs)) => Some(hs),
                    (true, _) => return Err(bad(path, "it holds no coupling state".into())),
                    (false, _) => None,
                };
                Ok((0..n)
                    .map(|rank| {
                        let mut part = whole.cut(&block_of(sub, rank));
                        if rank == 0 {
                            part.boundary_momentum = whole.boundary_momentum;
                        }
                        let mut w = W(vec![0]);
                        put_state(&mut w, &part);
                        if let Some(hs) = &hs {
                            let none = HostState {
                                ids: Vec::new(),
                                forces: Vec::new(),
                                ..*hs
                            };
                            put_host(&mut w, if rank == 0 { hs } else { &none });
                        }
                        w.0
                    })
                    .collect())
            });
            blocks.unwrap_or_else(|e| {
                let mut m = vec![1];
                m.extend(encode_error(&e));
                vec![m; n]
            })
        }
        _ => Vec::new(),
    };
    let mine = comm::scatter(comm, send, 0, SCATTER_TAG)?;
    let state = match mine.split_first() {
        Some((0, b)) => {
            let mut r = R {
                b,
                pos: 0,
                path: Path::new("<block of rank 0>"),
            };
            let state = get_state(&mut r, sub.block.shape)?;
            let hs = match &host {
                Some(h) => {
                    let hs = get_host(&mut r, path)?;
                    h.fits(&hs).map_err(|e| bad(path, e))?;
                    Some(hs)
                }
                None => None,
            };
            Ok((state, hs))
        }
        Some((_, e)) => Err(decode_error(e)),
        None => Err(Error::Internal("no block from rank 0".into())),
    };
    // Applied on every rank or on none.
    let (state, hs) = comm::agree(comm, state)?;
    if let (Some(h), Some(hs)) = (host, hs) {
        h.set_state(hs).map_err(|e| bad(path, e))?;
    }
    fluid.set_state(state);
    // The ghosts now, not at the next step: observables read them (a host's thermo output
    // right after a restart).
    fluid.refresh_ghosts()
}

/// Check the envelope (magic, version, length, checksum) of `b`.
fn verify(b: &[u8], path: &Path) -> Result<()> {
    if b.len() < 12 {
        return Err(truncated(
            path,
            format!("expected at least {PREFIX} bytes, the file has {}", b.len()),
        ));
    }
    if &b[..8] != MAGIC {
        return Err(bad(path, "no fluctlb state header".into()));
    }
    let version = u32::from_le_bytes(b[8..12].try_into().expect("4 bytes"));
    if version != VERSION && version != VERSION_PRECISION {
        let hint = if version < VERSION {
            " (version 1 states carry no parameters and no checksum and are not read; restart \
             from the run's configuration and save it again with this version)"
        } else {
            " (written by a newer fluctlb)"
        };
        return Err(bad(
            path,
            format!(
                "format version {version}, this fluctlb reads version {VERSION} (and \
                 {VERSION_PRECISION} for f32 fluids){hint}"
            ),
        ));
    }
    if b.len() < PREFIX {
        return Err(truncated(
            path,
            format!("expected at least {PREFIX} bytes, the file has {}", b.len()),
        ));
    }
    let total = u64::from_le_bytes(b[12..20].try_into().expect("8 bytes"));
    let n = b.len() as u64;
    let corrupted = |at: usize| {
        let stored = u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"));
        let sum = fnv1a(&b[..at]);
        (stored != sum).then(|| {
            bad(
                path,
                format!(
                    "corrupted: checksum {stored:016x} in the file, {sum:016x} of its contents"
                ),
            )
        })
    };
    if total < (PREFIX + 8) as u64 {
        return Err(bad(path, format!("corrupted: a length of {total} bytes")));
    }
    if n < total {
        return Err(truncated(
            path,
            format!("expected {total} bytes, the file has {n}"),
        ));
    }
    if let Some(e) = corrupted(total as usize - 8) {
        return Err(e);
    }
    if n > total {
        return Err(bad(
            path,
            format!(
                "{} trailing bytes after the checksum (at byte {total})",
                n - total
            ),
        ));
    }
    Ok(())
}

fn load_from(
    b: &[u8],
    path: &Path,
    fluid: &mut Fluid,
    host: Option<&mut HostCoupling>,
) -> Result<()> {
    let (state, part) = read_state(b, path, &Header::of(fluid))?;
    // Everything is read and checked; now apply.
    match (host, part) {
        (Some(h), ReadPart::Host(hs)) => h.set_state(hs).map_err(|e| bad(path, e))?,
        (Some(_), _) => return Err(bad(path, "it holds no coupling state".into())),
        (None, _) => {}
    }
    fluid.set_state(state);
    Ok(())
}

/// Restore a state of [`save_particles`] into `fluid` and return its particle record, once
/// `fits` (the system's own check that the record belongs to it) accepted it; refused, with
/// nothing changed, as [`load`].
pub(crate) fn load_particles(
    path: &Path,
    fluid: &mut Fluid,
    fits: impl FnOnce(&ParticleRecord) -> std::result::Result<(), String>,
) -> Result<ParticleRecord> {
    whole_with(fluid, "particles")?;
    let bytes = std::fs::read(path).map_err(io_error(path))?;
    let (state, part) = read_state(&bytes, path, &Header::of(fluid))?;
    let ReadPart::Particles(rec) = part else {
        return Err(bad(
            path,
            "it holds no particle state (written by Fluid.save or a host coupling, not by \
             System.save)"
                .into(),
        ));
    };
    fits(&rec).map_err(|e| bad(path, e))?;
    fluid.set_state(state);
    Ok(rec)
}

/// Parse and check a state file for a fluid (of the whole lattice) whose header is `expect`,
/// changing nothing.
fn read_state(b: &[u8], path: &Path, expect: &Header) -> Result<(FluidState, ReadPart)> {
    verify(b, path)?;
    let mut r = R {
        b: &b[..b.len() - 8],
        pos: PREFIX,
        path,
    };
    let shape = [r.u64()?, r.u64()?, r.u64()?];
    let [agrid, tau, density, viscosity, bulk_viscosity, kt] =
        [r.f64()?, r.f64()?, r.f64()?, r.f64()?, r.f64()?, r.f64()?];
    let seed = r.u64()?;
    let force_density = [r.f64()?, r.f64()?, r.f64()?];
    let (ghost_modes, noise) = (r.u8()?, r.u8()?);
    let version = u32::from_le_bytes(b[8..12].try_into().expect("4 bytes"));
    let precision = if version == VERSION_PRECISION {
        r.u8()?
    } else {
        0
    };
    let mut faces = [None; 6];
    for face in &mut faces {
        let on = r.u8()? != 0;
        let v = [r.f64()?, r.f64()?, r.f64()?];
        *face = on.then_some(v);
    }
    let header = Header {
        shape,
        agrid,
        tau,
        density,
        viscosity,
        bulk_viscosity,
        kt,
        seed,
        force_density,
        ghost_modes,
        noise,
        precision,
        faces,
        solid_count: r.u64()?,
        solid_hash: r.u64()?,
    };
    if let Some(d) = header.difference(expect) {
        return Err(bad(path, d));
    }
    let shape = expect.shape.map(|n| n as usize);
    let nodes = shape.iter().product::<usize>();
    let steps = r.u64()?;
    let boundary_momentum = [r.f64()?, r.f64()?, r.f64()?];
    let populations = r.f64s(19 * nodes)?;
    let force_field = r.opt_f64s(3 * nodes)?;
    let last_force_field = r.opt_f64s(3 * nodes)?;
    let part = match r.u8()? {
        0 => ReadPart::None,
        1 => ReadPart::Host(get_host(&mut r, path)?),
        2 => {
            let [k, md_step, substep, steps] = [r.u64()?, r.u64()?, r.u64()?, r.u64()?];
            let wall_momentum = [r.f64()?, r.f64()?, r.f64()?];
            let n = r.count(2)?;
            let ids = r.u64s(n)?;
            let types = r.u64s(n)?;
            let mass = r.f64s(n)?;
            counters_ok(path, k, md_step, substep)?;
            ReadPart::Particles(ParticleRecord {
                k,
                md_step,
                substep,
                steps,
                wall_momentum,
                ids,
                types,
                mass,
                positions: r.vec3s(n)?,
                unwrapped: r.vec3s(n)?,
                velocities: r.vec3s(n)?,
                forces: r.vec3s(n)?,
                solvent_forces: r.vec3s(n)?,
            })
        }
        tag => return Err(bad(path, format!("an unknown part tag {tag}"))),
    };
    if r.pos != r.b.len() {
        return Err(bad(
            path,
            format!("{} unread bytes before the checksum", r.b.len() - r.pos),
        ));
    }
    let state = FluidState {
        shape,
        steps,
        boundary_momentum,
        populations,
        force_field,
        last_force_field,
    };
    Ok((state, part))
}

/// The coupling counters of a part: τ/Δt ≥ 1, the substep below it and within the MD steps.
fn counters_ok(path: &Path, k: u64, md_step: u64, substep: u64) -> Result<()> {
    if k == 0 || substep >= k || substep > md_step {
        return Err(bad(
            path,
            format!("inconsistent counters: MD step {md_step}, substep {substep} of tau/dt = {k}"),
        ));
    }
    Ok(())
}
