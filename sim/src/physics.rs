//! One robot in one rapier world: loading the MJCF, explicit PD torques, the torso wrench,
//! joint state, contacts, and snapshot resets.
//!
//! Joint torques are computed by us (tau = kp (q_ref - q) - kd qdot, clipped to the torque
//! limit, as Isaac Gym's `set_dof_actuation_force_tensor` path the paper uses) and applied as
//! equal and opposite torques on the child and parent links, which works the same for
//! impulse and multibody joints. State is read back from the link poses for the same reason.

use std::sync::Arc;

use rapier3d::prelude::*;
use rapier3d_mjcf::{MjcfLoaderOptions, MjcfMultibodyOptions, MjcfRobot, MjcfRobotHandles};

use crate::config::{JointModel, RobotConfig, SimParams};
use crate::math::{hinge_angle, wrap_pi};
use crate::terrain::Terrain;
use crate::wrench::Wrench;
use crate::SimError;

const ROBOT_GROUP: Group = Group::GROUP_1;
const TERRAIN_GROUP: Group = Group::GROUP_2;

/// A revolute joint's attachment, read once from the MJCF.
#[derive(Debug, Clone)]
pub struct JointInfo {
    pub name: String,
    pub parent: RigidBodyHandle,
    pub child: RigidBodyHandle,
    /// Joint frame in the parent's and the child's local space; the hinge axis is local x.
    pub frame1: Pose,
    pub frame2: Pose,
    pub lower: f32,
    pub upper: f32,
}

/// Handles into a world built by [`RobotWorld::build`]; valid in every clone of it.
#[derive(Debug, Clone)]
pub struct RobotHandles {
    pub torso: RigidBodyHandle,
    pub bodies: Vec<RigidBodyHandle>,
    /// In action order.
    pub joints: Vec<JointInfo>,
    pub foot_colliders: Vec<ColliderHandle>,
    /// Robot colliders that are not feet: their terrain contacts count as collisions.
    pub link_colliders: Vec<ColliderHandle>,
    /// The terrain's foothold colliders (IslandTraverse; empty elsewhere).
    pub foothold_colliders: Vec<ColliderHandle>,
    pub total_mass: f32,
}

/// The parts of a world that change while stepping; cloning them is a full reset.
#[derive(Clone)]
pub struct Snapshot {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
}

/// The loader's handle tables, kept while building (keyframes need them).
enum Inserted {
    Impulse(MjcfRobotHandles<ImpulseJointHandle>),
    Multibody(MjcfRobotHandles<Option<MultibodyJointHandle>>),
}

impl Inserted {
    fn bodies(&self) -> Vec<Option<rapier3d_mjcf::MjcfBodyHandle>> {
        match self {
            Inserted::Impulse(h) => h.bodies.clone(),
            Inserted::Multibody(h) => h.bodies.clone(),
        }
    }
}

/// One robot collider seen in a view plane ([`RobotWorld::outlines`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Outline {
    /// Convex outline in the plane's (right, up) coordinates (m).
    pub points: Vec<[f32; 2]>,
    pub foot: bool,
    /// Attached to the torso (the trunk).
    pub torso: bool,
    /// Position of the collider's centre toward the viewer (m): larger is nearer.
    pub depth: f32,
}

/// One robot on one terrain.
pub struct RobotWorld {
    pub world: PhysicsWorld,
    pub handles: Arc<RobotHandles>,
    /// Unwrapped joint angles of the last read (revolute ranges can exceed pi).
    last_q: Vec<f32>,
    /// rapier quarantined a body (non-finite pose or velocity) since the last reset; the
    /// quarantine list itself only covers the latest step.
    quarantined: bool,
}

/// Per-joint actuation arrays, in action order.
#[derive(Debug, Clone)]
pub struct Actuation {
    pub kp: Vec<f32>,
    pub kd: Vec<f32>,
    pub torque_limits: Vec<f32>,
    pub velocity_limits: Vec<f32>,
}

impl Actuation {
    pub fn from_robot(r: &RobotConfig) -> Self {
        Self {
            kp: r.kp.clone(),
            kd: r.kd.clone(),
            torque_limits: r.torque_limits.clone(),
            velocity_limits: r.velocity_limits.clone(),
        }
    }

