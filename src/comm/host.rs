//! A [`Transport`] over functions the host supplies ([`FluctlbTransport`]): the host's MPI
//! library and communicator do the sending, so the engine links no MPI and never loads a
//! second one into the process. All-reductions are gathers combined here in rank order
//! ([`super::combine_in_rank_order`]), so that every rank gets the same bits whatever the MPI
//! library's reduction order.

use std::sync::Mutex;

use super::{combine_in_rank_order, InProcess, Pending, Reduce, Transport};
use crate::capi::FluctlbTransport;
use crate::error::{Error, Result};
use std::ffi::c_void;

/// Largest tag a transport is given (MPI guarantees tags up to 32767).
pub const MAX_TAG: u32 = 32767;

/// The host's transport (see [`FluctlbTransport`]).
pub struct HostTransport {
    /// The table; the lock keeps the host's functions from being called concurrently.
    table: Mutex<FluctlbTransport>,
    rank: usize,
    size: usize,
}

// SAFETY: the host's context is only used through its functions, which are called one at a
// time (the mutex), as the contract of `FluctlbTransport` allows from the calling thread.
unsafe impl Send for HostTransport {}
// SAFETY: as above; `&HostTransport` gives no access to the context but through the mutex.
unsafe impl Sync for HostTransport {}

impl HostTransport {
    /// Check and wrap the host's table: both functions present, 0 <= rank < size.
    ///
    /// # Safety
    /// The functions must behave as [`FluctlbTransport`] says, and `ctx` must stay valid for
    /// them as long as the transport lives.
    pub unsafe fn new(table: FluctlbTransport) -> Result<Self> {
        if table.sendrecv.is_none() || table.allgather.is_none() {
            return Err(Error::param(
                "transport",
                "a NULL sendrecv or allgather",
                "both functions must be given",
            ));
        }
        if table.start_sendrecv.is_some() != table.finish_sendrecv.is_some() {
            return Err(Error::param(
                "transport",
                "only one of start_sendrecv and finish_sendrecv",
                "both or neither (NULL) must be given",
            ));
        }
        if table.size < 1 || table.rank < 0 || table.rank >= table.size {
            return Err(Error::param(
                "transport rank",
                format!("{} of {}", table.rank, table.size),
                "must be 0 <= rank < size, size >= 1",
            ));
        }
        Ok(HostTransport {
            rank: table.rank as usize,
            size: table.size as usize,
            table: Mutex::new(table),
        })
    }

    fn rank_arg(&self, what: &str, r: usize) -> Result<i32> {
        if r >= self.size {
            return Err(Error::Internal(format!(
                "host transport: {what} rank {r} of {}",
                self.size
            )));
        }
        Ok(r as i32)
    }
}

/// The host's handle of an exchange under way (see [`FluctlbTransport::start_sendrecv`]).
struct Request(*mut c_void);

// SAFETY: the handle is only given back to the host's `finish_sendrecv`, under the table's lock.
unsafe impl Send for Request {}

/// The host's status `code` of `call` as an error (0: fine).
fn status(call: &str, code: i32) -> Result<()> {
    match code {
        0 => Ok(()),
        c => Err(Error::Internal(format!(
            "host transport: {call} failed with status {c}"
        ))),
    }
}

