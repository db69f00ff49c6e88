//! Checks of the hand model that `docs/model.md` states, plus the
//! cross-checks that make a wrong derivative impossible to miss.

use hand_model::kkt::{FullState, KktHand};
use hand_model::model::{fingertip_potential, NR};
use hand_model::*;

fn paper_setpoints() -> GraspSetpoints {
    GraspSetpoints {
        kp_index: 50.0,
        kp_thumb: 12.0,
        thumb_squeeze: 2.0_f64.to_radians(),
    }
}

fn grasp(hand: &Hand) -> InitialGrasp {
    initial_grasp(hand, &paper_setpoints()).expect("the paper's grasp exists")
}

/// The STP controller's proportional and derivative terms at fixed
/// set-points (the integrator frozen).
fn pd_torques(s: &HandState, des: [f64; 2], kd: f64) -> JointTorques {
    JointTorques {
        index: [-50.0 * (s.r[3] - des[0]) - kd * s.v[3], 0.0, 0.0],
        thumb: [-12.0 * (s.r[4] - des[1]) - kd * s.v[4], 0.0],
    }
}

#[test]
fn fingertips_are_71_6845_mm_apart_at_the_table_ii_pose() {
    let hand = Hand::new(HandParams::default());
    let tips = hand.fingertips(-40.0_f64.to_radians(), -40.0_f64.to_radians());
    let apart_mm = (tips[1][0] - tips[0][0]) * 1e3;
    assert!(
        (apart_mm - 71.6845).abs() < 5e-5,
        "tips {apart_mm} mm apart"
    );
    // 15.5 µm squeeze against W_o + 2a, shared by the two tips.
    let s = hand.table_ii_state();
    let o = hand.observe(&s);
    assert!(
        (o.d_n[0] + o.d_n[1] - 15.4986e-6).abs() < 1e-9,
        "d_n {:?}",
        o.d_n
    );
    assert_eq!(o.d_t, [0.0, 0.0]);
}

#[test]
fn fingertip_potential_partials_match_finite_differences() {
    let (e, dn, dt, th) = (0.232e6, 1.3e-3, -0.2e-3, -0.3);
    let (_, d) = fingertip_potential(e, dn, dt, th);
    let f = |a: f64, b: f64, c: f64| fingertip_potential(e, a, b, c).0;
    let fd = [
        (f(dn + 1e-9, dt, th) - f(dn - 1e-9, dt, th)) / 2e-9,
        (f(dn, dt + 1e-9, th) - f(dn, dt - 1e-9, th)) / 2e-9,
        (f(dn, dt, th + 1e-6) - f(dn, dt, th - 1e-6)) / 2e-6,
    ];
    for k in 0..3 {
        assert!(
            (d[k] - fd[k]).abs() <= 1e-6 * d[k].abs().max(1e-9),
            "partial {k}: {} vs {}",
            d[k],
            fd[k]
        );
    }
}

#[test]
fn potential_gradient_matches_finite_differences_of_the_potential() {
    let hand = Hand::new(HandParams::default());
    let g = grasp(&hand);
    let mut r = g.state.r;
    r[2] += 2.0_f64.to_radians(); // away from any symmetry
    r[0] += 1e-4;
    let (_, grad) = hand.potential_and_gradient(&r).unwrap();
    let scale = [1e-7, 1e-7, 1e-6, 1e-6, 1e-6];
    for k in 0..NR {
        let (mut rp, mut rm) = (r, r);
        rp[k] += scale[k];
        rm[k] -= scale[k];
        let fd = (hand.potential_and_gradient(&rp).unwrap().0
            - hand.potential_and_gradient(&rm).unwrap().0)
            / (2.0 * scale[k]);
        assert!(
            (grad[k] - fd).abs() < 1e-6 * grad[k].abs().max(1e-2),
            "∂V/∂r[{k}]: {} vs {}",
            grad[k],
            fd
        );
    }
}

#[test]
fn initial_grasp_is_an_equilibrium() {
    let hand = Hand::new(HandParams::default());
    let g = grasp(&hand);
    let s = g.state;
    assert!(s.r[2].abs() < 1e-12, "θ_o = {}", s.r[2]);
    let u = pd_torques(&s, [g.theta11_desired, g.theta21_desired], 1.0);
    let acc = hand.acceleration(&s, &u).unwrap();
    for a in acc {
        assert!(a.abs() < 1e-7, "accelerations {acc:?}");
    }
    let o = hand.observe(&s);
    assert!(
        o.normal_force[0] > 0.5 && o.normal_force[1] > 0.5,
        "{:?}",
        o.normal_force
    );
    assert!(
        (o.normal_force[0] - o.normal_force[1]).abs() < 1e-9,
        "{:?}",
        o.normal_force
    );
    // The tangential forces carry the object's weight: with θ_o = 0 the
    // tangential direction is +y.
    let weight = hand.params().object_mass * hand.params().gravity;
    let carried = -(o.tangential_force[0] + o.tangential_force[1]);
    assert!(
        (carried - weight).abs() < 1e-9,
        "carried {carried} N of {weight} N"
    );
    // The physical branch: the tips are pressed in far more than sheared.
    for i in 0..2 {
        assert!(
            o.d_n[i] > 1e-3 && o.d_t[i].abs() < 0.5e-3,
            "d_n {:?} d_t {:?}",
            o.d_n,
            o.d_t
        );
    }
    // Starting there, nothing moves.
    let mut st = s;
    for _ in 0..1000 {
        let u = pd_torques(&st, [g.theta11_desired, g.theta21_desired], 1.0);
        hand.advance(&mut st, &u, 1e-4, 10).unwrap();
    }
    for k in 0..NR {
        assert!(
            (st.r[k] - s.r[k]).abs() < 1e-10,
            "moved: {:?} vs {:?}",
            st.r,
            s.r
        );
    }
}

