//! State-machine, replay and persistence tests on synthetic episode streams.

use warl_curriculum::{
    CurriculumConfig, CurriculumError, DeltaZetaUnit, Mode, Phase, RecordOutcome, SwitchReason,
    SwitchingCurriculum, Transition, Wrench, ZetaConfig, ZERO_WRENCH,
};

/// Config whose phases converge as soon as delta_zeta is defined and 0: two iterations of
/// constant success per phase.
fn fast(mode: Mode) -> CurriculumConfig {
    CurriculumConfig {
        mode,
        delta: 0.0,
        min_phase_episodes: 0,
        max_phase_iterations: None,
        n_succ: 2,
        ..Default::default()
    }
}

/// Two adaptations before Done (sigma 0.8, epsilon 0.7: alpha 0.8, then 0.64, the last one),
/// each ramping in fixed base steps of (1 - 0.8) / 2 = 0.1 with no hold.
fn two_step_ramp() -> CurriculumConfig {
    CurriculumConfig {
        epsilon: 0.7,
        replay_ramp_iterations: 2,
        delta: 1.0,
        ..fast(Mode::Warl)
    }
}

/// One iteration with `successes` of `episodes` successful (successes first), every
/// episode carrying `wrench`.
fn iteration(
    cur: &mut SwitchingCurriculum,
    episodes: u32,
    successes: u32,
    wrench: Option<&[Wrench]>,
) -> Option<Transition> {
    for i in 0..episodes {
        cur.record_episode(i < successes, wrench).unwrap();
    }
    cur.end_iteration()
}

fn run_to_done(cur: &mut SwitchingCurriculum, wrench: Option<&[Wrench]>) -> Vec<Transition> {
    let mut ts = Vec::new();
    for _ in 0..10_000 {
        if cur.phase() == Phase::Done {
            break;
        }
        ts.extend(iteration(cur, 10, 10, wrench));
    }
    ts
}

#[test]
fn joint_wrench_waits_for_min_saved_updates() {
    // n_succ 10 and 10 successful episodes per iteration: one W_saved update per iteration.
    // Without the guard a phase converges at its 2nd iteration; with min_saved_updates 4 a
    // Joint+Wrench phase needs 4 updates of its own, the adaptation phase is unaffected.
    let w = vec![[1.0f32, 0.0, 0.0, 0.0, 0.0, 0.0]; 3];
    let run = |min_saved_updates: u64| {
        let mut cur = SwitchingCurriculum::new(CurriculumConfig {
            n_succ: 10,
            min_saved_updates,
            ..fast(Mode::Warl)
        })
        .unwrap();
        let mut switches = Vec::new();
        for n in 1..=30u64 {
            if let Some(t) = iteration(&mut cur, 10, 10, Some(&w)) {
                switches.push((n, t.from, t.saved_wrench_version));
            }
            if switches.len() == 3 {
                break;
            }
        }
        switches
    };
    use Phase::{Adaptation as A, JointWrench as J};
    assert_eq!(run(0), vec![(2, J, 2), (4, A, 2), (6, J, 4)]);
    assert_eq!(run(4), vec![(4, J, 4), (6, A, 4), (10, J, 8)]);
}

#[test]
fn replay_ramp_descends_from_one_to_sigma_while_success_holds() {
    // replay_ramp_iterations 4: the adaptation replays 1.0, 0.95, 0.9, 0.85, then sigma 0.8
    // (one step per iteration whose success rate is >= gamma); it cannot converge before the
    // scale is sigma and holds while success is below gamma. (0, the paper's constant sigma,
    // is the default the other tests run.)
    let w = vec![[2.0f32, 0.0, 0.0, 0.0, 0.0, 0.0]; 3];
    let in_adaptation = || {
        let mut cur = SwitchingCurriculum::new(CurriculumConfig {
            replay_ramp_iterations: 4,
            ..fast(Mode::Warl)
        })
        .unwrap();
        while cur.phase() == Phase::JointWrench {
            iteration(&mut cur, 10, 10, Some(&w));
        }
        cur
    };
    let scale = |c: &SwitchingCurriculum| {
        assert_eq!(c.phase(), Phase::Adaptation, "expected a replay");
        c.replay_scale()
    };
    let mut cur = in_adaptation();
    assert_eq!(scale(&cur), 1.0);
    assert_eq!(cur.saved_wrench_at(0)[0], 2.0);
    // Success 0.3 < gamma: the ramp holds (and the phase cannot converge).
    for _ in 0..3 {
        assert!(iteration(&mut cur, 10, 3, None).is_none());
        assert_eq!(scale(&cur), 1.0);
    }
    // An adaptation that succeeds from the start ramps down one step per iteration.
    let mut cur = in_adaptation();
    let mut seen = vec![scale(&cur)];
    let mut switched_at = None;
    for n in 1..=20u32 {
        if let Some(t) = iteration(&mut cur, 10, 10, None) {
            assert_eq!(t.from, Phase::Adaptation);
            assert_eq!(t.reason, SwitchReason::Converged);
            switched_at = Some(n);
            break;
        }
        seen.push(scale(&cur));
    }
    let expect = [1.0, 0.95, 0.9, 0.85, 0.8];
    assert_eq!(seen.len(), expect.len(), "{seen:?}");
    for (a, b) in seen.iter().zip(expect) {
        assert!((a - b).abs() < 1e-9, "{seen:?}");
    }
    // It converges once the scale is sigma (the `fast` config alone converges at the 2nd).
    assert_eq!(switched_at, Some(5));
    // The ramp restarts with each adaptation phase and survives a save/load mid-ramp.
    while cur.phase() != Phase::Adaptation {
        iteration(&mut cur, 10, 10, Some(&w));
    }
    iteration(&mut cur, 10, 10, None);
    iteration(&mut cur, 10, 10, None);
    let mid = scale(&cur);
    assert!(mid < 1.0 && mid > 0.8, "{mid}");
    // The gate is the iteration's own success rate: 5 of 10 holds the ramp although zeta
    // (here the phase mean, 25 of 30) is still above gamma.
    iteration(&mut cur, 10, 5, None);
    assert!(cur.zeta().unwrap() >= 0.6, "{:?}", cur.zeta());
    assert_eq!(scale(&cur), mid);
    let text = serde_json::to_string(&cur).unwrap();
    let back: SwitchingCurriculum = serde_json::from_str(&text).unwrap();
    assert_eq!(scale(&back), mid);
    // A replay scale outside [sigma, 1] is rejected by name.
    let bad = text.replace(&format!("\"replay_scale\":{mid}"), "\"replay_scale\":0.5");
    assert_ne!(bad, text);
    let err = serde_json::from_str::<SwitchingCurriculum>(&bad).unwrap_err();
    assert!(err.to_string().contains("replay_scale"), "{err}");
}