    /// PD torque with the torque limit and the speed limit (a motor at its speed limit
    /// cannot push further in the direction of motion).
    #[inline]
    pub fn torque(&self, j: usize, q_ref: f32, q: f32, qd: f32) -> f32 {
        self.torque_with_strength(j, q_ref, q, qd, 1.0)
    }

    /// [`Self::torque`] with the PD term scaled by `strength` before the limits
    /// (legged_gym's motor strength; 1.0 is exactly [`Self::torque`]).
    #[inline]
    pub fn torque_with_strength(
        &self,
        j: usize,
        q_ref: f32,
        q: f32,
        qd: f32,
        strength: f32,
    ) -> f32 {
        let lim = self.torque_limits[j];
        let mut tau = (strength * (self.kp[j] * (q_ref - q) - self.kd[j] * qd)).clamp(-lim, lim);
        if qd.abs() >= self.velocity_limits[j] && tau * qd > 0.0 {
            tau = 0.0;
        }
        tau
    }
}

/// The solver settings of `configs/sim.toml` (one place for both world constructors).
fn set_integration_parameters(p: &mut IntegrationParameters, sim: &SimParams) {
    p.dt = sim.dt;
    p.num_solver_iterations = sim.solver_iterations;
    p.num_internal_stabilization_iterations = sim.stabilization_iterations;
    p.warmstart_joints = sim.warmstart_joints;
}

fn sim_err(reason: impl Into<String>) -> SimError {
    SimError::Robot(reason.into())
}

