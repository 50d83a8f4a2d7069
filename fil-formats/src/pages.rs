//! Parquet page headers, read before the parquet crate reads the pages.
//!
//! The parquet crate sizes its decompression buffer from the `uncompressed_page_size` a page
//! header declares, before it checks that against anything: one corrupted header makes it allocate
//! gigabytes (and spend seconds) before it refuses the file. [`check_pages`] walks every column
//! chunk's page headers (Thrift compact protocol, parsed here with a depth limit) and refuses a
//! page that does not fit its chunk: a header running past the chunk, compressed bytes beyond its
//! end, or more uncompressed bytes than the whole chunk declares; and, because the crate's decoders
//! panic on them, a data page in an encoding the chunk's metadata does not list, or a
//! dictionary-encoded one with no dictionary page before it.

use std::fs::File;
use std::path::Path;

use parquet::arrow::arrow_reader::ArrowReaderMetadata;

use crate::error::{FormatError, Result};

/// The sizes a page header declares, and the header's own length in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct PageSizes {
    pub uncompressed: i64,
    pub compressed: i64,
    pub header_len: usize,
    /// The page type (0 data, 1 index, 2 dictionary, 3 data v2), when the header says.
    pub page_type: Option<i64>,
    /// A data page's value encoding (v1 or v2 header), when it has one.
    pub encoding: Option<i64>,
}

/// Page type of a dictionary page.
const DICTIONARY_PAGE: i64 = 2;

/// Whether `encoding` reads its values from the chunk's dictionary page (PLAIN_DICTIONARY,
/// RLE_DICTIONARY).
fn uses_dictionary(encoding: i64) -> bool {
    encoding == 2 || encoding == 8
}

/// Nesting deeper than this is not a Parquet page header.
const MAX_DEPTH: u32 = 16;

/// A cursor over Thrift compact-protocol bytes; `None` means the bytes ran out or are malformed.
struct Compact<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl Compact<'_> {
    fn byte(&mut self) -> Option<u8> {
        let b = *self.buf.get(self.pos)?;
        self.pos += 1;
        Some(b)
    }

    fn varint(&mut self) -> Option<u64> {
        let mut v = 0u64;
        for shift in (0..70).step_by(7) {
            let b = self.byte()?;
            if shift == 63 && b > 1 {
                return None;
            }
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Some(v);
            }
        }
        None
    }

    fn zigzag(&mut self) -> Option<i64> {
        let v = self.varint()?;
        Some((v >> 1) as i64 ^ -((v & 1) as i64))
    }

    fn skip_bytes(&mut self, n: u64) -> Option<()> {
        let end = self.pos.checked_add(usize::try_from(n).ok()?)?;
        if end > self.buf.len() {
            return None;
        }
        self.pos = end;
        Some(())
    }

    /// Refuses a list, set or map declaring more elements than bytes are left: every element
    /// takes at least one byte, so such a count is corrupt (and would loop for as long as it says).
    fn check_count(&self, n: u64) -> Option<()> {
        (n <= (self.buf.len() - self.pos) as u64).then_some(())
    }

    /// Skips one element of a list, set or map of compact type `t`: there, unlike in a struct's
    /// field header, a boolean is a byte of its own.
    fn skip_element(&mut self, t: u8, depth: u32) -> Option<()> {
        if t == 1 || t == 2 {
            self.byte().map(|_| ())
        } else {
            self.skip(t, depth)
        }
    }

    /// Skips one value of compact type `t`.
    fn skip(&mut self, t: u8, depth: u32) -> Option<()> {
        if depth > MAX_DEPTH {
            return None;
        }
        match t {
            // Booleans inside structs carry their value in the type; in lists, one byte.
            1 | 2 => Some(()),
            3 => self.byte().map(|_| ()),
            4..=6 => self.varint().map(|_| ()),
            7 => self.skip_bytes(8),
            8 => {
                let n = self.varint()?;
                self.skip_bytes(n)
            }
            9 | 10 => {
                let h = self.byte()?;
                let n = match h >> 4 {
                    15 => self.varint()?,
                    n => u64::from(n),
                };
                self.check_count(n)?;
                let et = h & 0x0f;
                for _ in 0..n {
                    self.skip_element(et, depth + 1)?;
                }
                Some(())
            }
            11 => {
                let n = self.varint()?;
                if n == 0 {
                    return Some(());
                }
                self.check_count(n)?;
                let kv = self.byte()?;
                for _ in 0..n {
                    self.skip_element(kv >> 4, depth + 1)?;
                    self.skip_element(kv & 0x0f, depth + 1)?;
                }
                Some(())
            }
            12 => self.skip_struct(depth + 1, |_, _, c| c.skip_value()),
            _ => None,
        }
    }

    /// Reads a struct's fields up to its stop byte, handing each (id, type) to `field`, which
    /// must consume the value.
    fn skip_struct(
        &mut self,
        depth: u32,
        mut field: impl FnMut(i64, u8, &mut FieldValue<'_, '_>) -> Option<()>,
    ) -> Option<()> {
        if depth > MAX_DEPTH {
            return None;
        }
        let mut last = 0i64;
        loop {
            let h = self.byte()?;
            if h == 0 {
                return Some(());
            }
            let t = h & 0x0f;
            let id = match h >> 4 {
                0 => self.zigzag()?,
                d => last + i64::from(d),
            };
            last = id;
            field(id, t, &mut FieldValue { c: self, t, depth })?;
        }
    }
}

