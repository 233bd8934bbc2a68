//! "Latest value" keys for late joiners, on the stable Zenoh API.
//!
//! Curriculum state, the saved wrench and the latest policy must reach a
//! process that starts after they were published. zenoh-ext's advanced
//! publisher/subscriber would do this but needs the `unstable` feature, so
//! instead the publisher also answers queries on its key with the latest
//! value ([`Latched`]) and the subscriber asks once after subscribing
//! ([`subscribe_with_latest`]).

use std::sync::{Arc, RwLock};
use std::time::Duration;

use zenoh::bytes::ZBytes;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::sample::Sample;
use zenoh::Session;

use crate::error::{BusError, Result};
use crate::publish::{declare_publisher, publish, Qos};

/// How long a late joiner waits for the current value by default.
pub const DEFAULT_FETCH_TIMEOUT: Duration = Duration::from_secs(2);

/// A publisher that remembers its last value and serves it to late joiners.
///
/// Dropping it undeclares both the publisher and the queryable.
pub struct Latched {
    key: String,
    publisher: Publisher<'static>,
    latest: Arc<RwLock<Option<ZBytes>>>,
    server: tokio::task::JoinHandle<()>,
}

impl Latched {
    /// Declares the publisher and the queryable on `key`.
    pub async fn declare(session: &Session, key: impl Into<String>, qos: Qos) -> Result<Self> {
        let key = key.into();
        let publisher = declare_publisher(session, key.clone(), qos).await?;
        let queryable = session
            .declare_queryable(key.clone())
            .await
            .map_err(|e| BusError::zenoh("declare_queryable", key.clone(), e))?;
        let latest: Arc<RwLock<Option<ZBytes>>> = Arc::default();
        // Replies are sent from a task rather than a Zenoh callback, which
        // must not call back into Zenoh.
        let server = tokio::spawn({
            let latest = latest.clone();
            let key = key.clone();
            async move {
                while let Ok(query) = queryable.recv_async().await {
                    let value = latest.read().map(|v| v.clone()).unwrap_or_default();
                    if let Some(value) = value {
                        if let Err(e) = query.reply(key.clone(), value).await {
                            tracing::warn!(key, error = %e, "latched reply failed");
                        }
                    }
                }
            }
        });
        Ok(Latched {
            key,
            publisher,
            latest,
            server,
        })
    }

    /// Stores `payload` as the latest value, then publishes it.
    pub async fn publish(&self, payload: impl Into<ZBytes>) -> Result<()> {
        let payload = payload.into();
        if let Ok(mut latest) = self.latest.write() {
            *latest = Some(payload.clone());
        }
        publish(&self.publisher, payload).await
    }

    /// The value late joiners currently receive.
    pub fn latest(&self) -> Option<Vec<u8>> {
        let latest = self.latest.read().ok()?;
        latest.as_ref().map(|v| v.to_bytes().into_owned())
    }

    pub fn key(&self) -> &str {
        &self.key
    }
}

impl Drop for Latched {
    fn drop(&mut self) {
        // The task owns the queryable; aborting it undeclares it.
        self.server.abort();
    }
}

/// Asks whoever latches `key` for its current value.
pub async fn fetch_latest(
    session: &Session,
    key: &str,
    timeout: Duration,
) -> Result<Option<Sample>> {
    let replies = session
        .get(key)
        .timeout(timeout)
        .await
        .map_err(|e| BusError::zenoh("get", key, e))?;
    let mut found = None;
    while let Ok(reply) = replies.recv_async().await {
        match reply.into_result() {
            Ok(sample) => found = Some(sample),
            Err(e) => tracing::debug!(key, error = ?e, "latched query error reply"),
        }
    }
    Ok(found)
}

/// A subscriber whose first sample may be the value latched before it joined.
pub struct LatestSubscriber {
    key: String,
    sub: Subscriber<RingChannelHandler<Sample>>,
    initial: Option<Sample>,
}

/// Subscribes to `key`, then fetches its latched value (waiting at most
/// `timeout`), so a late joiner starts from the current value.
///
/// The ring buffer keeps only the newest `capacity` samples: consumers of
/// latched keys want the latest state, not every intermediate one. If a
/// live sample arrived while fetching, the fetched one is discarded as
/// older. Messages carry versions; consumers should still ignore a value
/// older than one they already hold.
pub async fn subscribe_with_latest(
    session: &Session,
    key: impl Into<String>,
    capacity: usize,
    timeout: Duration,
) -> Result<LatestSubscriber> {
    let key = key.into();
    let sub = session
        .declare_subscriber(key.clone())
        .with(RingChannel::new(capacity.max(1)))
        .await
        .map_err(|e| BusError::zenoh("declare_subscriber", key.clone(), e))?;
    let initial = fetch_latest(session, &key, timeout).await?;
    Ok(LatestSubscriber { key, sub, initial })
}

impl LatestSubscriber {
    /// Next sample; `None` once the subscriber or session is closed.
    pub async fn recv(&mut self) -> Option<Sample> {
        if let Some(sample) = self.try_recv() {
            return Some(sample);
        }
        self.sub.recv_async().await.ok()
    }

    /// Next sample if one is available now.
    pub fn try_recv(&mut self) -> Option<Sample> {
        let live = self.sub.try_recv().ok().flatten();
        let initial = self.initial.take();
        live.or(initial)
    }

    /// Asks the latching publisher for its current value again; the next [`Self::recv`] gets
    /// it unless a live sample is queued. For a consumer that has waited too long: a
    /// publication sent while its publisher's link was down (a client reconnecting to its
    /// router) reaches no one, and the latched copy is the only one left. True if a value
    /// came back.
    pub async fn refetch(&mut self, session: &Session, timeout: Duration) -> Result<bool> {
        let found = fetch_latest(session, &self.key, timeout).await?;
        let got = found.is_some();
        if found.is_some() {
            self.initial = found;
        }
        Ok(got)
    }

    /// Latest payload available now, draining older queued ones.
    pub fn latest_now(&mut self) -> Option<Vec<u8>> {
        let mut last = None;
        while let Some(s) = self.try_recv() {
            last = Some(s);
        }
        last.map(|s| s.payload().to_bytes().into_owned())
    }
}
