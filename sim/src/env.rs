//! One environment (a robot, its terrain and its episode) and the batch of them.

use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::math::{Rotation, Vector};
use rayon::prelude::*;

use crate::config::{EnvConfig, JointModel, TaskKind};
use crate::physics::{Actuation, RobotHandles, RobotWorld, Snapshot};
use crate::randomization::EpisodePhysics;
use crate::task::{self, Failure, RobotState, Target};
use crate::terrain::Terrain;
use crate::wrench::{policy_wrench, Wrench, WrenchSource, WRENCH_ACTION_DIM};
use crate::SimError;

/// What the batch shares: configuration, terrain, and the settled start state.
pub struct EnvSpec {
    pub cfg: EnvConfig,
    pub terrain: Terrain,
    pub handles: Arc<RobotHandles>,
    pub snapshot: Snapshot,
    pub act: Actuation,
    pub q_lo: Vec<f32>,
    pub q_hi: Vec<f32>,
    /// Base pose after settling (the episode start).
    pub start_p: Vector,
    pub start_rot: Rotation,
    pub episode_steps: u32,
    pub obs_prop: usize,
    pub obs_priv: usize,
}

impl EnvSpec {
    /// Builds the robot at q_def, lets it settle under PD for `settle_s`, and snapshots it.
    pub fn new(cfg: EnvConfig) -> Result<Self, SimError> {
        cfg.sim.validate()?;
        cfg.robot.validate()?;
        cfg.task.validate()?;
        let rotors = cfg.robot.armature.iter().flatten().any(|a| *a > 0.0);
        if rotors && cfg.sim.joint_model != JointModel::Multibody {
            return Err(SimError::Invalid {
                file: "robot".into(),
                field: "armature".into(),
                reason: "needs joint_model = \"multibody\" (rapier models rotor inertia in joint coordinates only)".into(),
            });
        }
        let terrain = Terrain::new(&cfg.task.terrain)?;
        let q_def = cfg.robot.q_def.clone();
        let mut rw = RobotWorld::build(&cfg.robot, &cfg.sim, &terrain, &q_def)?;
        let act = Actuation::from_robot(&cfg.robot);
        let n = q_def.len();
        rw.hold_pd(
            &act,
            &q_def,
            (cfg.sim.settle_s / cfg.sim.dt).round() as usize,
        );
        if !rw.is_sane(cfg.sim.max_body_speed) {
            return Err(SimError::Robot(format!(
                "robot `{}` does not settle at q_def (state blew up)",
                cfg.robot.name
            )));
        }
        let start_p = rw.torso().translation();
        let start_rot = *rw.torso().rotation();
        let q_lo = rw.handles.joints.iter().map(|j| j.lower).collect();
        let q_hi = rw.handles.joints.iter().map(|j| j.upper).collect();
        let episode_steps = (cfg.task.episode_s / cfg.sim.policy_dt()).round().max(1.0) as u32;
        let (obs_prop, obs_priv) = task::obs_dims(cfg.task.kind, n);
        Ok(Self {
            snapshot: rw.snapshot(),
            handles: rw.handles.clone(),
            terrain,
            act,
            q_lo,
            q_hi,
            start_p,
            start_rot,
            episode_steps,
            obs_prop,
            obs_priv,
            cfg,
        })
    }

