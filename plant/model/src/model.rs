//! The reduced equations of motion of the hand (`docs/model.md#reduced-form`).
//!
//! The generalised coordinates are r = [x_o, y_o, θ_o, θ₁₁, θ₂₁]. The
//! coupled joints follow θ₁₁ and θ₂₁ through the integrated Eq. (11), and the
//! fingertip deformations d_n, d_t are explicit functions of r through the
//! contact constraints (3) and (4). The deformations carry no mass, so the
//! kinetic energy only involves the object and the links, and because each
//! finger is a one-degree-of-freedom chain and the object is coupled to the
//! fingers only through the fingertip potential, the mass matrix is diagonal:
//!
//! ```text
//! diag(M_o, M_o, I_o, m₁(θ₁₁), m₂(θ₂₁)) r̈ = Q − ∂V/∂r − ∂R/∂ṙ − velocity terms
//! ```
//!
//! where mᵢ(θ) is the effective inertia of finger i about its base and the
//! velocity term of a finger is ½ mᵢ′(θ) θ̇². Every derivative here is derived
//! by hand and checked against automatic differentiation in the tests and
//! against the independent 12-coordinate KKT form of the `kkt` module,
//! which is written on top of this one.

// Index loops over coordinates read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use crate::params::HandParams;
use std::f64::consts::FRAC_PI_2;
use std::fmt;

/// Index of each reduced coordinate in r.
pub mod idx {
    /// Object centre, x.
    pub const X_O: usize = 0;
    /// Object centre, y.
    pub const Y_O: usize = 1;
    /// Object orientation θ_o (clockwise-positive).
    pub const THETA_O: usize = 2;
    /// Index MP joint θ₁₁.
    pub const THETA_11: usize = 3;
    /// Thumb MP joint θ₂₁.
    pub const THETA_21: usize = 4;
}

/// Number of reduced coordinates.
pub const NR: usize = 5;

/// Position and velocity in the reduced coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandState {
    /// r = [x_o, y_o, θ_o, θ₁₁, θ₂₁] (m, m, rad, rad, rad).
    pub r: [f64; NR],
    /// ṙ.
    pub v: [f64; NR],
}

/// Torques at the five actuated joints, N·m (positive in each joint's own
/// angle direction).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointTorques {
    /// u₁₁, u₁₂, u₁₃ at the index MP, PIP and DIP joints.
    pub index: [f64; 3],
    /// u₂₁, u₂₂ at the thumb MP and IP joints.
    pub thumb: [f64; 2],
}

impl JointTorques {
    /// The generalised forces on the reduced coordinates: a torque at a
    /// coupled joint acts on its finger's MP coordinate with unit lever,
    /// because ∂θ₁ⱼ/∂θ₁₁ = 1 and ∂θ₂₂/∂θ₂₁ = 1.
    pub fn generalized(&self) -> [f64; 2] {
        [
            self.index[0] + self.index[1] + self.index[2],
            self.thumb[0] + self.thumb[1],
        ]
    }

    /// All five torques finite.
    pub fn is_finite(&self) -> bool {
        self.index
            .iter()
            .chain(self.thumb.iter())
            .all(|u| u.is_finite())
    }
}

/// Why the model cannot go on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ModelError {
    /// A fingertip's normal deformation reached zero or below: the object
    /// left the fingertip. The model is not valid there, so integration stops.
    GraspLost {
        /// 0 for the index, 1 for the thumb.
        finger: usize,
        /// The normal deformation found, m.
        d_n: f64,
    },
    /// A fingertip tilted to ±90° against the object face, where the
    /// fingertip potential is singular.
    TipTiltSingular {
        /// 0 for the index, 1 for the thumb.
        finger: usize,
        /// The tilt θ_p found, rad.
        theta_p: f64,
    },
    /// The state or the input became non-finite.
    NonFinite,
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ModelError::GraspLost { finger, d_n } => write!(
                f,
                "grasp lost: the {} fingertip's normal deformation is {:.4} mm (must stay > 0); \
                 the object slipped out",
                FINGER_NAMES[finger],
                d_n * 1e3
            ),
            ModelError::TipTiltSingular { finger, theta_p } => write!(
                f,
                "the {} fingertip tilted to {:.1}° against the object face; the soft-tip model \
                 holds only below 90°",
                FINGER_NAMES[finger],
                theta_p.to_degrees()
            ),
            ModelError::NonFinite => write!(f, "the simulation state became non-finite"),
        }
    }
}

