//! The transport of a fluid split over the ranks of an mpi4py communicator: the communicator's
//! own `Sendrecv` and `Allgather` (so the MPI library is the one mpi4py loaded, the host's),
//! called with the GIL taken back inside the engine's step (which runs with it released).
//! Messages go over a duplicate of the user's communicator, so they never meet the user's own.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyBytes, PyList};

use crate::comm::host::MAX_TAG;
use crate::comm::{combine_in_rank_order, Pending, Reduce, Transport};
use crate::error::{Error, Result};

/// The duplicated communicator, its rank and size, and what went through it.
pub(super) struct MpiComm {
    comm: Py<PyAny>,
    rank: usize,
    size: usize,
    /// Calls, bytes sent, nanoseconds inside the calls (waiting for the other ranks included).
    calls: AtomicU64,
    bytes: AtomicU64,
    nanos: AtomicU64,
}

impl MpiComm {
    /// (calls, bytes sent, seconds in the calls) so far.
    pub(super) fn stats(&self) -> (u64, u64, f64) {
        (
            self.calls.load(Ordering::Relaxed),
            self.bytes.load(Ordering::Relaxed),
            self.nanos.load(Ordering::Relaxed) as f64 * 1e-9,
        )
    }

    fn count(&self, bytes: usize, since: Instant) {
        self.calls.fetch_add(1, Ordering::Relaxed);
        self.bytes.fetch_add(bytes as u64, Ordering::Relaxed);
        self.nanos
            .fetch_add(since.elapsed().as_nanos() as u64, Ordering::Relaxed);
    }
}

/// A [`Transport`] over an [`MpiComm`] shared with the Python layer.
#[derive(Clone)]
pub(super) struct PyTransport(pub(super) Arc<MpiComm>);

/// Rank and size of an mpi4py-like communicator (`Get_rank`, `Get_size`); a `TypeError` if it
/// is none.
pub(super) fn rank_size(comm: &Bound<'_, PyAny>) -> PyResult<(usize, usize)> {
    let get = |m: &str| -> PyResult<usize> {
        comm.call_method0(m).and_then(|v| v.extract()).map_err(|e| {
            let ty = comm
                .get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_else(|_| "?".into());
            pyo3::exceptions::PyTypeError::new_err(format!(
                "comm must be an mpi4py communicator (e.g. MPI.COMM_WORLD) or None; got \
                     {ty} ({m}: {e})"
            ))
        })
    };
    Ok((get("Get_rank")?, get("Get_size")?))
}

impl PyTransport {
    /// `call(communicator, view of send, writable view of recv)` with the GIL taken back: one
    /// blocking mpi4py call, counted in the transport's statistics.
    fn call_views(
        &self,
        send: &[u8],
        recv: &mut [u8],
        call: impl for<'py> FnOnce(
            &Bound<'py, PyAny>,
            &Bound<'py, PyAny>,
            &Bound<'py, PyAny>,
        ) -> PyResult<Bound<'py, PyAny>>,
    ) -> PyResult<()> {
        let (rlen, rptr) = (recv.len(), recv.as_mut_ptr());
        let t = Instant::now();
        let r = Python::attach(|py| {
            // SAFETY: both buffers live through the call; the call is blocking and keeps no
            // reference (the views are released after it).
            unsafe {
                with_view(py, send.as_ptr(), send.len(), false, |s| {
                    with_view(py, rptr, rlen, true, |r| {
                        call(self.0.comm.bind(py), s, r).map(drop)
                    })
                })
            }
        });
        self.0.count(send.len(), t);
        r
    }

    /// A transport over a duplicate of `comm` (collective: `Dup` on every rank).
    pub(super) fn dup(comm: &Bound<'_, PyAny>) -> PyResult<Self> {
        let (rank, size) = rank_size(comm)?;
        let dup = comm.call_method0("Dup")?;
        Ok(PyTransport(Arc::new(MpiComm {
            comm: dup.unbind(),
            rank,
            size,
            calls: AtomicU64::new(0),
            bytes: AtomicU64::new(0),
            nanos: AtomicU64::new(0),
        })))
    }
}

impl Drop for MpiComm {
    fn drop(&mut self) {
        // Free the duplicate unless MPI has been finalised (at exit); errors are of no use here.
        Python::attach(|py| {
            let c = self.comm.bind(py);
            let live = py
                .import("mpi4py.MPI")
                .and_then(|m| m.call_method0("Is_finalized"))
                .and_then(|v| v.extract::<bool>())
                .map(|fin| !fin)
                .unwrap_or(false);
            if live {
                let _ = c.call_method0("Free");
            }
        });
    }
}

