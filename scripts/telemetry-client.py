#!/usr/bin/env python3
"""Read a warl run's telemetry from any machine that can reach its Zenoh router.

    pip install eclipse-zenoh==1.10.2
    scripts/telemetry-client.py --connect tcp/HOST:7447 --run RUN            # until both topics seen
    scripts/telemetry-client.py --connect tcp/HOST:7447 --run RUN --follow   # forever
    scripts/telemetry-client.py ... --json                                   # one JSON object a line

Topics (JSON, UTF-8, Zenoh encoding application/json):
  warl/<run>/curriculum/state        CurriculumState, latched: a `get` returns the current value
  warl/<run>/curriculum/wrench/json  SavedWrenchJson: W_saved with alpha and the replay scale,
                                     latched, republished with the state
  warl/<run>/learner/stats           LearnerStats, one per learner iteration

Every message is decoded and checked against the schema of proto/src/curriculum.rs,
proto/src/wrench.rs and proto/src/stats.rs (field names, JSON types, ranges,
protocol_version). The exit status is
0 once each topic has delivered at least --min valid messages, 1 on a schema violation,
2 on timeout. A Zenoh JSON5 file (--zenoh-config) carries TLS or user/password settings.
"""

import argparse
import json
import math
import queue
import sys
import time

import zenoh

PROTOCOL_VERSION = 3
PHASES = {"joint_wrench", "adaptation", "done"}


def _int(v):
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _in(lo, hi):
    return lambda v: _num(v) and lo <= v <= hi


def _str(v):
    return isinstance(v, str)


def _id(v):
    return isinstance(v, str) and v != "" and all(c.isascii() and (c.isalnum() or c in "_-") for c in v)


# field -> (check, description); mirrors proto/src/curriculum.rs (CurriculumState).
CURRICULUM_STATE = {
    "protocol_version": (lambda v: v == PROTOCOL_VERSION, f"== {PROTOCOL_VERSION}"),
    "run": (_id, "run id [A-Za-z0-9_-]+"),
    "cycle": (_int, "u32"),
    "phase": (lambda v: v in PHASES, "one of " + "|".join(sorted(PHASES))),
    "alpha": (_in(0.0, 1.0), "f32 in [0,1]"),
    "zeta": (_in(0.0, 1.0), "f32 in [0,1]"),
    "delta_zeta": (_in(-1.0, 1.0), "f32 in [-1,1]"),
    "iteration": (_int, "u64"),
    "phase_iterations": (_int, "u64"),
    "episodes_in_phase": (_int, "u64"),
    "saved_wrench_version": (_int, "u64"),
    "saved_wrench_len": (_int, "u32"),
    "cap_fired": (lambda v: isinstance(v, bool), "bool"),
    "mode": (lambda v: _str(v) and len(v) <= 256, "string"),
    "replay_scale": (_in(0.0, 1.0), "f32 in [0,1]"),
}

def _wrench_steps(v):
    return isinstance(v, list) and len(v) <= 10_000 and all(
        isinstance(w, list) and len(w) == 6 and all(_num(x) for x in w) for w in v)


# mirrors proto/src/wrench.rs (SavedWrenchJson).
CURRICULUM_WRENCH = {
    "protocol_version": (lambda v: v == PROTOCOL_VERSION, f"== {PROTOCOL_VERSION}"),
    "run": (_id, "run id"),
    "version": (_int, "u64"),
    "alpha": (_in(0.0, 1.0), "f32 in [0,1]"),
    "replay_scale": (_in(0.0, 1.0), "f32 in [0,1]"),
    "steps": (_wrench_steps, "list of [fx, fy, fz, tx, ty, tz] (finite, at most 10000)"),
}

# mirrors proto/src/stats.rs (LearnerStats).
LEARNER_STATS = {
    "protocol_version": (lambda v: v == PROTOCOL_VERSION, f"== {PROTOCOL_VERSION}"),
    "run": (_id, "run id"),
    "iteration": (_int, "u64"),
    "policy_version": (_int, "u64"),
    "mean_reward": (_num, "finite f32"),
    "episodes": (_int, "u64"),
    "success_rate": (lambda v: v is None or _in(0.0, 1.0)(v), "f32 in [0,1], or null when no episode ended"),
    "alpha": (_in(0.0, 1.0), "f32 in [0,1]"),
    "phase": (lambda v: v in PHASES, "one of " + "|".join(sorted(PHASES))),
    "policy_loss": (_num, "finite f32"),
    "value_loss": (_num, "finite f32"),
    "entropy": (_num, "finite f32"),
    "kl": (_num, "finite f32"),
    "learning_rate": (_num, "finite f32"),
    "collect_steps_per_s": (_num, "finite f64"),
    "learn_time_s": (_num, "finite f64"),
    "collect_time_s": (_num, "finite f64"),
    "policy_lag_max": (_int, "u64"),
    "dropped_batches": (_int, "u64"),
    "rejected_messages": (_int, "u64"),
    "live_actors": (lambda v: isinstance(v, list) and all(_id(a) for a in v), "list of actor ids"),
    "quarantined_actors": (lambda v: isinstance(v, list) and all(_id(a) for a in v), "list of actor ids"),
    "reward_terms": (
        lambda v: isinstance(v, dict) and all(_str(k) and _num(x) for k, x in v.items()),
        "object name -> finite f32",
    ),
}

