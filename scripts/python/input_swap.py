"""Which of a student's inputs read differently in MuJoCo: its imitation error with one o_prop
segment taken from the other engine.

Two traces of the same episode, one per engine, with the teacher acting and the student only
watching (`warl eval --trace T --teacher RUN --teacher-acts`, `scripts/sim2sim.sh --trace T
--teacher pi_j.onnx --teacher-acts`; a deterministic episode, e.g. from rest with a fixed goal,
so that step t of one is step t of the other). Each row holds the raw o_prop the student read,
its command slot and the teacher's actions (the label). For each 25-step window this prints the
student's imitation error (the DAgger loss: squared action error before eq. (2), zero where
both saturate on the same side) on each engine's own inputs, and with one segment (body
rates, projected gravity, joint positions, joint velocities, the command) replaced, step by
step and through the whole history, by the other engine's. A segment whose swap moves the
error most is where the engines' inputs part, as far as the student is concerned.

    target/sim2sim-venv/bin/python scripts/python/input_swap.py --policy student.onnx \\
        rapier.jsonl mujoco.jsonl [--steps 100] [--json]

A `measured_velocity` student's base_velocity input is read from the traces too, and swapped
like a segment.
"""
import argparse
import json
import sys

import numpy as np
import onnx
import onnxruntime as ort

WINDOW = 25


def segments(nj):
    """o_prop's segments (`warl_sim::task::obs_layout`), then the command."""
    out, at = [], 0
    for name, n in (("base_angular_velocity_body", 3), ("projected_gravity", 3),
                    ("joint_position_minus_q_def", nj), ("joint_velocity", nj),
                    ("phase_variable", 1)):
        out.append((name, slice(at, at + n)))
        at += n
    return out, at


