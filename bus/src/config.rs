//! Opening Zenoh sessions (peer, client or in-process router).
//!
//! Every role opens its session through [`open`], so start-order tolerance
//! and scouting policy are decided once: clients wait for their router
//! forever instead of exiting, and multicast scouting is off by default
//! because it does not cross Docker bridges and makes tests flaky.

use std::path::PathBuf;
use std::time::Duration;

use zenoh::{Config, Session};

use crate::error::{BusError, Result};

/// Zenoh node role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// Talks directly to other peers (and routers).
    #[default]
    Peer,
    /// Talks only through a router.
    Client,
    /// Routes for clients and peers.
    Router,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

impl std::str::FromStr for Mode {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s {
            "peer" => Ok(Mode::Peer),
            "client" => Ok(Mode::Client),
            "router" => Ok(Mode::Router),
            other => Err(format!("unknown zenoh mode {other:?} (peer|client|router)")),
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How to join the Zenoh network.
///
/// Fields override the optional config file; endpoint lists only when
/// non-empty, so a file can carry endpoints that the CLI does not repeat.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct BusConfig {
    pub mode: Mode,
    /// Endpoints to connect to, e.g. `tcp/router:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Base Zenoh JSON5 config file.
    pub config_file: Option<PathBuf>,
    /// Multicast scouting (off by default: explicit endpoints only).
    pub multicast_scouting: bool,
}

/// The `mode` a Zenoh JSON5 config file sets, if any: a role given only `--zenoh-config`
/// keeps it (a client file of a secured cluster must not be opened as a peer).
pub fn file_mode(path: &std::path::Path) -> Result<Option<Mode>> {
    let config = Config::from_file(path).map_err(|e| BusError::Config {
        key: format!("<file {}>", path.display()),
        reason: e.to_string(),
    })?;
    let Ok(json) = config.get_json("mode") else {
        return Ok(None);
    };
    match serde_json::from_str::<Option<String>>(&json) {
        Ok(Some(m)) => m.parse().map(Some).map_err(|reason| BusError::Config {
            key: format!("<file {}> mode", path.display()),
            reason,
        }),
        _ => Ok(None),
    }
}

impl BusConfig {
    /// A client of the router(s) at `connect`.
    pub fn client(connect: impl IntoIterator<Item = impl Into<String>>) -> Self {
        BusConfig {
            mode: Mode::Client,
            connect: connect.into_iter().map(Into::into).collect(),
            ..BusConfig::default()
        }
    }

    /// A router listening on `listen`.
    pub fn router(listen: impl IntoIterator<Item = impl Into<String>>) -> Self {
        BusConfig {
            mode: Mode::Router,
            listen: listen.into_iter().map(Into::into).collect(),
            ..BusConfig::default()
        }
    }