impl std::error::Error for ModelError {}

/// Names of the fingers, for messages.
pub const FINGER_NAMES: [&str; 2] = ["index", "thumb"];

/// One finger as a one-DOF chain: cumulative link angle φⱼ = nⱼ θ + φ⁰ⱼ.
#[derive(Debug, Clone)]
struct Finger {
    base_x: f64,
    /// +1 for the index (clockwise-positive), −1 for the thumb (mirrored).
    sigma: f64,
    /// (−1)ⁱ: −1 for the index, +1 for the thumb.
    side: f64,
    links: usize,
    length: [f64; 4],
    mass: [f64; 4],
    inertia: [f64; 4],
    /// nⱼ = ∂φⱼ/∂θ.
    rate: [f64; 4],
    /// φ⁰ⱼ.
    offset: [f64; 4],
    /// sin φ⁰ⱼ and cos φ⁰ⱼ, so that sin φⱼ and cos φⱼ follow from
    /// sin θ and cos θ by the multiple-angle and addition formulas: one
    /// `sin_cos` per finger instead of one per link, on the hot path.
    offset_sin_cos: [(f64, f64); 4],
}

/// Kinematic quantities of one finger at one angle.
#[derive(Debug, Clone, Copy, Default)]
struct FingerKin {
    tip: [f64; 2],
    tip_jac: [f64; 2],
    phi_last: f64,
    phi_last_sin_cos: (f64, f64),
    /// Effective inertia about the finger's coordinate.
    inertia: f64,
    /// Its derivative with respect to the coordinate.
    dinertia: f64,
    /// ∂V_gravity/∂θ.
    gravity_torque: f64,
    /// V_gravity of the links.
    gravity_potential: f64,
}

impl Finger {
    fn kin(&self, theta: f64, g: f64) -> FingerKin {
        let mut k = FingerKin::default();
        // sin and cos of nθ for n = 0..3 (the rates of the coupled chain).
        let (s1, c1) = theta.sin_cos();
        let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
        let (s3, c3) = (s2 * c1 + c2 * s1, c2 * c1 - s2 * s1);
        let multiple = [(0.0, 1.0), (s1, c1), (s2, c2), (s3, c3)];
        let (mut p, mut jp, mut hp) = ([self.base_x, 0.0], [0.0; 2], [0.0; 2]);
        for j in 0..self.links {
            let n = self.rate[j];
            let (sn, cn) = multiple[n as usize];
            let (so, co) = self.offset_sin_cos[j];
            let (s, c) = (sn * co + cn * so, cn * co - sn * so);
            let u = [self.sigma * s, c];
            let du = [self.sigma * c, -s];
            let (l, half) = (self.length[j], 0.5 * self.length[j]);
            let gpos = [p[0] + half * u[0], p[1] + half * u[1]];
            let gjac = [jp[0] + half * n * du[0], jp[1] + half * n * du[1]];
            let ghes = [hp[0] - half * n * n * u[0], hp[1] - half * n * n * u[1]];
            let m = self.mass[j];
            k.inertia += m * (gjac[0] * gjac[0] + gjac[1] * gjac[1]) + self.inertia[j] * n * n;
            k.dinertia += 2.0 * m * (gjac[0] * ghes[0] + gjac[1] * ghes[1]);
            k.gravity_torque += m * g * gjac[1];
            k.gravity_potential += m * g * gpos[1];
            for a in 0..2 {
                p[a] += l * u[a];
                jp[a] += l * n * du[a];
                hp[a] -= l * n * n * u[a];
            }
            k.phi_last = n * theta + self.offset[j];
            k.phi_last_sin_cos = (s, c);
        }
        k.tip = p;
        k.tip_jac = jp;
        k
    }

    fn last_rate(&self) -> f64 {
        self.rate[self.links - 1]
    }
}

/// The fingertip contact of one finger: deformations, tilt, and their
/// gradients over r.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Contact {
    /// Normal deformation d_n, m.
    pub d_n: f64,
    /// Tangential deformation d_t, m.
    pub d_t: f64,
    /// Fingertip tilt θ_p against the face normal, rad.
    pub theta_p: f64,
    /// sin θ_p and cos θ_p.
    pub theta_p_sin_cos: (f64, f64),
    /// ∂d_n/∂r.
    pub grad_d_n: [f64; NR],
    /// ∂d_t/∂r.
    pub grad_d_t: [f64; NR],
    /// ∂θ_p/∂r.
    pub grad_theta_p: [f64; NR],
}

