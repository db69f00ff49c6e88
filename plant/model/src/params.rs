//! Parameters of the hand model, in SI units, defaulted to the paper's
//! Table II and its completions (`docs/model.md#parameters`).

/// Everything the hand model needs to know, in SI units (m, kg, s, rad, N).
#[derive(Debug, Clone, PartialEq)]
pub struct HandParams {
    /// Gravitational acceleration along −y, m/s².
    pub gravity: f64,
    /// Object width W_o (the distance between the two grasped faces), m.
    pub object_width: f64,
    /// Object height H_o (only its inertia depends on it), m.
    pub object_height: f64,
    /// Object mass M_o, kg.
    pub object_mass: f64,
    /// Half the base distance, W_B (Table II gives 2W_B), m.
    pub base_half_distance: f64,
    /// Fingertip radius a, m.
    pub fingertip_radius: f64,
    /// Young's modulus E of the soft fingertip, Pa.
    pub young_modulus: f64,
    /// Index finger link masses m₁₁..m₁₄, kg.
    pub index_link_mass: [f64; 4],
    /// Thumb link masses m₂₁..m₂₃, kg.
    pub thumb_link_mass: [f64; 3],
    /// Index finger full link lengths 2l₁₁..2l₁₄, m.
    pub index_link_length: [f64; 4],
    /// Thumb full link lengths 2l₂₁..2l₂₃, m.
    pub thumb_link_length: [f64; 3],
    /// Link width w used for the link inertia I = m((2l)² + w²)/12, m.
    pub link_width: f64,
    /// Fingertip viscous resistance in the normal direction c_n, N·s/m.
    pub fingertip_damping_normal: f64,
    /// Fingertip viscous resistance in the tangential direction c_t, N·s/m.
    pub fingertip_damping_tangential: f64,
    /// Viscous friction of the two actuated finger DOFs (θ₁₁ and θ₂₁ with
    /// their coupled joints), N·m·s/rad. Zero for the STP controller, whose
    /// K_D damps the joints.
    pub joint_viscous_friction: f64,
    /// Passive stiffness at the two finger coordinates (θ₁₁, θ₂₁), N·m/rad:
    /// the antagonistic MP wire pairs (motors 1, 2, 5, 6 of Fig. 5) held
    /// under bias co-contraction act as a spring about `joint_rest`. Zero
    /// for the STP controller, whose K_P holds the joints. The encoderless
    /// controller of Eq. (12) needs it: with constant joint torques alone
    /// the rolling mode of the grasp has a negative stiffness (about
    /// −0.08 N·m/rad at the paper's grasp), which no integral action can
    /// stabilise.
    pub joint_stiffness: f64,
    /// Rest angles of that spring, θ₁₁ and θ₂₁, rad.
    pub joint_rest: [f64; 2],
    /// Fixed last joint of the index, θ₁₄, rad.
    pub index_fixed_joint: f64,
    /// Fixed last joint of the thumb, θ₂₃, rad.
    pub thumb_fixed_joint: f64,
    /// The Table II pose: θ₁₁, θ₁₂, θ₁₃, rad. The mechanical coupling of
    /// Eq. (11), integrated, keeps θ₁₂ − θ₁₁ and θ₁₃ − θ₁₁ at their values here.
    pub initial_index_joints: [f64; 3],
    /// The Table II pose: θ₂₁, θ₂₂, rad (θ₂₂ − θ₂₁ stays at its value here).
    pub initial_thumb_joints: [f64; 2],
    /// Initial object orientation θ_o, rad.
    pub initial_object_orientation: f64,
}

impl Default for HandParams {
    fn default() -> Self {
        Self {
            gravity: 9.81,
            object_width: 51.7e-3,
            object_height: 80e-3,
            object_mass: 86e-3,
            base_half_distance: 65e-3,
            fingertip_radius: 10e-3,
            young_modulus: 0.232e6,
            index_link_mass: [88e-3, 88e-3, 88e-3, 60e-3],
            thumb_link_mass: [88e-3, 88e-3, 60e-3],
            index_link_length: [50e-3, 40e-3, 40e-3, 30e-3],
            thumb_link_length: [50e-3, 50e-3, 30e-3],
            link_width: 20e-3,
            fingertip_damping_normal: 10.0,
            fingertip_damping_tangential: 10.0,
            joint_viscous_friction: 0.0,
            joint_stiffness: 0.0,
            joint_rest: [-40.0_f64.to_radians(), -40.0_f64.to_radians()],
            index_fixed_joint: 15.0_f64.to_radians(),
            thumb_fixed_joint: 10.0_f64.to_radians(),
            initial_index_joints: [
                -40.0_f64.to_radians(),
                40.0_f64.to_radians(),
                70.0_f64.to_radians(),
            ],
            initial_thumb_joints: [-40.0_f64.to_radians(), 80.0_f64.to_radians()],
            initial_object_orientation: 0.0,
        }
    }
}
