//! Quarantine of actors whose rollouts make the PPO update fail: one broken or malicious host
//! must not stop a cluster. When an update fails, each contributing batch is tried alone (on a
//! throwaway copy, undone); the actors whose batch fails alone, while others' do not, have
//! their batches dropped for a back-off that doubles each time
//! ([`QUARANTINE_ITERATIONS`] x 2^(k-1) for the k-th time). An update failure that no single
//! actor explains (every batch fails alone, or only their union does) is the model's, and
//! counts toward stopping the run as before.

use std::collections::BTreeMap;

/// Iterations a first quarantine lasts.
pub const QUARANTINE_ITERATIONS: u64 = 50;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Entry {
    /// Batches are dropped while the learner's iteration is below this.
    until: u64,
    /// How many times this actor was quarantined.
    times: u32,
}

/// Actors in quarantine, by id.
#[derive(Debug, Clone, Default)]
pub struct Quarantine {
    entries: BTreeMap<String, Entry>,
}

impl Quarantine {
    pub fn new() -> Self {
        Self::default()
    }

    /// Quarantines `actor` from `iteration` on; returns the iteration it ends at.
    pub fn add(&mut self, actor: &str, iteration: u64) -> u64 {
        let times = self.entries.get(actor).map_or(0, |e| e.times) + 1;
        let backoff = QUARANTINE_ITERATIONS.saturating_mul(1u64 << (times - 1).min(20));
        let until = iteration.saturating_add(backoff);
        self.entries
            .insert(actor.to_string(), Entry { until, times });
        until
    }

    /// Whether `actor`'s batches are dropped at `iteration`.
    pub fn holds(&self, actor: &str, iteration: u64) -> bool {
        self.entries.get(actor).is_some_and(|e| iteration < e.until)
    }

    /// The actors quarantined at `iteration`, sorted.
    pub fn active(&self, iteration: u64) -> Vec<String> {
        self.entries
            .iter()
            .filter(|(_, e)| iteration < e.until)
            .map(|(a, _)| a.clone())
            .collect()
    }
}

/// Of the batches' actors, those whose batch fails alone (`fails(i)` for batch i) when not
/// every batch does: the culprits of a failed update. Empty when nobody or everybody fails
/// alone (the model's failure, not an actor's).
pub fn culprits(actors: &[String], mut fails: impl FnMut(usize) -> bool) -> Vec<String> {
    let failing: Vec<String> = (0..actors.len())
        .filter(|&i| fails(i))
        .map(|i| actors[i].clone())
        .collect();
    if failing.len() == actors.len() {
        Vec::new()
    } else {
        failing
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_backoff_doubles_and_ends() {
        let mut q = Quarantine::new();
        assert_eq!(q.add("a", 10), 10 + QUARANTINE_ITERATIONS);
        assert!(q.holds("a", 10) && q.holds("a", 10 + QUARANTINE_ITERATIONS - 1));
        assert!(!q.holds("a", 10 + QUARANTINE_ITERATIONS));
        assert!(!q.holds("b", 10));
        assert_eq!(q.active(11), vec!["a".to_string()]);
        let again = 10 + QUARANTINE_ITERATIONS;
        assert_eq!(q.add("a", again), again + 2 * QUARANTINE_ITERATIONS);
        assert!(q.active(again + 2 * QUARANTINE_ITERATIONS).is_empty());
    }

    #[test]
    fn only_an_actor_that_fails_alone_while_others_do_not_is_a_culprit() {
        let ids: Vec<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
        assert_eq!(culprits(&ids, |i| i == 1), vec!["b".to_string()]);
        assert!(culprits(&ids, |_| true).is_empty(), "everyone: the model");
        assert!(
            culprits(&ids, |_| false).is_empty(),
            "nobody alone: the union"
        );
    }
}