SCHEMAS = {
    "curriculum/state": CURRICULUM_STATE,
    "curriculum/wrench/json": CURRICULUM_WRENCH,
    "learner/stats": LEARNER_STATS,
}
LATCHED = ("curriculum/state", "curriculum/wrench/json")


def check(topic, run, payload):
    """Decodes and validates one message; returns (dict, [errors])."""
    try:
        msg = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        return None, [f"not JSON: {e}"]
    if not isinstance(msg, dict):
        return None, ["not a JSON object"]
    errors = []
    for field, (ok, what) in SCHEMAS[topic].items():
        if field not in msg:
            errors.append(f"missing field {field!r} ({what})")
        elif not ok(msg[field]):
            errors.append(f"field {field!r}={msg[field]!r}: expected {what}")
    extra = set(msg) - set(SCHEMAS[topic])
    if topic == "curriculum/wrench/json" and extra:
        errors.append(f"unknown fields {sorted(extra)}")
    if msg.get("run") not in (None, run):
        errors.append(f"run {msg.get('run')!r} != {run!r}")
    return msg, errors


def summary(topic, m):
    if topic == "curriculum/state":
        return (f"iteration={m['iteration']} cycle={m['cycle']} phase={m['phase']} "
                f"alpha={m['alpha']:.3f} zeta={m['zeta']:.3f} mode={m['mode']}")
    if topic == "curriculum/wrench/json":
        norm = lambda v: math.sqrt(sum(x * x for x in v))
        force = max((norm(w[:3]) for w in m["steps"]), default=0.0)
        torque = max((norm(w[3:]) for w in m["steps"]), default=0.0)
        return (f"version={m['version']} len={len(m['steps'])} peak_force={force:.1f}N "
                f"peak_torque={torque:.1f}Nm alpha={m['alpha']:.3f} replay_scale={m['replay_scale']:.3f}")
    return (f"iteration={m['iteration']} reward={m['mean_reward']:.3f} "
            f"success={'-' if m['success_rate'] is None else format(m['success_rate'], '.2f')} alpha={m['alpha']:.3f} phase={m['phase']} "
            f"steps/s={m['collect_steps_per_s']:.0f} actors={','.join(m['live_actors'])}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", action="append", default=[], help="router endpoint, e.g. tcp/HOST:7447")
    ap.add_argument("--run", default="default")
    ap.add_argument("--zenoh-config", help="Zenoh JSON5 config file (TLS, usrpwd...)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds to wait (default 60)")
    ap.add_argument("--min", type=int, default=1, help="valid messages needed per topic (default 1)")
    ap.add_argument("--follow", action="store_true", help="keep printing until interrupted")
    ap.add_argument("--json", action="store_true", help="print {topic, data} JSON lines")
    ap.add_argument("--topics", default=",".join(SCHEMAS),
                    help="comma-separated topics that must each deliver --min messages "
                         "(default: all three)")
    a = ap.parse_args()
    wanted = [t for t in a.topics.split(",") if t]
    if not wanted or any(t not in SCHEMAS for t in wanted):
        ap.error(f"--topics: choose from {', '.join(SCHEMAS)}")

    conf = zenoh.Config.from_file(a.zenoh_config) if a.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", '"client"')
    if a.connect:
        conf.insert_json5("connect/endpoints", json.dumps(a.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    # Keep retrying a router that is not up yet (until --timeout) instead of failing at once.
    conf.insert_json5("connect/timeout_ms", str(int(a.timeout * 1000)))

    deadline = time.monotonic() + a.timeout
    inbox = queue.Queue()
    keys = {t: f"warl/{a.run}/{t}" for t in SCHEMAS}
    with zenoh.open(conf) as session:
        # Subscribe first, then ask for the latched state, so no update falls in between.
        subs = [
            session.declare_subscriber(keys[t], lambda s, t=t: inbox.put((t, "sub", s.payload.to_bytes())))
            for t in SCHEMAS
        ]
        for t in LATCHED:
            for reply in session.get(keys[t], timeout=5.0):
                if reply.ok is not None:
                    inbox.put((t, "get", reply.ok.payload.to_bytes()))
        seen = {t: 0 for t in wanted}
        status = 2
        while True:
            left = deadline - time.monotonic()
            if not a.follow and left <= 0:
                missing = [t for t, n in seen.items() if n < a.min]
                print(f"telemetry-client: timeout after {a.timeout:.0f} s; too few messages on {missing} "
                      f"(seen {seen})", file=sys.stderr)
                break
            try:
                topic, via, payload = inbox.get(timeout=1.0 if a.follow else min(left, 1.0))
            except queue.Empty:
                continue
            msg, errors = check(topic, a.run, payload)
            if errors:
                print(f"telemetry-client: invalid {keys[topic]} ({via}): {'; '.join(errors)}", file=sys.stderr)
                status = 1
                break
            if topic in seen:
                seen[topic] += 1
            if a.json:
                print(json.dumps({"topic": topic, "via": via, "data": msg}), flush=True)
            else:
                print(f"{topic:22} [{via}] {summary(topic, msg)}", flush=True)
            if not a.follow and all(n >= a.min for n in seen.values()):
                print(f"telemetry-client: OK, valid messages seen: {seen}", file=sys.stderr)
                status = 0
                break
        del subs
    return status


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