/// One field's value, to be read or skipped.
struct FieldValue<'c, 'a> {
    c: &'c mut Compact<'a>,
    t: u8,
    depth: u32,
}

impl FieldValue<'_, '_> {
    fn skip_value(&mut self) -> Option<()> {
        self.c.skip(self.t, self.depth)
    }

    /// The value as an integer (i8, i16, i32 or i64), or `None` if it is another type.
    fn int(&mut self) -> Option<i64> {
        match self.t {
            3 => self.c.byte().map(|b| i64::from(b as i8)),
            4..=6 => self.c.zigzag(),
            _ => None,
        }
    }
}

/// Parses a page header at the start of `buf`: `None` if `buf` ends before the header does or
/// the bytes are not a page header with both sizes.
pub(crate) fn parse_page_header(buf: &[u8]) -> Option<PageSizes> {
    let mut c = Compact { buf, pos: 0 };
    let (mut uncompressed, mut compressed) = (None, None);
    let (mut page_type, mut encoding) = (None, None);
    c.skip_struct(0, |id, t, v| match (id, t) {
        (1, _) => {
            page_type = Some(v.int()?);
            Some(())
        }
        (2, _) => {
            uncompressed = Some(v.int()?);
            Some(())
        }
        (3, _) => {
            compressed = Some(v.int()?);
            Some(())
        }
        // The data page header (v1: encoding is its field 2; v2: its field 4).
        (5 | 8, 12) => {
            let want = if id == 5 { 2 } else { 4 };
            v.c.skip_struct(v.depth + 1, |fid, _, w| {
                if fid == want {
                    encoding = Some(w.int()?);
                    Some(())
                } else {
                    w.skip_value()
                }
            })
        }
        _ => v.skip_value(),
    })?;
    Some(PageSizes {
        uncompressed: uncompressed?,
        compressed: compressed?,
        header_len: c.pos,
        page_type,
        encoding,
    })
}

/// Reads up to `len` bytes at `offset` (fewer at the end of the file).
fn read_at(file: &File, offset: u64, len: usize) -> std::io::Result<Vec<u8>> {
    use std::os::unix::fs::FileExt;
    let mut buf = vec![0u8; len];
    let mut got = 0;
    while got < len {
        let n = file.read_at(&mut buf[got..], offset + got as u64)?;
        if n == 0 {
            break;
        }
        got += n;
    }
    buf.truncate(got);
    Ok(buf)
}

/// The first read of a header; longer headers (page statistics of long values) are read again,
/// 16 times longer each time, up to the rest of their chunk.
const FIRST_READ: usize = 512;