    pub fn num_joints(&self) -> usize {
        self.cfg.robot.joints.len()
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_prop + self.obs_priv
    }
    pub fn term_names(&self) -> &'static [&'static str] {
        task::term_names(self.cfg.task.kind, self.cfg.rewards.target_rate != 0.0)
    }

    /// Eq. (2): q_ref = q_range * clip(lambda_joint a, -1, 1) + q_def, within joint limits.
    pub fn joint_targets(&self, a: &[f32], lambda_joint: f32, out: &mut [f32]) {
        let r = &self.cfg.robot;
        for j in 0..out.len() {
            let t = r.q_range[j] * (lambda_joint * a[j]).clamp(-1.0, 1.0) + r.q_def[j];
            out[j] = t.clamp(self.q_lo[j], self.q_hi[j]);
        }
    }

    fn sample_target(&self, rng: &mut ChaCha8Rng) -> Target {
        let t = &self.cfg.task;
        let z_star = self.cfg.robot.z_star;
        let stay = rng.random::<f32>() < t.stay_probability;
        let ground0 = self.terrain.height(self.start_p.x, self.start_p.y);
        let start = Vector::new(self.start_p.x, self.start_p.y, ground0 + z_star);
        let (p, angle) = match t.kind {
            TaskKind::Goal if !stay => {
                let x = self.start_p.x + t.goal_distance;
                (
                    Vector::new(
                        x,
                        self.start_p.y,
                        self.terrain.height(x, self.start_p.y) + z_star,
                    ),
                    0.0,
                )
            }
            TaskKind::Goal => (start, 0.0),
            _ => (start, if stay { 0.0 } else { std::f32::consts::TAU }),
        };
        let rot = Rotation::from_rotation_z(crate::math::yaw(self.start_rot));
        let command = match t.kind {
            TaskKind::Goal => (rot.inverse() * (p - start)).to_array(),
            _ => [angle / std::f32::consts::TAU, 0.0, 0.0],
        };
        Target {
            p,
            rot,
            stay,
            angle,
            z_star,
            command,
        }
    }
}

/// One finished episode, as the simulator records it (what `warl eval` reports). Actors send
/// its outcome over the network as `warl_proto::EpisodeReport` (converted in `warl_actor`).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeReport {
    pub env: u32,
    pub success: bool,
    /// Policy steps.
    pub length: u32,
    pub stay_in_place: bool,
    /// Ended early (fall, or a non-finite state) rather than by the time limit.
    pub terminated: bool,
    pub non_finite: bool,
    pub ret: f32,
    /// Highest torso (base) height above the world floor at a policy step, m: the physics
    /// behind a HurdleJump success (the hurdle is 0.5 m; the Go2 stands at ~0.3 m).
    pub peak_base_height_m: f32,
    /// Distance of the base from the episode's target position p* at its last step, m (what
    /// a goal task's success judges against `success_position_m`); None when the state went
    /// non-finite. `scripts/python/sim2sim.py` reports the same for MuJoCo.
    pub final_position_error_m: Option<f32>,
    /// Goal tasks: the attitude error at the last step, rad (what `success_orientation_deg`
    /// judges); None for dynamic tasks and non-finite states.
    pub final_orientation_error_rad: Option<f32>,
    /// Which criterion failed, or how the episode ended early; None for a success.
    pub failure: Option<Failure>,
    /// IslandTraverse: policy steps that ended with a foot on a foothold, and how many
    /// separate times a foot came down on one (None on other terrains).
    pub foothold_steps: Option<u32>,
    pub foothold_touchdowns: Option<u32>,
    /// Dynamic tasks: the rotation about the task axis at the end of the episode (rad;
    /// Backflip's pitch, BarrelRoll's roll), None for goal tasks.
    pub rotation_rad: Option<f32>,
    /// The joint targets' change over the episode, `sum |q_ref(t) - q_ref(t-1)|^2` (rad^2,
    /// the first step against q_def; what `[regularization] target_rate` weighs).
    pub target_change_rad2: f32,
    /// Highest joint speed at a policy step, rad/s (the Go2's motors: 20-30 rad/s).
    pub peak_joint_speed_rad_s: f32,
    /// Body-frame wrench applied at each step, kept for successful Joint+Wrench episodes
    /// (the curriculum's saved-wrench input, Sec. III-D).
    pub wrench: Option<Vec<[f32; 6]>>,
}

/// How an episode ended, as [`Env::finish`] reports it.
struct EpisodeEnd {
    failure: Option<Failure>,
    final_position_error_m: Option<f32>,
    final_orientation_error_rad: Option<f32>,
}

