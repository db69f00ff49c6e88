//! The initial grasp: the static equilibrium under the controller's
//! set-points (`docs/model.md#initial-grasp`).

use crate::model::{Hand, HandState, ModelError, NR};
use crate::params::HandParams;
use nalgebra::{SMatrix, SVector};
use std::fmt;

/// The joint-space springs that hold the grasp at equilibrium: the
/// proportional terms of the STP controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspSetpoints {
    /// K_P1, N·m/rad.
    pub kp_index: f64,
    /// K_P2, N·m/rad.
    pub kp_thumb: f64,
    /// θ₂₁^d − θ₂₁(0), rad: the thumb's squeeze.
    pub thumb_squeeze: f64,
}

/// The equilibrium found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialGrasp {
    /// The state at rest at the equilibrium.
    pub state: HandState,
    /// θ₁₁^d(0) that puts θ_o at its initial value.
    pub theta11_desired: f64,
    /// θ₂₁^d = θ₂₁(0) + squeeze.
    pub theta21_desired: f64,
    /// The generalised torques that hold the equilibrium at the two finger
    /// coordinates (−K_P(θ − θ^d)); the integral controller's bias torques.
    pub holding_torque: [f64; 2],
    /// |∇Π| at the solution (N and N·m mixed; a convergence measure).
    pub gradient_norm: f64,
}

/// Why no equilibrium was found.
#[derive(Debug, Clone, PartialEq)]
pub enum GraspError {
    /// The model failed along the way.
    Model(ModelError),
    /// Newton's method did not converge.
    NoConvergence {
        /// What was being solved.
        stage: &'static str,
        /// The residual reached.
        residual: f64,
    },
}

impl fmt::Display for GraspError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GraspError::Model(e) => write!(f, "no initial grasp: {e}"),
            GraspError::NoConvergence { stage, residual } => write!(
                f,
                "no initial grasp: {stage} did not converge (residual {residual:.3e}); \
                 check the hand geometry, the object width and the thumb squeeze"
            ),
        }
    }
}

impl std::error::Error for GraspError {}

impl From<ModelError> for GraspError {
    fn from(e: ModelError) -> Self {
        GraspError::Model(e)
    }
}

/// What holds the two finger coordinates at a static equilibrium: joint
/// springs K(θ − θ^d) (the STP controller's proportional terms) and
/// constant generalised torques (the integral controller's output).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Holding {
    /// Spring stiffness at θ₁₁ and θ₂₁, N·m/rad.
    pub stiffness: [f64; 2],
    /// Spring set-points θ₁₁^d and θ₂₁^d, rad.
    pub setpoint: [f64; 2],
    /// Constant generalised torques at θ₁₁ and θ₂₁, N·m.
    pub torque: [f64; 2],
}

/// Gradient of Π(r) = V(r) + ½K₁(θ₁₁ − θ₁₁^d)² + ½K₂(θ₂₁ − θ₂₁^d)² − τ·θ.
fn total_gradient(hand: &Hand, h: &Holding, r: &[f64; NR]) -> Result<SVector<f64, NR>, ModelError> {
    let (_, mut g) = hand.potential_and_gradient(r)?;
    for i in 0..2 {
        g[3 + i] += h.stiffness[i] * (r[3 + i] - h.setpoint[i]) - h.torque[i];
    }
    Ok(SVector::from_column_slice(&g))
}

/// The static equilibrium under `holding`, by Newton's method from `r`
/// (which it overwrites with the solution). Returns |∇Π| at the solution.
pub fn equilibrium(hand: &Hand, holding: &Holding, r: &mut [f64; NR]) -> Result<f64, GraspError> {
    solve_equilibrium(hand, holding, r)
}

fn springs(sp: &GraspSetpoints, des: [f64; 2]) -> Holding {
    Holding {
        stiffness: [sp.kp_index, sp.kp_thumb],
        setpoint: des,
        torque: [0.0; 2],
    }
}

/// Newton's method on ∇Π = 0. The Hessian is the central difference of the
/// analytic gradient: it only steers the iteration, the solution is where
/// the exact gradient vanishes.
fn solve_equilibrium(hand: &Hand, holding: &Holding, r: &mut [f64; NR]) -> Result<f64, GraspError> {
    let scale = [1e-3, 1e-3, 1e-2, 1e-2, 1e-2];
    let mut grad = total_gradient(hand, holding, r)?;
    for _ in 0..100 {
        let norm = grad.norm();
        if norm < 1e-11 {
            return Ok(norm);
        }
        let mut hess = SMatrix::<f64, NR, NR>::zeros();
        for k in 0..NR {
            let hk = 1e-6 * scale[k];
            let mut rp = *r;
            let mut rm = *r;
            rp[k] += hk;
            rm[k] -= hk;
            let col = (total_gradient(hand, holding, &rp)? - total_gradient(hand, holding, &rm)?)
                / (2.0 * hk);
            hess.set_column(k, &col);
        }
        let hess = 0.5 * (hess + hess.transpose());
        let step = hess.lu().solve(&(-grad)).ok_or(GraspError::NoConvergence {
            stage: "the Newton step",
            residual: norm,
        })?;
        // Backtrack until the grasp is valid and the residual falls.
        let mut t = 1.0;
        loop {
            let trial: [f64; NR] = std::array::from_fn(|k| r[k] + t * step[k]);
            if let Ok(g) = total_gradient(hand, holding, &trial) {
                if g.norm() < norm || t < 1e-6 {
                    *r = trial;
                    grad = g;
                    break;
                }
            }
            t *= 0.5;
            if t < 1e-9 {
                return Err(GraspError::NoConvergence {
                    stage: "the line search",
                    residual: norm,
                });
            }
        }
    }
    let norm = grad.norm();
    if norm < 1e-8 {
        Ok(norm)
    } else {
        Err(GraspError::NoConvergence {
            stage: "the equilibrium",
            residual: norm,
        })
    }
}

