//! Between the bus samples and the values of the closed loop
//! ([`Observation`], [`Command`], [`Estimate`]). Every conversion copies
//! `f64`s unchanged, so a value that crosses a process boundary arrives
//! with the same bits: this is what lets a lockstep run reproduce
//! `supervisor simulate` exactly.

use camera_model::Estimate;
use hand_bus::{PlantRecord, PlantState, TorqueCommand, VisionEstimate, NOT_MEASURED};
use hand_model::{JointTorques, Observation};

use crate::closed_loop::{Command, CommandInfo, EstimateAtUse, HoldGains, JointReading};
use crate::hold::Source;
use crate::in_process::SampleRecord;

/// The fields of a [`PlantState`] that describe the hand, from an
/// observation. Bookkeeping fields (seq, times, counters, flags) are the
/// caller's.
pub fn state_from_observation(obs: &Observation) -> PlantState {
    let mut s = PlantState {
        x_o: obs.object[0],
        y_o: obs.object[1],
        theta_o: obs.object[2],
        dx_o: obs.object_rate[0],
        dy_o: obs.object_rate[1],
        dtheta_o: obs.object_rate[2],
        d_n: obs.d_n,
        d_t: obs.d_t,
        applied_command_seq: NOT_MEASURED,
        ..Default::default()
    };
    s.set_joint_angles([
        obs.index_joints[0],
        obs.index_joints[1],
        obs.index_joints[2],
        obs.thumb_joints[0],
        obs.thumb_joints[1],
    ]);
    // The coupled joints move with their finger's MP joint.
    let [w1, w2] = obs.finger_rates;
    s.set_joint_rates([w1, w1, w1, w2, w2]);
    s
}

/// The observation a state carries. Fields the state does not carry
/// (fingertip centres, contact forces, energies) are zero; nothing
/// downstream of the plant reads them.
pub fn observation_of(s: &PlantState) -> Observation {
    let q = s.joint_angles();
    Observation {
        object: [s.x_o, s.y_o, s.theta_o],
        object_rate: [s.dx_o, s.dy_o, s.dtheta_o],
        index_joints: [q[0], q[1], q[2]],
        thumb_joints: [q[3], q[4]],
        finger_rates: [s.dtheta11, s.dtheta21],
        d_n: s.d_n,
        d_t: s.d_t,
        ..Default::default()
    }
}

/// What the controller reads of a state.
pub fn joint_reading(s: &PlantState) -> JointReading {
    JointReading {
        theta11: s.theta11,
        theta11_dot: s.dtheta11,
        theta21: s.theta21,
        theta21_dot: s.dtheta21,
    }
}

/// The torques of a command sample.
pub fn torques_of(c: &TorqueCommand) -> JointTorques {
    JointTorques {
        index: [c.u11, c.u12, c.u13],
        thumb: [c.u21, c.u22],
    }
}

/// The command sample of a controller output; the bookkeeping fields
/// (seq, answered state, estimate, times) are the caller's.
pub fn command_sample(cmd: &Command) -> TorqueCommand {
    let t = &cmd.torques;
    let mut c = TorqueCommand {
        theta11_desired: cmd.theta11_desired,
        theta21_desired: cmd.theta21_desired,
        theta_o_desired: cmd.theta_o_desired,
        kp_index: cmd.hold.kp_index,
        kp_thumb: cmd.hold.kp_thumb,
        kd: cmd.hold.kd,
        integral: cmd.integral,
        estimate_seq: NOT_MEASURED,
        estimate_age_ns: NOT_MEASURED,
        estimate_theta_o: f64::NAN,
        vision_delay_ms: f64::NAN,
        ..Default::default()
    };
    c.set_torques([t.index[0], t.index[1], t.index[2], t.thumb[0], t.thumb[1]]);
    c
}

/// The controller output a command sample carries.
pub fn command_of(c: &TorqueCommand) -> Command {
    Command {
        torques: torques_of(c),
        theta_o_desired: c.theta_o_desired,
        theta11_desired: c.theta11_desired,
        theta21_desired: c.theta21_desired,
        hold: HoldGains {
            kp_index: c.kp_index,
            kp_thumb: c.kp_thumb,
            kd: c.kd,
        },
        integral: c.integral,
    }
}

/// The estimate sample of the camera's output (`None`: no frame yet,
/// published as `valid = 0` so that a lockstep controller still gets an
/// answer for its state), with the latency in force and the camera's bound
/// on a fresh estimate's age.
pub fn estimate_sample(e: Option<&Estimate>, delay_ms: f64, fresh_bound_ns: u64) -> VisionEstimate {
    match e {
        Some(e) => VisionEstimate {
            frame_seq: e.frame_seq,
            capture_time_ns: e.capture_ns,
            delivery_time_ns: e.delivery_ns,
            theta_o_measured: e.theta_rad,
            delay_ms,
            fresh_bound_ns,
            valid: 1,
            ..Default::default()
        },
        None => VisionEstimate {
            frame_seq: NOT_MEASURED,
            capture_time_ns: NOT_MEASURED,
            delivery_time_ns: NOT_MEASURED,
            theta_o_measured: f64::NAN,
            delay_ms,
            fresh_bound_ns,
            valid: 0,
            ..Default::default()
        },
    }
}

