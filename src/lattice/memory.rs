//! Fallible allocation of user-sized buffers: a legal but huge size gives an error naming the
//! parameter and the bytes, never an abort of the host process.

use crate::error::{Error, Result};

/// `b` bytes as a short decimal size ("152.0 GB").
pub fn bytes_text(b: u128) -> String {
    let units = ["B", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1000.0 && u + 1 < units.len() {
        v /= 1000.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} B")
    } else {
        format!("{v:.1} {}", units[u])
    }
}

/// Physical memory plus swap in bytes, where the system says (Linux `/proc/meminfo`).
fn memory_limit() -> Option<u128> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kib = |key: &str| -> Option<u128> {
        let line = text.lines().find(|l| l.starts_with(key))?;
        line.split_whitespace().nth(1)?.parse().ok()
    };
    Some((kib("MemTotal:")? + kib("SwapTotal:").unwrap_or(0)) * 1024)
}

/// Refuse `bytes` for `what` when no allocation can provide them: beyond `isize::MAX` or beyond
/// the machine's memory plus swap (an overcommitting kernel would grant them, then kill the
/// process on first touch). `name = value` is the parameter the size comes from.
pub fn check_bytes(name: &str, value: &str, bytes: u128, what: &str) -> Result<()> {
    let refuse = |why: String| {
        Err(Error::param(
            name,
            value,
            format!("needs {} for {what}; {why}", bytes_text(bytes)),
        ))
    };
    if bytes > isize::MAX as u128 {
        return refuse("more than an address space holds".into());
    }
    if let Some(limit) = memory_limit() {
        if bytes > limit {
            return refuse(format!(
                "this machine has {} of memory and swap",
                bytes_text(limit)
            ));
        }
    }
    Ok(())
}

/// A vector of `len` copies of `value`, or an error naming `name = value_text` and the bytes
/// when it cannot be allocated.
pub fn try_filled<T: Clone>(
    len: usize,
    value: T,
    name: &str,
    value_text: &str,
    what: &str,
) -> Result<Vec<T>> {
    let bytes = len as u128 * std::mem::size_of::<T>() as u128;
    check_bytes(name, value_text, bytes, what)?;
    let mut v = Vec::new();
    if v.try_reserve_exact(len).is_err() {
        return Err(Error::param(
            name,
            value_text,
            format!("needs {} for {what}; allocation failed", bytes_text(bytes)),
        ));
    }
    v.resize(len, value);
    Ok(v)
}

/// Size in bytes of one instance of the largest (last-level) data cache of this CPU, from
/// CPUID (x86-64: leaf 4 on Intel, 0x8000001D on AMD; both list the caches with the same
/// fields); `None` where it does not say. Read once.
pub fn last_level_cache_bytes() -> Option<usize> {
    static LLC: std::sync::OnceLock<Option<usize>> = std::sync::OnceLock::new();
    *LLC.get_or_init(detect_last_level_cache)
}

#[cfg(target_arch = "x86_64")]
// CPUID is a safe intrinsic from Rust 1.94, unsafe before (rust-version is older).
#[allow(unused_unsafe)]
fn detect_last_level_cache() -> Option<usize> {
    use std::arch::x86_64::{__cpuid, __cpuid_count};
    // SAFETY: CPUID is part of x86-64; a leaf is read only if the CPU reports it.
    let (max_basic, max_ext) = unsafe { (__cpuid(0).eax, __cpuid(0x8000_0000).eax) };
    // The cache of the highest level listed by one of the two leaves (empty: none listed).
    let largest = |leaf: u32| -> Option<usize> {
        let mut best: Option<(u32, usize)> = None;
        for sub in 0..16 {
            // SAFETY: as above.
            let r = unsafe { __cpuid_count(leaf, sub) };
            let kind = r.eax & 0x1f;
            if kind == 0 {
                break;
            }
            // Type 1 = data, 3 = unified (2 = instruction).
            if kind == 2 {
                continue;
            }
            let level = (r.eax >> 5) & 0x7;
            let ways = ((r.ebx >> 22) & 0x3ff) as usize + 1;
            let parts = ((r.ebx >> 12) & 0x3ff) as usize + 1;
            let line = (r.ebx & 0xfff) as usize + 1;
            let sets = r.ecx as usize + 1;
            if best.is_none_or(|(l, _)| level > l) {
                best = Some((level, ways * parts * line * sets));
            }
        }
        best.map(|(_, b)| b)
    };
    (max_ext >= 0x8000_001D)
        .then(|| largest(0x8000_001D))
        .flatten()
        .or_else(|| (max_basic >= 4).then(|| largest(4)).flatten())
}

