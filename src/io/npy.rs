//! Minimal writer of numpy `.npy` files (format version 1.0, little-endian f64, C order), so
//! fields load with `numpy.load` and no extra dependency.

use crate::error::{Error, Result};
use std::io::Write;
use std::path::Path;

/// Write `data` with `shape` (C order) to `path`.
pub fn write_f64(path: &Path, shape: &[usize], data: &[f64]) -> Result<()> {
    assert_eq!(
        shape.iter().product::<usize>(),
        data.len(),
        "npy shape mismatch"
    );
    let io = |source| Error::Io {
        path: path.display().to_string(),
        source,
    };
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let tuple = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {tuple}, }}");
    // Magic (6) + version (2) + header length (2) + header, padded with spaces to a multiple of
    // 64 bytes and ended by a newline (numpy format spec).
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 8 * data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::File::create(path)
        .and_then(|mut f| f.write_all(&out))
        .map_err(io)
}

#[cfg(test)]
mod tests {
    #[test]
    fn header_is_aligned() {
        let dir = std::env::temp_dir().join(format!("fluctlb_npy_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.npy");
        super::write_f64(&p, &[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        let b = std::fs::read(&p).unwrap();
        let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hl) % 64, 0);
        assert_eq!(b.len(), 10 + hl + 48);
        assert_eq!(&b[10 + hl..10 + hl + 8], &1.0f64.to_le_bytes());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
