//! SHA-256 helpers (lower-case hex).

use std::io::Read;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use sha2::{Digest, Sha256};

use crate::error::{FormatError, Result};

static HASH_CHECKS_SKIPPED: AtomicBool = AtomicBool::new(false);

/// Stops, for the rest of the process, the comparison of stored hashes with the contents they
/// describe (a model's `model_hash` and `metadata_hash`, a dataset's `metadata_hash` and
/// `content_hash`, a table's `content_hash`, which a table written before tables stored one then
/// needs no more): the CLI's `--no-verify`, which says so. Everything else a reader checks
/// (structure, declared sizes, finite and in-range values) is still checked.
pub fn skip_hash_checks() {
    HASH_CHECKS_SKIPPED.store(true, Ordering::Relaxed);
}

/// Whether [`skip_hash_checks`] was called.
pub fn hash_checks_skipped() -> bool {
    HASH_CHECKS_SKIPPED.load(Ordering::Relaxed)
}

/// Refuses `computed` when it differs from the `stored` hash named `what` of `path`, unless hash
/// checks are skipped.
pub(crate) fn check_stored(path: &Path, what: &str, stored: &str, computed: &str) -> Result<()> {
    if stored == computed || hash_checks_skipped() {
        return Ok(());
    }
    Err(FormatError::hash_mismatch(path, what, stored, computed))
}

/// Lower-case hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// Lower-case hex SHA-256 of a file's contents, read in blocks.
pub fn file_sha256(path: &Path) -> Result<String> {
    let mut file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = file.read(&mut buf).map_err(|e| FormatError::io(path, e))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex(&hasher.finalize()))
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for &b in bytes {
        s.push(DIGITS[(b >> 4) as usize] as char);
        s.push(DIGITS[(b & 15) as usize] as char);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_vector() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn file_matches_bytes() {
        let dir = crate::testutil::TestDir::new("hash");
        let p = dir.path().join("f");
        std::fs::write(&p, vec![7u8; 200_000]).unwrap();
        assert_eq!(file_sha256(&p).unwrap(), sha256_hex(&vec![7u8; 200_000]));
        assert!(file_sha256(&dir.path().join("missing")).is_err());
    }
}