def load(path):
    rows = [json.loads(line) for line in open(path) if line.startswith("{")]
    if not rows:
        sys.exit(f"{path}: no trace rows")
    for key in ("o_prop", "teacher_actions"):
        if not rows[0].get(key):
            sys.exit(f"{path}: its rows have no `{key}` (trace with --teacher ... --teacher-acts)")
    o = np.array([r["o_prop"] for r in rows], np.float32)
    cmd = np.array([r.get("command") or [] for r in rows], np.float32)
    label = np.array([r["teacher_actions"] for r in rows], np.float32)
    own = np.array([r["joint_actions"] for r in rows], np.float32)
    vel = np.array([r.get("base_velocity") or [] for r in rows], np.float32)
    return o, cmd, label, own, vel


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="the student, exported by `warl export`")
    p.add_argument("--steps", type=int, default=100, help="policy steps to compare (from 0)")
    p.add_argument("--first-steps", type=int, default=12,
                   help="also list this many first steps one by one (default 12)")
    p.add_argument("--json", action="store_true", help="one JSON line instead of the table")
    p.add_argument("rapier")
    p.add_argument("mujoco")
    a = p.parse_args()
    model = onnx.load(a.policy)
    meta = {m.key: m.value for m in model.metadata_props}
    lam = float(meta["lambda_joint"])
    sess = ort.InferenceSession(model.SerializeToString())
    names = [i.name for i in sess.get_inputs()]
    if "o_prop_history" not in names:
        sys.exit(f"{a.policy}: not a student (no input o_prop_history)")
    hist_len = sess.get_inputs()[names.index("o_prop_history")].shape[1]
    traces = {"rapier": load(a.rapier), "mujoco": load(a.mujoco)}
    steps = min(a.steps, *(len(t[0]) for t in traces.values()))
    nj = traces["rapier"][2].shape[1]
    segs, prop = segments(nj)
    if traces["rapier"][0].shape[1] != prop:
        sys.exit(f"o_prop has {traces['rapier'][0].shape[1]} entries, expected {prop}")
    # Every slot holds the first row at the start (warl's PropHistory after a reset).
    idx = np.stack([np.clip(np.arange(t - hist_len + 1, t + 1), 0, None) for t in range(steps)])
    m = 1.0 / lam

    def sq_err(y, t):
        """The DAgger loss's terms: zero where both saturate on the same side."""
        both = ((t >= m) & (y >= m)) | ((t <= -m) & (y <= -m))
        return np.where(both, 0.0, y - np.clip(t, -m, m)) ** 2

    if "base_velocity" in names and any(t[4].shape[1] != 3 for t in traces.values()):
        sys.exit("the student reads base_velocity; a trace lacks it (trace with this warl)")

    def error(o, cmd, label, vel):
        feeds = {"o_prop_history": o[idx]}
        if "command" in names:
            feeds["command"] = cmd[:steps]
        if "base_velocity" in names:
            feeds["base_velocity"] = vel[:steps]
        y = sess.run(["actions"], feeds)[0]
        e = sq_err(y, label[:steps])
        return [float(e[lo:lo + WINDOW].mean()) for lo in range(0, steps, WINDOW)], y

    report = {"steps": steps, "window_steps": WINDOW, "engines": {}}
    for here, there in (("rapier", "mujoco"), ("mujoco", "rapier")):
        o, cmd, label, own, vel = traces[here]
        o2, cmd2, _, _, vel2 = traces[there]
        base, y = error(o, cmd, label, vel)
        row = {"own_inputs": base,
               "recomputed_max_abs_diff": float(np.abs(y - own[:steps]).max()),
               "swapped_from": there, "swapped": {}}
        for name, s in segs + [("command", None), ("base_velocity", None)]:
            if name == "phase_variable":
                continue
            oo, cc, vv = o.copy(), cmd.copy(), vel.copy()
            if name == "command":
                if cmd.shape[1] == 0:
                    continue
                cc[:steps] = cmd2[:steps]
            elif name == "base_velocity":
                if "base_velocity" not in names:
                    continue
                vv[:steps] = vel2[:steps]
            else:
                oo[:steps, s] = o2[:steps, s]
            row["swapped"][name], _ = error(oo, cc, label, vv)
        row["swapped"]["all"], _ = error(o2, cmd2, label, vel2)
        report["engines"][here] = row
    # Where each segment itself parts: mean |difference| per window, raw units.
    diff = {}
    for name, s in segs:
        d = np.abs(traces["rapier"][0][:steps, s] - traces["mujoco"][0][:steps, s]).mean(axis=1)
        diff[name] = [float(d[lo:lo + WINDOW].mean()) for lo in range(0, steps, WINDOW)]
    if traces["rapier"][1].shape[1]:
        d = np.abs(traces["rapier"][1][:steps] - traces["mujoco"][1][:steps]).mean(axis=1)
        diff["command"] = [float(d[lo:lo + WINDOW].mean()) for lo in range(0, steps, WINDOW)]
    if traces["rapier"][4].shape[1]:
        d = np.abs(traces["rapier"][4][:steps] - traces["mujoco"][4][:steps]).mean(axis=1)
        diff["base_velocity"] = [float(d[lo:lo + WINDOW].mean()) for lo in range(0, steps, WINDOW)]
    report["mean_abs_input_difference"] = diff
    # Each engine's own size of each segment (RMS per window): where one engine's motion is
    # larger or does not settle.
    report["rms"] = {
        engine: {name: [float(np.sqrt((t[0][lo:lo + WINDOW, s] ** 2).mean()))
                        for lo in range(0, steps, WINDOW)]
                 for name, s in segs[:4] if name != "projected_gravity"}  # a unit vector
        for engine, t in traces.items()}
    # The first steps one by one, while the two states are still close.
    first = []
    for k in range(min(a.first_steps, steps)):
        row = {"step": k}
        for name, s in segs[:4]:
            row[f"max_abs_diff_{name}"] = float(np.abs(traces["rapier"][0][k, s]
                                                       - traces["mujoco"][0][k, s]).max())
        row["max_abs_diff_teacher_actions"] = float(np.abs(traces["rapier"][2][k]
                                                           - traces["mujoco"][2][k]).max())
        for engine in ("rapier", "mujoco"):
            _, _, label, own, _ = traces[engine]
            row[f"error_{engine}"] = float(sq_err(own[k], label[k]).mean())
        first.append(row)
    report["first_steps"] = first
    if a.json:
        print(json.dumps(report))
        return
    wins = [f"{lo}-{min(lo + WINDOW, steps) - 1}" for lo in range(0, steps, WINDOW)]
    print(f"imitation error per window ({' | '.join(wins)}); teacher acting in each engine")
    for here, row in report["engines"].items():
        print(f"{here} (student output recomputed from the trace: max abs diff "
              f"{row['recomputed_max_abs_diff']:.2e})")
        print(f"  own inputs{'':28s}" + " ".join(f"{v:8.3f}" for v in row["own_inputs"]))
        for name, v in row["swapped"].items():
            print(f"  {name + ' from ' + row['swapped_from']:38s}" + " ".join(f"{x:8.3f}" for x in v))
    print("mean |rapier - mujoco| per window, raw units")
    for name, v in diff.items():
        print(f"  {name:38s}" + " ".join(f"{x:8.3f}" for x in v))
    print("RMS per window, raw units")
    for engine, rows in report["rms"].items():
        for name, v in rows.items():
            print(f"  {engine + ' ' + name:38s}" + " ".join(f"{x:8.3f}" for x in v))
    print("first steps: max |rapier - mujoco| of q, qdot, body rates, the teacher's actions;"
          " the student's error in each engine")
    for r in report["first_steps"]:
        print(f"  step {r['step']:2d}: q {r['max_abs_diff_joint_position_minus_q_def']:.3f}"
              f"  qdot {r['max_abs_diff_joint_velocity']:6.2f}"
              f"  omega {r['max_abs_diff_base_angular_velocity_body']:5.2f}"
              f"  teacher {r['max_abs_diff_teacher_actions']:5.2f}"
              f" | error rapier {r['error_rapier']:.3f}  mujoco {r['error_mujoco']:.3f}")


if __name__ == "__main__":
    main()
