//! The communication seam between subdomains (`lattice::subdomain`): point-to-point exchange
//! of byte buffers and all-reductions of a few numbers. [`Serial`] is the one-rank
//! transport; [`InProcess`] runs several subdomains in one process (one thread each), the
//! reference an MPI transport is held to: the same run, bit for bit, on any split.
//! [`host::HostTransport`] is a transport the host supplies as a table of C functions (its
//! MPI library, its communicator); the Python module has one over an mpi4py communicator.

pub mod host;

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Mutex;

use crate::error::{Error, Result};
use crate::lattice::memory::Pod;
use crate::lattice::subdomain::Subdomain;

/// Element-wise reduction of [`Transport::all_reduce`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reduce {
    Sum,
    Min,
    Max,
}

/// How subdomains talk. Every method is collective over the ranks it names: all ranks call
/// [`Transport::all_reduce`] in the same order; a [`Transport::sendrecv`] to rank r is matched
/// by r's call with the same tag.
pub trait Transport: Send + Sync {
    /// This subdomain's rank, 0 ≤ rank < size.
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn size(&self) -> usize;
    /// Send `send` to rank `to` and receive exactly `recv.len()` bytes from rank `from`, both
    /// tagged `tag` (messages of one tag between two ranks arrive in order).
    fn sendrecv(
        &self,
        send: &[u8],
        to: usize,
        recv: &mut [u8],
        from: usize,
        tag: u32,
    ) -> Result<()>;
    /// Reduce `v` element-wise over all ranks; every rank gets the same bits (ranks combined
    /// in rank order).
    fn all_reduce(&self, v: &mut [f64], op: Reduce) -> Result<()>;

    /// Start a [`Transport::sendrecv`] of `send` to `to` and `recv_len` bytes from `from`, and
    /// return at once if the transport can (the bytes then travel while the caller computes);
    /// [`Transport::finish_sendrecv`] waits and gives the received bytes. Each started exchange
    /// must be finished, in start order for one tag. The default sends and receives now.
    fn start_sendrecv(
        &self,
        send: Vec<u8>,
        to: usize,
        recv_len: usize,
        from: usize,
        tag: u32,
    ) -> Result<Pending> {
        Pending::now(self, send, [to, from], recv_len, tag)
    }
    /// Wait for an exchange begun by [`Transport::start_sendrecv`]; the received bytes.
    fn finish_sendrecv(&self, p: Pending) -> Result<Vec<u8>> {
        Ok(p.into_recv())
    }

    /// Send `send[r]` to every rank r and return what each rank sent to this one (any
    /// lengths; the message to itself is copied). Uses tags `tag` and `tag + 1`.
    fn all_to_all(&self, send: &[Vec<u8>], tag: u32) -> Result<Vec<Vec<u8>>> {
        let (n, me) = (self.size(), self.rank());
        let mut out = vec![Vec::new(); n];
        out[me] = send[me].clone();
        // Round k: to the rank k above, from the rank k below (every pair matched).
        for k in 1..n {
            let (to, from) = ((me + k) % n, (me + n - k) % n);
            let mut len = [0u8; 8];
            let sent = (send[to].len() as u64).to_le_bytes();
            self.sendrecv(&sent, to, &mut len, from, tag)?;
            let mut got = vec![0u8; u64::from_le_bytes(len) as usize];
            self.sendrecv(&send[to], to, &mut got, from, tag + 1)?;
            out[from] = got;
        }
        Ok(out)
    }
}

/// An exchange begun by [`Transport::start_sendrecv`]: it owns both buffers until
/// [`Transport::finish_sendrecv`], and a transport that sends in the background keeps its
/// handle of the transfer in `handle`. Dropped while its handle is still set (an unwinding
/// step), it leaks both buffers rather than free memory a transfer may still write.
pub struct Pending {
    /// The bytes sent.
    pub send: Vec<u8>,
    /// Where the bytes received go (its length is the length expected).
    pub recv: Vec<u8>,
    /// (to, from) ranks.
    pub peers: [usize; 2],
    pub tag: u32,
    /// The transport's handle of a transfer under way (`None`: complete).
    pub handle: Option<Box<dyn std::any::Any + Send>>,
}

impl Pending {
    /// An exchange of `send` and `recv_len` bytes, not yet started.
    pub fn new(send: Vec<u8>, recv_len: usize, peers: [usize; 2], tag: u32) -> Self {
        Pending {
            send,
            recv: vec![0; recv_len],
            peers,
            tag,
            handle: None,
        }
    }

