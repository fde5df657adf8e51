//! LZF decompression (the codec of PCD `binary_compressed`), with every read and write
//! bounds-checked.
//!
//! Semantics of liblzf's `lzf_d.c`: a control byte `ctrl < 32` starts a literal run of
//! `ctrl + 1` bytes; otherwise it is a back-reference of length `ctrl >> 5` (7 means "add the
//! next byte") plus 2, at distance `((ctrl & 0x1f) << 8) + next byte + 1` behind the output
//! cursor. Overlapping references repeat bytes, as in liblzf.

/// Why an LZF stream could not be decompressed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum LzfError {
    /// The input ends inside a literal run or a back-reference (at this input offset).
    TruncatedInput(usize),
    /// A back-reference points before the start of the output (at this input offset).
    BadReference(usize),
    /// The output would exceed the declared size (at this input offset).
    OutputOverflow(usize),
}

impl std::fmt::Display for LzfError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::TruncatedInput(at) => {
                write!(f, "LZF stream ends inside a run (compressed byte {at})")
            }
            Self::BadReference(at) => {
                write!(f, "LZF back-reference points before the start of the output (compressed byte {at})")
            }
            Self::OutputOverflow(at) => {
                write!(f, "LZF output exceeds the declared uncompressed size (compressed byte {at})")
            }
        }
    }
}

/// Largest output one input byte can produce: a 3-byte back-reference yields 264 bytes.
pub(crate) const MAX_EXPANSION: usize = 88;

/// Decompresses `input`, producing at most `max_out` bytes.
///
/// The returned buffer may be shorter than `max_out` (the caller checks the size it
/// expects). Preallocation is capped by what `input` could possibly expand to.
pub(crate) fn decompress(input: &[u8], max_out: usize) -> Result<Vec<u8>, LzfError> {
    let mut out: Vec<u8> = Vec::with_capacity(max_out.min(input.len().saturating_mul(MAX_EXPANSION)));
    let mut ip = 0usize;
    while let Some(&ctrl) = input.get(ip) {
        let at = ip;
        ip += 1;
        let ctrl = usize::from(ctrl);
        if ctrl < 32 {
            let len = ctrl + 1;
            let lit = input.get(ip..ip + len).ok_or(LzfError::TruncatedInput(at))?;
            if out.len() + len > max_out {
                return Err(LzfError::OutputOverflow(at));
            }
            out.extend_from_slice(lit);
            ip += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += usize::from(*input.get(ip).ok_or(LzfError::TruncatedInput(at))?);
                ip += 1;
            }
            len += 2;
            let low = usize::from(*input.get(ip).ok_or(LzfError::TruncatedInput(at))?);
            ip += 1;
            let distance = ((ctrl & 0x1f) << 8) + low + 1;
            if out.len() + len > max_out {
                return Err(LzfError::OutputOverflow(at));
            }
            let start = out.len().checked_sub(distance).ok_or(LzfError::BadReference(at))?;
            if distance >= len {
                out.extend_from_within(start..start + len);
            } else {
                // Overlapping: each byte may be one just written.
                for k in start..start + len {
                    let b = out.get(k).copied().ok_or(LzfError::BadReference(at))?;
                    out.push(b);
                }
            }
        }
    }
    Ok(out)
}

/// Encodes `data` as literal-only LZF runs (valid LZF, no compression). For tests.
#[cfg(test)]
pub(crate) fn literal_only(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + data.len() / 32 + 1);
    for run in data.chunks(32) {
        out.push((run.len() - 1) as u8);
        out.extend_from_slice(run);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn literal_runs_round_trip() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        let enc = literal_only(&data);
        assert_eq!(decompress(&enc, data.len()).unwrap(), data);
        assert_eq!(decompress(&[], 10).unwrap(), Vec::<u8>::new());
    }

    #[test]
    fn back_references_short_long_and_overlapping() {
        // "abc" then a reference of length 3 at distance 3 -> "abcabc".
        let enc = [2, b'a', b'b', b'c', 1 << 5, 2];
        assert_eq!(decompress(&enc, 100).unwrap(), b"abcabc");
        // "a" then an overlapping reference of length 9 at distance 1 -> ten 'a's.
        let enc = [0, b'a', 7 << 5, 0, 0];
        assert_eq!(decompress(&enc, 100).unwrap(), vec![b'a'; 10]);
        // Long form: 7 + 200 + 2 = 209 repeats of "xy".
        let enc = [1, b'x', b'y', 7 << 5, 200, 1];
        let out = decompress(&enc, 1000).unwrap();
        assert_eq!(out.len(), 2 + 209);
        assert!(out.chunks(2).all(|c| c[0] == b'x' && c.get(1).is_none_or(|&b| b == b'y')));
        // Distance uses the high bits of ctrl: (1 << 8) + 0 + 1 = 257.
        let mut enc = literal_only(&[5u8; 300]);
        enc.extend_from_slice(&[(1 << 5) | 1, 0]);
        let out = decompress(&enc, 1000).unwrap();
        assert_eq!(out.len(), 303);
    }

    #[test]
    fn malformed_streams_are_errors() {
        assert_eq!(decompress(&[5, 1, 2], 100), Err(LzfError::TruncatedInput(0)));
        assert_eq!(decompress(&[0, 1, 1 << 5], 100), Err(LzfError::TruncatedInput(2)));
        assert_eq!(decompress(&[0, 1, 7 << 5, 3], 100), Err(LzfError::TruncatedInput(2)));
        assert_eq!(decompress(&[0, 1, 1 << 5, 1], 100), Err(LzfError::BadReference(2)));
        assert_eq!(decompress(&[1 << 5, 0], 100), Err(LzfError::BadReference(0)));
        assert_eq!(decompress(&[3, 1, 2, 3, 4], 3), Err(LzfError::OutputOverflow(0)));
        assert_eq!(decompress(&[0, 1, 7 << 5, 255, 0], 10), Err(LzfError::OutputOverflow(2)));
    }
}
