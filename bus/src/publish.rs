//! Publishing with the right QoS for each kind of traffic.
//!
//! Two classes exist. *Bulk* (rollouts, weights) must never be dropped: a
//! multi-MB message is fragmented and Zenoh's default `Drop` congestion
//! control loses it under load, so bulk uses `Block` and lets the
//! transport apply backpressure. *Telemetry* (curriculum state, stats) is
//! small and latency-sensitive: it goes on its own high-priority queue,
//! unbatched, so it is not stuck behind a 45 MB rollout.

use zenoh::bytes::{Encoding, ZBytes};
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Session;

use crate::error::{BusError, Result};

/// Traffic class of a key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    /// Large binary payloads: `CongestionControl::Block`, data priority.
    Bulk,
    /// Small JSON payloads: `Priority::InteractiveHigh`, express, `Block`.
    Telemetry,
}

impl Qos {
    fn congestion(self) -> CongestionControl {
        CongestionControl::Block
    }

    fn priority(self) -> Priority {
        match self {
            Qos::Bulk => Priority::Data,
            Qos::Telemetry => Priority::InteractiveHigh,
        }
    }

    fn express(self) -> bool {
        matches!(self, Qos::Telemetry)
    }

    fn encoding(self) -> Encoding {
        match self {
            Qos::Bulk => Encoding::APPLICATION_OCTET_STREAM,
            Qos::Telemetry => Encoding::APPLICATION_JSON,
        }
    }
}

/// Declares a publisher with the QoS of `qos` (cheaper than [`put`] for
/// keys written repeatedly, e.g. an actor's rollout key).
pub async fn declare_publisher(
    session: &Session,
    key: impl Into<String>,
    qos: Qos,
) -> Result<Publisher<'static>> {
    let key = key.into();
    session
        .declare_publisher(key.clone())
        .congestion_control(qos.congestion())
        .priority(qos.priority())
        .express(qos.express())
        .encoding(qos.encoding())
        .await
        .map_err(|e| BusError::zenoh("declare_publisher", key, e))
}

/// One-shot put with the QoS of `qos`.
pub async fn put(session: &Session, key: &str, payload: impl Into<ZBytes>, qos: Qos) -> Result<()> {
    session
        .put(key, payload)
        .congestion_control(qos.congestion())
        .priority(qos.priority())
        .express(qos.express())
        .encoding(qos.encoding())
        .await
        .map_err(|e| BusError::zenoh("put", key, e))
}

/// Publishes a large binary message (rollout, weights) without loss.
pub async fn publish_bulk(session: &Session, key: &str, bytes: impl Into<ZBytes>) -> Result<()> {
    put(session, key, bytes, Qos::Bulk).await
}

/// Publishes a small JSON message on the high-priority express queue.
pub async fn publish_telemetry(
    session: &Session,
    key: &str,
    json: impl Into<ZBytes>,
) -> Result<()> {
    put(session, key, json, Qos::Telemetry).await
}

/// Publishes through a declared publisher, naming its key on failure.
pub async fn publish(publisher: &Publisher<'_>, payload: impl Into<ZBytes>) -> Result<()> {
    publisher
        .put(payload)
        .await
        .map_err(|e| BusError::zenoh("put", publisher.key_expr().as_str(), e))
}