    /// Builds the Zenoh [`Config`] this bus config describes.
    pub fn to_zenoh_config(&self) -> Result<Config> {
        let mut config = match &self.config_file {
            Some(path) => Config::from_file(path).map_err(|e| BusError::Config {
                key: format!("<file {}>", path.display()),
                reason: e.to_string(),
            })?,
            None => Config::default(),
        };
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| BusError::Config {
                    key: key.to_string(),
                    reason: format!("{value}: {e}"),
                })
        };
        set("mode", json_string(self.mode.as_str()))?;
        if !self.connect.is_empty() {
            set("connect/endpoints", json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set("listen/endpoints", json_list(&self.listen))?;
        }
        set(
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        if self.mode == Mode::Router {
            // Read-only admin space: lets `locators` (and operators'
            // `@/**` queries) see what the router actually bound.
            set("adminspace/enabled", "true".into())?;
        }
        if self.config_file.is_none() {
            // Zenoh closes a transport when a Block message (rollouts, weights) waits 5 s for
            // a free batch. On a loaded 2-core machine a resumed `warl train` hit that and
            // lost the weights of a version, so the roles waited forever; wait 60 s instead.
            // A config file keeps its own value.
            set(
                "transport/link/tx/queue/congestion_control/block/wait_before_close",
                BLOCK_WAIT_BEFORE_CLOSE_US.to_string(),
            )?;
        }
        if self.mode == Mode::Client {
            // Zenoh's client defaults (timeout 0, exit on failure) make a
            // client started before its router fail; wait for it instead.
            set("connect/timeout_ms", "-1".into())?;
            set("connect/exit_on_failure", "false".into())?;
        }
        Ok(config)
    }
}

/// How long a blocking publication may wait for the link before Zenoh gives it up (us).
pub const BLOCK_WAIT_BEFORE_CLOSE_US: u64 = 60_000_000;

fn json_string(s: &str) -> String {
    serde_json::Value::from(s).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

/// Opens a session as described by `cfg`.
///
/// In client mode this resolves only once a router is reachable (it keeps
/// retrying), so start the roles in any order.
pub async fn open(cfg: &BusConfig) -> Result<Session> {
    let config = cfg.to_zenoh_config()?;
    tracing::info!(mode = %cfg.mode, connect = ?cfg.connect, listen = ?cfg.listen, "opening zenoh session");
    zenoh::open(config)
        .await
        .map_err(|e| BusError::zenoh("open", cfg.mode.as_str(), e))
}

/// Runs a Zenoh router inside this process, listening on `listen`
/// (e.g. `tcp/0.0.0.0:7447`, or `tcp/127.0.0.1:0` for an ephemeral port;
/// see [`locators`] for the port actually bound). The router lives as long
/// as the returned session.
pub async fn router(listen: &[String]) -> Result<Session> {
    if listen.is_empty() {
        return Err(BusError::Config {
            key: "listen/endpoints".into(),
            reason: "a router needs at least one listen endpoint".into(),
        });
    }
    open(&BusConfig::router(listen.iter().cloned())).await
}

/// Locators a router actually listens on (e.g. `tcp/127.0.0.1:40123`),
/// which differ from the configured endpoints when port 0 was requested.
///
/// `SessionInfo::locators` needs zenoh's `unstable` feature, so this asks
/// the session's own admin space instead (enabled for [`Mode::Router`]);
/// on a session without admin space it returns an empty list.
pub async fn locators(session: &Session) -> Vec<String> {
    let key = format!("@/{}/*", session.zid());
    let replies = match session.get(&key).timeout(Duration::from_secs(2)).await {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!(key, error = %e, "admin space query failed");
            return Vec::new();
        }
    };
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.into_result() else {
            continue;
        };
        let info: serde_json::Value =
            serde_json::from_slice(&sample.payload().to_bytes()).unwrap_or_default();
        if let Some(list) = info.get("locators").and_then(|l| l.as_array()) {
            out.extend(list.iter().filter_map(|l| l.as_str().map(str::to_string)));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn client_config_tolerates_start_order() {
        let c = BusConfig::client(["tcp/127.0.0.1:7447"])
            .to_zenoh_config()
            .unwrap();
        let get = |k: &str| c.get_json(k).unwrap();
        assert_eq!(get("mode"), "\"client\"");
        assert!(get("connect/endpoints").contains("tcp/127.0.0.1:7447"));
        assert_eq!(get("connect/exit_on_failure"), "false");
        assert_eq!(get("connect/timeout_ms"), "-1");
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert_eq!(
            get("transport/link/tx/queue/congestion_control/block/wait_before_close"),
            BLOCK_WAIT_BEFORE_CLOSE_US.to_string()
        );
    }

    #[test]
    fn bad_endpoint_names_the_key() {
        let cfg = BusConfig::client(["not an endpoint"]);
        match cfg.to_zenoh_config() {
            Err(BusError::Config { key, .. }) => assert_eq!(key, "connect/endpoints"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn missing_file_is_a_config_error() {
        let cfg = BusConfig {
            config_file: Some("/nonexistent/zenoh.json5".into()),
            ..BusConfig::default()
        };
        assert!(matches!(
            cfg.to_zenoh_config(),
            Err(BusError::Config { .. })
        ));
    }

    #[test]
    fn parses_modes() {
        assert_eq!("client".parse::<Mode>(), Ok(Mode::Client));
        assert!("bogus".parse::<Mode>().is_err());
        assert_eq!(Mode::Router.to_string(), "router");
    }
}
