//! Raw little-endian tensor blocks.
//!
//! Big tensors travel as one contiguous block of LE `f32` per field, with no
//! per-element framing: encoding is a straight copy and decoding is one pass
//! that converts and checks finiteness together (a 48x1024x227 rollout is
//! ~45 MB of observations, so per-element allocation or a second scan would
//! show up directly in the learner's ingest rate).

use crate::ProtoError;

/// Whether a float is neither NaN nor infinite.
///
/// Written on the bit pattern so that the hot loops stay branch-free.
#[inline(always)]
fn finite(v: f32) -> bool {
    (v.to_bits() & 0x7f80_0000) != 0x7f80_0000
}

/// Index of the first non-finite value, if any.
pub(crate) fn first_non_finite(data: &[f32]) -> Option<usize> {
    // Branch-free fold first (vectorises), exact position only on failure.
    if data.iter().fold(true, |ok, v| ok & finite(*v)) {
        None
    } else {
        data.iter().position(|v| !finite(*v))
    }
}

/// Fails with [`ProtoError::NonFinite`] naming `field` if any value is NaN/inf.
pub(crate) fn check_finite(field: &'static str, data: &[f32]) -> Result<(), ProtoError> {
    match first_non_finite(data) {
        None => Ok(()),
        Some(i) => Err(ProtoError::NonFinite {
            field,
            index: i as u64,
        }),
    }
}

/// Fails with [`ProtoError::Shape`] if `got != expected` elements.
pub(crate) fn check_len(field: &'static str, expected: u64, got: usize) -> Result<(), ProtoError> {
    if got as u64 == expected {
        Ok(())
    } else {
        Err(ProtoError::Shape {
            field,
            expected,
            got: got as u64,
        })
    }
}

/// Fails with [`ProtoError::Invalid`] if any flag is not 0 or 1.
pub(crate) fn check_flags(field: &'static str, data: &[u8]) -> Result<(), ProtoError> {
    if data.iter().fold(true, |ok, b| ok & (*b <= 1)) {
        return Ok(());
    }
    let (i, b) = data
        .iter()
        .enumerate()
        .find(|(_, b)| **b > 1)
        .map(|(i, b)| (i, *b))
        .unwrap_or((0, 0));
    Err(ProtoError::invalid(
        field,
        format!("flag at index {i} is {b}, expected 0 or 1"),
    ))
}

/// Writes `src` as LE `f32` into `dst` (`dst.len()` must be `4 * src.len()`).
pub(crate) fn write_f32s(dst: &mut [u8], src: &[f32]) {
    for (d, v) in dst.chunks_exact_mut(4).zip(src) {
        d.copy_from_slice(&v.to_le_bytes());
    }
}

/// Converts an LE `f32` block, rejecting NaN/inf in the same pass.
pub(crate) fn read_f32s(field: &'static str, src: &[u8]) -> Result<Vec<f32>, ProtoError> {
    let mut out = vec![0.0f32; src.len() / 4];
    let mut ok = true;
    for (d, c) in out.iter_mut().zip(src.chunks_exact(4)) {
        let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        ok &= finite(v);
        *d = v;
    }
    if ok {
        Ok(out)
    } else {
        check_finite(field, &out).map(|()| out)
    }
}
