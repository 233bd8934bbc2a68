"""Sim2sim: runs a warl policy (trained in rapier) in MuJoCo, on the scene `warl scene` writes.

    sim2sim.py --policy P.onnx --scene S.json --episodes N [--seed S] [--json]
               [--video out.mp4] [--filmstrip out.png] [--envs-note] [--friction max|rapier]
    sim2sim.py --scene S.json --cross-check [--replay trace.jsonl] [--json]

The scene (`warl-scene-v1`) carries everything warl runs a task with: the robot MJCF, gains
and limits, the physics and action parameters, the task's rules and the terrain as boxes. This
file rebuilds the episode loop of sim/src/env.rs (EnvSpec::new, Env::reset, Env::step) and the
observation and success rule of sim/src/task.rs on MuJoCo, so that the only thing that
changes is the physics engine. `--cross-check` replays the scene's open-loop joint-target
scripts and compares MuJoCo's base height with rapier's, step by step; with `--replay` it
replays a learned episode's joint targets (`warl eval --trace`, from rest) the same way.

Errors a user can cause (a missing file, a scene of another format, a policy that does not fit
the scene) end with one line on stderr and exit status 2, not a traceback.
"""

import argparse
import json
import math
import os
import sys
import time

# Offscreen rendering (--video, --filmstrip) needs a GL backend chosen before the import.
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

FORMAT = "warl-scene-v1"
DEFAULT_SEED = 12345
# The height scan of o_priv (task.rs SCAN_X, SCAN_Y, SCAN_SPACING).
SCAN_X, SCAN_Y, SCAN_SPACING = 17, 11, 0.1
# o_priv of a goal task as task.rs observe writes it, after o_prop (a teacher's input only).
PRIV_LAYOUT = [("goal_offset_body", 3), ("orientation_error", 3),
               ("height_scan", SCAN_X * SCAN_Y), ("base_linear_velocity_body", 3)]
PRIV_DIM = sum(size for _, size in PRIV_LAYOUT)
# Height of the terrain where no box lies under a point (sim/src/terrain.rs VOID_HEIGHT).
VOID_HEIGHT = -10.0
# RobotWorld::build drops the robot so that its lowest foot is 2 mm above z = 0.
PLACEMENT_CLEARANCE_M = 0.002
# Contact bits: the robot touches the terrain only, never itself (as warl's collision groups
# in physics.rs). MuJoCo collides a pair when (contype1 & conaffinity2) | (contype2 &
# conaffinity1) is non-zero.
ROBOT_BIT, TERRAIN_BIT = 1, 2
# Cross-check tolerance on the base height, m.
CROSS_CHECK_TOL_M = 0.05
# The odometry's attitude error against MuJoCo's own (rad, ~3 deg).
CROSS_CHECK_TOL_RAD = 0.05
# Render size (--video, --filmstrip) and frames in the filmstrip.
RENDER_W, RENDER_H = 480, 320
FILMSTRIP_FRAMES = 8

# o_prop as task.rs observe writes it (the scene's obs.layout must start with these).
PROP_LAYOUT = ["base_angular_velocity_body", "projected_gravity", "joint_position_minus_q_def",
               "joint_velocity", "phase_variable"]


def envs_note(world):
    """How this MuJoCo environment differs from warl's rapier one (--envs-note)."""
    f = world.contact_friction
    return [
        "joints: MuJoCo integrates the robot in generalised coordinates (exact hinges); warl "
        "uses rapier impulse joints between separate link bodies, solved with "
        f"{world.scene['sim'].get('solver_iterations', '?')} iterations per step, so its joints "
        "can stretch a little under large torques",
        "contact: MuJoCo soft contacts (default solref/solimp, no margin, "
        f"{'elliptic' if world.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC else 'pyramidal'}"
        f" cone, impratio {world.model.opt.impratio:g}, Newton solver; feet creep a little "
        "under load) vs rapier's impulse contacts",
        f"friction ({world.friction_rule}): robot-terrain coefficient {f['mujoco']} in MuJoCo, "
        f"{f['rapier']} in rapier (MuJoCo combines two geoms by max unless one has the higher "
        "priority, rapier by average)",
        "actuation: the same PD law, torque and speed limits as joint torques every physics "
        "step; MuJoCo's joint limits are soft constraints, rapier's are hard",
        f"integration: MuJoCo steps {float(world.scene['sim']['dt']) / world.substeps * 1e3:g} ms "
        f"({world.substeps} per warl physics step of {float(world.scene['sim']['dt']) * 1e3:g} ms, "
        "under the PD torque computed at its start); rapier steps dt",
        "start: both settle settle_s under PD at q_def from the same placement; the settled "
        "base height and joint sag differ (start_height_m)",
    ]


class UserError(Exception):
    """A problem with the inputs: reported as one line, without a traceback."""


# --------------------------------------------------------------------------------------------
# Small rotation helpers (quaternions are MuJoCo's w, x, y, z).


def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def orientation_error(quat, q_target):
    """math.rs orientation_error: the rotation vector (shortest arc) of q^-1 q_target."""
    e = quat_mul(quat_conj(quat), q_target)
    if e[0] < 0:
        e = -e
    n = float(np.linalg.norm(e[1:]))
    return (e[1:] / n) * 2.0 * math.atan2(n, float(e[0])) if n > 1e-12 else np.zeros(3)


def quat_conj(q):
    return np.array([q[0], -q[1], -q[2], -q[3]])


def yaw_of(rot):
    """Heading of a body: angle of its x axis in the world xy plane (sim/src/math.rs yaw)."""
    return math.atan2(rot[1, 0], rot[0, 0])


def yaw_quat(yaw):
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def rotation_angle(q, q_target):
    """Angle of the rotation taking q to q_target (the norm of math.rs orientation_error)."""
    e = quat_mul(quat_conj(q), q_target)
    return 2.0 * math.atan2(float(np.linalg.norm(e[1:])), abs(float(e[0])))


# --------------------------------------------------------------------------------------------
# Inputs.


def load_json(path, what):
    if not os.path.isfile(path):
        raise UserError(f"{what} `{path}`: no such file")
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError) as e:
        raise UserError(f"{what} `{path}`: not readable JSON ({e})") from None


def load_scene(path):
    """Reads a `warl scene` JSON and checks the fields this runner uses."""
    s = load_json(path, "scene")
    if not isinstance(s, dict) or s.get("format") != FORMAT:
        got = s.get("format") if isinstance(s, dict) else type(s).__name__
        raise UserError(
            f"scene `{path}`: format is {got!r}, expected {FORMAT!r} "
            "(write one with `warl scene --task T --robot R --open-loop`)"
        )
    need = {
        "robot": ["name", "torso", "joints", "feet", "q_def", "z_star", "kp", "kd",
                  "torque_limits", "velocity_limits", "mjcf_text"],
        "sim": ["dt", "decimation", "policy_dt", "settle_s", "fall_depth", "terrain_friction"],
        "task": ["name", "kind", "goal_distance", "stay_probability", "episode_steps",
                 "success_position_m", "success_orientation_deg", "reset_velocity_noise_m_s"],
        "obs": ["prop_dim", "command_dim"],
    }
    for part, keys in need.items():
        if not isinstance(s.get(part), dict):
            raise UserError(f"scene `{path}`: no `{part}` object")
        missing = [k for k in keys if k not in s[part]]
        if missing:
            raise UserError(f"scene `{path}`: `{part}` lacks {', '.join(missing)}")
    if not isinstance(s.get("terrain_boxes"), list) or not s["terrain_boxes"]:
        raise UserError(f"scene `{path}`: no `terrain_boxes`")
    r = s["robot"]
    n = len(r["joints"])
    for k in ["q_def", "kp", "kd", "torque_limits", "velocity_limits"]:
        if len(r[k]) != n:
            raise UserError(f"scene `{path}`: robot.{k} has {len(r[k])} values for {n} joints")
    prop = 3 + 3 + 2 * n + 1
    layout = [x.get("name") for x in s["obs"].get("layout", [])][:len(PROP_LAYOUT)]
    if layout and layout != PROP_LAYOUT:
        raise UserError(f"scene `{path}`: o_prop layout {layout} is not the one this runner "
                        f"builds ({PROP_LAYOUT})")
    if s["obs"]["prop_dim"] != prop:
        raise UserError(
            f"scene `{path}`: obs.prop_dim is {s['obs']['prop_dim']}, but this runner builds "
            f"o_prop as angular velocity, gravity, q - q_def, qd, phase ({prop} values)"
        )
    return s