    /// The exchange done at once by `t`'s blocking [`Transport::sendrecv`].
    pub fn now<T: Transport + ?Sized>(
        t: &T,
        send: Vec<u8>,
        [to, from]: [usize; 2],
        recv_len: usize,
        tag: u32,
    ) -> Result<Self> {
        let mut p = Pending::new(send, recv_len, [to, from], tag);
        t.sendrecv(&p.send, to, &mut p.recv, from, tag)?;
        Ok(p)
    }

    /// The received bytes of a completed exchange.
    pub fn into_recv(mut self) -> Vec<u8> {
        self.handle = None;
        std::mem::take(&mut self.recv)
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        if self.handle.is_some() {
            std::mem::forget(std::mem::take(&mut self.send));
            std::mem::forget(std::mem::take(&mut self.recv));
        }
    }
}

/// `r` if every rank's call succeeded; else this rank's error, or one saying that another rank
/// failed (its own error names the cause). Collective.
pub fn agree<T>(comm: &dyn Transport, r: Result<T>) -> Result<T> {
    let mut failed = [f64::from(u8::from(r.is_err()))];
    comm.all_reduce(&mut failed, Reduce::Max)?;
    match r {
        Ok(_) if failed[0] != 0.0 => Err(Error::param(
            "the call on another rank",
            "failed",
            "every rank must succeed; that rank's error names the cause",
        )),
        r => r,
    }
}

/// `bytes` of every rank, at `root` (in rank order; empty on the other ranks). Collective;
/// tags `tag` and `tag + 1` (over [`Transport::all_to_all`]).
pub fn gather(comm: &dyn Transport, bytes: Vec<u8>, root: usize, tag: u32) -> Result<Vec<Vec<u8>>> {
    let mut send = vec![Vec::new(); comm.size()];
    send[root] = bytes;
    let got = comm.all_to_all(&send, tag)?;
    Ok(if comm.rank() == root { got } else { Vec::new() })
}

/// `send[r]` of `root` to every rank r (the other ranks' `send` is ignored). Collective; tags
/// `tag` and `tag + 1` (over [`Transport::all_to_all`]).
pub fn scatter(
    comm: &dyn Transport,
    mut send: Vec<Vec<u8>>,
    root: usize,
    tag: u32,
) -> Result<Vec<u8>> {
    let n = comm.size();
    if comm.rank() != root {
        send.clear();
    }
    // Every rank enters the exchange with n messages, root's too (no rank left waiting).
    send.resize(n, Vec::new());
    send.truncate(n);
    let mut got = comm.all_to_all(&send, tag)?;
    Ok(std::mem::take(&mut got[root]))
}

/// Fill the ghost layer of a per-node field of `sub` from the neighbours: `field` holds
/// `comps` values per node of the block and its ghost layer (one node deep on each split axis;
/// x fastest, components innermost). Along x, y, z in turn, each layer spanning the ghosts of
/// the axes done before, so that edges and corners arrive in two or three hops. Collective;
/// tags from `tag` to `tag + 5`.
pub fn fill_halo<T: Pod + Default>(
    sub: &Subdomain,
    comm: &dyn Transport,
    field: &mut [T],
    comps: usize,
    tag: u32,
) -> Result<()> {
    let n = sub.block.shape;
    let h: [usize; 3] = std::array::from_fn(|a| usize::from(sub.split(a)));
    let e: [usize; 3] = std::array::from_fn(|a| n[a] + 2 * h[a]);
    let at = |p: [usize; 3]| (p[0] + e[0] * (p[1] + e[1] * p[2])) * comps;
    for a in (0..3).filter(|&a| sub.split(a)) {
        // Layer `at_a` along a: all of the earlier axes, the owned nodes of the later ones.
        let layer = |at_a: usize| -> Vec<usize> {
            let span: [std::ops::Range<usize>; 3] = std::array::from_fn(|b| match b.cmp(&a) {
                std::cmp::Ordering::Less => 0..e[b],
                std::cmp::Ordering::Equal => at_a..at_a + 1,
                std::cmp::Ordering::Greater => h[b]..h[b] + n[b],
            });
            let mut idx = Vec::new();
            for z in span[2].clone() {
                for y in span[1].clone() {
                    for x in span[0].clone() {
                        idx.push(at([x, y, z]));
                    }
                }
            }
            idx
        };
        let [lo, hi] = sub.neighbours[a];
        // The last owned layer to the high neighbour's low ghosts, the first to the low one's
        // high ghosts.
        for (k, (from_layer, to_ghost, to, from)) in
            [(h[a] + n[a] - 1, 0, hi, lo), (h[a], h[a] + n[a], lo, hi)]
                .into_iter()
                .enumerate()
        {
            let send: Vec<T> = layer(from_layer)
                .into_iter()
                .flat_map(|s| field[s..s + comps].iter().copied())
                .collect();
            let dst = layer(to_ghost);
            let mut got = vec![T::default(); dst.len() * comps];
            let t = tag + (2 * a + k) as u32;
            comm.sendrecv(as_bytes(&send), to, as_bytes_mut(&mut got), from, t)?;
            for (s, v) in dst.into_iter().zip(got.chunks_exact(comps)) {
                field[s..s + comps].copy_from_slice(v);
            }
        }
    }
    Ok(())
}

