//! The constrained dynamics in all 12 coordinates (`docs/model.md#kkt-form`).
//!
//! q = [x_o, y_o, θ_o, θ₁₁, θ₁₂, θ₁₃, θ₂₁, θ₂₂, d_n1, d_n2, d_t1, d_t2], seven
//! constraints (two normal contacts, Eq. (3); two rolling contacts, Eq. (4)
//! corrected and integrated; three mechanical couplings, Eq. (11)
//! integrated), and each step solves the KKT system
//!
//! ```text
//! [M  −Φᵀ] [q̈]   [u − h − ∂V/∂q − ∂R/∂q̇       ]
//! [Φ   0 ] [λ] = [−Φ̇q̇ − 2αΦq̇ − β²C            ]
//! ```
//!
//! with Baumgarte stabilisation. It is written from the equations as
//! printed, independently of the hand-derived reduced form in
//! [`crate::model`]: positions, constraints and the potential are generic
//! scalar functions, and every derivative (Φ, ∂V/∂q, the mass matrix, the
//! velocity terms h and Φ̇q̇) comes from forward-mode automatic
//! differentiation (`num-dual`), which is exact to rounding. It is slower
//! than the reduced form and serves as its cross-check; the stack runs the
//! reduced form.

// Index loops over coordinates read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use crate::model::{Hand, HandState, JointTorques, ModelError};
use nalgebra::{SMatrix, SVector};
use num_dual::{Dual2_64, Dual64, DualNum};
use std::f64::consts::FRAC_PI_2;

/// Number of coordinates.
pub const NQ: usize = 12;
/// Number of constraints.
pub const NC: usize = 7;
const NK: usize = NQ + NC;
/// Bodies: the object, four index links, three thumb links.
const NB: usize = 8;

/// Full state of the KKT form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FullState {
    /// q (12).
    pub q: [f64; NQ],
    /// q̇ (12).
    pub qd: [f64; NQ],
}

/// The KKT form of the hand model.
#[derive(Debug, Clone)]
pub struct KktHand {
    g: f64,
    w_o: f64,
    a: f64,
    young: f64,
    w_b: f64,
    /// Mass and rotational inertia of each body.
    mass: [f64; NB],
    inertia: [f64; NB],
    index_length: [f64; 4],
    thumb_length: [f64; 3],
    theta14: f64,
    theta23: f64,
    coupling: [f64; 3],
    rolling: [f64; 2],
    c_n: f64,
    c_t: f64,
    b: f64,
    stiffness: f64,
    rest: [f64; 2],
    /// Baumgarte α and β, s⁻¹.
    pub alpha: f64,
    /// See `alpha`.
    pub beta: f64,
}

struct Eval<T> {
    /// Positions of the body centres of gravity.
    pos: [[T; 2]; NB],
    /// Body angles (θ_o for the object, cumulative φ for the links).
    angle: [T; NB],
    constraints: [T; NC],
    potential: T,
}

impl KktHand {
    /// The KKT form with the same parameters and constants as `hand`
    /// (coupling offsets and rolling constants are model constants).
    pub fn new(hand: &Hand) -> Self {
        let p = hand.params();
        let link_i = |m: f64, l: f64| m * (l * l + p.link_width * p.link_width) / 12.0;
        let mut mass = [0.0; NB];
        let mut inertia = [0.0; NB];
        mass[0] = p.object_mass;
        inertia[0] = hand.object_inertia();
        for j in 0..4 {
            mass[1 + j] = p.index_link_mass[j];
            inertia[1 + j] = link_i(p.index_link_mass[j], p.index_link_length[j]);
        }
        for j in 0..3 {
            mass[5 + j] = p.thumb_link_mass[j];
            inertia[5 + j] = link_i(p.thumb_link_mass[j], p.thumb_link_length[j]);
        }
        KktHand {
            g: p.gravity,
            w_o: p.object_width,
            a: p.fingertip_radius,
            young: p.young_modulus,
            w_b: p.base_half_distance,
            mass,
            inertia,
            index_length: p.index_link_length,
            thumb_length: p.thumb_link_length,
            theta14: p.index_fixed_joint,
            theta23: p.thumb_fixed_joint,
            coupling: hand.coupling(),
            rolling: hand.rolling_offset(),
            c_n: p.fingertip_damping_normal,
            c_t: p.fingertip_damping_tangential,
            b: p.joint_viscous_friction,
            stiffness: p.joint_stiffness,
            rest: p.joint_rest,
            alpha: 1000.0,
            beta: 1000.0,
        }
    }

