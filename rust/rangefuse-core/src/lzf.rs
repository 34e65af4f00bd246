//! LZF decompression (the format of Marc Lehmann's liblzf, used by PCD `binary_compressed`).
//!
//! The stream is a sequence of runs, each opened by a control byte. A control byte below 32
//! starts a literal run of `ctrl + 1` bytes copied from the input. Otherwise its top 3 bits
//! are the match length minus 2 (7: a further byte is added to the length) and its low 5
//! bits, with the next byte, the back-reference distance minus 1: the match copies bytes
//! already written, and may overlap the bytes it writes (a repeating pattern).

use crate::error::{Error, Result};

fn corrupt(offset: usize, reason: &'static str) -> Error {
    Error::CorruptData { arg: "data", offset, reason }
}

/// Decompresses an LZF stream into exactly `out_len` bytes.
///
/// # Errors
/// [`Error::CorruptData`] (`arg` = `"data"`, with the input offset) for a truncated run, a
/// back-reference before the start of the output, output longer than `out_len`, or a stream
/// that ends before `out_len` bytes are written.
///
/// # Examples
/// ```
/// // a literal "ab", then a match of length 4 at distance 2: "ababab"
/// let out = rangefuse_core::lzf_decompress(&[1, b'a', b'b', 2 << 5, 1], 6).unwrap();
/// assert_eq!(out, b"ababab");
/// assert!(rangefuse_core::lzf_decompress(&[1, b'a'], 2).is_err());
/// ```
pub fn lzf_decompress(data: &[u8], out_len: usize) -> Result<Vec<u8>> {
    let mut out = Vec::with_capacity(out_len);
    let mut ip = 0;
    while ip < data.len() {
        let start = ip;
        let ctrl = usize::from(data[ip]);
        ip += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            let lit = data.get(ip..ip + run).ok_or(corrupt(start, "truncated literal run"))?;
            if out.len() + run > out_len {
                return Err(corrupt(start, "output longer than expected"));
            }
            out.extend_from_slice(lit);
            ip += run;
            continue;
        }
        let mut len = ctrl >> 5;
        if len == 7 {
            len += usize::from(*data.get(ip).ok_or(corrupt(start, "truncated match length"))?);
            ip += 1;
        }
        let low = usize::from(*data.get(ip).ok_or(corrupt(start, "truncated match offset"))?);
        ip += 1;
        let distance = ((ctrl & 0x1f) << 8) + low + 1;
        len += 2;
        if distance > out.len() {
            return Err(corrupt(start, "back-reference before the start of the output"));
        }
        if out.len() + len > out_len {
            return Err(corrupt(start, "output longer than expected"));
        }
        let from = out.len() - distance;
        if distance >= len {
            out.extend_from_within(from..from + len);
        } else {
            // an overlapping match repeats the last `distance` bytes
            for k in 0..len {
                let b = out[from + k];
                out.push(b);
            }
        }
    }
    if out.len() != out_len {
        return Err(corrupt(data.len(), "stream ends before the expected output length"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reference compressor for the tests: greedy matches found by a hash of 3 bytes
    /// (liblzf's scheme, without its tuning), so that decompression can be checked on any
    /// input.
    fn compress(input: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut lit: Vec<u8> = Vec::new();
        let mut table = std::collections::HashMap::new();
        let flush = |out: &mut Vec<u8>, lit: &mut Vec<u8>| {
            for chunk in lit.chunks(32) {
                out.push((chunk.len() - 1) as u8);
                out.extend_from_slice(chunk);
            }
            lit.clear();
        };
        let mut i = 0;
        while i < input.len() {
            let mut matched = false;
            if i + 3 <= input.len() {
                let key = &input[i..i + 3];
                if let Some(&j) = table.get(key) {
                    let distance = i - j;
                    if (1..=8192).contains(&distance) {
                        let mut len = 0;
                        while i + len < input.len() && len < 264 && input[j + len] == input[i + len]
                        {
                            len += 1;
                        }
                        if len >= 3 {
                            flush(&mut out, &mut lit);
                            let (d, l) = (distance - 1, len - 2);
                            if l < 7 {
                                out.push(((l << 5) | (d >> 8)) as u8);
                            } else {
                                out.push(((7usize << 5) | (d >> 8)) as u8);
                                out.push((l - 7) as u8);
                            }
                            out.push((d & 0xff) as u8);
                            for k in i..i + len {
                                if k + 3 <= input.len() {
                                    table.insert(&input[k..k + 3], k);
                                }
                            }
                            i += len;
                            matched = true;
                        }
                    }
                }
                if !matched {
                    table.insert(key, i);
                }
            }
            if !matched {
                lit.push(input[i]);
                i += 1;
            }
        }
        flush(&mut out, &mut lit);
        out
    }

    #[test]
    fn round_trips_runs_literals_and_overlaps() {
        let mut input: Vec<u8> = (0..5000u32).map(|k| (k * 7 % 251) as u8).collect();
        input.extend(std::iter::repeat(0u8).take(3000)); // long overlapping matches
        input.extend((0..700u32).map(|k| (k.wrapping_mul(2654435761) >> 13) as u8));
        let packed = compress(&input);
        assert!(packed.len() < input.len());
        assert_eq!(lzf_decompress(&packed, input.len()).unwrap(), input);
    }

    #[test]
    fn corrupt_streams_are_errors() {
        let packed = compress(&[1, 2, 3, 1, 2, 3, 1, 2, 3, 4]);
        for cut in 0..packed.len() {
            assert!(lzf_decompress(&packed[..cut], 10).is_err(), "cut at {cut}");
        }
        assert!(lzf_decompress(&packed, 9).is_err());
        assert!(lzf_decompress(&packed, 11).is_err());
        // a back-reference to before the output's start
        let err = lzf_decompress(&[0, 9, 1 << 5, 5], 4).unwrap_err();
        assert!(matches!(err, Error::CorruptData { offset: 2, .. }), "{err}");
    }
}