/// The soft-fingertip potential P of one fingertip and its partial
/// derivatives (∂P/∂d_n, ∂P/∂d_t, ∂P/∂θ_p).
pub fn fingertip_potential(young: f64, d_n: f64, d_t: f64, theta_p: f64) -> (f64, [f64; 3]) {
    fingertip_potential_sc(young, d_n, d_t, theta_p.sin_cos())
}

/// [`fingertip_potential`] with sin θ_p and cos θ_p given.
fn fingertip_potential_sc(young: f64, d_n: f64, d_t: f64, (s, c): (f64, f64)) -> (f64, [f64; 3]) {
    let k = std::f64::consts::PI * young;
    let sec2 = 1.0 / (c * c);
    let tan = s / c;
    let p = k * (d_n * d_n * d_n * sec2 / 3.0 + d_n * d_n * d_t * tan + d_n * d_t * d_t);
    let dp_dn = k * (d_n * d_n * sec2 + 2.0 * d_n * d_t * tan + d_t * d_t);
    let dp_dt = k * (d_n * d_n * tan + 2.0 * d_n * d_t);
    let dp_dth = k * sec2 * (2.0 / 3.0 * d_n * d_n * d_n * tan + d_n * d_n * d_t);
    (p, [dp_dn, dp_dt, dp_dth])
}

/// Everything the reduced model evaluates at one state, for outputs and
/// reports.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Observation {
    /// x_o, y_o, θ_o.
    pub object: [f64; 3],
    /// ẋ_o, ẏ_o, θ̇_o.
    pub object_rate: [f64; 3],
    /// θ₁₁, θ₁₂, θ₁₃ (θ₁₄ is fixed).
    pub index_joints: [f64; 3],
    /// θ₂₁, θ₂₂ (θ₂₃ is fixed).
    pub thumb_joints: [f64; 2],
    /// θ̇₁₁ (= θ̇₁₂ = θ̇₁₃) and θ̇₂₁ (= θ̇₂₂).
    pub finger_rates: [f64; 2],
    /// Normal deformations d_n1, d_n2, m.
    pub d_n: [f64; 2],
    /// Tangential deformations d_t1, d_t2, m.
    pub d_t: [f64; 2],
    /// Fingertip centres O₁, O₂.
    pub tips: [[f64; 2]; 2],
    /// Normal contact forces (∂P/∂d_n + c_n ḋ_n), N.
    pub normal_force: [f64; 2],
    /// Tangential contact forces (∂P/∂d_t + c_t ḋ_t), N.
    pub tangential_force: [f64; 2],
    /// Kinetic energy, J.
    pub kinetic_energy: f64,
    /// Potential energy: gravity (zero at y = 0), the fingertips and the
    /// passive joint springs, J.
    pub potential_energy: f64,
}

/// The hand model with its derived constants.
#[derive(Debug, Clone)]
pub struct Hand {
    params: HandParams,
    fingers: [Finger; 2],
    object_inertia: f64,
    /// The integrated coupling of Eq. (11): θ₁₂ − θ₁₁, θ₁₃ − θ₁₁, θ₂₂ − θ₂₁.
    coupling: [f64; 3],
    /// cᵢ of the rolling constraint (4), fixed at the initial contact.
    rolling_offset: [f64; 2],
    /// The object pose at first contact (Table II pose, θ_o as given).
    contact_pose: [f64; 3],
}