/// The transport of a single rank: every message goes to itself.
#[derive(Clone, Copy, Debug, Default)]
pub struct Serial;

impl Transport for Serial {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn sendrecv(&self, send: &[u8], to: usize, recv: &mut [u8], from: usize, _: u32) -> Result<()> {
        if to != 0 || from != 0 || send.len() != recv.len() {
            return Err(Error::Internal(format!(
                "serial transport: message {} B to rank {to}, {} B from rank {from}",
                send.len(),
                recv.len()
            )));
        }
        recv.copy_from_slice(send);
        Ok(())
    }
    fn all_reduce(&self, _: &mut [f64], _: Reduce) -> Result<()> {
        Ok(())
    }
}

/// One message between in-process ranks.
struct Message {
    from: usize,
    tag: u32,
    bytes: Vec<u8>,
}

/// Ranks in one process, one thread each, connected by channels (see [`in_process`]).
pub struct InProcess {
    rank: usize,
    to: Vec<Sender<Message>>,
    inbox: Mutex<(Receiver<Message>, Vec<Message>)>,
}

/// `n` connected in-process ranks; hand one to each thread.
pub fn in_process(n: usize) -> Vec<InProcess> {
    let (senders, receivers): (Vec<_>, Vec<_>) = (0..n).map(|_| channel()).unzip();
    receivers
        .into_iter()
        .enumerate()
        .map(|(rank, rx)| InProcess {
            rank,
            to: senders.clone(),
            inbox: Mutex::new((rx, Vec::new())),
        })
        .collect()
}

/// Tag of the all-reduce messages (point-to-point tags are below it).
const REDUCE_TAG: u32 = u32::MAX;

impl InProcess {
    fn send(&self, to: usize, tag: u32, bytes: Vec<u8>) -> Result<()> {
        self.to
            .get(to)
            .ok_or_else(|| Error::Internal(format!("in-process transport: no rank {to}")))?
            .send(Message {
                from: self.rank,
                tag,
                bytes,
            })
            .map_err(|_| Error::Internal(format!("in-process transport: rank {to} has gone")))
    }

    /// The next message from `from` with `tag`, keeping others for later.
    fn recv(&self, from: usize, tag: u32) -> Result<Vec<u8>> {
        let mut inbox = self.inbox.lock().unwrap_or_else(|e| e.into_inner());
        let (rx, kept) = &mut *inbox;
        if let Some(k) = kept.iter().position(|m| m.from == from && m.tag == tag) {
            return Ok(kept.remove(k).bytes);
        }
        loop {
            let m = rx.recv().map_err(|_| {
                Error::Internal(format!("in-process transport: rank {from} has gone"))
            })?;
            if m.from == from && m.tag == tag {
                return Ok(m.bytes);
            }
            kept.push(m);
        }
    }
}

impl Transport for InProcess {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.to.len()
    }
    fn sendrecv(
        &self,
        send: &[u8],
        to: usize,
        recv: &mut [u8],
        from: usize,
        tag: u32,
    ) -> Result<()> {
        self.send(to, tag, send.to_vec())?;
        let got = self.recv(from, tag)?;
        if got.len() != recv.len() {
            return Err(Error::Internal(format!(
                "in-process transport: rank {from} sent {} B, rank {} expected {} B (tag {tag})",
                got.len(),
                self.rank,
                recv.len()
            )));
        }
        recv.copy_from_slice(&got);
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
        // The send completes at once (a channel); the receive waits for the finish.
        self.send(to, tag, send)?;
        let mut p = Pending::new(Vec::new(), recv_len, [to, from], tag);
        p.handle = Some(Box::new(()));
        Ok(p)
    }
    fn finish_sendrecv(&self, p: Pending) -> Result<Vec<u8>> {
        let (from, tag, want) = (p.peers[1], p.tag, p.recv.len());
        drop(p.into_recv());
        let got = self.recv(from, tag)?;
        if got.len() != want {
            return Err(Error::Internal(format!(
                "in-process transport: rank {from} sent {} B, rank {} expected {want} B (tag {tag})",
                got.len(),
                self.rank,
            )));
        }
        Ok(got)
    }
    fn all_reduce(&self, v: &mut [f64], op: Reduce) -> Result<()> {
        let n = self.size();
        for to in (0..n).filter(|&r| r != self.rank) {
            self.send(to, REDUCE_TAG, as_bytes(v).to_vec())?;
        }
        let m = v.len();
        let mut all = vec![0.0; n * m];
        for r in 0..n {
            let part = &mut all[r * m..(r + 1) * m];
            if r == self.rank {
                part.copy_from_slice(v);
            } else {
                as_bytes_mut(part).copy_from_slice(&self.recv(r, REDUCE_TAG)?);
            }
        }
        combine_in_rank_order(v, &all, op);
        Ok(())
    }
}