/// One robot's episode state.
pub struct Env {
    pub rw: RobotWorld,
    rng: ChaCha8Rng,
    index: u32,
    t: u32,
    target: Target,
    /// Accumulated rotation about the task axis (dynamic tasks), unwrapped.
    theta: f32,
    ret: f32,
    peak_z: f32,
    /// Foothold counters of this episode (see [`EpisodeReport::foothold_steps`]) and whether
    /// a foot was on a foothold after the last step.
    foothold_steps: u32,
    foothold_touchdowns: u32,
    on_foothold: bool,
    wrench_log: Vec<[f32; 6]>,
    q: Vec<f32>,
    qd: Vec<f32>,
    q_ref: Vec<f32>,
    /// Spare buffer for the next step's targets (swapped with `q_ref`'s copy).
    q_ref_next: Vec<f32>,
    /// This episode's [`EpisodeReport::target_change_rad2`] and peak joint speed so far.
    target_change: f32,
    peak_qd: f32,
    tau: Vec<f32>,
    last_wrench: Wrench,
    /// This episode's draw of `sim.randomization` (nominal when it is off).
    physics: EpisodePhysics,
    /// Policy steps left in the burn-in after a staggered start: an episode that ends inside
    /// it is not reported (see [`Env::stagger`]).
    burn_in: u32,
    /// How far [`Env::stagger`] started the clock ahead of the robot (0 after a reset): the
    /// replayed W_saved is indexed from the episode's physical start, `t - stagger_offset`,
    /// since W_saved was recorded from rest.
    stagger_offset: u32,
    /// Time spent in [`Env::simulate`] and in the rest of [`Env::step`] (when stepped by a
    /// [`VecEnv`]) since the last [`VecEnv::take_times`] (telemetry: where a collection's
    /// time goes).
    physics_time: Duration,
    task_time: Duration,
}

/// Result of one env's policy step.
pub struct EnvStep {
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub report: Option<EpisodeReport>,
    /// The state went non-finite (or blew up) and the env was reset.
    pub non_finite: bool,
}

