"""What a student's base-velocity estimator reads on a traced episode, against the truth.

A `warl distill` student with `[distill] estimator = true` carries an MLP from its o_prop
history to the base linear velocity (normalised as its teacher saw it); the exported ONNX keeps
that estimate internal. This script exposes it (the estimator's last Gemm becomes an extra
graph output), rebuilds the history from a trace's raw o_prop rows (`warl eval --trace` or
`scripts/sim2sim.sh --trace`: oldest first, every slot the first row at the start), undoes the
teacher's normalisation, and prints the estimate beside the base velocity the trace's positions
give (finite differences over the policy step, world frame: the traces here keep yaw ~0).

    target/sim2sim-venv/bin/python scripts/python/estimator_readout.py \
        --policy student.onnx --teacher-checkpoint RUN/checkpoints/checkpoint_N.json \
        rapier.jsonl mujoco.jsonl [--command 0 0 0] [--policy-dt 0.02]
"""
import argparse
import json
import sys

import numpy as np
import onnx
import onnxruntime as ort


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="an exported student with an estimator")
    p.add_argument("--teacher-checkpoint", required=True,
                   help="the teacher's checkpoint .json (its normaliser's last 3 dims are the velocity's)")
    p.add_argument("--command", type=float, nargs=3, default=[0.0, 0.0, 0.0])
    p.add_argument("--policy-dt", type=float, default=0.02)
    p.add_argument("traces", nargs="+")
    a = p.parse_args()
    model = onnx.load(a.policy)
    g = model.graph
    est = sorted((i.name for i in g.initializer if i.name.startswith("est_w")),
                 key=lambda n: int(n[len("est_w"):].split("_")[0] or 0))
    if not est:
        sys.exit(f"{a.policy}: no estimator in the graph (distil with [distill] estimator = true)")
    node = next(n for n in g.node if est[-1] in n.input)
    g.output.append(onnx.helper.make_tensor_value_info(node.output[0], onnx.TensorProto.FLOAT, None))
    s = ort.InferenceSession(model.SerializeToString())
    norm = json.load(open(a.teacher_checkpoint))["normalizer"]
    mean = np.array(norm["mean"][-3:])
    std = np.sqrt(np.array(norm["var"][-3:])) + norm["eps"]
    hist_len = s.get_inputs()[0].shape[1]
    for path in a.traces:
        rows = [json.loads(line) for line in open(path) if line.startswith("{")]
        o = np.array([r["o_prop"] for r in rows], dtype=np.float32)
        pos = np.array([r["base_pos_m"] for r in rows])
        idx = [np.clip(np.arange(t - hist_len + 1, t + 1), 0, None) for t in range(len(rows))]
        cmd = np.tile(np.array(a.command, np.float32), (len(rows), 1))
        out = s.run(None, {"o_prop_history": o[np.stack(idx)], "command": cmd})
        v_hat = out[-1] * std + mean
        v = np.vstack([np.zeros(3), np.diff(pos, axis=0) / a.policy_dt])
        print(path)
        for lo in range(0, len(rows), 25):
            hi = min(lo + 25, len(rows))
            c = np.corrcoef(v[lo:hi, 0], v_hat[lo:hi, 0])[0, 1] if hi - lo > 2 else float("nan")
            print(f"  steps {lo:3d}-{hi - 1:3d}: true vx {v[lo:hi, 0].mean():+.3f} vy {v[lo:hi, 1].mean():+.3f}"
                  f" | estimated vx {v_hat[lo:hi, 0].mean():+.3f} vy {v_hat[lo:hi, 1].mean():+.3f}"
                  f" | corr(vx) {c:+.2f}")


if __name__ == "__main__":
    main()