impl Hand {
    /// Builds the model. The rolling constants cᵢ are fixed with the object
    /// centred between the fingertips of the Table II pose (step 1 of the
    /// initial grasp, `docs/model.md#initial-grasp`), so that d_t = 0 there.
    pub fn new(params: HandParams) -> Self {
        let p = &params;
        let [t11, t12, t13] = p.initial_index_joints;
        let [t21, t22] = p.initial_thumb_joints;
        let coupling = [t12 - t11, t13 - t11, t22 - t21];
        let inertia = |m: f64, l: f64| m * (l * l + p.link_width * p.link_width) / 12.0;
        let index = Finger {
            base_x: -p.base_half_distance,
            sigma: 1.0,
            side: -1.0,
            links: 4,
            length: p.index_link_length,
            mass: p.index_link_mass,
            inertia: std::array::from_fn(|j| inertia(p.index_link_mass[j], p.index_link_length[j])),
            rate: [1.0, 2.0, 3.0, 3.0],
            offset: [
                0.0,
                coupling[0],
                coupling[0] + coupling[1],
                coupling[0] + coupling[1] + p.index_fixed_joint,
            ],
            offset_sin_cos: [(0.0, 1.0); 4],
        };
        let mut thumb_mass = [0.0; 4];
        let mut thumb_length = [0.0; 4];
        thumb_mass[..3].copy_from_slice(&p.thumb_link_mass);
        thumb_length[..3].copy_from_slice(&p.thumb_link_length);
        let thumb = Finger {
            base_x: p.base_half_distance,
            sigma: -1.0,
            side: 1.0,
            links: 3,
            length: thumb_length,
            mass: thumb_mass,
            inertia: std::array::from_fn(|j| inertia(thumb_mass[j], thumb_length[j])),
            rate: [1.0, 2.0, 2.0, 0.0],
            offset: [0.0, coupling[2], coupling[2] + p.thumb_fixed_joint, 0.0],
            offset_sin_cos: [(0.0, 1.0); 4],
        };
        let (mut index, mut thumb) = (index, thumb);
        for f in [&mut index, &mut thumb] {
            f.offset_sin_cos = f.offset.map(f64::sin_cos);
        }
        let object_inertia = p.object_mass
            * (p.object_width * p.object_width + p.object_height * p.object_height)
            / 12.0;
        let mut hand = Hand {
            params: params.clone(),
            fingers: [index, thumb],
            object_inertia,
            coupling,
            rolling_offset: [0.0; 2],
            contact_pose: [0.0; 3],
        };
        let g = hand.params.gravity;
        let tips = [
            hand.fingers[0].kin(t11, g).tip,
            hand.fingers[1].kin(t21, g).tip,
        ];
        let pose = [
            0.5 * (tips[0][0] + tips[1][0]),
            0.5 * (tips[0][1] + tips[1][1]),
            hand.params.initial_object_orientation,
        ];
        let r0 = [pose[0], pose[1], pose[2], t11, t21];
        for i in 0..2 {
            // With cᵢ = 0 the constraint gives d_t = −cᵢ's worth: set cᵢ to
            // that value so that d_t = 0 at first contact.
            hand.rolling_offset[i] = hand.contact(i, &r0).d_t;
        }
        hand.contact_pose = pose;
        hand
    }

    /// The parameters the model was built from.
    pub fn params(&self) -> &HandParams {
        &self.params
    }

    /// θ₁₂ − θ₁₁, θ₁₃ − θ₁₁, θ₂₂ − θ₂₁ held by the mechanical coupling.
    pub fn coupling(&self) -> [f64; 3] {
        self.coupling
    }

    /// The rolling constants c₁, c₂ of Eq. (4).
    pub fn rolling_offset(&self) -> [f64; 2] {
        self.rolling_offset
    }

    /// The object pose [x_o, y_o, θ_o] at first contact, the Table II pose.
    pub fn contact_pose(&self) -> [f64; 3] {
        self.contact_pose
    }

    /// The object inertia I_o about its centre.
    pub fn object_inertia(&self) -> f64 {
        self.object_inertia
    }

    /// The Table II pose with the object at first contact, at rest.
    pub fn table_ii_state(&self) -> HandState {
        let p = &self.params;
        let c = self.contact_pose;
        HandState {
            r: [
                c[0],
                c[1],
                c[2],
                p.initial_index_joints[0],
                p.initial_thumb_joints[0],
            ],
            v: [0.0; NR],
        }
    }

    /// The fingertip centres O₁ and O₂ for the finger angles θ₁₁, θ₂₁.
    pub fn fingertips(&self, theta11: f64, theta21: f64) -> [[f64; 2]; 2] {
        let g = self.params.gravity;
        [
            self.fingers[0].kin(theta11, g).tip,
            self.fingers[1].kin(theta21, g).tip,
        ]
    }