#[test]
fn replay_ramp_hold_skips_the_gate_after_each_step() {
    // replay_ramp_iterations 4, hold 2: after a step the next two iterations do not move the
    // scale even when they succeed, the third does; a failing iteration after the hold keeps
    // the scale and does not start a new hold. A hold without a ramp is a config error, and a
    // hold left larger than the config's is rejected by name on load.
    let w = vec![[2.0f32, 0.0, 0.0, 0.0, 0.0, 0.0]; 3];
    let mut cur = SwitchingCurriculum::new(CurriculumConfig {
        replay_ramp_iterations: 4,
        replay_ramp_hold_iterations: 2,
        ..fast(Mode::Warl)
    })
    .unwrap();
    while cur.phase() == Phase::JointWrench {
        iteration(&mut cur, 10, 10, Some(&w));
    }
    let scale = |c: &SwitchingCurriculum| {
        assert_eq!(c.phase(), Phase::Adaptation, "expected a replay");
        c.replay_scale()
    };
    // (successes of 10, scale after the iteration)
    let script = [
        (10, 0.95), // gate open: step, hold 2
        (10, 0.95), // held
        (10, 0.95), // held
        (3, 0.95),  // gate looked at, fails: no step, no hold
        (10, 0.9),  // step, hold 2
        (0, 0.9),   // held
    ];
    for (i, (succ, want)) in script.into_iter().enumerate() {
        assert!(
            iteration(&mut cur, 10, succ, None).is_none(),
            "iteration {i}"
        );
        assert!(
            (scale(&cur) - want).abs() < 1e-9,
            "iteration {i}: {}",
            scale(&cur)
        );
    }
    // Mid-hold state survives a save/load; one more held iteration, then a step.
    let text = serde_json::to_string(&cur).unwrap();
    assert!(text.contains("\"ramp_hold_left\":1"), "{text}");
    let mut back: SwitchingCurriculum = serde_json::from_str(&text).unwrap();
    iteration(&mut back, 10, 10, None);
    assert!((scale(&back) - 0.9).abs() < 1e-9);
    iteration(&mut back, 10, 10, None);
    assert!((scale(&back) - 0.85).abs() < 1e-9, "{}", scale(&back));
    let bad = text.replace("\"ramp_hold_left\":1", "\"ramp_hold_left\":3");
    let err = serde_json::from_str::<SwitchingCurriculum>(&bad).unwrap_err();
    assert!(err.to_string().contains("ramp_hold_left"), "{err}");
    let err = SwitchingCurriculum::new(CurriculumConfig {
        replay_ramp_hold_iterations: 2,
        ..fast(Mode::Warl)
    })
    .unwrap_err();
    assert!(
        err.to_string().contains("replay_ramp_hold_iterations"),
        "{err}"
    );
}

