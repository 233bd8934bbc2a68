#!/usr/bin/env bash
# sim2sim in CI: MuJoCo from PyPI (pinned, target/sim2sim-venv) must (1) give base heights within
# 5 cm of rapier's over 1 s of the open-loop scripts of `warl scene --open-loop` (the settled
# stand and a crouch-and-jump) on HurdleJump and LedgeJump (Go2) and HurdleJump (KLEIYN), and (2) run the exported committed
# HurdleJump student for 20 episodes beside its teacher and report them, and (3) act like rapier's on a teacher's
# first step, fed the o_priv it builds, and (5) feed a student the measured base velocity it
# reads. Success in MuJoCo is not asserted here
# (results/sim2sim/README.md has the comparison); the runner's working is.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
if [[ -z "${WARL_BIN:-}" ]]; then
    cargo build --release -p warl
    WARL_BIN=$root/target/release/warl
fi
export WARL_BIN
tmp=$(mktemp -d "${TMPDIR:-/tmp}/warl-sim2sim-test.XXXXXX")
trap 'rm -rf "$tmp"' EXIT
t0=$(date +%s)
for task in results/hurdle-jump-go2-s4/task.toml ledge-jump; do
    bash scripts/sim2sim.sh --task "$task" --robot go2 --cross-check --json
done
# MuJoCo at 1 ms (5 steps per warl step under the same PD torque): the crouch-and-jump agrees
# closer (max |dz| 0.015 m against 0.038 m at 5 ms; results/sim2sim/README.md, session 24).
bash scripts/sim2sim.sh --task results/hurdle-jump-go2-s4/task.toml --robot go2 --cross-check \
    --substeps 5 --json
# Menagerie's contact options (elliptic cones, impratio 100) reach the compiled model: the
# environment note reads them back from it (HurdleJump's students fail more under them,
# results/sim2sim/README.md, session 45).
bash scripts/sim2sim.sh --task hurdle-jump --robot go2 --cross-check --cone elliptic --impratio 100 \
    --envs-note --json > "$tmp/cone.json"
python3 - "$tmp/cone.json" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
assert (d["cone"], d["impratio"]) == ("elliptic", 100.0), d
assert any("elliptic cone, impratio 100," in n for n in d["envs_note"]), d["envs_note"]
PY
if bash scripts/sim2sim.sh --task hurdle-jump --robot go2 --cross-check --impratio 0.5 --json \
    > /dev/null 2> "$tmp/impratio.err"; then
    echo "sim2sim-test: --impratio 0.5 was accepted" >&2; exit 1
fi
grep -q -- "--impratio must be >= 1" "$tmp/impratio.err"
# KLEIYN (configs/robots/kleiyn.toml, 8 solver iterations): base heights within 5 cm over the
# same scripts (its jump: 0.024 m; at 4 iterations 0.099 m; docs/kleiyn.md). Its odometry
# check is reported, not asserted: no KLEIYN student integrates odometry (0.064 m on its jump).
bash scripts/sim2sim.sh --task hurdle-jump --robot kleiyn --cross-check --json > "$tmp/kleiyn.json" || true
python3 - "$tmp/kleiyn.json" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
for r in d["cross_check"]:
    print(f"kleiyn {r['name']}: max |dz| {r['max_abs_diff_m']:.4f} m, odometry {r['odometry_max_abs_err_m']:.4f} m")
    assert r["max_abs_diff_m"] <= d["tolerance_m"] or not r["asserted"], r
PY
run=results/hurdle-jump-go2-s4
"$WARL_BIN" export --checkpoint "$run/student" --task "$run/task.toml" \
    --out "$tmp/student.onnx" > /dev/null
# Beside its teacher (the run's pi_j, on MuJoCo's o_priv): the imitation error, and one line
# per episode whose failure reasons add up to the summary's.
"$WARL_BIN" export --checkpoint "$run" --task "$run/task.toml" --out "$tmp/pi_j.onnx" > /dev/null
bash scripts/sim2sim.sh --policy "$tmp/student.onnx" --task "$run/task.toml" --robot go2 \
    --episodes 20 --teacher "$tmp/pi_j.onnx" --episodes-out "$tmp/episodes.jsonl" --json \
    | tee "$tmp/out.json"
