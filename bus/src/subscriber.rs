//! Typed subscribers that decode, validate and count rejects.
//!
//! A learner must survive a buggy or hostile actor: a payload that fails
//! decoding is logged, counted (the count feeds `LearnerStats`), and
//! skipped; it never reaches training and never panics the process.

use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

use warl_proto::Limits;

use crate::decode::Decode;
use crate::error::{BusError, Result};

/// A decoded message and where it came from.
#[derive(Debug, Clone)]
pub struct Received<T> {
    /// Key the sample was published on (e.g. `warl/run/rollouts/actor-3`).
    pub key: String,
    /// Encoded size in bytes.
    pub bytes: usize,
    /// Seconds spent copying the payload out and decoding it.
    pub decode_s: f64,
    pub msg: T,
}

/// A subscriber that yields only messages that decode and validate.
///
/// Backed by a bounded FIFO: when the consumer falls behind, Zenoh's
/// delivery blocks, which with `Block` publishers turns into backpressure
/// on the senders rather than silent loss.
pub struct TypedSubscriber<T> {
    sub: Subscriber<FifoChannelHandler<Sample>>,
    limits: Limits,
    rejected: Arc<AtomicU64>,
    _msg: PhantomData<fn() -> T>,
}

impl<T: Decode> TypedSubscriber<T> {
    /// Subscribes to `key` (may contain wildcards) with a queue of `capacity` samples.
    pub async fn declare(
        session: &Session,
        key: impl Into<String>,
        capacity: usize,
        limits: Limits,
    ) -> Result<Self> {
        let key = key.into();
        let sub = session
            .declare_subscriber(key.clone())
            .with(FifoChannel::new(capacity.max(1)))
            .await
            .map_err(|e| BusError::zenoh("declare_subscriber", key, e))?;
        Ok(TypedSubscriber {
            sub,
            limits,
            rejected: Arc::new(AtomicU64::new(0)),
            _msg: PhantomData,
        })
    }

    /// Next valid message; `None` once the subscriber or session is closed.
    pub async fn recv(&self) -> Option<Received<T>> {
        loop {
            let sample = self.sub.recv_async().await.ok()?;
            if let Some(r) = self.accept(&sample) {
                return Some(r);
            }
        }
    }

    /// Next valid message if one is already queued.
    pub fn try_recv(&self) -> Option<Received<T>> {
        while let Ok(Some(sample)) = self.sub.try_recv() {
            if let Some(r) = self.accept(&sample) {
                return Some(r);
            }
        }
        None
    }

    /// Number of samples rejected so far.
    pub fn rejected(&self) -> u64 {
        self.rejected.load(Ordering::Relaxed)
    }

    /// Shared handle on the reject counter (e.g. for a stats task).
    pub fn rejected_counter(&self) -> Arc<AtomicU64> {
        self.rejected.clone()
    }

    /// Decodes one sample, counting and logging a failure.
    fn accept(&self, sample: &Sample) -> Option<Received<T>> {
        let key = sample.key_expr().as_str();
        let started = std::time::Instant::now();
        let payload = sample.payload().to_bytes();
        match T::decode(&payload, &self.limits) {
            Ok(msg) => Some(Received {
                key: key.to_string(),
                bytes: payload.len(),
                decode_s: started.elapsed().as_secs_f64(),
                msg,
            }),
            Err(error) => {
                let n = self.rejected.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::warn!(key, bytes = payload.len(), %error, rejected = n, "rejected {}", T::NAME);
                None
            }
        }
    }
}