#[test]
fn replay_ramp_step_doubles_while_the_gate_passes_and_reverts_when_it_fails() {
    // replay_ramp_iterations 8 (base step 0.025 with sigma 0.8), max factor 4, no hold: each
    // passed gate steps by the current factor and doubles it (1, 2, 4); a gate that fails
    // after a grown step goes back to the scale before it and caps the phase's factor at half
    // of it; a failed base step only waits. The last step stops at sigma, and a grown one
    // must pass its gate there before the phase may converge. The state survives a
    // save/load, and bad values are rejected by name.
    let w = vec![[2.0f32, 0.0, 0.0, 0.0, 0.0, 0.0]; 3];
    let config = CurriculumConfig {
        replay_ramp_iterations: 8,
        replay_ramp_max_step_factor: 4,
        // Any |delta_zeta| passes: the phase converges as soon as the ramp is done.
        delta: 1.0,
        ..fast(Mode::Warl)
    };
    let mut cur = SwitchingCurriculum::new(config.clone()).unwrap();
    while cur.phase() == Phase::JointWrench {
        iteration(&mut cur, 10, 10, Some(&w));
    }
    let scale = |c: &SwitchingCurriculum| {
        assert_eq!(c.phase(), Phase::Adaptation, "expected a replay");
        c.replay_scale()
    };
    let run = |cur: &mut SwitchingCurriculum, script: &[(u32, f64)]| {
        for (i, &(succ, want)) in script.iter().enumerate() {
            assert!(iteration(cur, 10, succ, None).is_none(), "iteration {i}");
            assert!(
                (scale(cur) - want).abs() < 1e-9,
                "iteration {i}: {} (want {want})",
                scale(cur)
            );
        }
    };
    assert_eq!(scale(&cur), 1.0);
    // (successes of 10, scale after the iteration)
    run(
        &mut cur,
        &[
            (10, 0.975), // step 1 x 0.025, factor -> 2
            (10, 0.925), // step 2 x, factor -> 4
            (10, 0.825), // step 4 x
            (3, 0.925),  // gate fails after a 4 x step: back to 0.925, factor cap 2
            (3, 0.925),  // a failed base-step gate only waits
            (10, 0.9),   // step 1 x, factor -> 2
            (10, 0.85),  // step 2 x (the cap)
        ],
    );
    let text = serde_json::to_string(&cur).unwrap();
    assert!(text.contains("\"ramp_factor_cap\":2"), "{text}");
    let back: SwitchingCurriculum = serde_json::from_str(&text).unwrap();
    // A failure now goes back to 0.9 and leaves base steps only (cap 1).
    let mut failed = back.clone();
    run(&mut failed, &[(3, 0.9), (10, 0.875), (10, 0.85)]);
    // Passing: 2 x 0.025 reaches sigma; that grown step must pass its gate (one more
    // iteration) before the phase converges.
    let mut back = back;
    run(&mut back, &[(10, 0.8), (10, 0.8)]);
    let t = iteration(&mut back, 10, 10, None).expect("converges at sigma");
    assert_eq!(t.from, Phase::Adaptation);
    // The next adaptation starts again at 1.0 with the base step.
    while back.phase() != Phase::Adaptation {
        iteration(&mut back, 10, 10, Some(&w));
    }
    run(&mut back, &[(10, 0.975), (10, 0.925)]);
    // Bad values, by name.
    for (from, to, name) in [
        (
            "\"ramp_factor_cap\":2",
            "\"ramp_factor_cap\":8",
            "ramp_factor_cap",
        ),
        (
            "\"ramp_step_factor\":2",
            "\"ramp_step_factor\":8",
            "ramp_step_factor",
        ),
        ("\"scale\":0.9,", "\"scale\":0.5,", "ramp_revert"),
    ] {
        let bad = text.replace(from, to);
        assert_ne!(bad, text, "{from}");
        let err = serde_json::from_str::<SwitchingCurriculum>(&bad).unwrap_err();
        assert!(err.to_string().contains(name), "{err}");
    }
    for bad in [
        CurriculumConfig {
            replay_ramp_max_step_factor: 0,
            ..config.clone()
        },
        CurriculumConfig {
            replay_ramp_max_step_factor: 2,
            ..fast(Mode::Warl)
        },
    ] {
        let err = SwitchingCurriculum::new(bad).unwrap_err();
        assert!(
            err.to_string().contains("replay_ramp_max_step_factor"),
            "{err}"
        );
    }
}

#[test]
fn ramp_switches_at_the_computed_iteration() {
    // Success rates per iteration 0.2, 0.4, 0.6, 0.8, then 1.0: after n >= 4 iterations
    // zeta_n = 1 - 2/n and delta_zeta_n = 2 / (n (n - 1)).
    // delta = 0.01 -> n (n - 1) >= 200 -> n = 15 (14 * 13 = 182 is not enough).
    // gamma = 0.9 additionally needs 1 - 2/n >= 0.9 -> n = 20.
    for (gamma, delta, unit, want) in [
        (0.6, 0.01, DeltaZetaUnit::PerIteration, 15),
        (0.9, 0.01, DeltaZetaUnit::PerIteration, 20),
        (0.6, 0.001, DeltaZetaUnit::PerEpisode, 15),
        (0.6, 0.05, DeltaZetaUnit::PerIteration, 7),
    ] {
        let cfg = CurriculumConfig {
            gamma,
            delta,
            delta_zeta_unit: unit,
            min_phase_episodes: 0,
            max_phase_iterations: None,
            ..Default::default()
        };
        let mut cur = SwitchingCurriculum::new(cfg).unwrap();
        let mut switched = None;
        for n in 1..=100u64 {
            let s = [2, 4, 6, 8].get(n as usize - 1).copied().unwrap_or(10);
            if let Some(t) = iteration(&mut cur, 10, s, None) {
                switched = Some((n, t));
                break;
            }
        }
        let (n, t) = switched.expect("no switch");
        assert_eq!(n, want, "gamma {gamma} delta {delta} {unit:?}");
        assert_eq!(t.iteration, want);
        assert_eq!(t.phase_iterations, want);
        assert_eq!(t.episodes_in_phase, 10 * want);
        assert!((t.zeta - (1.0 - 2.0 / want as f64)).abs() < 1e-12);
        assert_eq!(
            (t.from, t.to, t.reason),
            (
                Phase::JointWrench,
                Phase::Adaptation,
                SwitchReason::Converged
            )
        );
        assert_eq!((t.alpha_before, t.alpha_after), (1.0, 0.8));
        // The new phase starts from scratch.
        assert_eq!(cur.episodes_in_phase(), 0);
        assert_eq!(cur.zeta(), None);
        assert_eq!(cur.delta_zeta(), None);
        assert_eq!(cur.phase_iterations(), 0);
    }
}