python3 - "$tmp/out.json" "$tmp/episodes.jsonl" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
assert d["engine"].startswith("mujoco "), d
assert d["episodes"] == 20 and d["goal_episodes"] + d["stay_episodes"] == 20, d
assert 0.0 <= d["success_rate"] <= 1.0, d
im = d["imitation"]
assert im["mse"] > 0 and 0 < len(im["window_mse"]) <= 8 and im["steps"] > 0, im
eps = [json.loads(l) for l in open(sys.argv[2])]
assert len(eps) == 20, len(eps)
goal_failed = sum(1 for e in eps if not e["stay"] and not e["success"])
assert sum(d["goal_failure_reasons"].values()) == goal_failed, (d["goal_failure_reasons"], goal_failed)
stay_failed = sum(1 for e in eps if e["stay"] and not e["success"])
assert sum(d["stay_failure_reasons"].values()) == stay_failed, (d["stay_failure_reasons"], stay_failed)
assert d["stay_failure_reasons"].keys() == d["goal_failure_reasons"].keys(), d
assert all((e["failure"] is None) == e["success"] for e in eps), eps
PY
# (3) A teacher (pi_j, privileged o_priv built from MuJoCo's state): from the same settled stand
# (a stay episode from rest, noslip so that the feet settle as in rapier) its first joint
# targets must match its rapier trace: a wrong goal offset, height scan or velocity in o_priv
# moves them (measured: 0.014 rad apart with o_prop 0.009 apart).
teacher=results/hurdle-jump-go2-s4
sed -e 's/^stay_probability.*/stay_probability = 1.0/' \
    -e 's/^reset_velocity_noise_m_s.*/reset_velocity_noise_m_s = 0.0/' "$teacher/task.toml" > "$tmp/stay.toml"
"$WARL_BIN" export --checkpoint "$teacher" --task "$tmp/stay.toml" --out "$tmp/teacher.onnx" > /dev/null
"$WARL_BIN" eval --checkpoint "$teacher" --task "$tmp/stay.toml" --robot go2 --episodes 1 --envs 1 \
    --alpha 0 --trace "$tmp/rapier.jsonl" --json > /dev/null
bash scripts/sim2sim.sh --policy "$tmp/teacher.onnx" --task "$tmp/stay.toml" --robot go2 \
    --episodes 1 --noslip-iterations 10 --trace "$tmp/mujoco.jsonl" --json > /dev/null
python3 - "$tmp/rapier.jsonl" "$tmp/mujoco.jsonl" <<'PY'
import json, sys
r, m = ([json.loads(l) for l in open(p)] for p in sys.argv[1:3])
dq = max(abs(a - b) for a, b in zip(r[0]["joint_targets"], m[0]["joint_targets"]))
do = max(abs(a - b) for a, b in zip(r[0]["o_prop"], m[0]["o_prop"]))
print(f"teacher step 0: q_ref {dq:.4f} rad apart, o_prop {do:.4f} apart")
assert do < 0.05 and dq < 0.05, (dq, do)
PY
# The same rapier episode's joint targets replayed open loop in MuJoCo (`--cross-check
# --replay`): it starts where the cross-check does, and a stand stays within the tolerance.
bash scripts/sim2sim.sh --task "$tmp/stay.toml" --robot go2 --cross-check --replay "$tmp/rapier.jsonl" \
    --json > "$tmp/replay.json"
python3 - "$tmp/replay.json" "$tmp/rapier.jsonl" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
(r,) = d["cross_check"]
n = sum(1 for l in open(sys.argv[2]) if l.startswith("{"))
assert r["name"].startswith("replay") and len(r["max_abs_diff_m_per_25_steps"]) == -(-n // 25), r
assert abs(r["mujoco_start_height_m"] - r["rapier_start_height_m"]) < 0.02, r
assert d["ok"] and r["mean_abs_joint_diff_rad"] < 0.1, r
print(f"replayed stand: max |dz| {r['max_abs_diff_m']:.4f} m over {n} steps")
PY
# (4) The student beside its teacher, the teacher acting, in one goal episode from rest in each
# engine: both traces must hold everything the student read (scripts/python/input_swap.py
# recomputes its actions from them: o_prop history and command) and the teacher's label.
sed -e 's/^stay_probability.*/stay_probability = 0.0/' \
    -e 's/^reset_velocity_noise_m_s.*/reset_velocity_noise_m_s = 0.0/' "$run/task.toml" > "$tmp/rest.toml"
# swap_traces STUDENT_DIR STUDENT.onnx NAME: one traced episode per engine, the teacher acting,
# then input_swap.py on the two traces into $tmp/NAME.json.
swap_traces() {
    "$WARL_BIN" eval --checkpoint "$1" --task "$tmp/rest.toml" --robot go2 --episodes 1 \
        --envs 1 --teacher "$run" --teacher-acts --trace "$tmp/rapier-$3.jsonl" --json > /dev/null
    bash scripts/sim2sim.sh --policy "$2" --task "$tmp/rest.toml" --robot go2 \
        --episodes 1 --teacher "$tmp/pi_j.onnx" --teacher-acts --trace "$tmp/mujoco-$3.jsonl" \
        --json > /dev/null
    target/sim2sim-venv/bin/python scripts/python/input_swap.py --policy "$2" \
        --steps 50 --json "$tmp/rapier-$3.jsonl" "$tmp/mujoco-$3.jsonl" > "$tmp/$3.json"
}
swap_traces "$run/student" "$tmp/student.onnx" swap
cat "$tmp/swap.json"
python3 - "$tmp/swap.json" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read())
for engine, row in d["engines"].items():
    assert row["recomputed_max_abs_diff"] < 1e-3, (engine, row["recomputed_max_abs_diff"])
    assert len(row["own_inputs"]) == 2 and all(v >= 0 for v in row["own_inputs"]), row