    /// The contact of finger `i` (0 index, 1 thumb) at configuration r.
    pub fn contact(&self, i: usize, r: &[f64; NR]) -> Contact {
        let kin = self.fingers[i].kin(r[3 + i], self.params.gravity);
        self.contact_from_kin(i, r, &kin, r[idx::THETA_O].sin_cos())
    }

    /// The contact from the finger's kinematics and sin θ_o, cos θ_o.
    fn contact_from_kin(
        &self,
        i: usize,
        r: &[f64; NR],
        kin: &FingerKin,
        (s, c): (f64, f64),
    ) -> Contact {
        let f = &self.fingers[i];
        let p = &self.params;
        let side = f.side;
        let ex = [c, -s];
        let ey = [s, c];
        let rel = [kin.tip[0] - r[idx::X_O], kin.tip[1] - r[idx::Y_O]];
        let rel_ex = rel[0] * ex[0] + rel[1] * ex[1];
        let rel_ey = rel[0] * ey[0] + rel[1] * ey[1];
        let jac_ex = kin.tip_jac[0] * ex[0] + kin.tip_jac[1] * ex[1];
        let jac_ey = kin.tip_jac[0] * ey[0] + kin.tip_jac[1] * ey[1];
        let a = p.fingertip_radius;
        let theta_p = kin.phi_last + side * r[idx::THETA_O] - FRAC_PI_2;
        // θ_p = φ + side·θ_o − π/2: sin θ_p = −cos(φ + side·θ_o),
        // cos θ_p = sin(φ + side·θ_o).
        let (sf, cf) = kin.phi_last_sin_cos;
        let theta_p_sin_cos = (-(cf * c - side * sf * s), sf * c + side * cf * s);
        let d_n = 0.5 * p.object_width + a - side * rel_ex;
        let d_t = -rel_ey + a * theta_p - self.rolling_offset[i];
        let joint = 3 + i;
        let mut grad_d_n = [0.0; NR];
        grad_d_n[idx::X_O] = side * c;
        grad_d_n[idx::Y_O] = -side * s;
        grad_d_n[idx::THETA_O] = side * rel_ey;
        grad_d_n[joint] = -side * jac_ex;
        let mut grad_d_t = [0.0; NR];
        grad_d_t[idx::X_O] = s;
        grad_d_t[idx::Y_O] = c;
        grad_d_t[idx::THETA_O] = -rel_ex + a * side;
        grad_d_t[joint] = -jac_ey + a * f.last_rate();
        let mut grad_theta_p = [0.0; NR];
        grad_theta_p[idx::THETA_O] = side;
        grad_theta_p[joint] = f.last_rate();
        Contact {
            d_n,
            d_t,
            theta_p,
            theta_p_sin_cos,
            grad_d_n,
            grad_d_t,
            grad_theta_p,
        }
    }

    fn check_contact(i: usize, c: &Contact) -> Result<(), ModelError> {
        if c.d_n.is_nan() {
            return Err(ModelError::NonFinite);
        }
        if c.d_n <= 0.0 {
            return Err(ModelError::GraspLost {
                finger: i,
                d_n: c.d_n,
            });
        }
        // cos²θ_p → 0 makes the potential singular; 89° is already absurd.
        if c.theta_p.abs() >= 89.0f64.to_radians() {
            return Err(ModelError::TipTiltSingular {
                finger: i,
                theta_p: c.theta_p,
            });
        }
        Ok(())
    }

    /// The potential V(r) (gravity and fingertips) and its gradient.
    pub fn potential_and_gradient(&self, r: &[f64; NR]) -> Result<(f64, [f64; NR]), ModelError> {
        let p = &self.params;
        let g = p.gravity;
        let mut v = p.object_mass * g * r[idx::Y_O];
        let mut grad = [0.0; NR];
        grad[idx::Y_O] = p.object_mass * g;
        let object_sin_cos = r[idx::THETA_O].sin_cos();
        for i in 0..2 {
            let kin = self.fingers[i].kin(r[3 + i], g);
            let stretch = r[3 + i] - p.joint_rest[i];
            v += kin.gravity_potential + 0.5 * p.joint_stiffness * stretch * stretch;
            grad[3 + i] += kin.gravity_torque + p.joint_stiffness * stretch;
            let c = self.contact_from_kin(i, r, &kin, object_sin_cos);
            Self::check_contact(i, &c)?;
            let (pe, dp) = fingertip_potential_sc(p.young_modulus, c.d_n, c.d_t, c.theta_p_sin_cos);
            v += pe;
            for k in 0..NR {
                grad[k] +=
                    dp[0] * c.grad_d_n[k] + dp[1] * c.grad_d_t[k] + dp[2] * c.grad_theta_p[k];
            }
        }
        Ok((v, grad))
    }