impl Env {
    pub fn new(spec: &EnvSpec, index: u32, seed: u64) -> Self {
        let n = spec.num_joints();
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(index as u64 + 1)),
        );
        let target = spec.sample_target(&mut rng);
        let q_def = spec.cfg.robot.q_def.clone();
        let mut env = Self {
            rw: RobotWorld::from_snapshot(
                &spec.snapshot,
                spec.handles.clone(),
                &spec.cfg.sim,
                &q_def,
            ),
            rng,
            index,
            t: 0,
            target,
            theta: 0.0,
            ret: 0.0,
            peak_z: f32::NEG_INFINITY,
            foothold_steps: 0,
            foothold_touchdowns: 0,
            on_foothold: false,
            wrench_log: Vec::new(),
            q: q_def.clone(),
            qd: vec![0.0; n],
            q_ref: q_def,
            q_ref_next: Vec::new(),
            target_change: 0.0,
            peak_qd: 0.0,
            tau: vec![0.0; n],
            last_wrench: Wrench::ZERO,
            physics: EpisodePhysics::NOMINAL,
            burn_in: 0,
            stagger_offset: 0,
            physics_time: Duration::ZERO,
            task_time: Duration::ZERO,
        };
        env.perturb_start(spec);
        env.randomize(spec);
        env.rw.joint_state(&mut env.q, &mut env.qd);
        env
    }

    /// Draws this episode's physics from `sim.randomization` (nothing when it is off) and
    /// applies its friction and terrain contact; the motor strength acts in [`Env::simulate`].
    fn randomize(&mut self, spec: &EnvSpec) {
        self.physics = spec.cfg.sim.randomization.sample(&mut self.rng);
        if let Some(mu) = self.physics.friction {
            self.rw.set_friction(mu);
        }
        let p = &self.physics;
        if p.contact_frequency.is_some() || p.contact_damping.is_some() {
            self.rw
                .set_terrain_contact(p.contact_frequency, p.contact_damping);
        }
    }

    /// This episode's draw of `sim.randomization`.
    pub fn episode_physics(&self) -> EpisodePhysics {
        self.physics
    }

    /// `sim.randomization.push`: every `interval_s` of the episode the whole robot gets a
    /// random horizontal velocity change.
    fn maybe_push(&mut self, spec: &EnvSpec) {
        let s = &spec.cfg.sim;
        if let Some((every, v)) = s.randomization.push_every(s.policy_dt()) {
            if self.t.is_multiple_of(every) {
                let dv = Vector::new(
                    self.rng.random_range(-v..=v),
                    self.rng.random_range(-v..=v),
                    0.0,
                );
                self.rw.add_linvel(dv);
            }
        }
    }

    /// `task.reset_velocity_noise_m_s`: the whole robot moves at one random horizontal
    /// velocity at the episode's start (a rigid motion: the joints feel nothing).
    fn perturb_start(&mut self, spec: &EnvSpec) {
        let n = spec.cfg.task.reset_velocity_noise_m_s;
        if n > 0.0 {
            let v = Vector::new(
                self.rng.random_range(-n..=n),
                self.rng.random_range(-n..=n),
                0.0,
            );
            self.rw.add_linvel(v);
        }
    }

    /// Starts the episode clock at a random step so that a batch of envs does not time out
    /// in lock-step (legged_gym's `init_at_random_ep_len`), and opens a burn-in of one episode
    /// length in which no episode is reported. The first, shortened episode says nothing about
    /// the policy; and in that window only episodes shorter than the burn-in can end, i.e.
    /// early failures, so reporting them would read the success rate as ~0 for one episode
    /// length after every actor (re)start (IslandTraverse's resume at 1470: zeta 0.87 -> 0.45
    /// in five iterations, and a failed ramp gate). From the burn-in's end on, the reports at
    /// each step come from starts spread evenly over the past episode length, as in steady state.
    /// The robot itself starts from rest, so a replayed W_saved still starts at its first step.
    pub fn stagger(&mut self, spec: &EnvSpec) {
        self.t = self.rng.random_range(0..spec.episode_steps);
        self.stagger_offset = self.t;
        self.burn_in = spec.episode_steps;
    }

    pub fn target(&self) -> &Target {
        &self.target
    }
    pub fn theta(&self) -> f32 {
        self.theta
    }
    pub fn episode_step(&self) -> u32 {
        self.t
    }
    /// Last applied joint torques (action order).
    pub fn torques(&self) -> &[f32] {
        &self.tau
    }
    pub fn joint_positions(&self) -> &[f32] {
        &self.q
    }

    pub fn reset(&mut self, spec: &EnvSpec) {
        self.rw.restore(&spec.snapshot, &spec.cfg.robot.q_def);
        self.t = 0;
        self.stagger_offset = 0;
        self.theta = 0.0;
        self.ret = 0.0;
        self.peak_z = f32::NEG_INFINITY;
        (
            self.foothold_steps,
            self.foothold_touchdowns,
            self.on_foothold,
        ) = (0, 0, false);
        self.wrench_log.clear();
        self.target = spec.sample_target(&mut self.rng);
        self.perturb_start(spec);
        self.randomize(spec);
        // The settled snapshot, not q_def: PD sag leaves the joints up to ~0.15 rad off it.
        self.rw.joint_state(&mut self.q, &mut self.qd);
        self.last_wrench = Wrench::ZERO;
        self.q_ref.clear();
        self.q_ref.extend_from_slice(&spec.cfg.robot.q_def);
        (self.target_change, self.peak_qd) = (0.0, 0.0);
    }

    /// The wrench this env applies this step, from the curriculum's source (Algorithm 1).
    pub fn wrench_for(
        &self,
        spec: &EnvSpec,
        source: &WrenchSource,
        a_wrench: Option<&[f32]>,
    ) -> Wrench {
        let s = &spec.cfg.sim;
        match source {
            WrenchSource::None => Wrench::ZERO,
            WrenchSource::Policy { alpha } => match a_wrench {
                Some(a) => policy_wrench(a, s.lambda_wrench, s.f_max, s.tau_max, *alpha),
                None => Wrench::ZERO,
            },
            WrenchSource::Replay {
                scale,
                saved,
                feedback,
            } => {
                let replay = saved
                    .get((self.t - self.stagger_offset) as usize)
                    .map(|w| Wrench::from_array(*w))
                    .unwrap_or(Wrench::ZERO);
                match (feedback, a_wrench) {
                    (Some(fb), Some(a)) if fb.share > 0.0 => {
                        let closed =
                            policy_wrench(a, s.lambda_wrench, s.f_max, s.tau_max, fb.alpha);
                        replay.blend(scale * (1.0 - fb.share), closed, scale * fb.share)
                    }
                    _ => replay.scaled(*scale),
                }
            }
        }
    }

    /// Runs `decimation` physics steps toward the joint targets `q_ref` with the body-frame
    /// wrench `wrench`, then advances the episode clock.
    pub fn simulate(&mut self, spec: &EnvSpec, q_ref: &[f32], wrench: Wrench) {
        let t0 = Instant::now();
        self.simulate_untimed(spec, q_ref, wrench);
        self.physics_time += t0.elapsed();
    }

    fn simulate_untimed(&mut self, spec: &EnvSpec, q_ref: &[f32], wrench: Wrench) {
        let axis = task::task_axis(spec.cfg.task.kind);
        let dt = spec.cfg.sim.dt;
        // q and qd are current on entry (read after the last physics step or at reset), so
        // the first substep reuses them.
        for k in 0..spec.cfg.sim.decimation {
            if k > 0 {
                self.rw.joint_state(&mut self.q, &mut self.qd);
            }
            for (j, tau) in self.tau.iter_mut().enumerate() {
                *tau = spec.act.torque_with_strength(
                    j,
                    q_ref[j],
                    self.q[j],
                    self.qd[j],
                    self.physics.motor_strength,
                );
            }
            let rot = *self.rw.torso().rotation();
            self.rw.apply(&self.tau, wrench.to_world(rot));
            self.rw.step();
            self.theta += self.rw.torso_angvel_body().dot(axis) * dt;
        }
        self.rw.joint_state(&mut self.q, &mut self.qd);
        self.last_wrench = wrench;
        self.q_ref.clear();
        self.q_ref.extend_from_slice(q_ref);
        self.t += 1;
        self.burn_in = self.burn_in.saturating_sub(1);
    }

    pub fn observe(&self, spec: &EnvSpec, out: &mut [f32]) {
        let s = state_of(&self.rw, &self.q, &self.qd, spec, self.last_wrench, self.t);
        task::observe(
            spec.cfg.task.kind,
            &s,
            &self.target,
            self.theta,
            &spec.terrain,
            out,
        );
    }

    /// One policy step: act, simulate, reward, and (when the episode ends) report and reset.
    /// `obs` receives the next observation; `final_obs` the last observation of an episode
    /// that ended by time-out (for the critic's bootstrap), left untouched otherwise.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        spec: &EnvSpec,
        joint_action: &[f32],
        wrench_action: Option<&[f32]>,
        source: &WrenchSource,
        w_cur: f32,
        wrench_penalty: bool,
        terms: &mut [f32],
        obs: &mut [f32],
        final_obs: &mut [f32],
    ) -> EnvStep {
        let mut q_ref = std::mem::take(&mut self.q_ref_next);
        q_ref.resize(self.q_ref.len(), 0.0);
        spec.joint_targets(joint_action, spec.cfg.sim.lambda_joint, &mut q_ref);
        // The step's targets against the last step's (q_def after a reset).
        let change = task::target_rate(&q_ref, &self.q_ref);
        self.target_change += change;
        let rate_weight = spec.cfg.rewards.target_rate;
        let rate = (rate_weight != 0.0).then_some(rate_weight * change);
        let wrench = self.wrench_for(spec, source, wrench_action);
        // `simulate` keeps its own copy of the targets in `q_ref`.
        self.simulate(spec, &q_ref, wrench);
        self.q_ref_next = q_ref;
        let peak_qd = self.qd.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        self.peak_qd = self.peak_qd.max(peak_qd);
        self.maybe_push(spec);
        if !spec.terrain.footholds.is_empty() {
            let on = self.rw.feet_on_footholds() > 0;
            self.foothold_steps += on as u32;
            self.foothold_touchdowns += (on && !self.on_foothold) as u32;
            self.on_foothold = on;
        }
        if matches!(source, WrenchSource::Policy { .. }) {
            self.wrench_log.push(wrench.to_array());
        }

        let kind = spec.cfg.task.kind;
        let sane = self.rw.is_sane(spec.cfg.sim.max_body_speed);
        if !sane {
            terms.iter_mut().for_each(|x| *x = 0.0);
            let end = EpisodeEnd {
                failure: Some(Failure::NonFinite),
                final_position_error_m: None,
                final_orientation_error_rad: None,
            };
            let report = self.finish(spec, end);
            self.reset(spec);
            self.observe(spec, obs);
            return EnvStep {
                reward: 0.0,
                terminated: true,
                truncated: false,
                report,
                non_finite: true,
            };
        }
        let s = state_of(&self.rw, &self.q, &self.qd, spec, self.last_wrench, self.t);
        task::reward_terms(
            kind,
            &s,
            &self.target,
            self.theta,
            &spec.cfg.rewards,
            w_cur,
            wrench_penalty,
            terms,
        );
        if let (Some(r), Some(last)) = (rate, terms.last_mut()) {
            *last = r;
        }
        if spec.cfg.rewards.scale_by_policy_dt {
            let dt = spec.cfg.sim.policy_dt();
            terms.iter_mut().for_each(|x| *x *= dt);
        }
        let reward: f32 = terms.iter().sum();
        self.ret += reward;
        self.peak_z = self.peak_z.max(s.p.z);
        let fell = s.p.z < spec.start_p.z - spec.cfg.sim.fall_depth;
        let timeout = self.t >= spec.episode_steps;
        let mut out = EnvStep {
            reward,
            terminated: fell,
            truncated: timeout && !fell,
            report: None,
            non_finite: false,
        };
        if !(fell || timeout) {
            // The state just computed is the next observation: no second state read.
            task::observe(kind, &s, &self.target, self.theta, &spec.terrain, obs);
            return out;
        }
        let failure = if fell {
            Some(Failure::Fell)
        } else {
            task::failure(kind, &spec.cfg.task, &s, &self.target, self.theta)
        };
        if out.truncated {
            task::observe(kind, &s, &self.target, self.theta, &spec.terrain, final_obs);
        }
        let end = EpisodeEnd {
            failure,
            final_position_error_m: Some((s.p - self.target.p).length()),
            final_orientation_error_rad: task::final_orientation_error(kind, &s, &self.target),
        };
        out.report = self.finish(spec, end);
        self.reset(spec);
        self.observe(spec, obs);
        out
    }

    fn finish(&mut self, spec: &EnvSpec, end: EpisodeEnd) -> Option<EpisodeReport> {
        let success = end.failure.is_none();
        let non_finite = end.failure == Some(Failure::NonFinite);
        let terminated = non_finite || end.failure == Some(Failure::Fell);
        if self.burn_in > 0 {
            self.wrench_log.clear();
            return None;
        }
        let has_footholds = !spec.terrain.footholds.is_empty();
        Some(EpisodeReport {
            env: self.index,
            success,
            length: self.t,
            stay_in_place: self.target.stay,
            terminated,
            non_finite,
            ret: self.ret,
            peak_base_height_m: self.peak_z,
            final_position_error_m: end.final_position_error_m,
            final_orientation_error_rad: end.final_orientation_error_rad,
            failure: end.failure,
            foothold_steps: has_footholds.then_some(self.foothold_steps),
            foothold_touchdowns: has_footholds.then_some(self.foothold_touchdowns),
            rotation_rad: spec.cfg.task.kind.is_dynamic().then_some(self.theta),
            target_change_rad2: self.target_change,
            peak_joint_speed_rad_s: self.peak_qd,
            wrench: (success && !self.wrench_log.is_empty())
                .then(|| std::mem::take(&mut self.wrench_log)),
        })
    }

    /// Test hook: poisons the torso velocity to exercise the non-finite path.
    #[doc(hidden)]
    pub fn corrupt_state(&mut self) {
        let h = self.rw.handles.torso;
        self.rw.world.bodies[h].set_linvel(Vector::new(f32::NAN, 0.0, 0.0), true);
    }
}