/// The plant's record of a sample, as the report takes it.
pub fn sample_record_of(r: &PlantRecord) -> SampleRecord {
    let u = r.torques;
    SampleRecord {
        k: r.state.seq,
        t_ns: r.state.sim_time_ns,
        obs: observation_of(&r.state),
        torques: JointTorques {
            index: [u[0], u[1], u[2]],
            thumb: [u[3], u[4]],
        },
        theta11_desired: r.command.theta11_desired,
        theta21_desired: r.command.theta21_desired,
        source: match r.source {
            PlantRecord::FRESH => Source::Fresh,
            PlantRecord::INITIAL => Source::Initial,
            _ => Source::Held,
        },
        info: command_info(&r.command),
    }
}

/// What a command sample carries of its estimate, for the record.
pub fn command_info(c: &TorqueCommand) -> CommandInfo {
    CommandInfo {
        estimate_theta: c.estimate_theta_o,
        estimate_age_ns: (c.estimate_age_ns != NOT_MEASURED).then_some(c.estimate_age_ns),
        vision_delay_ms: c.vision_delay_ms,
    }
}

/// What the controller takes of an estimate sample at `now_ns` (on the
/// sample's clock): `None` for an invalid one.
pub fn estimate_at_use(v: &VisionEstimate, now_ns: u64) -> Option<EstimateAtUse> {
    v.is_valid().then(|| EstimateAtUse {
        theta_rad: v.theta_o_measured,
        age_ns: now_ns.saturating_sub(v.capture_time_ns),
        fresh_bound_ns: v.fresh_bound_ns,
    })
}

/// The camera estimate an estimate sample carries, its times shifted by
/// `−epoch_ns` (real time: onto the run's time axis; lockstep: 0).
pub fn estimate_of(v: &VisionEstimate, epoch_ns: u64) -> Option<Estimate> {
    v.is_valid().then(|| Estimate {
        theta_rad: v.theta_o_measured,
        capture_ns: v.capture_time_ns.saturating_sub(epoch_ns),
        delivery_ns: v.delivery_time_ns.saturating_sub(epoch_ns),
        frame_seq: v.frame_seq,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn odd_observation() -> Observation {
        // Values with every mantissa bit busy, and a NaN and a negative
        // zero, to catch any arithmetic on the way.
        Observation {
            object: [0.1 / 3.0, -0.0, std::f64::consts::PI / 7.0],
            object_rate: [1e-300, -2.5e-17, f64::MIN_POSITIVE],
            index_joints: [-0.7, 0.1 + 0.2, 1.0 / 3.0],
            thumb_joints: [-0.69, 1.2345678901234567],
            finger_rates: [3.0e-5, -7.77e-9],
            d_n: [1.0e-3 / 3.0, 2.0e-3 / 7.0],
            d_t: [f64::NAN, -1.0e-6],
            ..Default::default()
        }
    }

    fn bits(xs: &[f64]) -> Vec<u64> {
        xs.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn observation_round_trips_bit_for_bit() {
        let o = odd_observation();
        let back = observation_of(&state_from_observation(&o));
        for (a, b) in [
            (&o.object[..], &back.object[..]),
            (&o.object_rate[..], &back.object_rate[..]),
            (&o.index_joints[..], &back.index_joints[..]),
            (&o.thumb_joints[..], &back.thumb_joints[..]),
            (&o.finger_rates[..], &back.finger_rates[..]),
            (&o.d_n[..], &back.d_n[..]),
            (&o.d_t[..], &back.d_t[..]),
        ] {
            assert_eq!(bits(a), bits(b));
        }
        let s = state_from_observation(&o);
        assert_eq!(joint_reading(&s), JointReading::of(&o));
        assert_eq!(s.applied_command_seq, NOT_MEASURED);
    }

    #[test]
    fn command_round_trips_bit_for_bit() {
        let cmd = Command {
            torques: JointTorques {
                index: [0.1 / 3.0, -0.0, 1e-310],
                thumb: [-2.0 / 7.0, 5.5],
            },
            theta_o_desired: 3.0f64.to_radians(),
            theta11_desired: -0.7,
            theta21_desired: f64::NAN,
            hold: HoldGains {
                kp_index: 50.0 / 3.0,
                kp_thumb: 12.0,
                kd: 1e-3 / 7.0,
            },
            integral: -2.0 / 3.0,
        };
        let back = command_of(&command_sample(&cmd));
        assert_eq!(back.hold, cmd.hold);
        assert_eq!(back.integral.to_bits(), cmd.integral.to_bits());
        assert_eq!(bits(&back.torques.index), bits(&cmd.torques.index));
        assert_eq!(bits(&back.torques.thumb), bits(&cmd.torques.thumb));
        assert_eq!(
            bits(&[
                back.theta_o_desired,
                back.theta11_desired,
                back.theta21_desired
            ]),
            bits(&[
                cmd.theta_o_desired,
                cmd.theta11_desired,
                cmd.theta21_desired
            ])
        );
    }

    #[test]
    fn estimate_round_trips_and_none_is_invalid() {
        let e = Estimate {
            theta_rad: 0.1 / 3.0,
            capture_ns: 5_000_123,
            delivery_ns: 7_000_456,
            frame_seq: 42,
        };
        let v = estimate_sample(Some(&e), 12.5, 13_000_000);
        assert_eq!(estimate_of(&v, 0), Some(e));
        assert_eq!((v.delay_ms, v.fresh_bound_ns), (12.5, 13_000_000));
        let shifted = estimate_of(&v, 1_000_000).unwrap();
        assert_eq!(
            (shifted.capture_ns, shifted.delivery_ns),
            (4_000_123, 6_000_456)
        );
        let none = estimate_sample(None, 0.0, 13_000_000);
        assert!(!none.is_valid());
        assert_eq!(estimate_of(&none, 0), None);
    }
}