    /// The accelerations r̈ under the joint torques. This is the right-hand
    /// side the integrator calls at every stage, so it allocates nothing.
    pub fn acceleration(&self, s: &HandState, u: &JointTorques) -> Result<[f64; NR], ModelError> {
        let p = &self.params;
        let g = p.gravity;
        let r = &s.r;
        let v = &s.v;
        let ug = u.generalized();
        let mut force = [0.0; NR];
        force[idx::Y_O] -= p.object_mass * g;
        let mut finger_inertia = [0.0; 2];
        let object_sin_cos = r[idx::THETA_O].sin_cos();
        for i in 0..2 {
            let joint = 3 + i;
            let kin = self.fingers[i].kin(r[joint], g);
            let c = self.contact_from_kin(i, r, &kin, object_sin_cos);
            Self::check_contact(i, &c)?;
            let (_, dp) = fingertip_potential_sc(p.young_modulus, c.d_n, c.d_t, c.theta_p_sin_cos);
            let dn_rate = dot(&c.grad_d_n, v);
            let dt_rate = dot(&c.grad_d_t, v);
            // Contact forces along d_n and d_t: elastic plus viscous.
            let fn_ = dp[0] + p.fingertip_damping_normal * dn_rate;
            let ft = dp[1] + p.fingertip_damping_tangential * dt_rate;
            for k in 0..NR {
                force[k] -= fn_ * c.grad_d_n[k] + ft * c.grad_d_t[k] + dp[2] * c.grad_theta_p[k];
            }
            let w = v[joint];
            force[joint] += ug[i]
                - kin.gravity_torque
                - p.joint_stiffness * (r[joint] - p.joint_rest[i])
                - 0.5 * kin.dinertia * w * w
                - p.joint_viscous_friction * w;
            finger_inertia[i] = kin.inertia;
        }
        let acc = [
            force[0] / p.object_mass,
            force[1] / p.object_mass,
            force[2] / self.object_inertia,
            force[3] / finger_inertia[0],
            force[4] / finger_inertia[1],
        ];
        if acc.iter().all(|a| a.is_finite()) {
            Ok(acc)
        } else {
            Err(ModelError::NonFinite)
        }
    }

    /// One classical RK4 step of length `h` with the torques held.
    pub fn step_rk4(&self, s: &mut HandState, u: &JointTorques, h: f64) -> Result<(), ModelError> {
        self.step_rk4_with(s, h, |_| *u)
    }

    /// One classical RK4 step of length `h` with the torques a function of
    /// the state, evaluated at every stage (a joint spring is then a true
    /// potential; the energy test needs this).
    pub fn step_rk4_with(
        &self,
        s: &mut HandState,
        h: f64,
        torques: impl Fn(&HandState) -> JointTorques,
    ) -> Result<(), ModelError> {
        let k1a = self.acceleration(s, &torques(s))?;
        let k1v = s.v;
        let s2 = advance(s, &k1v, &k1a, 0.5 * h);
        let k2a = self.acceleration(&s2, &torques(&s2))?;
        let k2v = s2.v;
        let s3 = advance(s, &k2v, &k2a, 0.5 * h);
        let k3a = self.acceleration(&s3, &torques(&s3))?;
        let k3v = s3.v;
        let s4 = advance(s, &k3v, &k3a, h);
        let k4a = self.acceleration(&s4, &torques(&s4))?;
        let k4v = s4.v;
        for k in 0..NR {
            s.r[k] += h / 6.0 * (k1v[k] + 2.0 * k2v[k] + 2.0 * k3v[k] + k4v[k]);
            s.v[k] += h / 6.0 * (k1a[k] + 2.0 * k2a[k] + 2.0 * k3a[k] + k4a[k]);
        }
        // The end state is checked by the next step's first stage, or by
        // `advance` after its last step: checking here too would cost a
        // fifth of the step.
        Ok(())
    }