impl RobotWorld {
    /// Builds the terrain and the robot at `q` (action order) with the base at the origin,
    /// its lowest foot just touching z = 0.
    pub fn build(
        robot: &RobotConfig,
        sim: &SimParams,
        terrain: &Terrain,
        q: &[f32],
    ) -> Result<Self, SimError> {
        let options = MjcfLoaderOptions {
            disable_joint_motors: true,
            ..Default::default()
        };
        let (mut mjcf, _model) = MjcfRobot::from_str(&robot.mjcf_text, options, ".")
            .map_err(|e| sim_err(format!("MJCF of robot `{}`: {e:#}", robot.name)))?;
        let keep = mjcf.clone();
        let total_mass: f32 = mjcf.bodies.iter().map(|b| b.mass).sum();

        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        set_integration_parameters(&mut world.integration_parameters, sim);

        let body_of = |name: &str| {
            mjcf.body_name_to_idx.get(name).copied().ok_or_else(|| {
                sim_err(format!(
                    "robot `{}`: no body named `{name}` in the MJCF",
                    robot.name
                ))
            })
        };
        let torso_idx = body_of(&robot.torso)?;
        let mut joint_idx = Vec::with_capacity(robot.joints.len());
        for name in &robot.joints {
            let i = *mjcf.joint_name_to_idx.get(name).ok_or_else(|| {
                sim_err(format!(
                    "robot `{}`: field `joints` names `{name}`, which the MJCF lacks",
                    robot.name
                ))
            })?;
            joint_idx.push(i);
        }
        let mut foot_geoms = Vec::new();
        for name in &robot.feet {
            let g = *mjcf.geom_name_to_collider.get(name).ok_or_else(|| {
                sim_err(format!(
                    "robot `{}`: field `feet` names geom `{name}`, which the MJCF lacks",
                    robot.name
                ))
            })?;
            foot_geoms.push(g);
        }
        let joint_meta: Vec<_> = joint_idx
            .iter()
            .map(|&i| {
                let j = &mjcf.joints[i];
                let lim = j.joint.limits[JointAxis::AngX as usize];
                let has = j.joint.limit_axes.contains(JointAxesMask::ANG_X);
                (
                    j.name.clone().unwrap_or_default(),
                    j.link1,
                    j.link2,
                    j.joint.local_frame1,
                    j.joint.local_frame2,
                    if has { lim.min } else { -1e6 },
                    if has { lim.max } else { 1e6 },
                )
            })
            .collect();

        if let Some(a) = &robot.armature {
            for (&i, &a) in joint_idx.iter().zip(a) {
                mjcf.joints[i].armature_per_dof = a;
            }
        }
        if sim.joint_model == JointModel::Impulse {
            // Impulse joints have no joint coordinates to put a rotor inertia on, so rapier
            // drops an MJCF `<joint armature>` and the legs simulated are not the file's: say
            // so. The robot TOML's `armature` (zeros silence this) or `joint_model =
            // "multibody"` are the two ways to decide.
            let ignored: Vec<&str> = robot
                .joints
                .iter()
                .zip(&joint_idx)
                .filter(|(_, &i)| mjcf.joints[i].armature_per_dof > 0.0)
                .map(|(name, _)| name.as_str())
                .collect();
            if !ignored.is_empty() {
                tracing::warn!(
                    robot = %robot.name,
                    joints = ?ignored,
                    "the MJCF gives these joints an armature, which impulse joints ignore; set \
                     joint_model = \"multibody\" (sim.toml or --joint-model) to model it, or \
                     `armature` in the robot TOML (zeros to drop it)"
                );
            }
        }
        let inserted = match sim.joint_model {
            JointModel::Impulse => Inserted::Impulse(mjcf.insert_using_impulse_joints(
                &mut world.bodies,
                &mut world.colliders,
                &mut world.impulse_joints,
            )),
            JointModel::Multibody => Inserted::Multibody(mjcf.insert_using_multibody_joints(
                &mut world.bodies,
                &mut world.colliders,
                &mut world.multibody_joints,
                &mut world.impulse_joints,
                MjcfMultibodyOptions::DISABLE_SELF_CONTACTS,
            )),
        };
        let handle_bodies = inserted.bodies();
        let body_handle = |idx: usize| {
            handle_bodies
                .get(idx)
                .and_then(|b| b.as_ref())
                .map(|b| b.body)
                .ok_or_else(|| {
                    sim_err(format!(
                        "robot `{}`: body {idx} was not inserted",
                        robot.name
                    ))
                })
        };
        let torso = body_handle(torso_idx)?;
        let mut joints = Vec::new();
        for (name, l1, l2, f1, f2, lo, hi) in joint_meta {
            joints.push(JointInfo {
                name,
                parent: body_handle(l1)?,
                child: body_handle(l2)?,
                frame1: f1,
                frame2: f2,
                lower: lo,
                upper: hi,
            });
        }
        let mut foot_colliders = Vec::new();
        for (b, c) in foot_geoms {
            let h = handle_bodies
                .get(b)
                .and_then(|x| x.as_ref())
                .and_then(|x| x.colliders.get(c))
                .ok_or_else(|| sim_err("foot collider missing after insertion"))?;
            foot_colliders.push(h.handle);
        }
        let mut bodies = Vec::new();
        let mut link_colliders = Vec::new();
        for b in handle_bodies.iter().flatten() {
            bodies.push(b.body);
            for c in &b.colliders {
                if !foot_colliders.contains(&c.handle) {
                    link_colliders.push(c.handle);
                }
            }
        }
        // The robot touches only the terrain: no self-contacts between links.
        let robot_groups =
            InteractionGroups::new(ROBOT_GROUP, TERRAIN_GROUP, InteractionTestMode::And);
        for b in &bodies {
            let rb = &mut world.bodies[*b];
            rb.set_enabled_rotations(true, true, true, true);
            let cs: Vec<_> = rb.colliders().to_vec();
            for c in cs {
                world.colliders[c].set_collision_groups(robot_groups);
            }
        }
        let terrain_colliders = terrain.insert(
            &mut world.colliders,
            InteractionGroups::new(TERRAIN_GROUP, ROBOT_GROUP, InteractionTestMode::And),
            sim.terrain_friction,
        );
        let foothold_colliders = terrain
            .footholds
            .iter()
            .map(|&i| terrain_colliders[i])
            .collect();

        let handles = Arc::new(RobotHandles {
            torso,
            bodies,
            joints,
            foot_colliders,
            link_colliders,
            foothold_colliders,
            total_mass,
        });
        let mut rw = Self {
            world,
            last_q: q.to_vec(),
            handles,
            quarantined: false,
        };
        rw.set_configuration(&inserted, &keep, robot, q, 1.0)?;
        // Drop the robot so that its lowest foot touches z = 0 (plus 2 mm).
        let lowest = rw.lowest_foot_point();
        rw.set_configuration(&inserted, &keep, robot, q, 1.0 - lowest + 0.002)?;
        rw.last_q = q.to_vec();
        Ok(rw)
    }