impl Transport for HostTransport {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn sendrecv(
        &self,
        send: &[u8],
        to: usize,
        recv: &mut [u8],
        from: usize,
        tag: u32,
    ) -> Result<()> {
        let (to_i, from_i) = (self.rank_arg("to", to)?, self.rank_arg("from", from)?);
        if tag > MAX_TAG {
            return Err(Error::Internal(format!(
                "host transport: tag {tag} above {MAX_TAG}"
            )));
        }
        let t = self.table.lock().unwrap_or_else(|e| e.into_inner());
        let f = t.sendrecv.expect("checked in new");
        // SAFETY: the buffers are valid for their lengths during the call (the host keeps no
        // pointer after it returns), ctx as promised to `new`.
        let code = unsafe {
            f(
                t.ctx,
                send.as_ptr(),
                send.len(),
                to_i,
                recv.as_mut_ptr(),
                recv.len(),
                from_i,
                tag as i32,
            )
        };
        status(&format!("sendrecv (to {to}, from {from}, tag {tag})"), code)
    }
    fn start_sendrecv(
        &self,
        send: Vec<u8>,
        to: usize,
        recv_len: usize,
        from: usize,
        tag: u32,
    ) -> Result<Pending> {
        let t = self.table.lock().unwrap_or_else(|e| e.into_inner());
        let Some(start) = t.start_sendrecv else {
            drop(t);
            return Pending::now(self, send, [to, from], recv_len, tag);
        };
        let (to_i, from_i) = (self.rank_arg("to", to)?, self.rank_arg("from", from)?);
        if tag > MAX_TAG {
            return Err(Error::Internal(format!(
                "host transport: tag {tag} above {MAX_TAG}"
            )));
        }
        let mut p = Pending::new(send, recv_len, [to, from], tag);
        let mut request: *mut c_void = std::ptr::null_mut();
        // SAFETY: the buffers live in `p` (heap memory that does not move) until the finish,
        // as the table's contract asks; ctx as promised to `new`.
        let code = unsafe {
            start(
                t.ctx,
                p.send.as_ptr(),
                p.send.len(),
                to_i,
                p.recv.as_mut_ptr(),
                p.recv.len(),
                from_i,
                tag as i32,
                &mut request,
            )
        };
        status(
            &format!("start_sendrecv (to {to}, from {from}, tag {tag})"),
            code,
        )?;
        p.handle = Some(Box::new(Request(request)));
        Ok(p)
    }
    fn finish_sendrecv(&self, mut p: Pending) -> Result<Vec<u8>> {
        let Some(h) = p.handle.take() else {
            return Ok(p.into_recv());
        };
        let request = h
            .downcast::<Request>()
            .map_err(|_| Error::Internal("host transport: a foreign exchange handle".into()))?;
        let t = self.table.lock().unwrap_or_else(|e| e.into_inner());
        let finish = t.finish_sendrecv.expect("checked in new: both or neither");
        // SAFETY: the handle the host's start gave; ctx as promised to `new`.
        let code = unsafe { finish(t.ctx, request.0) };
        let [to, from] = p.peers;
        // Not given back on failure: the host may still write into the buffers.
        if code != 0 {
            p.handle = Some(request);
        }
        status(
            &format!("finish_sendrecv (to {to}, from {from}, tag {})", p.tag),
            code,
        )?;
        Ok(p.into_recv())
    }
    fn all_reduce(&self, v: &mut [f64], op: Reduce) -> Result<()> {
        let mut all = vec![0.0f64; v.len() * self.size];
        {
            let t = self.table.lock().unwrap_or_else(|e| e.into_inner());
            let f = t.allgather.expect("checked in new");
            let send = super::as_bytes(v);
            let recv = super::as_bytes_mut(&mut all);
            // SAFETY: `send` holds len bytes and `recv` size * len, valid during the call.
            let code = unsafe { f(t.ctx, send.as_ptr(), send.len(), recv.as_mut_ptr()) };
            status("allgather", code)?;
        }
        combine_in_rank_order(v, &all, op);
        Ok(())
    }
}

unsafe extern "C" fn in_process_sendrecv(
    ctx: *mut c_void,
    send: *const u8,
    send_len: usize,
    to: i32,
    recv: *mut u8,
    recv_len: usize,
    from: i32,
    tag: i32,
) -> i32 {
    // SAFETY: ctx is the &InProcess of `table`; the buffers are the engine's, valid now.
    let (t, s, r) = unsafe {
        (
            &*(ctx as *const InProcess),
            std::slice::from_raw_parts(send, send_len),
            std::slice::from_raw_parts_mut(recv, recv_len),
        )
    };
    i32::from(
        t.sendrecv(s, to as usize, r, from as usize, tag as u32)
            .is_err(),
    )
}

/// An allgather from point-to-point messages (rank order), like MPI_Allgather.
unsafe extern "C" fn in_process_allgather(
    ctx: *mut c_void,
    send: *const u8,
    len: usize,
    recv: *mut u8,
) -> i32 {
    // SAFETY: as in `sendrecv`; recv holds size * len bytes.
    let t = unsafe { &*(ctx as *const InProcess) };
    let (s, r) = unsafe {
        (
            std::slice::from_raw_parts(send, len),
            std::slice::from_raw_parts_mut(recv, len * t.size()),
        )
    };
    let msgs = vec![s.to_vec(); t.size()];
    match t.all_to_all(&msgs, 500) {
        Ok(got) => {
            for (k, g) in got.iter().enumerate() {
                r[k * len..(k + 1) * len].copy_from_slice(g);
            }
            0
        }
        Err(_) => 7,
    }
}