    /// Whether `s` is a valid grasp (both fingertips pressed in, tilts
    /// below 90°).
    pub fn check_state(&self, s: &HandState) -> Result<(), ModelError> {
        if !s.r.iter().chain(&s.v).all(|x| x.is_finite()) {
            return Err(ModelError::NonFinite);
        }
        for i in 0..2 {
            Self::check_contact(i, &self.contact(i, &s.r))?;
        }
        Ok(())
    }

    /// Advances `substeps` RK4 steps of `h` with the torques held
    /// (zero-order hold over one control sample), then checks that the
    /// grasp still holds at the end of the sample.
    pub fn advance(
        &self,
        s: &mut HandState,
        u: &JointTorques,
        h: f64,
        substeps: u32,
    ) -> Result<(), ModelError> {
        for _ in 0..substeps {
            self.step_rk4(s, u, h)?;
        }
        self.check_state(s)
    }

    /// Outputs, forces and energies at a state.
    pub fn observe(&self, s: &HandState) -> Observation {
        let p = &self.params;
        let g = p.gravity;
        let mut o = Observation {
            object: [s.r[0], s.r[1], s.r[2]],
            object_rate: [s.v[0], s.v[1], s.v[2]],
            index_joints: [s.r[3], s.r[3] + self.coupling[0], s.r[3] + self.coupling[1]],
            thumb_joints: [s.r[4], s.r[4] + self.coupling[2]],
            finger_rates: [s.v[3], s.v[4]],
            ..Default::default()
        };
        o.kinetic_energy = 0.5 * p.object_mass * (s.v[0] * s.v[0] + s.v[1] * s.v[1])
            + 0.5 * self.object_inertia * s.v[2] * s.v[2];
        o.potential_energy = p.object_mass * g * s.r[1];
        let object_sin_cos = s.r[idx::THETA_O].sin_cos();
        for i in 0..2 {
            let kin = self.fingers[i].kin(s.r[3 + i], g);
            let c = self.contact_from_kin(i, &s.r, &kin, object_sin_cos);
            let (pe, dp) = fingertip_potential_sc(p.young_modulus, c.d_n, c.d_t, c.theta_p_sin_cos);
            o.d_n[i] = c.d_n;
            o.d_t[i] = c.d_t;
            o.tips[i] = kin.tip;
            o.normal_force[i] = dp[0] + p.fingertip_damping_normal * dot(&c.grad_d_n, &s.v);
            o.tangential_force[i] = dp[1] + p.fingertip_damping_tangential * dot(&c.grad_d_t, &s.v);
            o.kinetic_energy += 0.5 * kin.inertia * s.v[3 + i] * s.v[3 + i];
            let stretch = s.r[3 + i] - p.joint_rest[i];
            o.potential_energy +=
                kin.gravity_potential + pe + 0.5 * p.joint_stiffness * stretch * stretch;
        }
        o
    }

    /// The full 12 coordinates q = [x_o, y_o, θ_o, θ₁₁, θ₁₂, θ₁₃, θ₂₁, θ₂₂,
    /// d_n1, d_n2, d_t1, d_t2] and their rates, for the KKT form.
    pub fn full_coordinates(&self, s: &HandState) -> ([f64; 12], [f64; 12]) {
        let c = [self.contact(0, &s.r), self.contact(1, &s.r)];
        let q = [
            s.r[0],
            s.r[1],
            s.r[2],
            s.r[3],
            s.r[3] + self.coupling[0],
            s.r[3] + self.coupling[1],
            s.r[4],
            s.r[4] + self.coupling[2],
            c[0].d_n,
            c[1].d_n,
            c[0].d_t,
            c[1].d_t,
        ];
        let qd = [
            s.v[0],
            s.v[1],
            s.v[2],
            s.v[3],
            s.v[3],
            s.v[3],
            s.v[4],
            s.v[4],
            dot(&c[0].grad_d_n, &s.v),
            dot(&c[1].grad_d_n, &s.v),
            dot(&c[0].grad_d_t, &s.v),
            dot(&c[1].grad_d_t, &s.v),
        ];
        (q, qd)
    }
}

fn dot(a: &[f64; NR], b: &[f64; NR]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn advance(s: &HandState, dr: &[f64; NR], dv: &[f64; NR], h: f64) -> HandState {
    HandState {
        r: std::array::from_fn(|k| s.r[k] + h * dr[k]),
        v: std::array::from_fn(|k| s.v[k] + h * dv[k]),
    }
}