/// `v` (m values) set to the element-wise reduction of `all`, the m values of each rank one
/// after the other in rank order, combined in that order from the identity of `op`: the
/// all-reduction every transport gives (the same bits on every rank, any transport).
pub fn combine_in_rank_order(v: &mut [f64], all: &[f64], op: Reduce) {
    v.fill(match op {
        Reduce::Sum => 0.0,
        Reduce::Min => f64::INFINITY,
        Reduce::Max => f64::NEG_INFINITY,
    });
    if v.is_empty() {
        return;
    }
    for part in all.chunks_exact(v.len()) {
        for (x, &y) in v.iter_mut().zip(part) {
            *x = match op {
                Reduce::Sum => *x + y,
                Reduce::Min => x.min(y),
                Reduce::Max => x.max(y),
            };
        }
    }
}

/// Tag of the messages of [`agree_same`].
const AGREE_TAG: u32 = 400;
/// Tags of [`gather_bytes`].
const GATHER_TAG: u32 = 402;

/// Like [`agree`], but every rank returns the same error: that of the lowest rank whose error
/// names a cause (not merely that another rank failed), sent to all. Collective.
pub fn agree_same<T>(comm: &dyn Transport, r: Result<T>) -> Result<T> {
    let (n, me) = (comm.size(), comm.rank());
    // The lowest failing rank with a cause (key: its rank), else the lowest failing one (n +
    // rank); 2n: every rank succeeded.
    let key = match &r {
        Ok(_) => 2 * n,
        Err(e) if is_other_ranks_failure(e) => n + me,
        Err(_) => me,
    };
    let mut k = [key as f64];
    comm.all_reduce(&mut k, Reduce::Min)?;
    if k[0] as usize >= 2 * n {
        return r;
    }
    let from = k[0] as usize % n;
    let mut send = vec![Vec::new(); n];
    if me == from {
        let bytes = encode_error(r.as_ref().err().expect("the chosen rank failed"));
        send.iter_mut().for_each(|s| s.clone_from(&bytes));
    }
    let got = comm.all_to_all(&send, AGREE_TAG)?;
    Err(decode_error(&got[from]))
}

/// Whether `e` is the error [`agree`] gives the ranks that did not fail themselves.
fn is_other_ranks_failure(e: &Error) -> bool {
    matches!(e, Error::InvalidParameter { name, .. } if name == "the call on another rank")
}

/// An error as bytes: its code, a step and its texts, each text 8 bytes of length then UTF-8.
fn encode_error(e: &Error) -> Vec<u8> {
    let (step, texts): (u64, Vec<String>) = match e {
        Error::InvalidParameter { name, value, valid } => {
            (0, vec![name.clone(), value.clone(), valid.clone()])
        }
        Error::Unstable { step, reason } => (*step, vec![reason.clone()]),
        Error::Config(m) | Error::Internal(m) => (0, vec![m.clone()]),
        Error::Io { path, source } => (0, vec![path.clone(), source.to_string()]),
    };
    let mut out = vec![e.code() as u8];
    out.extend(step.to_le_bytes());
    for t in texts {
        out.extend((t.len() as u64).to_le_bytes());
        out.extend(t.as_bytes());
    }
    out
}

