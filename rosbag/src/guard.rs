//! Length checks ahead of `mcap`'s record parser.
//!
//! mcap 0.26 parses the length-prefixed strings and byte arrays of a record with
//! binrw, which reserves the declared length before reading it: fuzzing found an
//! 87-byte file whose header record declares a 3 GB string, and `BagReader::open`
//! allocated 3 GB for it (`fuzzing/regressions/mcap_reader/`). Written here because
//! the crate has no bound to set: every prefix of every record is checked against the
//! bytes its record holds before mcap sees the record.

use mcap::records::op;

/// Reads a record body field by field; every length prefix must fit in what is left.
struct Fields<'a> {
    body: &'a [u8],
    at: usize,
}

impl Fields<'_> {
    fn skip(&mut self, n: usize) -> Option<()> {
        let end = self.at.checked_add(n)?;
        (end <= self.body.len()).then(|| self.at = end)
    }

    fn u32(&mut self) -> Option<usize> {
        let b = self.body.get(self.at..self.at.checked_add(4)?)?;
        self.at += 4;
        usize::try_from(u32::from_le_bytes(b.try_into().ok()?)).ok()
    }

    fn u64(&mut self) -> Option<usize> {
        let b = self.body.get(self.at..self.at.checked_add(8)?)?;
        self.at += 8;
        usize::try_from(u64::from_le_bytes(b.try_into().ok()?)).ok()
    }

    /// A u32-prefixed string or byte array.
    fn string(&mut self) -> Option<()> {
        let n = self.u32()?;
        self.skip(n)
    }

    /// A u64-prefixed byte array.
    fn bytes64(&mut self) -> Option<()> {
        let n = self.u64()?;
        self.skip(n)
    }

    /// A u32 byte length, then string-to-string entries filling exactly that length.
    fn string_map(&mut self) -> Option<()> {
        let n = self.u32()?;
        let end = self.at.checked_add(n)?;
        if end > self.body.len() {
            return None;
        }
        let mut inner = Fields {
            body: &self.body[..end],
            at: self.at,
        };
        while inner.at < end {
            inner.string()?;
            inner.string()?;
        }
        self.at = end;
        Some(())
    }

    /// A u32 byte length of fixed-size entries.
    fn array(&mut self) -> Option<()> {
        let n = self.u32()?;
        self.skip(n)
    }
}

/// Whether every length prefix of the record `(opcode, body)` fits in `body` (the
/// MCAP specification's field layouts; unknown opcodes have no prefixes mcap parses).
pub(crate) fn record_fits(opcode: u8, body: &[u8]) -> bool {
    let mut f = Fields { body, at: 0 };
    let ok = match opcode {
        op::HEADER => f.string().and_then(|()| f.string()),
        op::SCHEMA => f
            .skip(2)
            .and_then(|()| f.string())
            .and_then(|()| f.string())
            .and_then(|()| f.string()),
        op::CHANNEL => f
            .skip(4)
            .and_then(|()| f.string())
            .and_then(|()| f.string())
            .and_then(|()| f.string_map()),
        op::CHUNK => f
            .skip(8 + 8 + 8 + 4)
            .and_then(|()| f.string())
            .and_then(|()| f.bytes64()),
        op::MESSAGE_INDEX => f.skip(2).and_then(|()| f.array()),
        op::CHUNK_INDEX => f
            .skip(8 + 8 + 8 + 8)
            .and_then(|()| f.array())
            .and_then(|()| f.skip(8))
            .and_then(|()| f.string()),
        op::ATTACHMENT => f
            .skip(16)
            .and_then(|()| f.string())
            .and_then(|()| f.string())
            .and_then(|()| f.bytes64()),
        op::ATTACHMENT_INDEX => f
            .skip(8 * 5)
            .and_then(|()| f.string())
            .and_then(|()| f.string()),
        op::STATISTICS => f
            .skip(8 + 2 + 4 + 4 + 4 + 4 + 8 + 8)
            .and_then(|()| f.array()),
        op::METADATA => f.string().and_then(|()| f.string_map()),
        op::METADATA_INDEX => f.skip(16).and_then(|()| f.string()),
        _ => Some(()),
    };
    ok.is_some()
}

/// Checks every record of a mapped file from `start` (after the magic) to the end,
/// and the records inside each uncompressed chunk, with [`record_fits`]; returns the
/// offset and opcode of the first record that does not fit. Stops quietly at a
/// record that runs past the end (the callers report truncation themselves).
pub(crate) fn first_bad_record(map: &[u8], start: usize) -> Option<(usize, u8)> {
    let mut pos = start;
    while let Some((opcode, body, next)) = super::reader::record_at(map, pos) {
        if !record_fits(opcode, body) {
            return Some((pos, opcode));
        }
        if opcode == op::CHUNK {
            if let Some(records) = uncompressed_chunk_records(body) {
                let mut inner = 0;
                while let Some((o, b, n)) = super::reader::record_at(records, inner) {
                    if !record_fits(o, b) {
                        return Some((pos, o));
                    }
                    inner = n;
                }
            }
        }
        if opcode == op::FOOTER {
            break;
        }
        pos = next;
    }
    None
}

/// The records of a chunk body stored without compression (already checked to fit).
fn uncompressed_chunk_records(body: &[u8]) -> Option<&[u8]> {
    let mut f = Fields {
        body,
        at: 8 + 8 + 8 + 4,
    };
    let n = f.u32()?;
    let compression = body.get(f.at..f.at + n)?;
    f.at += n;
    let len = f.u64()?;
    if !compression.is_empty() {
        return None;
    }
    body.get(f.at..f.at.checked_add(len)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_header_string_longer_than_its_record_does_not_fit() {
        // profile "ros2", library declared 0xb2434d89 bytes long.
        let mut body = 4u32.to_le_bytes().to_vec();
        body.extend_from_slice(b"ros2");
        body.extend_from_slice(&0xb243_4d89u32.to_le_bytes());
        body.extend_from_slice(b"v2x");
        assert!(!record_fits(op::HEADER, &body));
        let mut good = 4u32.to_le_bytes().to_vec();
        good.extend_from_slice(b"ros2");
        good.extend_from_slice(&3u32.to_le_bytes());
        good.extend_from_slice(b"v2x");
        assert!(record_fits(op::HEADER, &good));
    }

    #[test]
    fn a_map_entry_longer_than_its_map_does_not_fit() {
        let mut body = vec![0u8; 4];
        body.extend_from_slice(&1u32.to_le_bytes());
        body.push(b't');
        body.extend_from_slice(&0u32.to_le_bytes());
        // metadata map of 8 bytes whose key claims 1000.
        body.extend_from_slice(&8u32.to_le_bytes());
        body.extend_from_slice(&1000u32.to_le_bytes());
        body.extend_from_slice(&0u32.to_le_bytes());
        assert!(!record_fits(op::CHANNEL, &body));
    }
}