/// A memoryview of `len` bytes at `ptr` (read-only unless `write`), released after `f`.
///
/// # Safety
/// `ptr` is valid for `len` bytes (for writes if `write`) while `f` runs.
unsafe fn with_view<'py, R>(
    py: Python<'py>,
    ptr: *const u8,
    len: usize,
    write: bool,
    f: impl FnOnce(&Bound<'py, PyAny>) -> PyResult<R>,
) -> PyResult<R> {
    let flags = if write {
        pyo3::ffi::PyBUF_WRITE
    } else {
        pyo3::ffi::PyBUF_READ
    };
    // SAFETY: the memory is valid as the caller promises; a zero length needs no memory.
    let view = unsafe {
        Bound::from_owned_ptr_or_err(
            py,
            pyo3::ffi::PyMemoryView_FromMemory(ptr as *mut _, len as isize, flags),
        )
    }?;
    let r = f(&view);
    // Released, the view no longer reaches the memory even if someone kept it.
    let released = view.call_method0("release");
    let r = r?;
    released?;
    Ok(r)
}

fn mpi_err(call: &str, e: PyErr) -> Error {
    Error::Internal(format!("mpi4py transport: {call} failed: {e}"))
}

impl Transport for PyTransport {
    fn rank(&self) -> usize {
        self.0.rank
    }
    fn size(&self) -> usize {
        self.0.size
    }
    fn sendrecv(
        &self,
        send: &[u8],
        to: usize,
        recv: &mut [u8],
        from: usize,
        tag: u32,
    ) -> Result<()> {
        if tag > MAX_TAG || to >= self.0.size || from >= self.0.size {
            return Err(Error::Internal(format!(
                "mpi4py transport: sendrecv to {to}, from {from}, tag {tag} of {} ranks",
                self.0.size
            )));
        }
        self.call_views(send, recv, |c, s, r| {
            c.call_method1("Sendrecv", (s, to, tag, r, from, tag))
        })
        .map_err(|e| mpi_err(&format!("Sendrecv (to {to}, from {from}, tag {tag})"), e))
    }
    fn all_reduce(&self, v: &mut [f64], op: Reduce) -> Result<()> {
        let mut all = vec![0.0f64; v.len() * self.0.size];
        {
            let (send, recv) = (
                crate::comm::as_bytes(v),
                crate::comm::as_bytes_mut(&mut all),
            );
            self.call_views(send, recv, |c, s, r| c.call_method1("Allgather", (s, r)))
                .map_err(|e| mpi_err("Allgather", e))?;
        }
        combine_in_rank_order(v, &all, op);
        Ok(())
    }
    fn start_sendrecv(
        &self,
        send: Vec<u8>,
        to: usize,
        recv_len: usize,
        from: usize,
        tag: u32,
    ) -> Result<Pending> {
        if tag > MAX_TAG || to >= self.0.size || from >= self.0.size {
            return Err(Error::Internal(format!(
                "mpi4py transport: start_sendrecv to {to}, from {from}, tag {tag} of {} ranks",
                self.0.size
            )));
        }
        let t = Instant::now();
        // Irecv into a bytearray and Isend of a copy: both Python objects, kept alive by the
        // requests (and by the handle) while the transfer runs, so no engine memory is lent.
        let r = Python::attach(|py| -> PyResult<Pending> {
            let c = self.0.comm.bind(py);
            let buf = PyByteArray::new_with(py, recv_len, |_| Ok(()))?;
            let rreq = c.call_method1("Irecv", (&buf, from, tag))?;
            let sreq = c.call_method1("Isend", (PyBytes::new(py, &send), to, tag))?;
            let mut p = Pending::new(Vec::new(), 0, [to, from], tag);
            p.handle = Some(Box::new(Requests {
                reqs: vec![rreq.unbind(), sreq.unbind()],
                buf: buf.unbind(),
            }));
            Ok(p)
        });
        self.0.count(send.len(), t);
        r.map_err(|e| mpi_err(&format!("Irecv/Isend (to {to}, from {from}, tag {tag})"), e))
    }
    fn finish_sendrecv(&self, mut p: Pending) -> Result<Vec<u8>> {
        let Some(h) = p.handle.take() else {
            return Ok(p.into_recv());
        };
        let Ok(req) = h.downcast::<Requests>() else {
            return Err(Error::Internal(
                "mpi4py transport: a foreign exchange handle".into(),
            ));
        };
        let t = Instant::now();
        let r = Python::attach(|py| -> PyResult<Vec<u8>> {
            let request = py.import("mpi4py.MPI")?.getattr("Request")?;
            request.call_method1("Waitall", (PyList::new(py, &req.reqs)?,))?;
            Ok(req.buf.bind(py).to_vec())
        });
        self.0.count(0, t);
        let [to, from] = p.peers;
        r.map_err(|e| mpi_err(&format!("Waitall (to {to}, from {from}, tag {})", p.tag), e))
    }
}

/// The mpi4py requests of a started exchange and its receive buffer.
struct Requests {
    reqs: Vec<Py<PyAny>>,
    buf: Py<PyByteArray>,
}