fn state_of<'a>(
    rw: &RobotWorld,
    q: &'a [f32],
    qd: &'a [f32],
    spec: &'a EnvSpec,
    wrench: Wrench,
    t: u32,
) -> RobotState<'a> {
    let torso = rw.torso();
    let rot = *torso.rotation();
    RobotState {
        p: torso.translation(),
        rot,
        v_body: rot.inverse() * torso.linvel(),
        w_body: rot.inverse() * torso.angvel(),
        q,
        qd,
        q_def: &spec.cfg.robot.q_def,
        n_contact: rw.link_contacts(),
        wrench,
        t: t as f32 * spec.cfg.sim.policy_dt(),
    }
}

/// Outputs of one batched step (time-major layouts: env i at rows i * dim).
#[derive(Debug, Clone, Default)]
pub struct StepBuffers {
    pub obs: Vec<f32>,
    pub rewards: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// N x K weighted reward terms (names: [`VecEnv::term_names`]).
    pub terms: Vec<f32>,
    /// Last observation of episodes that timed out this step (valid where `truncated`).
    pub final_obs: Vec<f32>,
    pub episodes: Vec<EpisodeReport>,
    /// Envs reset this step because their state went non-finite or blew up.
    pub non_finite_resets: u32,
}

/// N environments stepped as a batch, in parallel over a thread pool of its own.
pub struct VecEnv {
    pub spec: Arc<EnvSpec>,
    envs: Vec<Env>,
    pool: rayon::ThreadPool,
    buf: StepBuffers,
    wrench_actions: bool,
    source: WrenchSource,
    iteration: u64,
    wrench_penalty: bool,
    total_non_finite: u64,
}