    /// Writes the base pose (upright at height `z`) and joint angles through the MJCF
    /// keyframe machinery, which handles both joint models.
    fn set_configuration(
        &mut self,
        inserted: &Inserted,
        mjcf: &MjcfRobot,
        robot: &RobotConfig,
        q: &[f32],
        z: f32,
    ) -> Result<(), SimError> {
        let mut qpos = Vec::new();
        for dof in &mjcf.qpos_dofs {
            match dof.kind {
                rapier3d_mjcf::MjcfDofKind::Free => {
                    qpos.extend([0.0, 0.0, z as f64, 1.0, 0.0, 0.0, 0.0])
                }
                rapier3d_mjcf::MjcfDofKind::Hinge => {
                    let name = dof
                        .joint
                        .and_then(|j| mjcf.joints[j].name.clone())
                        .unwrap_or_default();
                    let a = robot
                        .joints
                        .iter()
                        .position(|n| *n == name)
                        .ok_or_else(|| {
                            sim_err(format!(
                                "robot `{}`: MJCF joint `{name}` is not listed in field `joints`",
                                robot.name
                            ))
                        })?;
                    qpos.push((q[a] + dof.reference) as f64);
                }
                _ => return Err(sim_err("only free and hinge joints are supported")),
            }
        }
        let key = rapier3d_mjcf::mjcf_rs::extras::Keyframe {
            name: None,
            time: 0.0,
            qpos,
            qvel: Vec::new(),
            act: Vec::new(),
            ctrl: Vec::new(),
            mpos: Vec::new(),
            mquat: Vec::new(),
        };
        match inserted {
            Inserted::Impulse(h) => h.apply_keyframe(&mut self.world.bodies, mjcf, &key),
            Inserted::Multibody(h) => h.apply_keyframe(
                &mut self.world.bodies,
                &mut self.world.multibody_joints,
                mjcf,
                &key,
            ),
        }
        for b in &self.handles.bodies {
            let rb = &mut self.world.bodies[*b];
            rb.set_linvel(Vector::ZERO, true);
            rb.set_angvel(Vector::ZERO, true);
        }
        Ok(())
    }