assert set(d["mean_abs_input_difference"]) >= {"joint_velocity", "command"}, d
PY
# (5) A student that reads the measured base velocity (`[distill] measured_velocity`): a
# 2-iteration distillation, exported with its third input `base_velocity`, which the runner
# must feed from MuJoCo's state (2 episodes).
sed -e 's/^measured_velocity.*/measured_velocity = true/' -e 's/^hidden = .*/hidden = [32]/' \
    configs/train/default.toml > "$tmp/velocity.toml"
"$WARL_BIN" distill --teacher "$run" --task "$run/task.toml" --robot go2 --config "$tmp/velocity.toml" \
    --out "$tmp/velocity" --iterations 2 --envs 8 --history 3 --no-progress 2> /dev/null
"$WARL_BIN" export --checkpoint "$tmp/velocity" --task "$run/task.toml" --out "$tmp/velocity.onnx" > /dev/null
bash scripts/sim2sim.sh --policy "$tmp/velocity.onnx" --task "$run/task.toml" --robot go2 \
    --episodes 2 --json | tee "$tmp/velocity.json"
python3 - "$tmp/velocity.json" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
assert d["episodes"] == 2 and 0.0 <= d["success_rate"] <= 1.0, d
PY
# Its traces in both engines carry the velocity it read: input_swap.py recomputes its actions
# from them (a missing or wrong velocity shows as a recomputation error) and swaps it.
swap_traces "$tmp/velocity" "$tmp/velocity.onnx" swap-velocity
python3 - "$tmp/swap-velocity.json" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read())
for engine, row in d["engines"].items():
    assert row["recomputed_max_abs_diff"] < 1e-3, (engine, row["recomputed_max_abs_diff"])
    assert "base_velocity" in row["swapped"], row["swapped"].keys()
assert "base_velocity" in d["mean_abs_input_difference"], d["mean_abs_input_difference"].keys()
print("velocity student: traces recompute in both engines;", {k: round(v[0], 3) for k, v in d["mean_abs_input_difference"].items()})
PY
# (5b) A student with `odometry = "pose"`: its command slot holds the odometry's offset and
# then its attitude error (6 entries), which the runner must integrate from MuJoCo's state as
# warl does from rapier's: both engines' traces recompute its actions.
sed -e 's/^odometry.*/odometry = "pose"/' -e 's/^hidden = .*/hidden = [32]/' \
    configs/train/default.toml > "$tmp/pose.toml"
"$WARL_BIN" distill --teacher "$run" --task "$run/task.toml" --robot go2 --config "$tmp/pose.toml" \
    --out "$tmp/pose" --iterations 2 --envs 8 --history 3 --no-progress 2> /dev/null
"$WARL_BIN" export --checkpoint "$tmp/pose" --task "$run/task.toml" --out "$tmp/pose.onnx" > /dev/null
swap_traces "$tmp/pose" "$tmp/pose.onnx" swap-pose
python3 - "$tmp/swap-pose.json" "$tmp/mujoco-swap-pose.jsonl" "$tmp/rapier-swap-pose.jsonl" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read())
for engine, row in d["engines"].items():
    assert row["recomputed_max_abs_diff"] < 1e-3, (engine, row["recomputed_max_abs_diff"])
for path in sys.argv[2:]:
    rows = [json.loads(l) for l in open(path)]
    assert rows and all(len(r["command"]) == 6 for r in rows), (path, rows[0].get("command"))