impl VecEnv {
    /// `wrench_actions`: whether actions carry the 7 wrench-policy outputs after the joints.
    pub fn new(
        cfg: EnvConfig,
        num_envs: usize,
        threads: usize,
        seed: u64,
        wrench_actions: bool,
    ) -> Result<Self, SimError> {
        let spec = Arc::new(EnvSpec::new(cfg)?);
        Self::from_spec(spec, num_envs, threads, seed, wrench_actions)
    }

    pub fn from_spec(
        spec: Arc<EnvSpec>,
        num_envs: usize,
        threads: usize,
        seed: u64,
        wrench_actions: bool,
    ) -> Result<Self, SimError> {
        if num_envs == 0 {
            return Err(SimError::Invalid {
                file: "cli".into(),
                field: "envs".into(),
                reason: "must be at least 1".into(),
            });
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .build()
            .map_err(|e| SimError::Robot(format!("thread pool: {e}")))?;
        let envs: Vec<Env> = pool.install(|| {
            (0..num_envs)
                .into_par_iter()
                .map(|i| Env::new(&spec, i as u32, seed))
                .collect()
        });
        let od = spec.obs_dim();
        let k = spec.term_names().len();
        let mut v = Self {
            buf: StepBuffers {
                obs: vec![0.0; num_envs * od],
                rewards: vec![0.0; num_envs],
                terminated: vec![false; num_envs],
                truncated: vec![false; num_envs],
                terms: vec![0.0; num_envs * k],
                final_obs: vec![0.0; num_envs * od],
                episodes: Vec::new(),
                non_finite_resets: 0,
            },
            spec,
            envs,
            pool,
            wrench_actions,
            source: WrenchSource::None,
            iteration: 0,
            wrench_penalty: true,
            total_non_finite: 0,
        };
        v.observe_all();
        Ok(v)
    }

    fn observe_all(&mut self) {
        let od = self.spec.obs_dim();
        let spec = &self.spec;
        let obs = &mut self.buf.obs;
        self.pool.install(|| {
            self.envs
                .par_iter()
                .zip(obs.par_chunks_mut(od))
                .for_each(|(e, o)| e.observe(spec, o))
        });
    }

    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }
    pub fn obs_dim(&self) -> usize {
        self.spec.obs_dim()
    }
    pub fn num_joints(&self) -> usize {
        self.spec.num_joints()
    }
    /// Joint actions, plus 7 wrench actions when the batch was built with them.
    pub fn action_dim(&self) -> usize {
        self.num_joints()
            + if self.wrench_actions {
                WRENCH_ACTION_DIM
            } else {
                0
            }
    }
    /// Packs a policy's outputs into this env's action rows (`num_envs x action_dim`): each
    /// robot's joint actions (`num_joints`), then its wrench action (`WRENCH_ACTION_DIM`, zero
    /// without one) where the env takes wrench actions. The actor and `warl eval` both build
    /// [`Self::step`]'s input here.
    pub fn pack_actions(&self, joint: &[f32], wrench: Option<&[f32]>, out: &mut [f32]) {
        let (n, nj, ad) = (self.num_envs(), self.num_joints(), self.action_dim());
        debug_assert!(joint.len() == n * nj && out.len() == n * ad);
        for i in 0..n {
            let row = &mut out[i * ad..(i + 1) * ad];
            row[..nj].copy_from_slice(&joint[i * nj..(i + 1) * nj]);
            match wrench {
                Some(w) if ad > nj => row[nj..]
                    .copy_from_slice(&w[i * WRENCH_ACTION_DIM..(i + 1) * WRENCH_ACTION_DIM]),
                _ => row[nj..].iter_mut().for_each(|x| *x = 0.0),
            }
        }
    }