    /// Positions, constraints and potential as generic functions of q, so
    /// that dual numbers carry their exact derivatives.
    fn eval<T: DualNum<Primitive = f64> + Copy>(&self, q: &[T; NQ]) -> Eval<T> {
        let zero = T::from(0.0);
        let mut pos = [[zero; 2]; NB];
        let mut angle = [zero; NB];
        pos[0] = [q[0], q[1]];
        angle[0] = q[2];
        // Index: φ₁ⱼ = Σ_{k≤j} θ₁ₖ, link direction (sin φ, cos φ).
        let idx_theta = [q[3], q[4], q[5], T::from(self.theta14)];
        let mut p = [T::from(-self.w_b), zero];
        let mut phi = zero;
        for j in 0..4 {
            phi += idx_theta[j];
            let (s, c) = phi.sin_cos();
            let l = self.index_length[j];
            pos[1 + j] = [p[0] + s * (0.5 * l), p[1] + c * (0.5 * l)];
            angle[1 + j] = phi;
            p = [p[0] + s * l, p[1] + c * l];
        }
        let (o1, phi1) = (p, phi);
        // Thumb, mirrored: link direction (−sin φ, cos φ).
        let th_theta = [q[6], q[7], T::from(self.theta23)];
        let mut p = [T::from(self.w_b), zero];
        let mut phi = zero;
        for j in 0..3 {
            phi += th_theta[j];
            let (s, c) = phi.sin_cos();
            let l = self.thumb_length[j];
            pos[5 + j] = [p[0] - s * (0.5 * l), p[1] + c * (0.5 * l)];
            angle[5 + j] = phi;
            p = [p[0] - s * l, p[1] + c * l];
        }
        let (o2, phi2) = (p, phi);

        let (x, y, th) = (q[0], q[1], q[2]);
        let (s, c) = th.sin_cos();
        let half_w = T::from(0.5 * self.w_o);
        let a = T::from(self.a);
        let tips = [o1, o2];
        let theta_p = [phi1 - th - FRAC_PI_2, phi2 + th - FRAC_PI_2];
        let mut cons = [zero; NC];
        for i in 0..2 {
            let sign = if i == 0 { -1.0 } else { 1.0 }; // (−1)ⁱ, i = 1, 2
            let dx = x - tips[i][0];
            let dy = y - tips[i][1];
            // Eq. (3) as printed.
            cons[i] = -(dx * c) * sign + dy * s * sign - a + q[8 + i] - half_w;
            // Eq. (4) with the rolling sign corrected, integrated.
            cons[2 + i] = dx * s + dy * c + a * theta_p[i] - q[10 + i] - self.rolling[i];
        }
        cons[4] = q[4] - q[3] - self.coupling[0];
        cons[5] = q[5] - q[3] - self.coupling[1];
        cons[6] = q[7] - q[6] - self.coupling[2];

        let mut v = zero;
        for b in 0..NB {
            v += pos[b][1] * (self.mass[b] * self.g);
        }
        for (i, &j) in [3usize, 6].iter().enumerate() {
            let stretch = q[j] - self.rest[i];
            v += stretch * stretch * (0.5 * self.stiffness);
        }
        let k = std::f64::consts::PI * self.young;
        for i in 0..2 {
            let (dn, dt) = (q[8 + i], q[10 + i]);
            let (sp, cp) = theta_p[i].sin_cos();
            let tan = sp / cp;
            v += (dn * dn * dn / (cp * cp * 3.0) + dn * dn * dt * tan + dn * dt * dt) * k;
        }
        Eval {
            pos,
            angle,
            constraints: cons,
            potential: v,
        }
    }

    /// Constraint residuals C(q).
    pub fn constraints(&self, q: &[f64; NQ]) -> [f64; NC] {
        self.eval(q).constraints
    }

    /// Total energy T + V at a state (gravity zero at y = 0).
    pub fn energy(&self, s: &FullState) -> f64 {
        let (m, _, _, _, _, v) = self.terms(s);
        let qd = SVector::<f64, NQ>::from_column_slice(&s.qd);
        0.5 * (qd.transpose() * m * qd)[0] + v
    }

    /// The mass matrix, the velocity terms h, ∂V/∂q, Φ, Φ̇q̇ and V.
    #[allow(clippy::type_complexity)]
    fn terms(
        &self,
        s: &FullState,
    ) -> (
        SMatrix<f64, NQ, NQ>,
        SVector<f64, NQ>,
        SVector<f64, NQ>,
        SMatrix<f64, NC, NQ>,
        SVector<f64, NC>,
        f64,
    ) {
        let mut jac_pos = [[[0.0; NQ]; 2]; NB];
        let mut jac_ang = [[0.0; NQ]; NB];
        let mut phi = SMatrix::<f64, NC, NQ>::zeros();
        let mut dv = SVector::<f64, NQ>::zeros();
        for k in 0..NQ {
            let qk: [Dual64; NQ] =
                std::array::from_fn(|j| Dual64::new(s.q[j], if j == k { 1.0 } else { 0.0 }));
            let e = self.eval(&qk);
            for b in 0..NB {
                jac_pos[b][0][k] = e.pos[b][0].eps;
                jac_pos[b][1][k] = e.pos[b][1].eps;
                jac_ang[b][k] = e.angle[b].eps;
            }
            for c in 0..NC {
                phi[(c, k)] = e.constraints[c].eps;
            }
            dv[k] = e.potential.eps;
        }
        // Second directional derivatives along q̇: J̇q̇ for the bodies and
        // Φ̇q̇ for the constraints.
        let qs: [Dual2_64; NQ] = std::array::from_fn(|j| Dual2_64::new(s.q[j], s.qd[j], 0.0));
        let e2 = self.eval(&qs);
        let mut m = SMatrix::<f64, NQ, NQ>::zeros();
        let mut h = SVector::<f64, NQ>::zeros();
        for b in 0..NB {
            for row in 0..NQ {
                for col in 0..NQ {
                    m[(row, col)] += self.mass[b]
                        * (jac_pos[b][0][row] * jac_pos[b][0][col]
                            + jac_pos[b][1][row] * jac_pos[b][1][col])
                        + self.inertia[b] * jac_ang[b][row] * jac_ang[b][col];
                }
                h[row] += self.mass[b]
                    * (jac_pos[b][0][row] * e2.pos[b][0].v2 + jac_pos[b][1][row] * e2.pos[b][1].v2)
                    + self.inertia[b] * jac_ang[b][row] * e2.angle[b].v2;
            }
        }
        let phidot_qd = SVector::<f64, NC>::from_fn(|c, _| e2.constraints[c].v2);
        (m, h, dv, phi, phidot_qd, e2.potential.re)
    }