print("pose student: traces recompute in both engines; command",
      round(d["mean_abs_input_difference"]["command"][0], 4))
PY
# (6) Rotor inertia: the Go2 with `armature = 0.01` on every joint in its robot file and
# multibody joints (the only rapier joints that model it); the scene passes it to MuJoCo, and
# rapier and MuJoCo (1 ms) agree on the scripted crouch-and-jump within the tolerance, joints too.
sed -e "s|^mjcf = \"go2.xml\"|mjcf = \"$root/configs/robots/go2.xml\"|" configs/robots/go2.toml > "$tmp/go2-armature.toml"
printf 'joint_model = "multibody"\narmature = [%s0.01]\n' "$(printf '0.01, %.0s' $(seq 11))" >> "$tmp/go2-armature.toml"
"$WARL_BIN" scene --task hurdle-jump --robot "$tmp/go2-armature.toml" --open-loop > "$tmp/armature-scene.json"
bash scripts/sim2sim.sh --scene "$tmp/armature-scene.json" --cross-check --substeps 5 --json | tee "$tmp/armature.json"
python3 - "$tmp/armature.json" "$tmp/armature-scene.json" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
scene = json.loads(open(sys.argv[2]).read())
rotors = scene["robot"]["armature"]
assert len(rotors) == 12 and all(abs(a - 0.01) < 1e-6 for a in rotors), rotors
assert d["ok"], d
# The joints follow too: 0.085 rad apart with the rotors in both engines, 0.163 if MuJoCo's had none.
(jump,) = [r for r in d["cross_check"] if r["name"] == "crouch_jump"]
assert jump["max_abs_joint_diff_rad"] < 0.12, jump
# The dither (targets flipped every policy step about the stand) is measured, not asserted:
# both engines report how far the joints and the base follow it, and the base's roll agrees
# (1.97 against 1.85 rad/s RMS at 1 ms; its pitch is MuJoCo's soft-contact rocking, 0.76 / 0.40).
(dither,) = [r for r in d["cross_check"] if r["name"] == "dither"]
assert not dither["asserted"], dither
w = dither["base_omega_rms_rad_s"]
assert abs(w["mujoco"][0] - w["rapier"][0]) < 0.3 * w["rapier"][0], w
assert dither["joint_change_rad2"]["targets"] > 1.0 > dither["joint_change_rad2"]["mujoco"], dither
PY
# (7) `--ensemble`: students acting as one, their mean actions through eq. (2). The student with
# itself must act as the student alone (the same targets, step by step), and a member whose
# inputs differ (the pose student's 6-entry command) is refused with a clear error.
bash scripts/sim2sim.sh --policy "$tmp/student.onnx" --task "$tmp/rest.toml" --robot go2 \
    --episodes 1 --trace "$tmp/alone.jsonl" --json > /dev/null
bash scripts/sim2sim.sh --policy "$tmp/student.onnx" --ensemble "$tmp/student.onnx" --task "$tmp/rest.toml" \
    --robot go2 --episodes 1 --trace "$tmp/ensemble.jsonl" --json > "$tmp/ensemble.json"
python3 - "$tmp/alone.jsonl" "$tmp/ensemble.jsonl" "$tmp/ensemble.json" <<'PY'
import json, sys
a, e = ([json.loads(l) for l in open(p)] for p in sys.argv[1:3])
assert len(a) == len(e) > 50, (len(a), len(e))
dq = max(abs(x - y) for ra, re in zip(a, e) for x, y in zip(ra["joint_targets"], re["joint_targets"]))
assert dq < 1e-5, dq
d = json.loads(open(sys.argv[3]).read().strip().splitlines()[-1])
assert d["policy"].startswith("ensemble of 2"), d["policy"]
print(f"ensemble of the student with itself: targets {dq:.2e} rad from the student's over {len(a)} steps")
PY
if bash scripts/sim2sim.sh --policy "$tmp/student.onnx" --ensemble "$tmp/pose.onnx" --task "$tmp/rest.toml" \
    --robot go2 --episodes 1 --json > /dev/null 2> "$tmp/ensemble.err"; then
    echo "an ensemble with a member of other inputs ran" >&2; exit 1