class Terrain:
    """The scene's axis-aligned boxes and warl's exact height query (terrain.rs height)."""

    def __init__(self, boxes):
        self.boxes = [(np.asarray(b["min"], float), np.asarray(b["max"], float)) for b in boxes]

    def height(self, x, y):
        h = VOID_HEIGHT
        for lo, hi in self.boxes:
            if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]:
                h = max(h, hi[2])
        return h


# --------------------------------------------------------------------------------------------
# The MuJoCo world.


class World:
    """The compiled scene, its index maps, the PD law and the settled episode-start snapshot."""

    def __init__(self, scene, friction_rule="max", contact_timeconst=None, noslip_iterations=0,
                 substeps=1, limit_timeconst=None, armature=None, cone="pyramidal", impratio=1.0):
        self.scene = scene
        self.substeps = substeps
        r, sim = scene["robot"], scene["sim"]
        self.terrain = Terrain(scene["terrain_boxes"])
        self.friction_rule = friction_rule
        self.model, self.contact_friction = self._compile(scene, friction_rule,
                                                          contact_timeconst, noslip_iterations,
                                                          substeps, limit_timeconst, armature,
                                                          cone, impratio)
        m = self.model
        self.n = len(r["joints"])
        self.q_def = np.asarray(r["q_def"], float)
        self.kp = np.asarray(r["kp"], float)
        self.kd = np.asarray(r["kd"], float)
        self.tau_lim = np.asarray(r["torque_limits"], float)
        self.vel_lim = np.asarray(r["velocity_limits"], float)
        self.decimation = int(sim["decimation"])
        self.policy_dt = float(sim["policy_dt"])

        # Hinges in action order. qpos of a hinge is its angle plus `ref` (qpos0); warl's
        # joint angle is measured from the model pose, so q = qpos - qpos0 (RobotWorld
        # set_configuration writes q + reference the same way).
        qadr, dadr = [], []
        for name in r["joints"]:
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0:
                raise UserError(f"robot `{r['name']}`: joint `{name}` is not in the MJCF")
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise UserError(f"robot `{r['name']}`: joint `{name}` is not a hinge")
            qadr.append(m.jnt_qposadr[j])
            dadr.append(m.jnt_dofadr[j])
        self.qadr = np.asarray(qadr)
        self.dadr = np.asarray(dadr)
        self.qref0 = m.qpos0[self.qadr].copy()

        self.base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, r["torso"])
        if self.base < 0:
            raise UserError(f"robot `{r['name']}`: no body `{r['torso']}` in the MJCF")
        j = m.body_jntadr[self.base]
        if m.body_jntnum[self.base] < 1 or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE \
                or m.body_parentid[self.base] != 0:
            raise UserError(f"robot `{r['name']}`: body `{r['torso']}` is not a child of the "
                            "world with a free joint")
        self.bq = m.jnt_qposadr[j]  # base position qpos[bq:bq+3], quaternion [bq+3:bq+7]
        self.bv = m.jnt_dofadr[j]   # linear velocity (world) qvel[bv:bv+3], angular (body) +3
        self.feet = []
        for name in r["feet"]:
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
            if g < 0:
                raise UserError(f"robot `{r['name']}`: foot geom `{name}` is not in the MJCF")
            self.feet.append(g)

        self.snapshot = self._settle(scene)
        d = self.new_data()
        self.restore(d)
        self.start_p, self.start_quat, rot = self.base_pose(d)
        self.start_yaw = yaw_of(rot)
        self.start_q = d.qpos[self.qadr] - self.qref0

    @staticmethod
    def _compile(scene, friction_rule, contact_timeconst=None, noslip_iterations=0, substeps=1,
                 limit_timeconst=None, armature=None, cone="pyramidal", impratio=1.0):
        """MJCF + terrain boxes + a light. The robot's geoms collide with the terrain only.
        Returns the model and the robot-terrain friction coefficients in effect (MuJoCo's and
        rapier's, one per distinct robot geom friction)."""
        r, sim = scene["robot"], scene["sim"]
        try:
            spec = mujoco.MjSpec.from_string(r["mjcf_text"])
        except Exception as e:  # noqa: BLE001 (mujoco raises ValueError with the XML error)
            raise UserError(f"robot `{r['name']}`: MuJoCo cannot load the MJCF ({e})") from None
        # With substeps > 1 MuJoCo integrates each warl step of dt in `substeps` steps under
        # the same torque (the PD law still runs at dt): finer contact integration only, which
        # also admits stiffer contacts (MuJoCo clamps solref's time constant to >= 2 timesteps).
        spec.option.timestep = float(sim["dt"]) / substeps
        if noslip_iterations:
            # MuJoCo's soft contacts let a loaded foot creep sideways; rapier's friction holds
            # it (results/sim2sim/README.md, "The settled stance").
            spec.option.noslip_iterations = noslip_iterations
        spec.option.gravity = [0.0, 0.0, -9.81]
        # MuJoCo's friction cone and the weight of friction against normal forces in the
        # solver. Menagerie's Go2 (and MuJoCo Playground's legged scenes) ship
        # cone="elliptic" impratio="100" (stiffer friction, less slip of a loaded foot).
        spec.option.cone = (mujoco.mjtCone.mjCONE_ELLIPTIC if cone == "elliptic"
                            else mujoco.mjtCone.mjCONE_PYRAMIDAL)
        spec.option.impratio = float(impratio)
        if limit_timeconst is not None:
            # MuJoCo's joint limits are soft constraints (solreflimit, 0.02 s by default);
            # rapier's impulse-joint limits are close to hard. Policies that drive joints into
            # their stops (targets clamped at the range) meet the two differently.
            for j in spec.joints:
                if j.type == mujoco.mjtJoint.mjJNT_HINGE:
                    j.solref_limit = [limit_timeconst, 1.0]
        rotors = r.get("armature")
        if rotors is not None:
            # The robot file's `armature` (rapier: multibody joints), joint by joint.
            if len(rotors) != len(r["joints"]):
                raise UserError(f"robot `{r['name']}`: {len(rotors)} armature values for "
                                f"{len(r['joints'])} joints")
            for name, a in zip(r["joints"], rotors):
                j = spec.joint(name)
                if j is None:
                    raise UserError(f"robot `{r['name']}`: joint `{name}` is not in the MJCF")
                j.armature = float(a)
        if armature is not None:
            # --armature: reflected rotor inertia on every hinge, in place of the robot's
            # (warl's Go2 has none; Menagerie's has 0.01): how much a policy relies on
            # weightless joints (results/sim2sim/README.md, "Rotor inertia").
            for j in spec.joints:
                if j.type == mujoco.mjtJoint.mjJNT_HINGE:
                    j.armature = armature
        spec.visual.global_.offwidth = max(640, RENDER_W)
        spec.visual.global_.offheight = max(480, RENDER_H)
        robot_frictions = set()
        for g in spec.geoms:
            if g.contype or g.conaffinity:  # collision geoms (0/0 ones are visual only)
                g.contype, g.conaffinity = ROBOT_BIT, TERRAIN_BIT
                robot_frictions.add(round(float(g.friction[0]), 9))
                if contact_timeconst is not None:
                    g.solref = [contact_timeconst, 1.0]

        # Friction. warl's terrain colliders get sim.terrain_friction (terrain.rs insert) and
        # each robot collider its MJCF geom friction (rapier3d-mjcf); rapier combines the two
        # by their average (CoefficientCombineRule::Average, its default), MuJoCo by max
        # (option fricmix). "max" keeps MuJoCo's own rule; "rapier" gives the terrain the
        # higher geom priority (MuJoCo then uses that geom's friction alone) with the value
        # rapier computes, which needs one friction for all robot geoms.
        mu = float(sim["terrain_friction"])
        rapier_mu = sorted({(r_mu + mu) / 2.0 for r_mu in robot_frictions})
        priority = 0
        if friction_rule == "rapier":
            if len(robot_frictions) != 1:
                raise UserError(
                    "--friction rapier: the robot's collision geoms have several frictions "
                    f"({sorted(robot_frictions)}); one terrain value cannot reproduce them all"
                )
            mu, priority = rapier_mu[0], 1
            mujoco_mu = [mu]
        else:
            mujoco_mu = sorted({max(r_mu, mu) for r_mu in robot_frictions})

        grid = spec.add_texture(name="warl_grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                                builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256,
                                height=256, rgb1=[0.42, 0.46, 0.5], rgb2=[0.32, 0.35, 0.38])
        floor_mat = spec.add_material(name="warl_floor", texrepeat=[2, 2], texuniform=True)
        floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = grid.name
        for i, b in enumerate(scene["terrain_boxes"]):
            lo, hi = np.asarray(b["min"], float), np.asarray(b["max"], float)
            g = spec.worldbody.add_geom(
                name=f"terrain_{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                size=(hi - lo) / 2.0, pos=(hi + lo) / 2.0,
                friction=[mu, 0.005, 0.0001], priority=priority,
                contype=TERRAIN_BIT, conaffinity=ROBOT_BIT,
            )
            if contact_timeconst is not None:
                g.solref = [contact_timeconst, 1.0]
            if hi[2] <= 1e-6:
                g.material = "warl_floor"
            else:
                g.rgba = [0.85, 0.45, 0.2, 1.0]
        spec.add_texture(name="warl_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, width=256, height=256,
                         rgb1=[0.55, 0.7, 0.85], rgb2=[0.1, 0.12, 0.15])
        spec.worldbody.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                                 pos=[0, -2, 5], dir=[0.2, 0.4, -1.0], castshadow=True)
        try:
            model = spec.compile()
        except Exception as e:  # noqa: BLE001
            raise UserError(f"robot `{r['name']}`: the scene does not compile in MuJoCo ({e})") \
                from None
        return model, {"mujoco": mujoco_mu, "rapier": rapier_mu}

    def new_data(self):
        return mujoco.MjData(self.model)

    def _settle(self, scene):
        """RobotWorld::build + EnvSpec::new: the robot at q_def, upright, base above the
        origin with its lowest foot just touching z = 0, then settle_s of PD at q_def."""
        m, d = self.model, self.new_data()
        d.qpos[self.bq:self.bq + 7] = [0, 0, 1.0, 1, 0, 0, 0]
        d.qpos[self.qadr] = self.q_def + self.qref0
        mujoco.mj_kinematics(m, d)
        lowest = min(d.geom_xpos[g][2] - self._foot_radius(g) for g in self.feet)
        d.qpos[self.bq + 2] = 1.0 - lowest + PLACEMENT_CLEARANCE_M
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        steps = round(scene["sim"]["settle_s"] / scene["sim"]["dt"])
        for _ in range(steps):
            self.pd_step(d, self.q_def)
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            raise UserError(f"robot `{scene['robot']['name']}` does not settle at q_def in MuJoCo")
        return d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy()

    def _foot_radius(self, g):
        # As RobotWorld::lowest_foot_point: a sphere's radius, 0 for another shape.
        if self.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
            return float(self.model.geom_size[g][0])
        return 0.0

    def restore(self, d):
        qpos, qvel, warm = self.snapshot
        mujoco.mj_resetData(self.model, d)  # also clears the warning counters sane() reads
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.qacc_warmstart[:] = warm
        mujoco.mj_forward(self.model, d)

    def joint_state(self, d):
        return d.qpos[self.qadr] - self.qref0, d.qvel[self.dadr]

    def pd_step(self, d, q_ref):
        """One physics step under Actuation::torque (physics.rs): the clipped PD torque, zeroed
        where a joint at its speed limit would be pushed further along its motion."""
        q, qd = self.joint_state(d)
        tau = np.clip(self.kp * (q_ref - q) - self.kd * qd, -self.tau_lim, self.tau_lim)
        tau[(np.abs(qd) >= self.vel_lim) & (tau * qd > 0)] = 0.0
        d.qfrc_applied[self.dadr] = tau
        mujoco.mj_step(self.model, d, nstep=self.substeps)

    def simulate(self, d, q_ref):
        """Env::simulate: `decimation` physics steps toward one fixed q_ref."""
        for _ in range(self.decimation):
            self.pd_step(d, q_ref)

    def base_z(self, d):
        return float(d.qpos[self.bq + 2])

    def base_pose(self, d):
        """Base position, quaternion (w, x, y, z) and rotation matrix, read from the free
        joint's qpos: after mj_step, d.xpos / d.xmat still hold the pose before the step's
        integration, qpos the pose after it."""
        p = d.qpos[self.bq:self.bq + 3].copy()
        quat = d.qpos[self.bq + 3:self.bq + 7].copy()
        quat /= np.linalg.norm(quat)
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, quat)
        return p, quat, rot.reshape(3, 3)

    def touching(self, d):
        """(feet, links) touching the terrain: the feet and the other robot geoms (Table II's
        N_contact) with an active contact, each counted once, as physics.rs counts colliders."""
        m, feet, links = self.model, set(), set()
        for c in d.contact[:d.ncon]:
            for g, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                if m.geom_contype[g] == ROBOT_BIT and m.geom_contype[other] == TERRAIN_BIT:
                    (feet if g in self.feet else links).add(int(g))
        return len(feet), len(links)

    def sane(self, d):
        """False for a non-finite state or one MuJoCo flagged (it resets such a state)."""
        w = d.warning
        bad = sum(w[k].number for k in (mujoco.mjtWarning.mjWARN_BADQACC,
                                         mujoco.mjtWarning.mjWARN_BADQPOS,
                                         mujoco.mjtWarning.mjWARN_BADQVEL))
        return bad == 0 and np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()

    def observe(self, d, step):
        """o_prop (task.rs observe): base angular velocity in the body frame, projected
        gravity, q - q_def, qd, phase variable phi = t^3 / (1 + t^3) with t in seconds.

        MuJoCo's free-joint qvel[3:6] is the angular velocity in the body's own frame (checked
        against mj_objectVelocity with flg_local = 1), warl's R^T * angvel; its qvel[0:3] is
        the world-frame linear velocity of the body origin."""
        _, _, rot = self.base_pose(d)
        w_body = d.qvel[self.bv + 3:self.bv + 6]
        g = -rot[2, :]  # R^T (0, 0, -1)
        q, qd = self.joint_state(d)
        t = step * self.policy_dt
        phi = t ** 3 / (1.0 + t ** 3)
        return np.concatenate([w_body, g, q - self.q_def, qd, [phi]]).astype(np.float32)

    def base_velocity(self, d):
        """The body-frame base linear velocity (o_priv's last entries, and what a student's
        measured odometry integrates)."""
        _, _, rot = self.base_pose(d)
        return rot.T @ d.qvel[self.bv:self.bv + 3]

    def observe_priv(self, d, target, q_target):
        """o_priv of a goal task (task.rs observe, after o_prop): the goal offset and the
        orientation error in the body frame, the 17 x 11 height scan at 0.1 m around the base
        (turned with its heading, heights relative to the base) and the body-frame linear
        velocity. Only a teacher (pi_j) reads it."""
        p, quat, rot = self.base_pose(d)
        dp = rot.T @ (target - p)
        e_vec = orientation_error(quat, q_target)
        yaw = yaw_of(rot)
        sy, cy = math.sin(yaw), math.cos(yaw)
        heights = []
        for ix in range(SCAN_X):
            px = (ix - SCAN_X // 2) * SCAN_SPACING
            for iy in range(SCAN_Y):
                py = (iy - SCAN_Y // 2) * SCAN_SPACING
                wx, wy = p[0] + cy * px - sy * py, p[1] + sy * px + cy * py
                heights.append(self.terrain.height(wx, wy) - p[2])
        v_body = rot.T @ d.qvel[self.bv:self.bv + 3]
        return np.concatenate([dp, e_vec, heights, v_body]).astype(np.float32)


# --------------------------------------------------------------------------------------------
# The policy.


class Policy:
    """An exported warl student: raw o_prop history (oldest first) and the command in, q_ref
    out (the normaliser and eq. (2) are inside the graph). Or a run's joint policy pi_j (a
    teacher: input `obs`, o_prop then o_priv), for a goal task: a diagnosis of whether a
    failure in MuJoCo is the student's or the physics', not a deployable policy."""

    def __init__(self, path, scene):
        if not os.path.isfile(path):
            raise UserError(f"policy `{path}`: no such file")
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1  # one core for the whole run, as measured
        opts.inter_op_num_threads = 1
        try:
            self.sess = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # noqa: BLE001 (onnxruntime raises its own exception types)
            raise UserError(f"policy `{path}`: onnxruntime cannot load it ({e})") from None
        meta = self.sess.get_modelmeta().custom_metadata_map
        ins = {i.name: i.shape for i in self.sess.get_inputs()}
        outs = {o.name: o.shape for o in self.sess.get_outputs()}
        r = scene["robot"]
        n, prop, cmd = len(r["joints"]), scene["obs"]["prop_dim"], scene["obs"]["command_dim"]

        def bad(why):
            return UserError(f"policy `{path}` does not fit scene `{r['name']}`/"
                             f"`{scene['task']['name']}`: {why}")

        self.teacher = "obs" in ins and "q_ref" in outs
        self.odometry = False
        self.attitude = False
        self.velocity = False
        if self.teacher:
            layout = [(x.get("name"), x.get("size")) for x in scene["obs"].get("layout", [])]
            if scene["task"]["kind"] != "goal" or layout[len(PROP_LAYOUT):] != PRIV_LAYOUT:
                raise bad("a teacher runs on goal tasks only, whose o_priv this runner builds "
                          f"as {PRIV_LAYOUT}; the scene's layout is {layout}")
            shape = ins["obs"]
            if len(shape) != 2 or (isinstance(shape[1], int) and shape[1] != prop + PRIV_DIM):
                raise bad(f"input `obs` has shape {shape}, expected [batch, {prop + PRIV_DIM}]")
            if "robot" in meta and meta["robot"] != r["name"]:
                raise bad(f"it was trained on robot `{meta['robot']}`")
            self.history, self.prop, self.cmd_dim = 1, prop, cmd
            self.task = meta.get("task")
            self.name = meta.get("policy", "joint policy")
            return
        if "o_prop_history" not in ins or "command" not in ins or "q_ref" not in outs:
            raise bad(f"expected inputs o_prop_history, command and output q_ref; it has inputs "
                      f"{sorted(ins)} and outputs {sorted(outs)} (or, for a teacher, input obs "
                      "and output q_ref)")
        h_shape, c_shape, q_shape = ins["o_prop_history"], ins["command"], outs["q_ref"]
        if len(h_shape) != 3 or len(c_shape) != 2 or len(q_shape) != 2:
            raise bad(f"input shapes {h_shape}, {c_shape} and output {q_shape} are not "
                      "[batch, history, prop], [batch, command], [batch, joints]")
        history = meta.get("history", h_shape[1])
        try:
            self.history = int(history)
        except (TypeError, ValueError):
            raise bad(f"history length {history!r} is not a number") from None
        odometry = meta.get("odometry", "off").split(":")[0]
        if odometry not in ("off", "measured", "pose"):
            raise bad(f"its odometry is {odometry!r}; this runner knows \"off\", \"measured\" "
                      "and \"pose\"")
        if odometry != "off" and scene["task"]["kind"] != "goal":
            raise bad("it integrates odometry towards a goal, and the task is not a goal task")
        self.odometry = odometry != "off"
        # `pose`: the command slot holds the attitude error after the offset.
        self.attitude = odometry == "pose"
        checks = [
            ("prop_dim", h_shape[2], meta.get("prop_dim"), prop),
            ("command_dim", c_shape[1], meta.get("command_dim"), cmd + (3 if self.attitude else 0)),
            ("joint count", q_shape[1], None, n),
        ]
        for what, dim, m_val, want in checks:
            for got in (dim, m_val):
                if got is not None and isinstance(got, (int, str)) and str(got).isdigit() \
                        and int(got) != want:
                    raise bad(f"its {what} is {got}, the scene's {want}")
        if isinstance(h_shape[1], int) and h_shape[1] != self.history:
            raise bad(f"metadata history {self.history} but input shape {h_shape}")
        if "joint_names" in meta and json.loads(meta["joint_names"]) != r["joints"]:
            raise bad(f"joint order {meta['joint_names']} differs from the scene's")
        if "q_def" in meta and not np.allclose(json.loads(meta["q_def"]), r["q_def"], atol=1e-6):
            raise bad("its q_def differs from the scene's (o_prop holds q - q_def)")
        if "robot" in meta and meta["robot"] != r["name"]:
            raise bad(f"it was trained on robot `{meta['robot']}`")
        self.task = meta.get("task")
        self.name = meta.get("policy", "?")
        self.prop, self.cmd_dim = prop, cmd + (3 if self.attitude else 0)
        # `[distill] measured_velocity`: the body-frame base velocity as a third input.
        if "base_velocity" in ins:
            v_shape = ins["base_velocity"]
            if len(v_shape) != 2 or (isinstance(v_shape[1], int) and v_shape[1] != 3) \
                    or meta.get("velocity_dim", "3") != "3":
                raise bad(f"input `base_velocity` has shape {v_shape} (metadata velocity_dim "
                          f"{meta.get('velocity_dim')!r}), expected [batch, 3]")
            self.velocity = True

    def __call__(self, history, command, priv=None, velocity=None):
        return self.run(history, command, priv, velocity)[1]

    def run(self, history, command, priv=None, velocity=None):
        """(actions, q_ref): the mean joint actions before eq. (2), and the joint targets.
        `velocity`: the body-frame base velocity, for a student that reads it."""
        if self.teacher:
            obs = np.concatenate([history[:, -1], priv], axis=1).astype(np.float32)
            return self.sess.run(["actions", "q_ref"], {"obs": obs})
        feed = {"o_prop_history": history, "command": command}
        if self.velocity:
            feed["base_velocity"] = velocity.astype(np.float32)
        return self.sess.run(["actions", "q_ref"], feed)


class Ensemble:
    """`--ensemble`: several students of one recipe (distilled with different seeds) acting as
    one: their mean actions through eq. (2), as `warl eval --ensemble` steps them. A diagnosis
    of whether a student's MuJoCo failures are its own draw's (the seeds spread 0.38-0.795 at
    timeconst 0.005) or the recipe's."""

    def __init__(self, members, scene):
        first = members[0]
        for m in members[1:]:
            if m.teacher or (m.history, m.prop, m.cmd_dim, m.odometry, m.attitude,
                             m.velocity) != (first.history, first.prop, first.cmd_dim,
                                             first.odometry, first.attitude, first.velocity):
                raise UserError("--ensemble: every member must be a student with --policy's "
                                "inputs (history, command, odometry, base velocity)")
        self.members = members
        for k in ("teacher", "odometry", "attitude", "velocity", "history", "prop", "cmd_dim",
                  "task"):
            setattr(self, k, getattr(first, k))
        self.name = f"ensemble of {len(members)} ({first.name})"
        r = scene["robot"]
        self.q_def, self.q_range, self.q_lo, self.q_hi = (
            np.asarray(r[k], np.float32) for k in ("q_def", "q_range", "q_lo", "q_hi"))
        self.lam = float(scene["sim"]["lambda_joint"])

    def __call__(self, history, command, priv=None, velocity=None):
        return self.run(history, command, priv, velocity)[1]

    def run(self, history, command, priv=None, velocity=None):
        a = np.mean([m.run(history, command, priv, velocity)[0] for m in self.members], axis=0)
        q_ref = self.q_def + self.q_range * np.clip(self.lam * a, -1.0, 1.0)
        return a, np.clip(q_ref, self.q_lo, self.q_hi).astype(np.float32)


class Imitation:
    """`--teacher`: a student's disagreement with its teacher on the states the student visits
    in MuJoCo, as `warl eval --teacher` measures it in rapier: the DAgger loss (squared action
    error before eq. (2), zero where both saturate on the same side), overall and per window
    of WINDOW policy steps from the episode's start."""

    WINDOW = 25

    def __init__(self, teacher, scene, acts=False):
        if not teacher.teacher:
            raise UserError("--teacher: expected a run's joint policy (input `obs`), got a "
                            "student")
        self.policy, self.acts = teacher, acts
        self.saturation = 1.0 / float(scene["sim"]["lambda_joint"])
        self.sums, self.counts = [], []
        self.last_actions = None

    def record(self, student_actions, history, priv, step):
        """Adds this step's error; returns the teacher's q_ref (its actions a_j stay in
        `last_actions`, for the trace)."""
        t, q_ref = self.policy.run(history, None, priv)
        self.last_actions = t
        m = self.saturation
        both = ((t >= m) & (student_actions >= m)) | ((t <= -m) & (student_actions <= -m))
        err = np.where(both, 0.0, student_actions - np.clip(t, -m, m)) ** 2
        w = (step - 1) // self.WINDOW
        while len(self.sums) <= w:
            self.sums.append(0.0)
            self.counts.append(0)
        self.sums[w] += float(err.mean(axis=1).sum())
        self.counts[w] += err.shape[0]
        return q_ref

    def report(self):
        steps = sum(self.counts)
        return {"mse": sum(self.sums) / max(steps, 1), "window_steps": self.WINDOW,
                "window_mse": [s / max(c, 1) for s, c in zip(self.sums, self.counts)],
                "steps": steps, "acting": "teacher" if self.acts else "student"}


# --------------------------------------------------------------------------------------------
# Episodes.


class Odometry:
    """warl_policy::odometry, the same integrator: the offset to p* in the body frame that a
    student distilled with `odometry = "measured"` reads in its command slot. Roll and pitch
    from the projected gravity, yaw integrated from the body rates, p += dt (u_prev + u) / 2
    with u = R v_body (yaw by the trapezoid too), both 0 at the start;
    offset = R^T (command - p)."""

    MIN_COS_PITCH = 0.1

    def __init__(self, command, dt, omega, g, v_body):
        self.command, self.dt = np.asarray(command, float), dt
        self.yaw, self.p = 0.0, np.zeros(3)
        roll, pitch = self._tilt(g)
        self.u = self._rot(0.0, roll, pitch) @ np.asarray(v_body, float)
        self.yaw_rate = self._yaw_rate(roll, pitch, omega)

    @classmethod
    def _yaw_rate(cls, roll, pitch, omega):
        return (math.sin(roll) * float(omega[1]) + math.cos(roll) * float(omega[2])) \
            / max(math.cos(pitch), cls.MIN_COS_PITCH)

    @staticmethod
    def _tilt(g):
        g = np.asarray(g, float) / max(float(np.linalg.norm(g)), 1e-6)
        return math.atan2(-g[1], -g[2]), math.asin(min(1.0, max(-1.0, g[0])))

    @staticmethod
    def _rot(yaw, roll, pitch):
        return yaw_matrix(yaw) @ axis_matrix(1, pitch) @ axis_matrix(0, roll)

    def update(self, omega, g, v_body):
        roll, pitch = self._tilt(g)
        rate = self._yaw_rate(roll, pitch, omega)
        self.yaw += self.dt * 0.5 * (self.yaw_rate + rate)
        self.yaw_rate = rate
        u = self._rot(self.yaw, roll, pitch) @ np.asarray(v_body, float)
        self.p += self.dt * 0.5 * (self.u + u)
        self.u = u

    def offset(self, g):
        return self._rot(self.yaw, *self._tilt(g)).T @ (self.command - self.p)

    def attitude_error(self, g):
        """The rotation vector (shortest arc) of R^T, R = Rz(yaw) Ry(pitch) Rx(roll): o_priv's
        orientation error to q* (upright at the start heading) as `odometry = "pose"` reads it
        (warl_policy::odometry attitude_error)."""
        roll, pitch = self._tilt(g)
        sr, cr = math.sin(roll / 2), math.cos(roll / 2)
        sp, cp = math.sin(pitch / 2), math.cos(pitch / 2)
        sy, cy = math.sin(self.yaw / 2), math.cos(self.yaw / 2)
        w = cy * cp * cr + sy * sp * sr
        v = -np.array([cy * cp * sr - sy * sp * cr, cy * sp * cr + sy * cp * sr,
                       sy * cp * cr - cy * sp * sr])
        if w < 0:
            w, v = -w, -v
        n = float(np.linalg.norm(v))
        return v * (2.0 * math.atan2(n, w) / n) if n > 1e-12 else np.zeros(3)

    def slot(self, g, attitude=False):
        """What the student's command slot holds: the offset, then with `attitude` the
        attitude error."""
        off = self.offset(g)
        return np.concatenate([off, self.attitude_error(g)]) if attitude else off


def axis_matrix(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    if axis == 0:
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def yaw_matrix(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def plan_episodes(world, scene, n, seed):
    """Env::reset + sample_target + perturb_start for n episodes, drawn in episode order
    (so results do not depend on the batch size): stay or go, the target, the command and
    the start velocity."""
    t, z_star = scene["task"], float(scene["robot"]["z_star"])
    rng = np.random.default_rng(seed)
    sx, sy = float(world.start_p[0]), float(world.start_p[1])
    start = np.array([sx, sy, world.terrain.height(sx, sy) + z_star])
    yaw = world.start_yaw
    c, s = math.cos(-yaw), math.sin(-yaw)
    plans = []
    noise = float(t["reset_velocity_noise_m_s"])
    for _ in range(n):
        stay = rng.random() < t["stay_probability"]
        if stay:
            p = start.copy()
        else:
            x = sx + float(t["goal_distance"])
            p = np.array([x, sy, world.terrain.height(x, sy) + z_star])
        dp = p - start
        command = np.array([c * dp[0] - s * dp[1], s * dp[0] + c * dp[1], dp[2]])
        v = rng.uniform(-noise, noise, 2) if noise > 0 else np.zeros(2)
        plans.append({"stay": bool(stay), "target": p, "command": command, "v0": v})
    return plans


def run_episodes(world, policy, scene, plans, batch, record_first, trace=None, imitation=None):
    """Runs the planned episodes, `batch` MjData at a time with one policy call per step.
    Returns one result per episode and, with record_first, the first episode's qpos at its
    start and after every policy step (for rendering). With `imitation` (an Imitation), its
    teacher is run beside the policy on every state."""
    task = scene["task"]
    steps = int(task["episode_steps"])
    fall_z = float(world.start_p[2]) - float(scene["sim"]["fall_depth"])
    tol_p = float(task["success_position_m"])
    tol_r = math.radians(float(task["success_orientation_deg"]))
    q_target = yaw_quat(world.start_yaw)
    datas = [world.new_data() for _ in range(min(batch, len(plans)))]
    results, frames = [None] * len(plans), []
    for b0 in range(0, len(plans), batch):
        idx = list(range(b0, min(b0 + batch, len(plans))))
        k = len(idx)
        hist = np.zeros((k, policy.history, policy.prop), np.float32)
        cmd = np.zeros((k, policy.cmd_dim), np.float32)
        cmd[:, :3] = np.stack([plans[i]["command"] for i in idx])
        need_priv = policy.teacher or imitation is not None
        priv = np.zeros((k, PRIV_DIM), np.float32) if need_priv else None
        odo = [None] * k
        vel = np.zeros((k, 3), np.float32)
        for e, i in enumerate(idx):
            d = datas[e]
            world.restore(d)
            d.qvel[world.bv:world.bv + 2] += plans[i]["v0"]  # a rigid motion of the robot
            mujoco.mj_forward(world.model, d)
            hist[e, :] = world.observe(d, 0)  # every slot holds the first o_prop
            vel[e] = world.base_velocity(d)
            if policy.odometry:
                o = hist[e, -1]
                odo[e] = Odometry(plans[i]["command"], world.policy_dt, o[0:3], o[3:6],
                                  world.base_velocity(d))
                cmd[e] = odo[e].slot(hist[e, -1, 3:6], policy.attitude)
            if priv is not None:
                priv[e] = world.observe_priv(d, plans[i]["target"], q_target)
        record = record_first and b0 == 0
        if record:
            frames.append(datas[0].qpos.copy())
        active = np.ones(k, bool)
        fell = np.zeros(k, bool)
        broke = np.zeros(k, bool)
        peak = np.full(k, -np.inf)
        length = np.zeros(k, int)
        # As `warl eval`'s `motion`: the targets' change per step (from q_def, as rapier's
        # reset) and the highest joint speed at a policy step.
        prev_q_ref = np.tile(world.q_def, (k, 1))
        target_change = np.zeros(k)
        peak_qd = np.zeros(k)
        for step in range(1, steps + 1):
            act = np.flatnonzero(active)
            p_act = None if priv is None else priv[act]
            actions, q_ref = policy.run(hist[act], cmd[act], p_act, vel[act])
            q_ref = q_ref.astype(float)
            if imitation is not None:
                teacher_q = imitation.record(actions, hist[act], p_act, step)
                if imitation.acts:
                    q_ref = teacher_q.astype(float)
            if trace is not None and b0 == 0 and active[0]:
                # As `warl eval --trace`: the o_prop the policy read, the base, its q_ref.
                feet, links = world.touching(datas[0])
                row = {"step": step - 1,
                       "base_pos_m": world.base_pose(datas[0])[0].tolist(),
                       "feet_in_contact": feet,
                       "link_contacts": links,
                       "o_prop": hist[0, -1].tolist(),
                       "joint_targets": q_ref[0].tolist(),
                       "joint_actions": actions[0].tolist()}
                if not policy.teacher:
                    row["command"] = cmd[0].tolist()
                    if policy.velocity:
                        row["base_velocity"] = vel[0].tolist()
                if imitation is not None:
                    row["teacher_actions"] = imitation.last_actions[0].tolist()
                trace.append(row)
            for e, qr in zip(act, q_ref):
                d = datas[e]
                target_change[e] += float(((qr - prev_q_ref[e]) ** 2).sum())
                prev_q_ref[e] = qr
                world.simulate(d, qr)
                peak_qd[e] = max(peak_qd[e], float(np.abs(d.qvel[world.dadr]).max()))
                length[e] = step
                if not world.sane(d):
                    broke[e] = fell[e] = True
                    active[e] = False
                    continue
                z = world.base_z(d)
                peak[e] = max(peak[e], z)
                if z < fall_z:
                    fell[e] = True
                    active[e] = False
                elif step < steps:
                    hist[e, :-1] = hist[e, 1:]
                    hist[e, -1] = world.observe(d, step)
                    vel[e] = world.base_velocity(d)
                    if odo[e] is not None:
                        o = hist[e, -1]
                        odo[e].update(o[0:3], o[3:6], world.base_velocity(d))
                        cmd[e] = odo[e].slot(o[3:6], policy.attitude)
                    if priv is not None:
                        priv[e] = world.observe_priv(d, plans[idx[e]]["target"], q_target)
            if record and length[0] == step:
                frames.append(datas[0].qpos.copy())
            if not active.any():
                break
        for e, i in enumerate(idx):
            d = datas[e]
            p_star = plans[i]["target"]
            if broke[e]:
                err, ang = float("nan"), float("nan")
                offset = [float("nan")] * 3
            else:
                p, quat, _ = world.base_pose(d)
                err = float(np.linalg.norm(p - p_star))
                ang = rotation_angle(quat, q_target)
                offset = (p - p_star).tolist()
            # task.rs success, judged on the state at the time-out; a fall is a failure.
            failure = failure_reason(fell[e], broke[e], err, tol_p, ang, tol_r)
            ok = failure is None
            results[i] = {"stay": plans[i]["stay"], "success": bool(ok),
                          "terminated": bool(fell[e]), "non_finite": bool(broke[e]),
                          "length": int(length[e]), "peak_z": float(peak[e]),
                          "final_position_error_m": err,
                          "final_orientation_error_deg": math.degrees(ang),
                          "final_offset_m": offset,
                          "target_change_rad2": float(target_change[e]),
                          "peak_joint_speed_rad_s": float(peak_qd[e]),
                          "failure": failure}
    return results, frames


FAILURES = ("fell", "non_finite", "position", "orientation", "position_and_orientation")


def failure_reason(fell, broke, err, tol_p, ang, tol_r):
    """Why an episode failed, as sim/src/task.rs's Failure names it for a goal task: `fell`,
    `non_finite`, `position` (only the distance to p* is at or over success_position_m),
    `orientation` (only the angle to the target attitude is at or over
    success_orientation_deg) or `position_and_orientation`; None for a success."""
    if broke:
        return "non_finite"
    if fell:
        return "fell"
    far, turned = not err < tol_p, not ang < tol_r
    if far and turned:
        return "position_and_orientation"
    if far:
        return "position"
    if turned:
        return "orientation"
    return None


def failure_reasons(results, stay=False):
    """Counts of the goal episodes' failure reasons (see failure_reason), or of the stay
    episodes' with stay=True, as `warl eval`'s goal_failure_reasons / stay_failure_reasons."""
    out = {k: 0 for k in FAILURES}
    for r in results:
        if r["stay"] == stay and r["failure"] is not None:
            out[r["failure"]] += 1
    return out


def stats(values):
    v = [x for x in values if math.isfinite(x)]
    if not v:
        return None
    return {"min": min(v), "mean": sum(v) / len(v), "max": max(v)}


def summarise(results, scene, world, args, wall_s, episodes_s, policy):
    def rate(sel):
        sel = list(sel)
        return (sum(r["success"] for r in sel) / len(sel) if sel else 0.0), len(sel)

    def goal_split(key):
        # As `warl eval`: over the goal episodes, successes and failures apart.
        return {name: stats(r[key] for r in results if not r["stay"] and r["success"] == ok)
                for name, ok in (("goal_success", True), ("goal_failure", False))}

    n = len(results)
    all_rate, _ = rate(results)
    goal_rate, ng = rate(r for r in results if not r["stay"])
    stay_rate, ns = rate(r for r in results if r["stay"])
    errs = [r["final_position_error_m"] for r in results
            if math.isfinite(r["final_position_error_m"])]
    out = {
        "engine": f"mujoco {mujoco.__version__}",
        "task": scene["task"]["name"],
        "robot": scene["robot"]["name"],
        "episodes": n,
        "success_rate": all_rate,
        "goal_success_rate": goal_rate,
        "stay_success_rate": stay_rate,
        "goal_episodes": ng,
        "stay_episodes": ns,
        "terminated_rate": sum(r["terminated"] for r in results) / n,
        "peak_base_height_m": goal_split("peak_z"),
        "final_position_error_m": goal_split("final_position_error_m"),
        "mean_final_position_error_m": sum(errs) / len(errs) if errs else None,
        "final_orientation_error_deg": goal_split("final_orientation_error_deg"),
        "goal_failure_reasons": failure_reasons(results),
        "stay_failure_reasons": failure_reasons(results, stay=True),
        "motion": {
            "target_change_rad2_per_step": (sum(r["target_change_rad2"] for r in results)
                                            / max(1, sum(r["length"] for r in results))),
            "peak_joint_speed_rad_s": stats(r["peak_joint_speed_rad_s"] for r in results),
        },
        "seed": args.seed,
        "wall_s": round(wall_s, 3),
        "episodes_wall_s": round(episodes_s, 3),
        "policy_steps": sum(r["length"] for r in results),
        "non_finite_episodes": sum(r["non_finite"] for r in results),
        "reset_velocity_noise_m_s": scene["task"]["reset_velocity_noise_m_s"],
        "friction_rule": args.friction,
        "contact_timeconst_s": args.contact_timeconst,
        "limit_timeconst_s": args.limit_timeconst,
        "armature": args.armature,
        "noslip_iterations": args.noslip_iterations,
        "cone": args.cone,
        "impratio": args.impratio,
        "substeps": args.substeps,
        "contact_friction": world.contact_friction,
        "policy": policy.name,
        "policy_task": policy.task,
        "start_height_m": {"mujoco": float(world.start_p[2]),
                           "rapier": _rapier_start_z(scene)},
    }
    if args.envs_note:
        out["envs_note"] = envs_note(world)
    return out


def _rapier_start_z(scene):
    try:
        return float(scene["start_rapier"]["base_pos"][2])
    except (KeyError, IndexError, TypeError):
        return None


# --------------------------------------------------------------------------------------------
# Rendering.


def render(world, frames, video, filmstrip, fps):
    """Renders the recorded qpos frames with a camera beside the robot (at -y, looking along
    +y, so forward motion runs left to right and a jump shows its height)."""
    m = world.model
    d = world.new_data()
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.azimuth, cam.elevation, cam.distance = 90.0, -12.0, 2.4
    try:
        renderer = mujoco.Renderer(m, RENDER_H, RENDER_W)
    except Exception as e:  # noqa: BLE001 (no GL context: say so instead of a traceback)
        raise UserError(f"offscreen rendering failed (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): "
                        f"{e}") from None
    images = []
    for qpos in frames:
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        p = d.xpos[world.base]
        cam.lookat[:] = [p[0], p[1], 0.4]
        renderer.update_scene(d, cam)
        images.append(renderer.render().copy())
    renderer.close()
    if video:
        import imageio.v2 as imageio

        with imageio.get_writer(video, fps=fps, codec="libx264", macro_block_size=16,
                                quality=7) as w:
            for im in images:
                w.append_data(im)
    if filmstrip:
        from PIL import Image, ImageDraw

        picks = np.linspace(0, len(images) - 1, min(FILMSTRIP_FRAMES, len(images))).round()
        strip = Image.new("RGB", (RENDER_W * len(picks), RENDER_H))
        for k, i in enumerate(picks.astype(int)):
            tile = Image.fromarray(images[i])
            ImageDraw.Draw(tile).text((8, 6), f"t = {i * world.policy_dt:.2f} s",
                                      fill=(255, 255, 255))
            strip.paste(tile, (k * RENDER_W, 0))
        strip.save(filmstrip)


# --------------------------------------------------------------------------------------------
# Commands.


def trace_script(path, world):
    """`--replay`: a `warl eval --trace` episode's joint targets as an open-loop script, with
    rapier's base heights and joint positions (o_prop holds q - q_def) to compare. The episode
    should start where the cross-check does (from rest, no start noise: the settled stand);
    `rapier_start_height_m` against `mujoco_start_height_m` says whether it did."""
    try:
        rows = [json.loads(line) for line in open(path) if line.startswith("{")]
    except (OSError, ValueError) as e:
        raise UserError(f"--replay {path}: {e}") from e
    if not rows:
        raise UserError(f"--replay {path}: no trace rows (write one with `warl eval --trace`)")
    nj = len(world.q_def)
    for k, r in enumerate(rows):
        for key in ("joint_targets", "base_height_m", "o_prop"):
            if key not in r:
                raise UserError(f"--replay {path}: row {k} has no `{key}`")
        if len(r["joint_targets"]) != nj or len(r["o_prop"]) < 6 + nj:
            raise UserError(f"--replay {path}: row {k} is not for a robot with {nj} joints")
    return {"name": f"replay {os.path.basename(path)}",
            "q_ref": [r["joint_targets"] for r in rows],
            "base_height": [r["base_height_m"] for r in rows],
            "q": [(np.asarray(r["o_prop"][6:6 + nj], float) + world.q_def).tolist()
                  for r in rows]}


def cross_check(world, scene):
    """The scene's open-loop scripts (`warl scene --open-loop`) from the settled start, no
    noise: MuJoCo's base height at the start of each policy step against rapier's."""
    scripts = scene.get("open_loop")
    if not scripts:
        raise UserError("the scene has no `open_loop` scripts: write it with "
                        "`warl scene --task T --robot R --open-loop`")
    d = world.new_data()
    rows = []
    for s in scripts:
        world.restore(d)
        heights, qs, omegas = [], [], []
        # The odometry a `measured` student reads, against MuJoCo's own offset to a point 1 m
        # ahead of the start, in the body frame (o_priv's goal offset).
        p0, _, _ = world.base_pose(d)
        target = p0 + yaw_matrix(world.start_yaw) @ np.array([1.0, 0.0, 0.0])
        o = world.observe(d, 0)
        odo = Odometry([1.0, 0.0, 0.0], world.policy_dt, o[0:3], o[3:6], world.base_velocity(d))
        odo_err, att_err = 0.0, 0.0
        q_target = yaw_quat(world.start_yaw)
        for step, q_ref in enumerate(s["q_ref"]):
            heights.append(world.base_z(d))
            qs.append(d.qpos[world.qadr].copy())
            omegas.append(d.qvel[world.bv + 3:world.bv + 6].copy())
            world.simulate(d, np.asarray(q_ref, float))
            o = world.observe(d, step + 1)
            odo.update(o[0:3], o[3:6], world.base_velocity(d))
            p, quat, rot = world.base_pose(d)
            odo_err = max(odo_err, float(np.abs(odo.offset(o[3:6]) - rot.T @ (target - p)).max()))
            # `pose`'s attitude error against o_priv's orientation error.
            att_err = max(att_err, float(np.abs(odo.attitude_error(o[3:6])
                                                - orientation_error(quat, q_target)).max()))
        mj, rp = np.asarray(heights), np.asarray(s["base_height"], float)
        if len(mj) != len(rp):
            raise UserError(f"open-loop script `{s['name']}`: {len(s['q_ref'])} q_ref rows "
                            f"but {len(rp)} base heights")
        diff = np.abs(mj - rp)
        apart = np.flatnonzero(diff > CROSS_CHECK_TOL_M)
        rows.append({
            "name": s["name"],
            # A script that is not asserted is measured only (not part of `ok`).
            "asserted": bool(s.get("asserted", True)),
            "max_abs_diff_m": float(diff.max()),
            "mean_abs_diff_m": float(diff.mean()),
            # Where they part: the largest |dz| in each 25-step window, and the first step
            # past the tolerance (null: never).
            "max_abs_diff_m_per_25_steps": [float(diff[k:k + 25].max())
                                            for k in range(0, len(diff), 25)],
            "first_step_apart": int(apart[0]) if len(apart) else None,
            "mujoco_peak_m": float(mj.max()),
            "rapier_peak_m": float(rp.max()),
            "mujoco_start_height_m": float(mj[0]),
            "rapier_start_height_m": float(rp[0]),
            "odometry_max_abs_err_m": odo_err,
            "odometry_attitude_max_abs_err_rad": att_err,
        })
        if s.get("q"):  # the joints' PD response, step by step (scenes before it had none)
            dq = np.abs(np.asarray(qs) - np.asarray(s["q"], float))
            rows[-1]["max_abs_joint_diff_rad"] = float(dq.max())
            rows[-1]["mean_abs_joint_diff_rad"] = float(dq.mean())
            # How far the joints move per policy step (as `motion`'s target change: the sum
            # over joints of the squared change, averaged over steps), in each engine, and how
            # much the targets do: for `dither` their ratio is each engine's gain at the
            # policy's Nyquist rate.
            def per_step(x):
                return float((np.diff(np.asarray(x, float), axis=0) ** 2).sum(1).mean())
            rows[-1]["joint_change_rad2"] = {"mujoco": per_step(qs), "rapier": per_step(s["q"]),
                                             "targets": per_step(s["q_ref"])}
        if s.get("omega"):  # the base's rocking: its angular velocity's RMS, roll pitch yaw
            def rms(x):
                return np.sqrt((np.asarray(x, float) ** 2).mean(0)).tolist()
            rows[-1]["base_omega_rms_rad_s"] = {"mujoco": rms(omegas), "rapier": rms(s["omega"])}
    out = {"cross_check": rows, "engine": f"mujoco {mujoco.__version__}"}
    sr = scene.get("start_rapier")
    if sr:
        out["settled"] = {
            "mujoco_base_pos": [float(x) for x in world.start_p],
            "rapier_base_pos": sr["base_pos"],
            "mujoco_base_quat_wxyz": [float(x) for x in world.start_quat],
            "rapier_base_quat_wxyz": sr["base_quat_wxyz"],
            "max_abs_joint_diff_rad": float(np.abs(world.start_q - np.asarray(sr["q"])).max()),
        }
    out["tolerance_m"] = CROSS_CHECK_TOL_M
    out["ok"] = all(r["max_abs_diff_m"] <= CROSS_CHECK_TOL_M
                    and r["odometry_max_abs_err_m"] <= CROSS_CHECK_TOL_M
                    and r["odometry_attitude_max_abs_err_rad"] <= CROSS_CHECK_TOL_RAD
                    for r in rows if r["asserted"])
    return out


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", required=True, help="`warl scene` JSON (warl-scene-v1)")
    p.add_argument("--policy", help="exported student policy (.onnx)")
    p.add_argument("--ensemble", nargs="+", metavar="ONNX",
                   help="more students of --policy's recipe: all act as one, their actions "
                        "averaged (a diagnosis, not a deployable file; `warl eval --ensemble`)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument("--json", action="store_true", help="print one JSON line only")
    p.add_argument("--video", help="render the first episode to this .mp4")
    p.add_argument("--filmstrip", help="render ~8 frames of the first episode to this .png")
    p.add_argument("--envs-note", action="store_true",
                   help="add to the output how the MuJoCo environment differs from warl's")
    p.add_argument("--cross-check", action="store_true",
                   help="compare the scene's open-loop scripts with rapier instead of a policy")
    p.add_argument("--replay", help="with --cross-check: replay this `warl eval --trace` "
                                    "episode's joint targets open loop instead of the scene's "
                                    "scripts (where a learned motion's physics part)")
    p.add_argument("--friction", choices=["max", "rapier"], default="max",
                   help="terrain friction: MuJoCo's max rule (default) or rapier's average")
    p.add_argument("--contact-timeconst", type=float, default=None,
                   help="MuJoCo contact solref time constant, s (default MuJoCo's 0.02; "
                        "smaller is stiffer, at least 2 x dt / substeps)")
    p.add_argument("--limit-timeconst", type=float, default=None,
                   help="MuJoCo joint-limit solref time constant, s (default MuJoCo's 0.02; "
                        "smaller is a harder stop, at least 2 x dt / substeps)")
    p.add_argument("--noslip-iterations", type=int, default=0,
                   help="MuJoCo noslip solver iterations (default 0, MuJoCo's): no tangential "
                        "creep of loaded contacts, as rapier's friction")
    p.add_argument("--cone", choices=["pyramidal", "elliptic"], default="pyramidal",
                   help="MuJoCo friction cone (default pyramidal, MuJoCo's; Menagerie's Go2 uses "
                        "elliptic)")
    p.add_argument("--impratio", type=float, default=1.0,
                   help="MuJoCo's frictional-to-normal constraint impedance ratio (default 1, "
                        "MuJoCo's; Menagerie's Go2 uses 100 with elliptic cones)")
    p.add_argument("--armature", type=float, default=None,
                   help="set MuJoCo's armature (reflected rotor inertia, kg m^2) on every hinge "
                        "(default: the MJCF's; warl's robot files have none): a diagnosis")
    p.add_argument("--substeps", type=int, default=1,
                   help="MuJoCo steps per warl physics step dt, under the torque the PD law "
                        "computed at its start (default 1: MuJoCo's timestep is dt)")
    p.add_argument("--trace", help="write the first episode step by step to this .jsonl "
                                   "(base position, raw o_prop, q_ref: as `warl eval --trace`)")
    p.add_argument("--teacher", help="a run's joint policy (ONNX, `warl export` of the run): "
                                     "run it beside the student on every MuJoCo state and "
                                     "report their disagreement (`imitation`, as `warl eval "
                                     "--teacher`)")
    p.add_argument("--teacher-acts", action="store_true",
                   help="with --teacher: the teacher acts, the student only watches (the "
                        "imitation error on the teacher's states; success is the teacher's)")
    p.add_argument("--episodes-out", help="write one JSON line per episode to this .jsonl "
                                          "(stay or go, success, failure reason, final offset "
                                          "to p*, final orientation error, peak height)")
    p.add_argument("--batch", type=int, default=50,
                   help="episodes stepped together (one policy call per step for all)")
    a = p.parse_args(argv)
    if a.replay and not a.cross_check:
        p.error("--replay needs --cross-check")
    if not a.cross_check and not a.policy:
        p.error("--policy is required (or --cross-check)")
    if a.episodes < 1 or a.batch < 1:
        p.error("--episodes and --batch must be at least 1")
    if a.contact_timeconst is not None and not a.contact_timeconst > 0:
        p.error("--contact-timeconst must be > 0")
    if a.armature is not None and not a.armature >= 0:
        p.error("--armature must be >= 0")
    if a.limit_timeconst is not None and not a.limit_timeconst > 0:
        p.error("--limit-timeconst must be > 0")
    if a.substeps < 1:
        p.error("--substeps must be >= 1")
    if a.noslip_iterations < 0:
        p.error("--noslip-iterations must be >= 0")
    if not a.impratio >= 1.0:
        p.error("--impratio must be >= 1 (MuJoCo clamps smaller values to 1)")
    return a


def world_from_args(scene, args):
    """The World the command line asks for (the physics flags, one place)."""
    return World(scene, args.friction, args.contact_timeconst, args.noslip_iterations,
                 args.substeps, args.limit_timeconst, args.armature, args.cone, args.impratio)


def main(argv):
    t0 = time.perf_counter()
    args = parse_args(argv)
    scene = load_scene(args.scene)
    if args.cross_check:
        world = world_from_args(scene, args)
        if args.replay:
            scene = {**scene, "open_loop": [trace_script(args.replay, world)]}
        out = cross_check(world, scene)
        out["friction_rule"] = args.friction
        out["noslip_iterations"] = args.noslip_iterations
        out["cone"] = args.cone
        out["impratio"] = args.impratio
        out["substeps"] = args.substeps
        out["contact_friction"] = world.contact_friction
        out["wall_s"] = round(time.perf_counter() - t0, 3)
        if args.envs_note:
            out["envs_note"] = envs_note(world)
        if args.json:
            print(json.dumps(out))
        else:
            for r in out["cross_check"]:
                print(f"{r['name']}: max |dz| {r['max_abs_diff_m']:.4f} m, mean "
                      f"{r['mean_abs_diff_m']:.4f} m; peak mujoco {r['mujoco_peak_m']:.3f} / "
                      f"rapier {r['rapier_peak_m']:.3f} m; start {r['mujoco_start_height_m']:.3f}"
                      f" / {r['rapier_start_height_m']:.3f} m"
                      + ("" if r["asserted"] else " (reported, not asserted)"))
            print("ok" if out["ok"] else "FAIL: a base height or odometry difference above "
                  f"{CROSS_CHECK_TOL_M} m (attitude: {CROSS_CHECK_TOL_RAD} rad)")
        return 0 if out["ok"] else 1

    kind = scene["task"]["kind"]
    if kind != "goal":
        raise UserError(f"task `{scene['task']['name']}` is of kind `{kind}`: not supported yet "
                        "(goal tasks only; --cross-check works for any task)")
    policy = Policy(args.policy, scene)
    if args.ensemble:
        if policy.teacher:
            raise UserError("--ensemble: --policy is a joint policy; an ensemble is of students")
        policy = Ensemble([policy] + [Policy(p, scene) for p in args.ensemble], scene)
    if policy.task and policy.task != scene["task"]["name"]:
        print(f"sim2sim: warning: policy `{args.policy}` was trained on task `{policy.task}`,"
              f" the scene is `{scene['task']['name']}`", file=sys.stderr)
    world = world_from_args(scene, args)
    plans = plan_episodes(world, scene, args.episodes, args.seed)
    t1 = time.perf_counter()
    record = bool(args.video or args.filmstrip)
    trace = [] if args.trace else None
    if args.teacher_acts and not args.teacher:
        raise UserError("--teacher-acts needs --teacher")
    imitation = (Imitation(Policy(args.teacher, scene), scene, args.teacher_acts)
                 if args.teacher else None)
    if imitation is not None and policy.teacher:
        raise UserError("--teacher: the policy is a joint policy already; give a student")
    results, frames = run_episodes(world, policy, scene, plans, args.batch, record, trace,
                                   imitation)
    episodes_s = time.perf_counter() - t1
    if trace is not None:
        with open(args.trace, "w") as f:
            for row in trace:
                f.write(json.dumps(row) + "\n")
    if args.episodes_out:
        with open(args.episodes_out, "w") as f:
            for k, r in enumerate(results):
                f.write(json.dumps({"episode": k, **r}) + "\n")
    if record:
        render(world, frames, args.video, args.filmstrip, fps=round(1.0 / world.policy_dt))
    out = summarise(results, scene, world, args, time.perf_counter() - t0, episodes_s, policy)
    if imitation is not None:
        out["imitation"] = imitation.report()
    if args.json:
        print(json.dumps(out))
    else:
        o = out
        print(f"mujoco {mujoco.__version__}: success {o['success_rate']:.3f} over "
              f"{o['episodes']} episodes (goal {o['goal_success_rate']:.3f} of "
              f"{o['goal_episodes']}, stay {o['stay_success_rate']:.3f} of {o['stay_episodes']}),"
              f" terminated {o['terminated_rate']:.3f}, {o['wall_s']:.1f} s")
        for line in out.get("envs_note", []):
            print(f"  note: {line}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except UserError as e:
        print(f"sim2sim: {e}", file=sys.stderr)
        sys.exit(2)