#[test]
fn no_switch_before_min_phase_episodes() {
    let cfg = CurriculumConfig {
        min_phase_episodes: 50,
        ..fast(Mode::Warl)
    };
    let mut cur = SwitchingCurriculum::new(cfg).unwrap();
    for _ in 0..4 {
        assert!(iteration(&mut cur, 10, 10, None).is_none());
    }
    // 50 episodes after the fifth iteration, delta_zeta = 0.
    assert!(iteration(&mut cur, 10, 10, None).is_some());
}

#[test]
fn empty_iterations_and_first_iteration_never_switch() {
    let mut cur = SwitchingCurriculum::new(fast(Mode::Warl)).unwrap();
    assert!(cur.end_iteration().is_none()); // no episodes
    assert!(iteration(&mut cur, 10, 10, None).is_none()); // no zeta_before
    assert!(cur.end_iteration().is_none()); // empty iteration: delta undefined
    assert_eq!(cur.delta_zeta(), None);
    assert!(iteration(&mut cur, 10, 10, None).is_some());
}

#[test]
fn warl_alpha_schedule_reaches_done_after_21_decays() {
    let mut cur = SwitchingCurriculum::new(fast(Mode::Warl)).unwrap();
    assert_eq!(cur.alpha(), 1.0);
    let ts = run_to_done(&mut cur, None);
    assert_eq!(ts.len(), 42, "21 Joint+Wrench and 21 adaptation phases");
    for (k, pair) in ts.chunks(2).enumerate() {
        let (jw, ad) = (&pair[0], &pair[1]);
        let a = 0.8f64.powi(k as i32);
        assert_eq!((jw.from, jw.to), (Phase::JointWrench, Phase::Adaptation));
        assert!((jw.alpha_before - a).abs() < 1e-12 && (jw.alpha_after - 0.8 * a).abs() < 1e-12);
        assert_eq!(jw.cycle, k as u64);
        assert_eq!(ad.from, Phase::Adaptation);
        assert_eq!(
            ad.alpha_before, ad.alpha_after,
            "alpha changes only after Joint+Wrench"
        );
        if k < 20 {
            assert_eq!((ad.to, ad.cycle), (Phase::JointWrench, k as u64 + 1));
        } else {
            assert_eq!((ad.to, ad.cycle), (Phase::Done, 20));
        }
        assert!(ts.iter().all(|t| t.phase_iterations == 2));
    }
    // 0.8^20 = 0.0115 > 0.01 still runs a Joint+Wrench phase; 0.8^21 = 0.0092 still gets
    // its adaptation phase, then the outer while condition ends the curriculum.
    assert!((ts[40].alpha_before - 0.8f64.powi(20)).abs() < 1e-15);
    assert!((cur.alpha() - 0.8f64.powi(21)).abs() < 1e-15 && cur.alpha() < 0.01);
    assert_eq!(cur.decays(), 21);
    assert_eq!(cur.phase(), Phase::Done);
    assert_eq!(cur.iteration(), 84);
    for _ in 0..5 {
        assert!(iteration(&mut cur, 10, 3, None).is_none());
    }
    assert!(
        (cur.zeta().unwrap() - 0.3).abs() < 1e-12,
        "zeta still tracked when done"
    );
    let s = cur.summary();
    assert_eq!(
        (s.phase, s.mode, s.cycle, s.phase_serial),
        ("done", "warl", 20, 42)
    );
    assert!(!s.cap_fired);
}

#[test]
fn no_switch_never_adapts() {
    let mut cur = SwitchingCurriculum::new(fast(Mode::NoSwitch)).unwrap();
    let w = vec![[1.0f32; 6]; 4];
    let ts = run_to_done(&mut cur, Some(&w));
    assert_eq!(ts.len(), 21);
    assert!(ts.iter().all(|t| t.from == Phase::JointWrench));
    assert!(ts[..20].iter().all(|t| t.to == Phase::JointWrench));
    assert_eq!(ts[20].to, Phase::Done);
    for (k, t) in ts.iter().enumerate() {
        assert!((t.alpha_after - 0.8f64.powi(k as i32 + 1)).abs() < 1e-12);
    }
    assert_eq!(
        cur.saved_wrench().version,
        0,
        "nothing replays, nothing stored"
    );
    assert!(cur.buffer().is_empty());
    assert!(!warl_curriculum::wrench_penalty_enabled(
        Mode::NoWrenchReward
    ));
}

#[test]
fn no_wrench_reward_has_warl_state_machine() {
    let mut a = SwitchingCurriculum::new(fast(Mode::Warl)).unwrap();
    let mut b = SwitchingCurriculum::new(fast(Mode::NoWrenchReward)).unwrap();
    let ta = run_to_done(&mut a, None);
    let tb = run_to_done(&mut b, None);
    assert_eq!(ta, tb);
}

