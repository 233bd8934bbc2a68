//! `warl probe`: is this role's own process alive on the bus? It looks for the role's
//! liveliness token (`warl/<run>/alive/<role>/<id>`), which a role declares when it starts and
//! Zenoh withdraws when its session ends, so a container's health check says what it means
//! (`warl watch --count 1` only proved that the router and the curriculum were up).

use std::time::Duration;

use anyhow::Result;
use clap::Args;

use crate::train::BusArgs;

#[derive(Args)]
pub struct ProbeArgs {
    #[arg(long, default_value = "default")]
    pub run: String,
    /// learner, curriculum or actor.
    #[arg(long)]
    pub role: String,
    /// The id to find (learner and curriculum: 0). Default: any process of the role.
    #[arg(long, conflicts_with = "this_host")]
    pub id: Option<String>,
    /// Find an id of this host's actors (`<hostname>-<pid>`, the actor's default id): the
    /// health check of an actor container, whose id the compose file cannot know.
    #[arg(long)]
    pub this_host: bool,
    /// Give up after this long.
    #[arg(long, default_value_t = 10.0)]
    pub timeout_s: f64,
    #[command(flatten)]
    pub bus: BusArgs,
}

pub async fn probe(a: ProbeArgs) -> Result<()> {
    warl_proto::keys::validate_id("run", &a.run).map_err(|e| anyhow::anyhow!("--run: {e}"))?;
    anyhow::ensure!(
        [
            warl_bus::ROLE_LEARNER,
            warl_bus::ROLE_CURRICULUM,
            warl_bus::ROLE_ACTOR
        ]
        .contains(&a.role.as_str()),
        "--role `{}`: expected learner, curriculum or actor",
        a.role
    );
    anyhow::ensure!(
        a.timeout_s.is_finite() && a.timeout_s > 0.0,
        "--timeout-s: must be > 0"
    );
    let prefix = a
        .this_host
        .then(|| format!("{}-", crate::roles::host_name()));
    let s = warl_bus::open(&a.bus.config()?).await?;
    let live = warl_bus::LiveSet::declare(&s, &a.run).await?;
    let role = a.role.clone();
    let matches = |id: &str| match (&a.id, &prefix) {
        (Some(want), _) => id == want,
        (None, Some(p)) => id.starts_with(p.as_str()),
        (None, None) => true,
    };
    let found = live
        .wait_until(Duration::from_secs_f64(a.timeout_s), |m| {
            m.get(&role)
                .is_some_and(|ids| ids.iter().any(|i| matches(i)))
        })
        .await;
    let ids: Vec<String> = live
        .live(&role)
        .into_iter()
        .filter(|i| matches(i))
        .collect();
    println!(
        "{}",
        serde_json::json!({"run": a.run, "role": role, "alive": found, "ids": ids})
    );
    anyhow::ensure!(
        found,
        "no live {role}{} in run `{}` within {} s",
        a.id.as_ref()
            .map(|i| format!(" with id `{i}`"))
            .or(prefix.map(|p| format!(" with an id starting `{p}`")))
            .unwrap_or_default(),
        a.run,
        a.timeout_s
    );
    Ok(())
}