/// Start of an exchange over in-process rank `ctx`: the send now, the receive at the finish
/// (the handle holds the receive buffer's place and the peer).
unsafe extern "C" fn in_process_start(
    ctx: *mut c_void,
    send: *const u8,
    send_len: usize,
    to: i32,
    recv: *mut u8,
    recv_len: usize,
    from: i32,
    tag: i32,
    request: *mut *mut c_void,
) -> i32 {
    // SAFETY: as in `in_process_sendrecv`; `request` is writable.
    let (t, s) = unsafe {
        (
            &*(ctx as *const InProcess),
            std::slice::from_raw_parts(send, send_len),
        )
    };
    match t.start_sendrecv(s.to_vec(), to as usize, recv_len, from as usize, tag as u32) {
        Ok(p) => {
            let req = Box::new((p, recv as usize));
            // SAFETY: writable by contract.
            unsafe { *request = Box::into_raw(req) as *mut c_void };
            0
        }
        Err(_) => 3,
    }
}

unsafe extern "C" fn in_process_finish(ctx: *mut c_void, request: *mut c_void) -> i32 {
    // SAFETY: ctx as in `in_process_start`; `request` is the box it made.
    let (t, req) = unsafe {
        (
            &*(ctx as *const InProcess),
            Box::from_raw(request as *mut (Pending, usize)),
        )
    };
    let (p, recv) = *req;
    let len = p.recv.len();
    match t.finish_sendrecv(p) {
        Ok(got) => {
            // SAFETY: the engine keeps the receive buffer of `len` bytes until we return.
            unsafe { std::slice::from_raw_parts_mut(recv as *mut u8, len) }.copy_from_slice(&got);
            0
        }
        Err(_) => 4,
    }
}

/// A host table over in-process rank `t`, through the C calling convention (as a host's MPI
/// would fill it): for tests of [`HostTransport`] and of the C ABI on split fluids. `t` must
/// outlive every use of the table.
#[doc(hidden)]
pub fn in_process_table(t: &InProcess) -> FluctlbTransport {
    FluctlbTransport {
        ctx: t as *const InProcess as *mut c_void,
        rank: t.rank() as i32,
        size: t.size() as i32,
        sendrecv: Some(in_process_sendrecv),
        allgather: Some(in_process_allgather),
        start_sendrecv: Some(in_process_start),
        finish_sendrecv: Some(in_process_finish),
    }
}

#[cfg(test)]
mod tests {
    //! A host table over the in-process transport (as a host's MPI would be), through the C
    //! calling convention: a split fluid on it runs bitwise as on the in-process ranks.
    use super::*;
    use crate::comm::{in_process, InProcess};
    use crate::fluid::{Fluid, FluidParams};
    use crate::lattice::subdomain::Decomposition;
    use std::ffi::c_void;

    /// How `run` reaches the in-process ranks.
    #[derive(Clone, Copy, PartialEq)]
    enum Via {
        Direct,
        /// The host table with its start/finish pair (the exchange overlaps the interior).
        Table,
        /// The host table without it (the blocking sendrecv only).
        BlockingTable,
    }

    /// Populations after a few noisy steps with a body force, by global node, on `ranks` split
    /// `parts`, through the host table or straight over the in-process ranks.
    fn run(parts: [usize; 3], via: Via) -> Vec<(u64, [u64; 19])> {
        let shape = [8, 6, 5];
        let d = Decomposition::even(shape, parts).unwrap();
        let ranks = in_process(d.len());
        let mut out: Vec<_> = std::thread::scope(|s| {
            let hs: Vec<_> = ranks
                .into_iter()
                .map(|t| {
                    let d = &d;
                    s.spawn(move || {
                        let p = FluidParams {
                            shape,
                            kt: 1e-4,
                            seed: 3,
                            force_density: [1e-5, 0.0, 2e-5],
                            ..Default::default()
                        };
                        let sub = d.subdomain(t.rank()).unwrap();
                        let b = sub.block.clone();
                        let comm: Box<dyn Transport> = match via {
                            Via::Direct => Box::new(t),
                            v => Box::new(OverTable::new(t, v == Via::Table)),
                        };
                        let mut f = Fluid::new_subdomain(p, sub, comm).unwrap();
                        f.run(6).unwrap();
                        let mut v = Vec::new();
                        for z in 0..b.shape[2] {
                            for y in 0..b.shape[1] {
                                for x in 0..b.shape[0] {
                                    let n = f.populations_at(x, y, z).map(f64::to_bits);
                                    v.push((b.global_index(x, y, z), n));
                                }
                            }
                        }
                        v
                    })
                })
                .collect();
            hs.into_iter().flat_map(|h| h.join().unwrap()).collect()
        });
        out.sort_by_key(|v| v.0);
        out
    }