/// Finds the initial grasp (`docs/model.md#initial-grasp`): from the Table II pose, the
/// thumb squeeze is ramped in without gravity, then gravity, while Newton's
/// method follows the equilibrium; then a secant iteration on θ₁₁^d puts
/// θ_o at its initial value.
pub fn initial_grasp(hand: &Hand, sp: &GraspSetpoints) -> Result<InitialGrasp, GraspError> {
    let params: &HandParams = hand.params();
    let theta11_0 = params.initial_index_joints[0];
    let theta21_des = params.initial_thumb_joints[0] + sp.thumb_squeeze;
    let target = params.initial_object_orientation;
    let mut r = hand.table_ii_state().r;

    // First the squeeze alone, without gravity, so that d_t stays zero and
    // the iteration starts on the physical branch (d_n ≫ |d_t|); then
    // gravity. Ramping both at once from the barely touching Table II pose
    // lands on the other branch of the fingertip potential, where the
    // weight hangs on a large tangential deformation and d_n is tiny.
    const SQUEEZE_STEPS: usize = 30;
    const GRAVITY_STEPS: usize = 10;
    let weightless = Hand::new(HandParams {
        gravity: 0.0,
        ..params.clone()
    });
    for k in 0..SQUEEZE_STEPS {
        // Geometric from 1% of the squeeze: the first steps are the hardest.
        let lambda = 0.01f64.powf(1.0 - k as f64 / (SQUEEZE_STEPS - 1) as f64);
        let ramp_sp = GraspSetpoints {
            thumb_squeeze: lambda * sp.thumb_squeeze,
            ..*sp
        };
        let des = [
            theta11_0,
            params.initial_thumb_joints[0] + ramp_sp.thumb_squeeze,
        ];
        solve_equilibrium(&weightless, &springs(&ramp_sp, des), &mut r)?;
    }
    for k in 1..=GRAVITY_STEPS {
        let lambda = k as f64 / GRAVITY_STEPS as f64;
        let ramp_hand = Hand::new(HandParams {
            gravity: lambda * params.gravity,
            ..params.clone()
        });
        solve_equilibrium(&ramp_hand, &springs(sp, [theta11_0, theta21_des]), &mut r)?;
    }

    // Secant on θ₁₁^d so that θ_o = target at equilibrium.
    let solve_at = |t11d: f64, r: &mut [f64; NR]| -> Result<f64, GraspError> {
        solve_equilibrium(hand, &springs(sp, [t11d, theta21_des]), r)?;
        Ok(r[2] - target)
    };
    let mut x0 = theta11_0;
    let mut f0 = solve_at(x0, &mut r)?;
    let mut x1 = x0 + 0.1f64.to_radians();
    let mut f1 = solve_at(x1, &mut r)?;
    for _ in 0..50 {
        if f1.abs() < 1e-13 {
            break;
        }
        let x2 = x1 - f1 * (x1 - x0) / (f1 - f0);
        x0 = x1;
        f0 = f1;
        x1 = x2;
        f1 = solve_at(x1, &mut r)?;
    }
    if f1.abs() > 1e-10 {
        return Err(GraspError::NoConvergence {
            stage: "the θ₁₁^d secant",
            residual: f1,
        });
    }
    let gradient_norm = solve_equilibrium(hand, &springs(sp, [x1, theta21_des]), &mut r)?;
    Ok(InitialGrasp {
        state: HandState { r, v: [0.0; NR] },
        theta11_desired: x1,
        theta21_desired: theta21_des,
        holding_torque: [
            -sp.kp_index * (r[3] - x1),
            -sp.kp_thumb * (r[4] - theta21_des),
        ],
        gradient_norm,
    })
}

/// The static gain dθ_o/dθ₁₁^d of the STP loop at the grasp: how far the
/// object turns at equilibrium per radian of index set-point, by central
/// differences of exact equilibria. Its sign is the sign the integrator of
/// Eq. (8) must have; its size sets the loop gain K_I·|dθ_o/dθ₁₁^d|.
pub fn stp_static_gain(
    hand: &Hand,
    sp: &GraspSetpoints,
    g: &InitialGrasp,
) -> Result<f64, GraspError> {
    let delta = 1e-4;
    let at = |d: f64| -> Result<f64, GraspError> {
        let mut r = g.state.r;
        solve_equilibrium(
            hand,
            &springs(sp, [g.theta11_desired + d, g.theta21_desired]),
            &mut r,
        )?;
        Ok(r[2])
    };
    Ok((at(delta)? - at(-delta)?) / (2.0 * delta))
}

/// The static gain dθ_o/dX of the integral controller of Eq. (12) at the
/// grasp, where X is its integral term: u₁₂ = τ₁₂ + X, u₂₂ = τ₂₂ − X, with
/// no joint springs. Fails where the constant-torque equilibrium does not
/// exist or is singular.
pub fn integral_static_gain(hand: &Hand, g: &InitialGrasp) -> Result<f64, GraspError> {
    let delta = 1e-5;
    let at = |d: f64| -> Result<f64, GraspError> {
        let mut r = g.state.r;
        let holding = Holding {
            stiffness: [0.0; 2],
            setpoint: [0.0; 2],
            torque: [g.holding_torque[0] + d, g.holding_torque[1] - d],
        };
        solve_equilibrium(hand, &holding, &mut r)?;
        Ok(r[2])
    };
    Ok((at(delta)? - at(-delta)?) / (2.0 * delta))
}