#[test]
fn baseline_is_done_with_zero_alpha() {
    let mut cur = SwitchingCurriculum::new(fast(Mode::Baseline)).unwrap();
    assert_eq!((cur.phase(), cur.alpha()), (Phase::Done, 0.0));
    assert!(!cur.wrench_policy_trainable());
    let w = vec![[1.0f32; 6]; 3];
    for _ in 0..10 {
        assert!(iteration(&mut cur, 10, 7, Some(&w)).is_none());
    }
    assert!((cur.zeta().unwrap() - 0.7).abs() < 1e-12);
    assert_eq!(cur.delta_zeta(), Some(0.0));
    assert!(cur.buffer().is_empty());
    assert_eq!(cur.summary().mode, "baseline");
}

#[test]
fn cap_fires_and_is_reported() {
    let cfg = CurriculumConfig {
        max_phase_iterations: Some(5),
        ..fast(Mode::Warl)
    };
    let mut cur = SwitchingCurriculum::new(cfg).unwrap();
    for _ in 0..4 {
        assert!(iteration(&mut cur, 10, 0, None).is_none());
    }
    let t = iteration(&mut cur, 10, 0, None).expect("cap");
    assert_eq!(
        (t.reason, t.from, t.to, t.phase_iterations),
        (SwitchReason::Cap, Phase::JointWrench, Phase::Adaptation, 5)
    );
    assert_eq!(t.zeta, 0.0);
    assert!(cur.cap_fired());
    assert_eq!(cur.last_transition(), Some(&t));
    let s = cur.summary();
    assert!(s.cap_fired);
    assert_eq!((s.cap_fires, s.phase, s.alpha), (1, "adaptation", 0.8));
    // A converging phase is reported as converged, not cap.
    iteration(&mut cur, 10, 10, None);
    let t = iteration(&mut cur, 10, 10, None).unwrap();
    assert_eq!(t.reason, SwitchReason::Converged);
    assert_eq!(cur.cap_fires(), 1);
}

#[test]
fn stores_only_successful_joint_wrench_sequences_and_replays_sigma_w_saved() {
    let cfg = CurriculumConfig {
        n_succ: 3,
        delta: 0.05,
        delta_zeta_unit: DeltaZetaUnit::PerIteration,
        ..fast(Mode::Warl)
    };
    let mut cur = SwitchingCurriculum::new(cfg).unwrap();
    assert!(cur.wrench_policy_trainable());
    let seq = |x: f32, len: usize| vec![[x, 0.0, 0.0, 0.0, 0.0, 0.0]; len];
    assert_eq!((cur.phase(), cur.alpha()), (Phase::JointWrench, 1.0));
    assert_eq!(
        cur.record_episode(false, Some(&seq(9.0, 3))).unwrap(),
        RecordOutcome::Counted
    );
    assert_eq!(
        cur.record_episode(true, None).unwrap(),
        RecordOutcome::Counted
    );
    assert_eq!(
        cur.record_episode(true, Some(&seq(1.0, 3))).unwrap(),
        RecordOutcome::Stored
    );
    assert_eq!(
        cur.record_episode(true, Some(&seq(3.0, 3))).unwrap(),
        RecordOutcome::Stored
    );
    assert_eq!(
        cur.record_episode(true, Some(&seq(2.0, 3))).unwrap(),
        RecordOutcome::SavedWrenchUpdated { version: 1 }
    );
    assert_eq!(cur.saved_wrench().steps, seq(2.0, 3));
    // zeta 4/5, then 14/15 (delta 0.13), then 24/25 (delta 0.027 <= 0.05): switch.
    assert!(cur.end_iteration().is_none());
    assert!(iteration(&mut cur, 10, 10, None).is_none());
    let t = iteration(&mut cur, 10, 10, None).unwrap();
    assert_eq!(t.to, Phase::Adaptation);
    assert_eq!(t.saved_wrench_version, 1);
    assert!(!cur.wrench_policy_trainable());
    assert_eq!((cur.phase(), cur.replay_scale()), (Phase::Adaptation, 0.8));
    // Replay: sigma * W_saved(t), zero beyond its length.
    assert_eq!(cur.saved_wrench_at(2), seq(2.0, 1)[0]);
    assert_eq!(cur.saved_wrench_at(3), ZERO_WRENCH);
    assert_eq!(cur.saved_wrench_at(1), seq(2.0, 1)[0]);
    // No storing during adaptation.
    let before = cur.buffer().clone();
    for _ in 0..5 {
        assert_eq!(
            cur.record_episode(true, Some(&seq(7.0, 3))).unwrap(),
            RecordOutcome::Counted
        );
    }
    assert_eq!(cur.buffer(), &before);
    // Non-finite wrench: error, nothing recorded.
    let n = cur.episodes_in_phase();
    let mut bad = seq(1.0, 2);
    bad[1][3] = f32::INFINITY;
    assert!(matches!(
        cur.record_episode(true, Some(&bad)),
        Err(CurriculumError::NonFiniteWrench {
            step: 1,
            component: 3
        })
    ));
    assert_eq!(cur.episodes_in_phase(), n);
}

#[test]
fn stale_episodes_are_ignored() {
    let mut cur = SwitchingCurriculum::new(fast(Mode::Warl)).unwrap();
    let serial = cur.phase_serial();
    iteration(&mut cur, 10, 10, None);
    iteration(&mut cur, 10, 10, None).unwrap();
    assert_eq!(cur.phase_serial(), serial + 1);
    assert_eq!(
        cur.record_episode_in_phase(serial, true, None).unwrap(),
        RecordOutcome::Stale
    );
    assert_eq!(cur.episodes_in_phase(), 0);
    assert_eq!(
        cur.record_episode_in_phase(serial + 1, true, None).unwrap(),
        RecordOutcome::Counted
    );
    assert_eq!(cur.episodes_in_phase(), 1);
}