/// No damping, no control but the proportional springs: T + V + the
/// springs' energy is conserved.
#[test]
fn energy_is_conserved_without_damping() {
    let params = HandParams {
        fingertip_damping_normal: 0.0,
        fingertip_damping_tangential: 0.0,
        joint_viscous_friction: 0.0,
        ..HandParams::default()
    };
    let hand = Hand::new(params);
    let g = grasp(&hand);
    let des = [g.theta11_desired, g.theta21_desired];
    let mut s = g.state;
    // Knock it: a spin of the object and a push on the index.
    s.v[2] = 0.2;
    s.v[3] = -0.05;
    let energy = |s: &HandState| {
        let o = hand.observe(s);
        o.kinetic_energy
            + o.potential_energy
            + 0.5 * 50.0 * (s.r[3] - des[0]).powi(2)
            + 0.5 * 12.0 * (s.r[4] - des[1]).powi(2)
    };
    let e0 = energy(&s);
    let motion0 = hand.observe(&s).kinetic_energy;
    let mut worst: f64 = 0.0;
    for _ in 0..2000 {
        // The springs change within a step, so a held torque would do work:
        // conservation is checked with the torque evaluated inside every
        // RK4 stage, i.e. as a potential.
        hand.step_rk4_with(&mut s, 1e-4, |st| pd_torques(st, des, 0.0))
            .unwrap();
        worst = worst.max((energy(&s) - e0).abs());
    }
    let moved = (s.r[2] - g.state.r[2]).abs();
    assert!(moved > 1e-4, "the knock must move the object: {moved}");
    assert!(
        worst / e0.abs() < 1e-9,
        "relative drift {:e} of total energy {e0} J",
        worst / e0.abs()
    );
    eprintln!(
        "energy drift {:e} J: {:e} of the total, {:e} of the knock's kinetic energy",
        worst,
        worst / e0,
        worst / motion0
    );
}

/// The reduced form and the independent 12-coordinate KKT form (written
/// from the printed constraints, differentiated automatically) follow the
/// same closed-loop trajectory, and the KKT form keeps its constraints.
#[test]
fn kkt_and_reduced_forms_agree_in_closed_loop() {
    let hand = Hand::new(HandParams::default());
    let kkt = KktHand::new(&hand);
    let g = grasp(&hand);
    let mut reduced = g.state;
    let mut full: FullState = KktHand::from_reduced(&hand, &reduced);
    let residual0 = kkt
        .constraints(&full.q)
        .iter()
        .fold(0.0f64, |m, c| m.max(c.abs()));
    assert!(residual0 < 1e-15, "initial residual {residual0}");
    let (mut des11, des21) = (g.theta11_desired, g.theta21_desired);
    let target = 3.0_f64.to_radians();
    let (mut worst_residual, mut worst_gap) = (0.0f64, 0.0f64);
    for _ in 0..400 {
        // STP with its corrected sign, on the reduced state's θ_o.
        des11 += -0.2 * (target - reduced.r[2]) * 1e-3 * 20.0; // 20× K_I: move visibly in 0.4 s
        let u = pd_torques(&reduced, [des11, des21], 1.0);
        let u_full = JointTorques {
            index: [-50.0 * (full.q[3] - des11) - full.qd[3], 0.0, 0.0],
            thumb: [-12.0 * (full.q[6] - des21) - full.qd[6], 0.0],
        };
        for _ in 0..10 {
            hand.step_rk4(&mut reduced, &u, 1e-4).unwrap();
            kkt.step_rk4(&mut full, &u_full, 1e-4).unwrap();
        }
        let c = kkt.constraints(&full.q);
        worst_residual = c.iter().fold(worst_residual, |m, x| m.max(x.abs()));
        let (q, _) = hand.full_coordinates(&reduced);
        worst_gap = q
            .iter()
            .zip(&full.q)
            .fold(worst_gap, |m, (a, b)| m.max((a - b).abs()));
    }
    let turned = reduced.r[2] - g.state.r[2];
    assert!(
        turned.abs() > 0.5_f64.to_radians(),
        "the run must turn the object: {} deg",
        turned.to_degrees()
    );
    assert!(
        worst_residual < 1e-9,
        "constraint residual {worst_residual:e}"
    );
    assert!(worst_gap < 1e-9, "the forms differ by {worst_gap:e}");
    eprintln!(
        "turned {:.3} deg; residual {worst_residual:e}; gap {worst_gap:e}",
        turned.to_degrees()
    );
}