#[cfg(not(target_arch = "x86_64"))]
fn detect_last_level_cache() -> Option<usize> {
    None
}

/// One cache line.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Line([u64; 8]);

/// Element types of an [`AlignedBuf`]: plain numbers for which every bit pattern (all zeros
/// in particular) is a value.
pub trait Pod: Copy + Send + Sync + 'static {}
impl Pod for f64 {}
impl Pod for f32 {}
impl Pod for u8 {}

/// A buffer of `T` whose first element starts a 64-byte cache line, so that the kernels'
/// vector stores (streaming stores among them) are aligned. Reads and writes as a slice.
pub struct AlignedBuf<T: Pod> {
    lines: Vec<Line>,
    len: usize,
    _t: std::marker::PhantomData<T>,
}

/// The f64 buffer of the fluid's default precision.
pub type AlignedF64 = AlignedBuf<f64>;

impl<T: Pod> Default for AlignedBuf<T> {
    fn default() -> Self {
        AlignedBuf {
            lines: Vec::new(),
            len: 0,
            _t: std::marker::PhantomData,
        }
    }
}

impl<T: Pod> std::ops::Deref for AlignedBuf<T> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        // SAFETY: `lines` holds at least `len` initialised T (len · size_of::<T>() ≤ 64 ·
        // lines.len(), checked at allocation; any bit pattern is a T, see `Pod`); a Line is
        // 64-byte aligned, more than any Pod needs.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr() as *const T, self.len) }
    }
}

impl<T: Pod> std::ops::DerefMut for AlignedBuf<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        // SAFETY: as in `deref`; the borrow of `self` is exclusive.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr() as *mut T, self.len) }
    }
}

/// [`try_filled`] for a cache-line-aligned buffer.
pub fn try_aligned<T: Pod>(
    len: usize,
    value: T,
    name: &str,
    value_text: &str,
    what: &str,
) -> Result<AlignedBuf<T>> {
    let per_line = 64 / std::mem::size_of::<T>();
    let mut line = Line([0; 8]);
    // SAFETY: a Line is 64 bytes, 64-byte aligned: room for per_line values of any Pod T.
    unsafe { std::slice::from_raw_parts_mut(&mut line as *mut Line as *mut T, per_line) }
        .fill(value);
    let lines = try_filled(len.div_ceil(per_line), line, name, value_text, what)?;
    Ok(AlignedBuf {
        lines,
        len,
        _t: std::marker::PhantomData,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_read_short() {
        assert_eq!(bytes_text(512), "512 B");
        assert_eq!(bytes_text(152_000_000_000), "152.0 GB");
        let e = try_filled(usize::MAX / 8, 0.0f64, "n", "huge", "the test")
            .unwrap_err()
            .to_string();
        assert!(e.contains("n = huge") && e.contains("needs 18.4 EB"), "{e}");
    }

    #[test]
    fn last_level_cache_is_plausible() {
        // Where the CPU reports one: between 256 KiB and 4 GiB (any cache of this century).
        if let Some(b) = last_level_cache_bytes() {
            assert!((256 << 10..=4 << 30).contains(&b), "{b} B");
        }
    }

    #[test]
    fn aligned_buffer_starts_a_cache_line() {
        let mut b = try_aligned(13, 1.5, "n", "13", "the test").unwrap();
        assert_eq!(b.len(), 13);
        assert_eq!(b.as_ptr() as usize % 64, 0);
        b[12] = 2.0;
        assert_eq!(b.iter().sum::<f64>(), 12.0 * 1.5 + 2.0);
        assert!(AlignedF64::default().is_empty());
        let c = try_aligned(21, 0.5f32, "n", "21", "the test").unwrap();
        assert_eq!((c.len(), c.as_ptr() as usize % 64), (21, 0));
        assert!(c.iter().all(|&v| v == 0.5));
    }
}