#[test]
fn ema_zeta_drives_switches() {
    let cfg = CurriculumConfig {
        zeta: ZetaConfig::Ema { beta: 0.9 },
        delta: 1e-3,
        ..fast(Mode::Warl)
    };
    let mut cur = SwitchingCurriculum::new(cfg).unwrap();
    // Alternate 10 failures then 10 successes: the bias-corrected EMA moves a lot, no
    // switch; then steady successes converge.
    for _ in 0..5 {
        assert!(iteration(&mut cur, 10, 0, None).is_none());
        assert!(iteration(&mut cur, 10, 10, None).is_none());
    }
    let mut n = 0;
    while iteration(&mut cur, 10, 10, None).is_none() {
        n += 1;
        assert!(n < 100);
    }
    assert_eq!(cur.phase(), Phase::Adaptation);
}

/// Drives `cur` through a fixed, varied stream and returns what happened.
fn drive(cur: &mut SwitchingCurriculum, iters: usize) -> Vec<(Option<Transition>, String)> {
    (0..iters)
        .map(|i| {
            let succ = ((i * 7) % 11) as u32;
            let w: Vec<Wrench> = (0..(i % 5 + 1))
                .map(|t| [t as f32, i as f32 * 0.5, 0.0, 0.1, 0.0, 0.0])
                .collect();
            let t = iteration(cur, 10, succ, Some(&w));
            (t, serde_json::to_string(&cur.summary()).unwrap())
        })
        .collect()
}

fn resumable_cfg() -> CurriculumConfig {
    CurriculumConfig {
        delta: 0.05,
        gamma: 0.3,
        min_phase_episodes: 0,
        max_phase_iterations: Some(7),
        n_succ: 4,
        ..Default::default()
    }
}

#[test]
fn persistence_round_trip_continues_identically() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("curriculum.json");
    let mut cur = SwitchingCurriculum::new(resumable_cfg()).unwrap();
    drive(&mut cur, 23);
    // Mid-iteration state (pending episodes, partly filled buffer) must survive too.
    cur.record_episode(true, Some(&[[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]]))
        .unwrap();
    assert!(
        cur.phase_serial() > 0 && cur.saved_wrench().version > 0,
        "{:?}",
        cur.summary()
    );
    cur.save(&path).unwrap();
    let mut loaded = SwitchingCurriculum::load(&path).unwrap();
    assert_eq!(loaded, cur);
    let a = drive(&mut cur, 40);
    let b = drive(&mut loaded, 40);
    assert_eq!(a, b);
    assert!(a.iter().any(|(t, _)| t.is_some()));
    assert_eq!(loaded, cur);
    // Overwriting works and leaves no temporary files.
    cur.save(&path).unwrap();
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
    // Plain serde goes through the same validation.
    let v: serde_json::Value = serde_json::from_slice(&cur.to_json().unwrap()).unwrap();
    let back: SwitchingCurriculum = serde_json::from_value(v).unwrap();
    assert_eq!(back, cur);
}

fn corrupted(
    edit: impl FnOnce(&mut serde_json::Value),
) -> Result<SwitchingCurriculum, CurriculumError> {
    let mut cur = SwitchingCurriculum::new(resumable_cfg()).unwrap();
    drive(&mut cur, 23);
    let mut v: serde_json::Value = serde_json::from_slice(&cur.to_json().unwrap()).unwrap();
    edit(&mut v);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.json");
    std::fs::write(&path, serde_json::to_vec(&v).unwrap()).unwrap();
    SwitchingCurriculum::load(&path)
}

fn field_of(r: Result<SwitchingCurriculum, CurriculumError>) -> String {
    match r {
        Err(CurriculumError::InvalidState { field, .. }) => field,
        other => panic!("expected InvalidState, got {other:?}"),
    }
}

#[test]
fn corrupted_files_are_rejected_naming_the_field() {
    // NaN cannot be written as JSON: serde_json writes null, which must not load.
    assert!(matches!(
        corrupted(|v| v["alpha"] = serde_json::Value::from(f64::NAN)),
        Err(CurriculumError::Parse { .. })
    ));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nan.json");
    let cur = SwitchingCurriculum::new(resumable_cfg()).unwrap();
    let text = String::from_utf8(cur.to_json().unwrap())
        .unwrap()
        .replace("\"alpha\":1.0", "\"alpha\":NaN");
    assert!(text.contains("NaN"));
    std::fs::write(&path, text).unwrap();
    assert!(matches!(
        SwitchingCurriculum::load(&path),
        Err(CurriculumError::Parse { .. })
    ));

    assert_eq!(field_of(corrupted(|v| v["alpha"] = 1.5.into())), "alpha");
    assert_eq!(field_of(corrupted(|v| v["alpha"] = 0.5.into())), "alpha");
    assert_eq!(
        field_of(corrupted(|v| v["config"]["sigma"] = 1.5.into())),
        "config.sigma"
    );
    assert_eq!(field_of(corrupted(|v| v["cycle"] = 99.into())), "cycle");
    assert_eq!(field_of(corrupted(|v| v["format"] = 2.into())), "format");
    assert_eq!(
        field_of(corrupted(|v| v["phase_iterations"] = 7.into())),
        "phase_iterations"
    );
    assert_eq!(
        field_of(corrupted(
            |v| v["zeta_tracker"]["successes"] = 100_000.into()
        )),
        "zeta_tracker.successes"
    );
    assert_eq!(
        field_of(corrupted(|v| {
            let seq = serde_json::json!([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]);
            v["buffer"]["sequences"] = serde_json::json!([seq, seq, seq, seq]);
        })),
        "buffer.sequences"
    );
    assert!(matches!(
        corrupted(|v| v["bogus"] = 1.into()),
        Err(CurriculumError::Parse { .. })
    ));
    let path = dir.path().join("trunc.json");
    let bytes = cur.to_json().unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    assert!(matches!(
        SwitchingCurriculum::load(&path),
        Err(CurriculumError::Parse { .. })
    ));
    assert!(matches!(
        SwitchingCurriculum::load(&dir.path().join("missing.json")),
        Err(CurriculumError::Io { .. })
    ));
}

