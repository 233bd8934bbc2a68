"""How far a traced goal episode has rotated about the pitch axis, step by step.

The HurdleJump policies of `hurdle-jump-go2-s4-drca` (the teacher at alpha 0 and its students)
clear the hurdle by a front somersault: every goal episode goes through the inverted attitude
in both engines. Whether one lands depends on how much of the 360 degrees it has turned by the
touchdown. This script reads traces (`warl eval --trace` or `scripts/sim2sim.sh --trace`, one
episode each, with the eval's JSON line beside it as `<trace>.json` or given by --results) and
prints, per trace, the pitch rotation unwrapped from o_prop's projected gravity
(atan2(g_x, -g_z): 0 upright, +-180 inverted; the roll the wind-up adds makes it approximate),
whether the base was ever inverted (g_z > 0.5), and whether the episode succeeded; then the
medians over successes and failures. Traces that record contacts (`feet_in_contact`,
`link_contacts`, both engines since session 45) also give the steps of the flight at which a
non-foot link struck the terrain (over a hurdle: a thigh on its top) and what the robot lands
on (links or feet; `contacts` below).

    target/sim2sim-venv/bin/python scripts/python/somersault_readout.py \
        --steps 20 30 40 50 trace-1.jsonl trace-2.jsonl ...

A trace `T.jsonl` is paired with the JSON line its run printed in `T.json` (`--json` output of
`warl eval --episodes 1` or `scripts/sim2sim.sh --episodes 1`); stay episodes are skipped.
"""
import argparse
import json
import math
import statistics
import sys

# o_prop's projected-gravity segment (warl_sim::task::obs_layout: body rates 0-2, gravity 3-5).
GRAVITY = slice(3, 6)


def pitch_rotation(rows):
    """Unwrapped pitch angle (deg) at every step, from the projected gravity."""
    out, prev, acc = [], None, 0.0
    for r in rows:
        gx, _, gz = r["o_prop"][GRAVITY]
        a = math.degrees(math.atan2(gx, -gz))
        if prev is not None:
            d = (a - prev + 180.0) % 360.0 - 180.0
            acc += d
        prev = a
        out.append(acc)
    return out


# The jump's flight: the first run of at least this many policy steps with no foot down (0.16 s
# at 50 Hz), longer than a gallop's flights in the run-up.
MIN_FLIGHT_STEPS = 8
# The landing: from the first step after the apex at which the base is below this height, this
# many steps (HurdleJump on the Go2: the base stands at 0.30 m and clears the hurdle at ~0.78).
LANDING_Z_M = 0.35
LANDING_STEPS = 15


def contacts(rows):
    """From traces with contact fields (`feet_in_contact`, `link_contacts`; both engines since
    session 45), None otherwise:
    - `strike_steps`: policy steps of the jump's flight (the first run of MIN_FLIGHT_STEPS or
      more with no foot down) at which a non-foot link touches the terrain while the base is
      still above LANDING_Z_M: over a hurdle, a thigh or knee on its top;
    - `landing_links_only` / `landing_feet_only`: of the LANDING_STEPS steps from the landing,
      those with links down and no foot, and those with feet down and no link."""
    if not rows or "link_contacts" not in rows[0]:
        return None
    strike, start = [], None
    for i, r in enumerate(rows + [{"feet_in_contact": 1}]):
        if r["feet_in_contact"] == 0:
            start = i if start is None else start
        elif start is not None:
            if i - start >= MIN_FLIGHT_STEPS:
                strike = [rows[k]["step"] for k in range(start, i)
                          if rows[k]["link_contacts"] > 0 and rows[k]["base_pos_m"][2] >= LANDING_Z_M]
                break
            start = None
    z = [r["base_pos_m"][2] for r in rows]
    apex = max(range(len(z)), key=z.__getitem__)
    land = next((i for i in range(apex, len(z)) if z[i] < LANDING_Z_M), None)
    window = rows[land:land + LANDING_STEPS] if land is not None else []
    return {
        "strike_steps": strike,
        "landing_links_only": sum(r["link_contacts"] > 0 and r["feet_in_contact"] == 0 for r in window),
        "landing_feet_only": sum(r["feet_in_contact"] > 0 and r["link_contacts"] == 0 for r in window),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, nargs="+", default=[20, 30, 40, 50])
    p.add_argument("--json", action="store_true", help="one JSON line instead of the table")
    p.add_argument("traces", nargs="+")
    a = p.parse_args()
    groups = {"success": [], "failure": []}
    for path in a.traces:
        result_path = path[: -len(".jsonl")] + ".json" if path.endswith(".jsonl") else path + ".json"
        try:
            with open(result_path) as f:
                result = json.loads(f.readline())
            with open(path) as f:
                rows = [json.loads(line) for line in f if line.strip()]
        except (OSError, ValueError) as e:
            sys.exit(f"{path}: {e}")
        if result.get("goal_episodes") != 1:
            continue
        if not rows or any(s >= len(rows) for s in a.steps):
            sys.exit(f"{path}: {len(rows)} steps, --steps asks for {max(a.steps)}")
        theta = pitch_rotation(rows)
        inverted = max(r["o_prop"][GRAVITY][2] for r in rows) > 0.5
        ok = result["success_rate"] == 1.0
        rec = {"trace": path, "success": ok, "inverted": inverted,
               "theta_deg": [round(theta[s], 1) for s in a.steps], "theta_end_deg": round(theta[-1], 1),
               "contacts": contacts(rows)}
        groups["success" if ok else "failure"].append(rec)
        if not a.json:
            c = rec["contacts"]
            print(f"{path}: {'success' if ok else 'failure'} inverted={inverted} "
                  f"theta@{a.steps}={rec['theta_deg']} end={rec['theta_end_deg']}"
                  + ("" if c is None else f" strike@{c['strike_steps']} landing: "
                     f"{c['landing_links_only']} steps on links only, "
                     f"{c['landing_feet_only']} on feet only"))
    summary = {"steps": a.steps}
    for k, recs in groups.items():
        summary[k] = {
            "episodes": len(recs),
            "inverted": sum(r["inverted"] for r in recs),
            "median_theta_deg": [statistics.median(r["theta_deg"][i] for r in recs)
                                 for i in range(len(a.steps))] if recs else None,
            "median_theta_end_deg": statistics.median(r["theta_end_deg"] for r in recs) if recs else None,
        }
        cs = [r["contacts"] for r in recs]
        if cs and all(c is not None for c in cs):
            # Episodes with a link strike in flight; the landings' medians.
            summary[k]["strike"] = sum(bool(c["strike_steps"]) for c in cs)
            summary[k]["median_landing_links_only"] = statistics.median(
                c["landing_links_only"] for c in cs)
            summary[k]["median_landing_feet_only"] = statistics.median(
                c["landing_feet_only"] for c in cs)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