fi
grep -q -- "--ensemble: every member" "$tmp/ensemble.err" || { cat "$tmp/ensemble.err" >&2; exit 1; }
# (8) scripts/python/somersault_readout.py on real traces (rapier, deterministic): the committed
# -drca HurdleJump student clears the hurdle by a front somersault (the base goes inverted and
# turns 360 degrees in a goal episode it wins), the LedgeJump teacher at alpha 0 does not
# (it rears up and lands: its pitch stays within 90 degrees). MuJoCo's trace is read, not judged.
drca=results/hurdle-jump-go2-s4-drca
"$WARL_BIN" eval --checkpoint "$drca/student-noise2" --task "$run/task.toml" --robot "$drca/go2-armature.toml" \
    --episodes 1 --seed 2 --threads 1 --json --trace "$tmp/flip.jsonl" > "$tmp/flip.json"
"$WARL_BIN" eval --checkpoint results/ledge-jump-go2-s4-drca --task results/ledge-jump-go2-s4/task.toml \
    --robot "$drca/go2-armature.toml" --alpha 0 --episodes 1 --seed 2 --threads 1 --json \
    --trace "$tmp/ledge.jsonl" > "$tmp/ledge.json"
"$WARL_BIN" export --checkpoint "$drca/student-noise2" --task "$run/task.toml" --out "$tmp/drca.onnx" > /dev/null
"$WARL_BIN" scene --task "$run/task.toml" --robot "$drca/go2-armature.toml" --open-loop > "$tmp/drca-scene.json"
bash scripts/sim2sim.sh --policy "$tmp/drca.onnx" --scene "$tmp/drca-scene.json" --episodes 1 --seed 2 \
    --substeps 5 --contact-timeconst 0.005 --json --trace "$tmp/flip-mujoco.jsonl" > "$tmp/flip-mujoco.json"
"$root/target/sim2sim-venv/bin/python" scripts/python/somersault_readout.py "$tmp/flip-mujoco.jsonl"
"$root/target/sim2sim-venv/bin/python" scripts/python/somersault_readout.py --json "$tmp/flip.jsonl" > "$tmp/flip.out"
"$root/target/sim2sim-venv/bin/python" scripts/python/somersault_readout.py --json "$tmp/ledge.jsonl" > "$tmp/ledge.out"
python3 - "$tmp/flip.out" "$tmp/ledge.out" <<'PY'
import json, sys
flip, ledge = (json.loads(open(p).read()) for p in sys.argv[1:3])
f = flip["success"]
assert f["episodes"] == 1 and f["inverted"] == 1, flip
assert abs(f["median_theta_end_deg"] - 360) < 30 and f["median_theta_deg"][1] > 90, flip
l = ledge["success"]
assert l["episodes"] == 1 and l["inverted"] == 0, ledge
assert max(abs(t) for t in l["median_theta_deg"]) < 90 and abs(l["median_theta_end_deg"]) < 30, ledge
print(f"somersault readout: HurdleJump student turns {f['median_theta_end_deg']} deg, LedgeJump teacher {l['median_theta_end_deg']} deg")
PY
# (9) Contacts in the traces (`feet_in_contact`, `link_contacts`: Table II's N_contact), both
# engines: the settled stance stands on its four feet with no link down; rapier's somersault
# (the same seed-2 episode as (8)) comes down on its links, nose first, and rolls onto its feet
# (results/sim2sim/README.md, "The thigh on the hurdle"); MuJoCo's landing is printed.
"$root/target/sim2sim-venv/bin/python" scripts/python/somersault_readout.py --json "$tmp/flip-mujoco.jsonl" > "$tmp/flip-mujoco.out"
python3 - "$tmp/flip.jsonl" "$tmp/flip-mujoco.jsonl" "$tmp/flip.out" "$tmp/flip-mujoco.out" <<'PY'
import json, sys
for trace in sys.argv[1:3]:
    first = json.loads(open(trace).readline())
    assert (first["feet_in_contact"], first["link_contacts"]) == (4, 0), (trace, first)
rapier, mujoco = (json.loads(open(p).read()) for p in sys.argv[3:5])
r = rapier["success"]
assert r["median_landing_links_only"] >= 5 and r["median_landing_feet_only"] <= 2, rapier
m = mujoco["success"] if mujoco["success"]["episodes"] else mujoco["failure"]
print(f"landing, steps of 15 on links only / feet only: rapier {r['median_landing_links_only']} / "
      f"{r['median_landing_feet_only']}, MuJoCo {m['median_landing_links_only']} / "
      f"{m['median_landing_feet_only']} (strike: {m['strike']})")
PY
echo "sim2sim-test: PASS in $(( $(date +%s) - t0 )) s"