/// xorshift64*: a tiny deterministic RNG so the test needs no dependency.
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Paper scale: 983 episodes per iteration, success probability rising from 0.4 to 0.9
/// with a time constant of 20 iterations. With the default config (paper values,
/// per-episode delta_zeta) a phase lasts ~60 iterations, so 42 phases take ~2500
/// iterations (paper: "about 2000 iterations to complete the curriculum"). With the
/// per-iteration unit the same phase runs for hundreds of iterations.
#[test]
fn paper_scale_phase_length_matches_the_paper() {
    let e = warl_curriculum::PAPER_EPISODES_PER_ITERATION.round() as u32;
    let phase_len = |unit: DeltaZetaUnit, seed: u64| -> Option<u64> {
        let cfg = CurriculumConfig {
            delta_zeta_unit: unit,
            max_phase_iterations: None,
            ..Default::default()
        };
        let mut cur = SwitchingCurriculum::new(cfg).unwrap();
        let mut rng = Rng(seed);
        for n in 1..=300u64 {
            let p = 0.9 - 0.5 * (-(n as f64) / 20.0).exp();
            for _ in 0..e {
                cur.record_episode(rng.uniform() < p, None).unwrap();
            }
            if let Some(t) = cur.end_iteration() {
                return Some(t.phase_iterations);
            }
        }
        None
    };
    for seed in [1, 2, 3] {
        let n =
            phase_len(DeltaZetaUnit::PerEpisode, seed * 7919).expect("per-episode phase converges");
        assert!(
            (40..=100).contains(&n),
            "seed {seed}: phase of {n} iterations"
        );
        eprintln!(
            "seed {seed}: per-episode {n}, per-iteration {:?}",
            phase_len(DeltaZetaUnit::PerIteration, seed * 7919)
        );
        assert!(phase_len(DeltaZetaUnit::PerIteration, seed * 7919).is_none_or(|m| m > 150));
    }
}

#[test]
fn final_replay_to_zero_ramps_the_last_adaptation_down_to_no_wrench() {
    // sigma 0.8, epsilon 0.7: the first adaptation (alpha 0.8) ramps to sigma, the second
    // (alpha 0.64 <= epsilon, the last one) to 0 with the flag, to sigma without it. Base
    // step (1 - 0.8) / 2 = 0.1, fixed, no hold; every gate passes.
    let w = vec![[2.0f32, 0.0, 0.0, 0.0, 0.0, 0.0]; 3];
    let config = |final_replay_to_zero: bool| CurriculumConfig {
        final_replay_to_zero,
        ..two_step_ramp()
    };
    // (alpha, replay scale) after each adaptation iteration, until Done.
    let trace = |cur: &mut SwitchingCurriculum| {
        let mut out = Vec::new();
        while cur.phase() != Phase::Done {
            let adapting = cur.phase() == Phase::Adaptation;
            let alpha = cur.alpha();
            let scale = cur.replay_scale();
            iteration(cur, 10, 10, if adapting { None } else { Some(&w) });
            if adapting {
                out.push((alpha, scale));
            }
            assert!(out.len() < 100, "never done: {out:?}");
        }
        out
    };
    let scales = |t: &[(f64, f64)], alpha: f64| -> Vec<f64> {
        t.iter()
            .filter(|(a, _)| (a - alpha).abs() < 1e-12)
            .map(|&(_, k)| (k * 1e6).round() / 1e6)
            .collect()
    };
    let paper = trace(&mut SwitchingCurriculum::new(config(false)).unwrap());
    assert_eq!(scales(&paper, 0.8), [1.0, 0.9, 0.8]);
    assert_eq!(scales(&paper, 0.64), [1.0, 0.9, 0.8]);

    let mut cur = SwitchingCurriculum::new(config(true)).unwrap();
    let out = trace(&mut cur.clone());
    assert_eq!(
        scales(&out, 0.8),
        [1.0, 0.9, 0.8],
        "not the last adaptation"
    );
    let want: Vec<f64> = (0..=10).map(|i| (10 - i) as f64 / 10.0).collect();
    assert_eq!(scales(&out, 0.64), want, "the last adaptation ends at 0");

    // Mid-ramp below sigma in the last adaptation: saved, loaded, and still going down;
    // the same scale in an adaptation that is not the last one is rejected by name.
    while !(cur.phase() == Phase::Adaptation && cur.alpha() < 0.7) {
        iteration(&mut cur, 10, 10, Some(&w));
    }
    for _ in 0..5 {
        iteration(&mut cur, 10, 10, None);
    }
    assert!(
        (cur.replay_scale() - 0.5).abs() < 1e-9,
        "{}",
        cur.replay_scale()
    );
    let text = serde_json::to_string(&cur).unwrap();
    let mut back: SwitchingCurriculum = serde_json::from_str(&text).unwrap();
    iteration(&mut back, 10, 10, None);
    assert!((back.replay_scale() - 0.4).abs() < 1e-9);
    let bad = text.replace(
        "\"final_replay_to_zero\":true",
        "\"final_replay_to_zero\":false",
    );
    assert_ne!(bad, text);
    let err = serde_json::from_str::<SwitchingCurriculum>(&bad).unwrap_err();
    assert!(err.to_string().contains("replay_scale"), "{err}");

    let err = SwitchingCurriculum::new(CurriculumConfig {
        replay_ramp_iterations: 0,
        ..config(true)
    })
    .unwrap_err();
    assert!(err.to_string().contains("final_replay_to_zero"), "{err}");
}