/// The error of [`encode_error`]'s bytes (an I/O error keeps its message, not its kind).
fn decode_error(b: &[u8]) -> Error {
    let bad = || Error::Internal(format!("a rank failed; its error arrived damaged ({b:?})"));
    if b.len() < 9 {
        return bad();
    }
    let step = u64::from_le_bytes(b[1..9].try_into().expect("8 bytes"));
    let mut texts = Vec::new();
    let mut at = 9;
    while at + 8 <= b.len() {
        let len = u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes")) as usize;
        at += 8;
        match b.get(at..at.saturating_add(len)) {
            Some(t) => texts.push(String::from_utf8_lossy(t).into_owned()),
            None => return bad(),
        }
        at += len;
    }
    let mut t = texts.into_iter();
    let mut next = || t.next().unwrap_or_default();
    match b[0] {
        1 => Error::InvalidParameter {
            name: next(),
            value: next(),
            valid: next(),
        },
        2 => Error::Unstable {
            step,
            reason: next(),
        },
        3 => Error::Config(next()),
        4 => Error::Io {
            path: next(),
            source: std::io::Error::other(next()),
        },
        5 => Error::Internal(next()),
        _ => bad(),
    }
}

/// `bytes` of every rank at rank `root` (in rank order; `None` elsewhere). Collective.
pub fn gather_bytes(
    comm: &dyn Transport,
    bytes: &[u8],
    root: usize,
) -> Result<Option<Vec<Vec<u8>>>> {
    let mut send = vec![Vec::new(); comm.size()];
    send[root] = bytes.to_vec();
    let got = comm.all_to_all(&send, GATHER_TAG)?;
    Ok((comm.rank() == root).then_some(got))
}

/// The bytes of a slice of plain numbers.
pub fn as_bytes<T: Pod>(s: &[T]) -> &[u8] {
    // SAFETY: a Pod has no padding and no invalid bit patterns; u8 has alignment 1.
    unsafe { std::slice::from_raw_parts(s.as_ptr() as *const u8, std::mem::size_of_val(s)) }
}

/// The bytes of a mutable slice of plain numbers (any bytes written are valid values).
pub fn as_bytes_mut<T: Pod>(s: &mut [T]) -> &mut [u8] {
    // SAFETY: as in `as_bytes`; every bit pattern is a T (see `Pod`), the borrow is exclusive.
    unsafe { std::slice::from_raw_parts_mut(s.as_mut_ptr() as *mut u8, std::mem::size_of_val(s)) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_process_ranks_exchange_and_reduce_in_rank_order() {
        let ranks = in_process(3);
        let out: Vec<(Vec<u8>, Vec<f64>)> = std::thread::scope(|s| {
            let hs: Vec<_> = ranks
                .iter()
                .map(|t| {
                    s.spawn(move || {
                        let r = t.rank();
                        let mut got = vec![0u8; 2];
                        t.sendrecv(&[r as u8, 7], (r + 1) % 3, &mut got, (r + 2) % 3, 5)
                            .unwrap();
                        let mut v = vec![0.1 * (r + 1) as f64, r as f64];
                        t.all_reduce(&mut v, Reduce::Sum).unwrap();
                        (got, v)
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for (r, (got, v)) in out.iter().enumerate() {
            assert_eq!(got, &vec![((r + 2) % 3) as u8, 7]);
            assert_eq!(v, &vec![0.1 + 0.2 + 0.30000000000000004, 3.0]);
            assert_eq!(v[0].to_bits(), out[0].1[0].to_bits());
        }
    }

    #[test]
    fn agree_same_gives_every_rank_the_cause() {
        let ranks = in_process(4);
        let out: Vec<(String, String, bool)> = std::thread::scope(|s| {
            let hs: Vec<_> = ranks
                .iter()
                .map(|t| {
                    s.spawn(move || {
                        let r = t.rank();
                        let mine: Result<()> = match r {
                            1 => agree(t, Ok(())),
                            2 => Err(Error::param("mask", "shape (3, 4)", "must be (4, 4)")),
                            3 => Err(Error::Unstable {
                                step: 7,
                                reason: "LB step 7: boom".into(),
                            }),
                            _ => Ok(()),
                        };
                        // Rank 1 took part in an `agree` of its own: pair it on the others.
                        let mine = if r == 1 { mine } else { agree(t, mine) };
                        let e = agree_same(t, mine).unwrap_err();
                        let last = agree_same(t, Ok(())).is_ok();
                        let unstable = agree_same(
                            t,
                            if r == 3 {
                                Err(Error::Unstable {
                                    step: 9,
                                    reason: "x".into(),
                                })
                            } else {
                                Ok(())
                            },
                        )
                        .unwrap_err();
                        (e.to_string(), format!("{unstable:?}"), last)
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for (e, u, ok) in &out {
            assert_eq!(e, "invalid parameter mask = shape (3, 4): must be (4, 4)");
            assert_eq!(u, "Unstable { step: 9, reason: \"x\" }");
            assert!(ok);
        }
    }
}
