"""Runs a `warl export` file in onnxruntime on the inputs of `warl export --samples-out` and
compares with warl's own outputs for them. Prints one JSON line; exits 1 when they differ by
more than the tolerance (actions: 2e-5 relative to max(1, |a|), as
warl/tests/export.rs's ACTION_RTOL says why; q_ref: 1e-5 absolute)."""
import json
import sys

import numpy as np
import onnxruntime as ort


def main(model: str, samples: str) -> int:
    s = json.load(open(samples))
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    feeds = {
        name: np.asarray(x, dtype=np.float32).reshape(shape)
        for name, x, shape in zip(s["input_names"], s["inputs"], s["input_shapes"])
    }
    actions, q_ref = sess.run(["actions", "q_ref"], feeds)
    want_a = np.asarray(s["actions"], np.float32).reshape(actions.shape)
    want_q = np.asarray(s["q_ref"], np.float32).reshape(q_ref.shape)
    abs_a = float(np.abs(actions - want_a).max())
    rel_a = float((np.abs(actions - want_a) / np.maximum(1.0, np.abs(want_a))).max())
    abs_q = float(np.abs(q_ref - want_q).max())
    meta = sess.get_modelmeta().custom_metadata_map
    ok = rel_a <= 2e-5 and abs_q <= 1e-5
    print(json.dumps({
        "runtime": "onnxruntime " + ort.__version__,
        "model": model,
        "policy": meta.get("policy"),
        "format": meta.get("warl.format"),
        "samples": s["n"],
        "max_abs_diff_actions": abs_a,
        "max_rel_diff_actions": rel_a,
        "max_abs_action": float(np.abs(want_a).max()),
        "max_abs_diff_q_ref": abs_q,
        "ok": ok,
    }))
    return 0 if ok else 1


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: onnx_check.py POLICY.onnx SAMPLES.json")
    sys.exit(main(sys.argv[1], sys.argv[2]))
