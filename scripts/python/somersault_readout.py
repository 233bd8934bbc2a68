"""How far a traced goal episode has rotated about the pitch axis, step by step.

The HurdleJump policies of `hurdle-jump-go2-s4-drca` (the teacher at alpha 0 and its students)
clear the hurdle by a front somersault: every goal episode goes through the inverted attitude
in both engines. Whether one lands depends on how much of the 360 degrees it has turned by the
touchdown. This script reads traces (`warl eval --trace` or `scripts/sim2sim.sh --trace`, one
episode each, with the eval's JSON line beside it as `<trace>.json` or given by --results) and
prints, per trace, the pitch rotation unwrapped from o_prop's projected gravity
(atan2(g_x, -g_z): 0 upright, +-180 inverted; the roll the wind-up adds makes it approximate),
whether the base was ever inverted (g_z > 0.5), and whether the episode succeeded; then the
medians over successes and failures.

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
               "theta_deg": [round(theta[s], 1) for s in a.steps], "theta_end_deg": round(theta[-1], 1)}
        groups["success" if ok else "failure"].append(rec)
        if not a.json:
            print(f"{path}: {'success' if ok else 'failure'} inverted={inverted} "
                  f"theta@{a.steps}={rec['theta_deg']} end={rec['theta_end_deg']}")
    summary = {"steps": a.steps}
    for k, recs in groups.items():
        summary[k] = {
            "episodes": len(recs),
            "inverted": sum(r["inverted"] for r in recs),
            "median_theta_deg": [statistics.median(r["theta_deg"][i] for r in recs)
                                 for i in range(len(a.steps))] if recs else None,
            "median_theta_end_deg": statistics.median(r["theta_end_deg"] for r in recs) if recs else None,
        }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