    /// A host transport over an in-process rank it owns (boxed: the table points at it).
    struct OverTable {
        host: HostTransport,
        _rank: Box<InProcess>,
    }
    impl OverTable {
        fn new(t: InProcess, nonblocking: bool) -> Self {
            let rank = Box::new(t);
            let mut table = in_process_table(&rank);
            if !nonblocking {
                (table.start_sendrecv, table.finish_sendrecv) = (None, None);
            }
            // SAFETY: the functions above keep the contract; the box outlives `host` (fields
            // drop in order) and does not move.
            let host = unsafe { HostTransport::new(table) }.unwrap();
            OverTable { host, _rank: rank }
        }
    }
    impl Transport for OverTable {
        fn rank(&self) -> usize {
            self.host.rank()
        }
        fn size(&self) -> usize {
            self.host.size()
        }
        fn sendrecv(&self, s: &[u8], to: usize, r: &mut [u8], from: usize, tag: u32) -> Result<()> {
            self.host.sendrecv(s, to, r, from, tag)
        }
        fn all_reduce(&self, v: &mut [f64], op: Reduce) -> Result<()> {
            self.host.all_reduce(v, op)
        }
        fn start_sendrecv(
            &self,
            s: Vec<u8>,
            to: usize,
            n: usize,
            from: usize,
            tag: u32,
        ) -> Result<Pending> {
            self.host.start_sendrecv(s, to, n, from, tag)
        }
        fn finish_sendrecv(&self, p: Pending) -> Result<Vec<u8>> {
            self.host.finish_sendrecv(p)
        }
    }

    #[test]
    fn host_table_runs_a_split_fluid_bitwise_as_in_process() {
        let whole = run([1, 1, 1], Via::Direct);
        for parts in [[2, 1, 1], [1, 2, 2], [2, 2, 1]] {
            for via in [Via::Table, Via::BlockingTable] {
                assert!(run(parts, via) == whole, "parts {parts:?}");
            }
        }
    }

    #[test]
    fn bad_tables_and_failing_hosts_are_errors() {
        let ranks = in_process(1);
        let mut t = in_process_table(&ranks[0]);
        t.rank = 1;
        // SAFETY: the functions are never called: the table is refused.
        let e = unsafe { HostTransport::new(t) }.err().unwrap().to_string();
        assert!(e.contains("transport rank = 1 of 1"), "{e}");
        t.rank = 0;
        t.finish_sendrecv = None;
        // SAFETY: as above.
        let e = unsafe { HostTransport::new(t) }.err().unwrap().to_string();
        assert!(
            e.contains("only one of start_sendrecv and finish_sendrecv"),
            "{e}"
        );
        t.start_sendrecv = None;
        t.allgather = None;
        // SAFETY: as above.
        let e = unsafe { HostTransport::new(t) }.err().unwrap().to_string();
        assert!(e.contains("NULL sendrecv or allgather"), "{e}");
        unsafe extern "C" fn fails(_: *mut c_void, _: *const u8, _: usize, _: *mut u8) -> i32 {
            3
        }
        t.allgather = Some(fails);
        // SAFETY: `fails` touches nothing; sendrecv is the in-process one, ranks[0] outlives h.
        let h = unsafe { HostTransport::new(t) }.unwrap();
        let e = h
            .all_reduce(&mut [1.0], Reduce::Sum)
            .unwrap_err()
            .to_string();
        assert!(e.contains("allgather failed with status 3"), "{e}");
        let e = h
            .sendrecv(&[], 0, &mut [], 0, 40000)
            .unwrap_err()
            .to_string();
        assert!(e.contains("tag 40000"), "{e}");
    }
}