    pub fn term_names(&self) -> &'static [&'static str] {
        self.spec.term_names()
    }
    pub fn observations(&self) -> &[f32] {
        &self.buf.obs
    }
    /// Every env's [`crate::task::Target::command`], `n x COMMAND_DIM`: the current
    /// episode's (an env that just reset holds its new one).
    pub fn commands(&self) -> Vec<f32> {
        self.envs.iter().flat_map(|e| e.target.command).collect()
    }
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }
    pub fn envs_mut(&mut self) -> &mut [Env] {
        &mut self.envs
    }
    pub fn total_non_finite_resets(&self) -> u64 {
        self.total_non_finite
    }
    /// Desynchronises the episode clocks (see [`Env::stagger`]); call once after creation.
    pub fn stagger_episodes(&mut self) {
        let spec = &self.spec;
        for e in &mut self.envs {
            e.stagger(spec);
        }
        self.observe_all();
    }

    /// Where the applied wrench comes from (curriculum phase).
    pub fn set_wrench_source(&mut self, source: WrenchSource) {
        self.source = source;
    }
    pub fn wrench_source(&self) -> &WrenchSource {
        &self.source
    }
    /// Training iteration i of w_cur(i) (Table I).
    pub fn set_iteration(&mut self, i: u64) {
        self.iteration = i;
    }
    /// The paper's "w/o wrench reward" ablation turns the no-wrench penalty off.
    pub fn set_wrench_penalty(&mut self, on: bool) {
        self.wrench_penalty = on;
    }

    /// Seconds spent in physics and in the task's work (observations, rewards, resets) since
    /// the last call, summed over envs (so over the pool's threads); the counters restart.
    pub fn take_times(&mut self) -> (f64, f64) {
        let (mut physics, mut task) = (Duration::ZERO, Duration::ZERO);
        for e in &mut self.envs {
            physics += std::mem::take(&mut e.physics_time);
            task += std::mem::take(&mut e.task_time);
        }
        (physics.as_secs_f64(), task.as_secs_f64())
    }

    /// Steps every env with `actions` (N x action_dim, row-major).
    pub fn step(&mut self, actions: &[f32]) -> Result<&StepBuffers, SimError> {
        let n = self.num_envs();
        let ad = self.action_dim();
        if actions.len() != n * ad {
            return Err(SimError::Invalid {
                file: "step".into(),
                field: "actions".into(),
                reason: format!(
                    "expected {n} x {ad} = {} values, got {}",
                    n * ad,
                    actions.len()
                ),
            });
        }
        let nj = self.num_joints();
        let od = self.spec.obs_dim();
        let k = self.term_names().len();
        let w_cur = self.spec.cfg.rewards.w_cur(self.iteration);
        let (spec, source, penalty, wa) = (
            &self.spec,
            &self.source,
            self.wrench_penalty,
            self.wrench_actions,
        );
        let b = &mut self.buf;
        let results: Vec<EnvStep> = self.pool.install(|| {
            self.envs
                .par_iter_mut()
                .zip(actions.par_chunks(ad))
                .zip(b.terms.par_chunks_mut(k))
                .zip(b.obs.par_chunks_mut(od))
                .zip(b.final_obs.par_chunks_mut(od))
                .map(|((((e, a), t), o), fo)| {
                    let (aj, aw) = a.split_at(nj);
                    let (t0, physics0) = (Instant::now(), e.physics_time);
                    let r = e.step(spec, aj, wa.then_some(aw), source, w_cur, penalty, t, o, fo);
                    let physics = e.physics_time - physics0;
                    e.task_time += t0.elapsed().saturating_sub(physics);
                    r
                })
                .collect()
        });
        b.episodes.clear();
        b.non_finite_resets = 0;
        for (i, r) in results.into_iter().enumerate() {
            b.rewards[i] = r.reward;
            b.terminated[i] = r.terminated;
            b.truncated[i] = r.truncated;
            b.non_finite_resets += r.non_finite as u32;
            if let Some(rep) = r.report {
                b.episodes.push(rep);
            }
        }
        self.total_non_finite += b.non_finite_resets as u64;
        Ok(&self.buf)
    }
}
