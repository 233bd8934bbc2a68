//! Binary framing shared by every binary message.
//!
//! ```text
//! [magic: 4][protocol version: u16 LE][envelope len: u32 LE][postcard envelope][raw blocks...]
//! ```
//!
//! The envelope carries the header fields and small vectors; the raw blocks
//! carry the big tensors, whose lengths are derived from the envelope, so
//! the exact total size is known (and checked) before any block is read.

use serde::{de::DeserializeOwned, Serialize};

use crate::tensor::{check_flags, read_f32s, write_f32s};
use crate::{Limits, ProtoError, PROTOCOL_VERSION};

/// Bytes before the envelope: magic + version + envelope length.
pub(crate) const HEADER_LEN: usize = 4 + 2 + 4;

/// Builds one framed message in a buffer allocated once at its final size.
///
/// The buffer is zero-allocated (`calloc`, so untouched pages cost
/// nothing) and blocks are written in place: one pass per tensor, no
/// reallocation, no separate memset.
pub(crate) struct FrameWriter {
    buf: Vec<u8>,
    pos: usize,
}

impl FrameWriter {
    /// Starts a frame; `payload_bytes` is the total size of the raw blocks to follow.
    pub(crate) fn new(magic: [u8; 4], envelope: &impl Serialize, payload_bytes: usize) -> Self {
        // Postcard only fails for unsized sequences or custom serializer
        // errors, neither of which our plain derived envelopes can produce.
        let env = postcard::to_stdvec(envelope).expect("postcard encoding of a plain struct");
        let mut buf = vec![0u8; HEADER_LEN + env.len() + payload_bytes];
        buf[..4].copy_from_slice(&magic);
        buf[4..6].copy_from_slice(&PROTOCOL_VERSION.to_le_bytes());
        buf[6..HEADER_LEN].copy_from_slice(&(env.len() as u32).to_le_bytes());
        buf[HEADER_LEN..HEADER_LEN + env.len()].copy_from_slice(&env);
        FrameWriter {
            buf,
            pos: HEADER_LEN + env.len(),
        }
    }

    /// Space for the next `n` bytes, growing the buffer if the caller
    /// under-declared the payload size.
    fn next(&mut self, n: usize) -> &mut [u8] {
        let start = self.pos;
        self.pos += n;
        if self.buf.len() < self.pos {
            self.buf.resize(self.pos, 0);
        }
        &mut self.buf[start..self.pos]
    }

    /// Appends one LE `f32` block.
    pub(crate) fn f32s(&mut self, data: &[f32]) {
        write_f32s(self.next(data.len() * 4), data);
    }

    /// Appends one raw byte block.
    pub(crate) fn bytes(&mut self, data: &[u8]) {
        self.next(data.len()).copy_from_slice(data);
    }

    pub(crate) fn finish(mut self) -> Vec<u8> {
        self.buf.truncate(self.pos);
        self.buf
    }
}

/// Reads one framed message, bounds-checked at every step.
pub(crate) struct FrameReader<'a> {
    rest: &'a [u8],
}

impl<'a> FrameReader<'a> {
    /// Checks size cap, magic and version; returns the decoded envelope and
    /// a reader positioned on the raw blocks.
    pub(crate) fn open<E: DeserializeOwned>(
        buf: &'a [u8],
        magic: [u8; 4],
        kind: &'static str,
        limits: &Limits,
    ) -> Result<(E, Self), ProtoError> {
        Limits::check("message bytes", buf.len() as u64, limits.max_bytes)?;
        let seen = &buf[..buf.len().min(4)];
        if seen != &magic[..seen.len()] {
            return Err(ProtoError::Magic {
                kind,
                expected: magic,
                got: seen.to_vec(),
            });
        }
        if buf.len() < HEADER_LEN {
            return Err(ProtoError::Truncated {
                field: "header",
                needed: HEADER_LEN as u64,
                got: buf.len() as u64,
            });
        }
        let version = u16::from_le_bytes([buf[4], buf[5]]);
        if version != PROTOCOL_VERSION {
            return Err(ProtoError::Version {
                got: version,
                expected: PROTOCOL_VERSION,
            });
        }
        let env_len = u32::from_le_bytes([buf[6], buf[7], buf[8], buf[9]]) as usize;
        let rest = &buf[HEADER_LEN..];
        let (env, rest) = rest
            .split_at_checked(env_len)
            .ok_or(ProtoError::Truncated {
                field: "envelope",
                needed: env_len as u64,
                got: rest.len() as u64,
            })?;
        let (envelope, extra) =
            postcard::take_from_bytes::<E>(env).map_err(|e| ProtoError::Envelope {
                field: kind,
                reason: e.to_string(),
            })?;
        if !extra.is_empty() {
            return Err(ProtoError::Envelope {
                field: kind,
                reason: format!("{} unread bytes after envelope", extra.len()),
            });
        }
        Ok((envelope, FrameReader { rest }))
    }

    /// Requires exactly `expected` bytes of raw blocks to remain.
    pub(crate) fn expect_payload(&self, expected: u64) -> Result<(), ProtoError> {
        let got = self.rest.len() as u64;
        if got < expected {
            Err(ProtoError::Truncated {
                field: "payload",
                needed: expected,
                got,
            })
        } else if got > expected {
            Err(ProtoError::Length { expected, got })
        } else {
            Ok(())
        }
    }

    fn take(&mut self, field: &'static str, n: u64) -> Result<&'a [u8], ProtoError> {
        let got = self.rest.len() as u64;
        let n_usize = usize::try_from(n).ok().filter(|n| *n <= self.rest.len());
        let n_usize = n_usize.ok_or(ProtoError::Truncated {
            field,
            needed: n,
            got,
        })?;
        let (head, tail) = self.rest.split_at(n_usize);
        self.rest = tail;
        Ok(head)
    }

    /// Reads `n` LE `f32`, rejecting NaN/inf.
    pub(crate) fn f32s(&mut self, field: &'static str, n: u64) -> Result<Vec<f32>, ProtoError> {
        let bytes = self.take(field, n.saturating_mul(4))?;
        read_f32s(field, bytes)
    }

    /// Reads `n` flag bytes, rejecting anything but 0/1.
    pub(crate) fn flags(&mut self, field: &'static str, n: u64) -> Result<Vec<u8>, ProtoError> {
        let bytes = self.take(field, n)?;
        check_flags(field, bytes)?;
        Ok(bytes.to_vec())
    }

    /// Reads `n` opaque bytes.
    pub(crate) fn bytes(&mut self, field: &'static str, n: u64) -> Result<Vec<u8>, ProtoError> {
        Ok(self.take(field, n)?.to_vec())
    }
}