    /// Lowest point of any foot sphere in the world frame.
    fn lowest_foot_point(&self) -> f32 {
        let mut lowest = f32::INFINITY;
        for c in &self.handles.foot_colliders {
            let col = &self.world.colliders[*c];
            let parent = col.parent().expect("foot collider has a parent body");
            let pose = self.world.bodies[parent].position()
                * col.position_wrt_parent().copied().unwrap_or_default();
            let r = col.shape().as_ball().map(|b| b.radius).unwrap_or(0.0);
            lowest = lowest.min(pose.translation.z - r);
        }
        lowest
    }

    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            bodies: self.world.bodies.clone(),
            colliders: self.world.colliders.clone(),
            impulse_joints: self.world.impulse_joints.clone(),
            multibody_joints: self.world.multibody_joints.clone(),
            islands: self.world.islands.clone(),
            broad_phase: self.world.broad_phase.clone(),
            narrow_phase: self.world.narrow_phase.clone(),
        }
    }

    /// Restores a snapshot taken from this world or a clone of it (handles stay valid).
    pub fn restore(&mut self, s: &Snapshot, q: &[f32]) {
        self.world.bodies.clone_from(&s.bodies);
        self.world.colliders.clone_from(&s.colliders);
        self.world.impulse_joints.clone_from(&s.impulse_joints);
        self.world.multibody_joints.clone_from(&s.multibody_joints);
        self.world.islands.clone_from(&s.islands);
        self.world.broad_phase.clone_from(&s.broad_phase);
        self.world.narrow_phase.clone_from(&s.narrow_phase);
        self.last_q.clear();
        self.last_q.extend_from_slice(q);
        self.quarantined = false;
    }

    /// A fresh world from a snapshot (the vectorised env clones one settled robot N times).
    pub fn from_snapshot(
        s: &Snapshot,
        handles: Arc<RobotHandles>,
        sim: &SimParams,
        q: &[f32],
    ) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        set_integration_parameters(&mut world.integration_parameters, sim);
        let mut rw = Self {
            world,
            handles,
            last_q: q.to_vec(),
            quarantined: false,
        };
        rw.restore(s, q);
        rw
    }

    /// Joint angles and velocities (action order) from the link poses.
    pub fn joint_state(&mut self, q: &mut [f32], qd: &mut [f32]) {
        let b = &self.world.bodies;
        for (j, info) in self.handles.joints.iter().enumerate() {
            let p = &b[info.parent];
            let c = &b[info.child];
            let r1 = p.rotation() * info.frame1.rotation;
            let r2 = c.rotation() * info.frame2.rotation;
            let raw = hinge_angle(r1.inverse() * r2);
            // Unwrap against the previous reading: thigh ranges reach beyond pi.
            let prev = self.last_q[j];
            let angle = prev + wrap_pi(raw - prev);
            self.last_q[j] = angle;
            q[j] = angle;
            let axis = r1 * Vector::X;
            qd[j] = (c.angvel() - p.angvel()).dot(axis);
        }
    }

    /// Applies the joint torques (action order) and a world-frame torso wrench for the next
    /// physics step; user forces persist in rapier, so everything is reset first.
    pub fn apply(&mut self, tau: &[f32], wrench_world: Wrench) {
        let h = &self.handles;
        for b in &h.bodies {
            let rb = &mut self.world.bodies[*b];
            rb.reset_forces(false);
            rb.reset_torques(false);
        }
        for (j, info) in h.joints.iter().enumerate() {
            let r1 = self.world.bodies[info.parent].rotation() * info.frame1.rotation;
            let t = (r1 * Vector::X) * tau[j];
            self.world.bodies[info.child].add_torque(t, true);
            self.world.bodies[info.parent].add_torque(-t, true);
        }
        let torso = &mut self.world.bodies[h.torso];
        torso.add_force(wrench_world.force, true);
        torso.add_torque(wrench_world.torque, true);
    }

    /// Adds `v` to the linear velocity of every robot body: a rigid motion of the whole
    /// robot. With impulse joints each link is its own rigid body. A multibody keeps its
    /// velocities in joint coordinates and writes the links' from them at each step: there
    /// the robot's rigid motion is its root's free joint, whose first three generalised
    /// velocities are the root's linear velocity in the world frame.
    pub fn add_linvel(&mut self, v: Vector) {
        for b in &self.handles.bodies {
            let rb = &mut self.world.bodies[*b];
            rb.set_linvel(rb.linvel() + v, true);
        }
        let joints = &mut self.world.multibody_joints;
        let root = joints
            .rigid_body_link(self.handles.torso)
            .map(|l| (l.multibody, l.id));
        if let Some((index, link)) = root {
            if let Some(mb) = joints.get_multibody_mut(index) {
                if mb.ndofs() >= 6 && link == 0 {
                    let mut gv = mb.generalized_velocity_mut();
                    gv[0] += v.x;
                    gv[1] += v.y;
                    gv[2] += v.z;
                }
            }
        }
    }

    /// Sets every collider's friction coefficient, the robot's and the terrain's, so that
    /// each contact's coefficient is `mu` under rapier's averaging rule. [`Self::restore`]
    /// brings back the snapshot's coefficients.
    pub fn set_friction(&mut self, mu: f32) {
        for (_, c) in self.world.colliders.iter_mut() {
            c.set_friction(mu);
        }
    }

    /// The spring of rapier's soft contacts with the terrain (fixed bodies): natural
    /// frequency (Hz) and damping ratio, each `None` for rapier's nominal (60 Hz, 10).
    /// Integration parameters are not part of a [`Snapshot`]: the value holds until set again.
    pub fn set_terrain_contact(&mut self, frequency: Option<f32>, damping: Option<f32>) {
        let nominal = SpringCoefficients::<f32>::contact_static_defaults();
        self.world.integration_parameters.static_contact_softness = SpringCoefficients::new(
            frequency.unwrap_or(nominal.natural_frequency),
            damping.unwrap_or(nominal.damping_ratio),
        );
    }

    /// Holds the joints at `q_ref` under `act`'s PD law for `steps` physics steps, with no
    /// wrench (the settle before an episode; standing checks).
    pub fn hold_pd(&mut self, act: &Actuation, q_ref: &[f32], steps: usize) {
        let n = q_ref.len();
        let (mut q, mut qd, mut tau) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for _ in 0..steps {
            self.joint_state(&mut q, &mut qd);
            for j in 0..n {
                tau[j] = act.torque(j, q_ref[j], q[j], qd[j]);
            }
            self.apply(&tau, Wrench::ZERO);
            self.step();
        }
    }

    pub fn step(&mut self) {
        self.world.step();
        self.quarantined |= !self.world.quarantine().is_empty();
    }

    pub fn torso(&self) -> &RigidBody {
        &self.world.bodies[self.handles.torso]
    }

    /// The torso's angular velocity in its own frame (o_prop's first entries).
    pub fn torso_angvel_body(&self) -> Vector {
        let torso = self.torso();
        torso.rotation().inverse() * torso.angvel()
    }

    /// Number of feet touching the terrain (0: the robot is in the air).
    pub fn foot_contacts(&self) -> u32 {
        self.touching(&self.handles.foot_colliders)
    }

    /// Number of feet touching a foothold (IslandTraverse's islands; 0 on other terrains).
    pub fn feet_on_footholds(&self) -> u32 {
        let np = &self.world.narrow_phase;
        let h = &self.handles;
        h.foot_colliders
            .iter()
            .filter(|f| {
                h.foothold_colliders.iter().any(|i| {
                    np.contact_pair(**f, *i)
                        .is_some_and(|p| p.has_any_active_contact())
                })
            })
            .count() as u32
    }

    /// The robot's collision shapes projected onto a view plane spanned by the world
    /// directions `right` and `up` (unit, orthogonal), for pictures (`warl render`): one convex
    /// outline per collider with `segments` vertices, from the shape's support function, so
    /// boxes, capsules and spheres all come out exact. Sorted far to near along
    /// `right x up`, the order to paint them in.
    pub fn outlines(&self, right: [f32; 3], up: [f32; 3], segments: usize) -> Vec<Outline> {
        let (right, up) = (Vector::from(right), Vector::from(up));
        let h = &self.handles;
        let toward_viewer = right.cross(up);
        let mut out: Vec<Outline> = h
            .link_colliders
            .iter()
            .map(|c| (c, false))
            .chain(h.foot_colliders.iter().map(|c| (c, true)))
            .filter_map(|(c, foot)| {
                let col = self.world.colliders.get(*c)?;
                let support = col.shape().as_support_map()?;
                let pose = col.position();
                let points = (0..segments)
                    .map(|k| {
                        let a = std::f32::consts::TAU * k as f32 / segments as f32;
                        let dir = right * a.cos() + up * a.sin();
                        let p = support.support_point(pose, dir);
                        [p.dot(right), p.dot(up)]
                    })
                    .collect();
                Some(Outline {
                    points,
                    foot,
                    torso: col.parent() == Some(h.torso),
                    depth: pose.translation.dot(toward_viewer),
                })
            })
            .collect();
        out.sort_by(|a, b| a.depth.total_cmp(&b.depth));
        out
    }

    /// Number of non-foot robot colliders touching the terrain (N_contact of Tables II-III).
    pub fn link_contacts(&self) -> u32 {
        self.touching(&self.handles.link_colliders)
    }

    fn touching(&self, colliders: &[ColliderHandle]) -> u32 {
        let np = &self.world.narrow_phase;
        colliders
            .iter()
            .filter(|c| {
                np.contact_pairs_with(**c)
                    .any(|p| p.has_any_active_contact())
            })
            .count() as u32
    }

    /// False when any body is non-finite, was quarantined by rapier, or moves faster than
    /// `max_speed` (a blown-up state that would poison the batch).
    pub fn is_sane(&self, max_speed: f32) -> bool {
        if self.quarantined {
            return false;
        }
        self.handles.bodies.iter().all(|b| {
            let rb = &self.world.bodies[*b];
            let p = rb.translation();
            let v = rb.linvel();
            let w = rb.angvel();
            p.is_finite()
                && rb.rotation().is_finite()
                && v.is_finite()
                && w.is_finite()
                && v.length() < max_speed
                && w.length() < max_speed * 10.0
        })
    }
}
