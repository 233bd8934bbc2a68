//! Zenoh plumbing shared by every warl role.
//!
//! - [`config`]: open a session ([`open`]), run an in-process [`router`],
//!   read bound [`locators`].
//! - [`publish`]: QoS per traffic class ([`Qos::Bulk`] never drops,
//!   [`Qos::Telemetry`] jumps the queue).
//! - [`subscriber`]: [`TypedSubscriber`] decodes, validates and counts rejects.
//! - [`latched`]: latest-value keys for late joiners ([`Latched`],
//!   [`subscribe_with_latest`]) on the stable API.
//! - [`live`]: liveliness tokens and the [`LiveSet`] of live processes.

pub mod config;
pub mod decode;
pub mod error;
pub mod latched;
pub mod live;
pub mod publish;
pub mod subscriber;

pub use config::{file_mode, locators, open, router, BusConfig, Mode};
pub use decode::Decode;
pub use error::{BusError, Result};
pub use latched::{
    fetch_latest, subscribe_with_latest, Latched, LatestSubscriber, DEFAULT_FETCH_TIMEOUT,
};
pub use live::{declare_alive, LiveSet, Members, ROLE_ACTOR, ROLE_CURRICULUM, ROLE_LEARNER};
pub use publish::{declare_publisher, publish, publish_bulk, publish_telemetry, put, Qos};
pub use subscriber::{Received, TypedSubscriber};

/// Re-exported so dependents use the same Zenoh version.
pub use zenoh;