/// After a learner resumes from an older checkpoint the run's iteration numbers are the
/// learner's: the curriculum takes them, and drops the lost iterations from the phase count.
#[test]
fn align_iteration_takes_the_learners_count() {
    let mut cur = SwitchingCurriculum::new(CurriculumConfig {
        max_phase_iterations: None,
        ..fast(Mode::Warl)
    })
    .unwrap();
    for _ in 0..5 {
        iteration(&mut cur, 10, 0, None);
    }
    assert_eq!(cur.iteration(), 5);
    assert_eq!(
        cur.phase_iterations(),
        5,
        "no success: still the first phase"
    );
    assert_eq!(cur.align_iteration(5), None, "already the learner's count");
    assert_eq!(cur.align_iteration(3), Some(5), "the learner went back 2");
    assert_eq!(cur.iteration(), 3);
    assert_eq!(
        cur.phase_iterations(),
        3,
        "the lost iterations leave the phase count"
    );
    iteration(&mut cur, 10, 0, None);
    assert_eq!(cur.iteration(), 4);
    // The aligned state's snapshot loads (phase_iterations <= iteration holds).
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("curriculum.json");
    cur.save(&path).unwrap();
    let back = SwitchingCurriculum::load(&path).unwrap();
    assert_eq!((back.iteration(), back.phase_iterations()), (4, 4));
    // A curriculum that missed iterations (it was down) catches up; the phase count stays.
    assert_eq!(cur.align_iteration(9), Some(4));
    assert_eq!((cur.iteration(), cur.phase_iterations()), (9, 4));
}

/// `replay_feedback`: pi_w's share of the replay is `(k - floor) / (1 - floor)` of the ramp's
/// scale k, 1 when an adaptation starts and 0 at the floor (sigma; 0 in the last adaptation
/// with `final_replay_to_zero`), 0 outside adaptation and without the flag; its alpha is the
/// one the frozen pi_w was trained at. Without a ramp the flag is refused by name.
#[test]
fn replay_feedback_falls_with_the_ramp_from_pi_w_alone_to_w_saved_alone() {
    let w = vec![[2.0f32, 0.0, 0.0, 0.0, 0.0, 0.0]; 3];
    let config = |replay_feedback: bool| CurriculumConfig {
        final_replay_to_zero: true,
        replay_feedback,
        ..two_step_ramp()
    };
    // (alpha, k, b, pi_w's alpha) at each adaptation iteration, until Done.
    let trace = |cur: &mut SwitchingCurriculum| {
        let mut out = Vec::new();
        while cur.phase() != Phase::Done {
            let adapting = cur.phase() == Phase::Adaptation;
            if adapting {
                let r = |x: f64| (x * 1e6).round() / 1e6;
                out.push((
                    r(cur.alpha()),
                    r(cur.replay_scale()),
                    r(cur.replay_feedback()),
                    r(cur.feedback_alpha()),
                ));
            } else {
                assert_eq!(cur.replay_feedback(), 0.0, "no feedback in Joint+Wrench");
            }
            iteration(cur, 10, 10, if adapting { None } else { Some(&w) });
            assert!(out.len() < 100, "never done: {out:?}");
        }
        out
    };
    let on = trace(&mut SwitchingCurriculum::new(config(true)).unwrap());
    let first: Vec<_> = on.iter().filter(|x| x.0 == 0.8).copied().collect();
    assert_eq!(
        first,
        [
            (0.8, 1.0, 1.0, 1.0),
            (0.8, 0.9, 0.5, 1.0),
            (0.8, 0.8, 0.0, 1.0)
        ]
    );
    // The last adaptation ramps to 0: b = k, pi_w's alpha is the previous phase's 0.8.
    let last: Vec<_> = on.iter().filter(|x| x.0 == 0.64).collect();
    assert_eq!(last.len(), 11, "{last:?}");
    assert!(last.iter().all(|x| x.2 == x.1 && x.3 == 0.8), "{last:?}");
    let off = trace(&mut SwitchingCurriculum::new(config(false)).unwrap());
    assert!(off.iter().all(|x| x.2 == 0.0), "{off:?}");

    let err = SwitchingCurriculum::new(CurriculumConfig {
        replay_ramp_iterations: 0,
        final_replay_to_zero: false,
        ..config(true)
    })
    .unwrap_err();
    assert!(err.to_string().contains("replay_feedback"), "{err}");
}