/// Checks every page header of every column chunk against its chunk (see the module docs). The
/// chunks themselves have been checked to lie inside the file.
pub(crate) fn check_pages(path: &Path, file: &File, meta: &ArrowReaderMetadata) -> Result<()> {
    for (g, rg) in meta.metadata().row_groups().iter().enumerate() {
        for (c, col) in rg.columns().iter().enumerate() {
            let start = col
                .dictionary_page_offset()
                .unwrap_or(col.data_page_offset()) as u64;
            let end = start + col.compressed_size() as u64;
            let limit = col.uncompressed_size();
            let bad = |pos: u64, detail: String| {
                FormatError::corrupt(
                    path,
                    format!("row group {g}, column {c}: page at offset {pos}: {detail}"),
                )
            };
            // Encodings the footer lists for the chunk's pages (bit n: encoding n).
            let listed = col.encodings_mask().as_i32();
            let mut pos = start;
            let mut dictionary = false;
            while pos < end {
                let rest = usize::try_from(end - pos).unwrap_or(usize::MAX);
                let mut len = FIRST_READ.min(rest);
                let header = loop {
                    let buf = read_at(file, pos, len).map_err(|e| FormatError::io(path, e))?;
                    let header = parse_page_header(&buf);
                    if header.is_some() || len == rest {
                        break header;
                    }
                    len = len.saturating_mul(16).min(rest);
                };
                let Some(h) = header else {
                    return Err(bad(
                        pos,
                        "no valid page header before the end of the column chunk".into(),
                    ));
                };
                if h.compressed < 0 || h.uncompressed < 0 {
                    return Err(bad(
                        pos,
                        format!(
                            "negative page size ({} compressed, {} uncompressed bytes)",
                            h.compressed, h.uncompressed
                        ),
                    ));
                }
                let next = pos + h.header_len as u64 + h.compressed as u64;
                if next > end {
                    return Err(bad(
                        pos,
                        format!(
                            "{} compressed bytes run past the column chunk's end at {end}",
                            h.compressed
                        ),
                    ));
                }
                if h.uncompressed > limit {
                    return Err(bad(
                        pos,
                        format!(
                            "declares {} uncompressed bytes, more than the whole column chunk's {limit}",
                            h.uncompressed
                        ),
                    ));
                }
                // The parquet crate panics inside its decoders on a page encoded otherwise than the
                // footer lists for the chunk, and on a dictionary-encoded page it has no dictionary
                // for.
                if let Some(e) = h.encoding {
                    let known = (0..32).contains(&e) && listed & (1 << e) != 0;
                    if listed != 0 && !known {
                        return Err(bad(
                            pos,
                            format!(
                                "a data page in encoding {e}, which the column chunk does not list"
                            ),
                        ));
                    }
                }
                if h.page_type == Some(DICTIONARY_PAGE) {
                    dictionary = true;
                } else if h.encoding.is_some_and(uses_dictionary) && !dictionary {
                    return Err(bad(
                        pos,
                        "a dictionary-encoded data page with no dictionary page before it".into(),
                    ));
                }
                pos = next;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A compact-protocol page header: type, sizes, a nested data-page header (num_values,
    /// encodings and a statistics struct with a binary max), then stop.
    fn header(uncompressed: i32, compressed: i32) -> Vec<u8> {
        let zz = |v: i64| -> Vec<u8> {
            let mut u = ((v << 1) ^ (v >> 63)) as u64;
            let mut out = Vec::new();
            loop {
                let b = (u & 0x7f) as u8;
                u >>= 7;
                if u == 0 {
                    out.push(b);
                    return out;
                }
                out.push(b | 0x80);
            }
        };
        let mut h = vec![0x15];
        h.extend(zz(0));
        h.push(0x15);
        h.extend(zz(uncompressed.into()));
        h.push(0x15);
        h.extend(zz(compressed.into()));
        // field 5 (delta 2), struct: num_values i32, encoding i32, a statistics struct (field 5)
        // holding max (field 1, binary of 3 bytes) and a list of two bools.
        h.push(0x2c);
        h.push(0x15);
        h.extend(zz(10));
        h.push(0x15);
        h.extend(zz(0));
        h.push(0x3c);
        h.extend([0x18, 3, b'a', b'b', b'c']);
        h.extend([0x19, 0x21, 1, 2]);
        h.push(0);
        h.push(0);
        h.push(0);
        h
    }

    #[test]
    fn parses_sizes_and_length_past_nested_structs() {
        let h = header(300, 120);
        let mut buf = h.clone();
        buf.extend([0xAA; 7]);
        assert_eq!(
            parse_page_header(&buf),
            Some(PageSizes {
                uncompressed: 300,
                compressed: 120,
                header_len: h.len(),
                page_type: Some(0),
                encoding: Some(0),
            })
        );
    }

    #[test]
    fn truncated_or_garbage_headers_are_none_without_panicking() {
        let h = header(300, 120);
        for n in 0..h.len() {
            assert_eq!(parse_page_header(&h[..n]), None, "cut at {n}");
        }
        // Deep nesting of structs is refused, not recursed into without bound.
        let deep = vec![0x1c; 10_000];
        assert_eq!(parse_page_header(&deep), None);
        // A map of bool -> bool declaring 2^62 entries (the fuzzer's hang: booleans in a map took
        // no bytes, so the skip looped for as long as the count said), and a list of i32 declaring
        // more elements than bytes follow: refused at once.
        let mut map = vec![0x1b];
        map.extend([0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x40]);
        map.extend([0x11, 0x01, 0x01]);
        assert_eq!(parse_page_header(&map), None);
        let list = [0x19, 0xf5, 0xff, 0xff, 0xff, 0x0f, 0x02, 0x02];
        assert_eq!(parse_page_header(&list), None);
        // Every byte string of length 3 over a few interesting bytes: no panic.
        let bytes = [0x00, 0x01, 0x0c, 0x15, 0x19, 0x1b, 0xf9, 0xff];
        for a in bytes {
            for b in bytes {
                for c in bytes {
                    let _ = parse_page_header(&[a, b, c]);
                }
            }
        }
    }
}