    /// q̈ and the constraint forces λ.
    pub fn acceleration(
        &self,
        s: &FullState,
        u: &JointTorques,
    ) -> Result<([f64; NQ], [f64; NC]), ModelError> {
        for i in 0..2 {
            if s.q[8 + i].is_nan() || s.q[8 + i] <= 0.0 {
                return Err(ModelError::GraspLost {
                    finger: i,
                    d_n: s.q[8 + i],
                });
            }
        }
        let (m, h, dv, phi, phidot_qd, _) = self.terms(s);
        let qd = SVector::<f64, NQ>::from_column_slice(&s.qd);
        let c = SVector::<f64, NC>::from_column_slice(&self.constraints(&s.q));
        let mut force = SVector::<f64, NQ>::zeros();
        force[3] = u.index[0] - self.b * s.qd[3];
        force[4] = u.index[1];
        force[5] = u.index[2];
        force[6] = u.thumb[0] - self.b * s.qd[6];
        force[7] = u.thumb[1];
        force[8] -= self.c_n * s.qd[8];
        force[9] -= self.c_n * s.qd[9];
        force[10] -= self.c_t * s.qd[10];
        force[11] -= self.c_t * s.qd[11];
        let rhs_dyn = force - h - dv;
        let rhs_con = -phidot_qd - (phi * qd) * (2.0 * self.alpha) - c * (self.beta * self.beta);
        let mut kkt = SMatrix::<f64, NK, NK>::zeros();
        kkt.fixed_view_mut::<NQ, NQ>(0, 0).copy_from(&m);
        kkt.fixed_view_mut::<NQ, NC>(0, NQ)
            .copy_from(&(-phi.transpose()));
        kkt.fixed_view_mut::<NC, NQ>(NQ, 0).copy_from(&phi);
        let mut rhs = SVector::<f64, NK>::zeros();
        rhs.fixed_rows_mut::<NQ>(0).copy_from(&rhs_dyn);
        rhs.fixed_rows_mut::<NC>(NQ).copy_from(&rhs_con);
        let sol = kkt.lu().solve(&rhs).ok_or(ModelError::NonFinite)?;
        let qdd = std::array::from_fn(|k| sol[k]);
        let lambda = std::array::from_fn(|k| sol[NQ + k]);
        Ok((qdd, lambda))
    }

    /// One RK4 step of length `h`.
    pub fn step_rk4(&self, s: &mut FullState, u: &JointTorques, h: f64) -> Result<(), ModelError> {
        let f = |st: &FullState| -> Result<([f64; NQ], [f64; NQ]), ModelError> {
            Ok((st.qd, self.acceleration(st, u)?.0))
        };
        let add = |st: &FullState, d: &([f64; NQ], [f64; NQ]), dt: f64| FullState {
            q: std::array::from_fn(|k| st.q[k] + dt * d.0[k]),
            qd: std::array::from_fn(|k| st.qd[k] + dt * d.1[k]),
        };
        let k1 = f(s)?;
        let k2 = f(&add(s, &k1, 0.5 * h))?;
        let k3 = f(&add(s, &k2, 0.5 * h))?;
        let k4 = f(&add(s, &k3, h))?;
        for k in 0..NQ {
            s.q[k] += h / 6.0 * (k1.0[k] + 2.0 * k2.0[k] + 2.0 * k3.0[k] + k4.0[k]);
            s.qd[k] += h / 6.0 * (k1.1[k] + 2.0 * k2.1[k] + 2.0 * k3.1[k] + k4.1[k]);
        }
        Ok(())
    }

    /// The full state matching a reduced state.
    pub fn from_reduced(hand: &Hand, s: &HandState) -> FullState {
        let (q, qd) = hand.full_coordinates(s);
        FullState { q, qd }
    }
}
