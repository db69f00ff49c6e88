//! `[plant]`: the hand of Table II, its integrator and watchdog, and which
//! backend stands behind `plant/state` (the `canopen` backend's own table is
//! [`super::canopen`]).

use serde::{Deserialize, Serialize};

use crate::config::canopen::{CanopenTable, PlantBackend};
use crate::config::check::{int_range, range, range_each, ranges, ConfigError, RangeRow};

/// `[plant]`: the hand of Table II.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Gravitational acceleration g along −y, m/s².
    pub gravity_m_per_s2: f64,
    /// Object width W_o, the distance between the two grasped faces, mm.
    pub object_width_mm: f64,
    /// Object height H_o (only the object's inertia depends on it), mm.
    pub object_height_mm: f64,
    /// Object mass M_o, g.
    pub object_mass_g: f64,
    /// Distance between the two finger bases, 2W_B as Table II gives it, mm.
    pub base_distance_mm: f64,
    /// Fingertip radius a, mm.
    pub fingertip_radius_mm: f64,
    /// Young's modulus E of the soft fingertip, MPa.
    pub young_modulus_mpa: f64,
    /// Index link masses m₁₁..m₁₄, g.
    pub link_masses_index_g: [f64; 4],
    /// Thumb link masses m₂₁..m₂₃, g.
    pub link_masses_thumb_g: [f64; 3],
    /// Index full link lengths 2l₁₁..2l₁₄, mm.
    pub link_lengths_index_mm: [f64; 4],
    /// Thumb full link lengths 2l₂₁..2l₂₃, mm.
    pub link_lengths_thumb_mm: [f64; 3],
    /// Link width w of the link inertia I = m((2l)² + w²)/12, mm.
    pub link_width_mm: f64,
    /// Fingertip viscous resistance c_n, N·s/m.
    pub fingertip_damping_normal_ns_per_m: f64,
    /// Fingertip viscous resistance c_t, N·s/m.
    pub fingertip_damping_tangential_ns_per_m: f64,
    /// Viscous friction of the actuated joints when the STP controller runs,
    /// N·m·s/rad. 0: its K_D already damps the joints.
    pub joint_viscous_friction_nms_per_rad: f64,
    /// Viscous friction of the actuated joints when the integral controller
    /// runs, N·m·s/rad. Eq. (12) has no joint feedback at all, so without
    /// some motor friction nothing damps the fingers; 0.1 stands for the
    /// viscous friction of small geared motors and damps the slowest
    /// finger mode (about 25 rad/s with the default stiffness) to ζ ≈ 0.2.
    pub integral_joint_viscous_friction_nms_per_rad: f64,
    /// Passive stiffness at θ₁₁ and θ₂₁ when the STP controller runs,
    /// N·m/rad. 0: its K_P holds the joints.
    pub joint_stiffness_nm_per_rad: f64,
    /// Passive stiffness at θ₁₁ and θ₂₁ when the integral controller runs,
    /// N·m/rad: the antagonistic MP wires under bias co-contraction. With
    /// constant joint torques alone the grasp's rolling mode has a negative
    /// stiffness (−0.08 N·m/rad at the paper's grasp, mostly θ_o) that no
    /// integral action can stabilise, so Eq. (12) needs some. 5 N·m/rad, a
    /// tenth of K_P1, is the smallest round value that leaves the open loop
    /// a clear margin (2 N·m/rad is only just stable).
    pub integral_joint_stiffness_nm_per_rad: f64,
    /// Fixed last index joint θ₁₄, degrees.
    pub index_fixed_joint_deg: f64,
    /// Fixed last thumb joint θ₂₃, degrees.
    pub thumb_fixed_joint_deg: f64,
    /// Table II pose, θ₁₁, degrees.
    pub initial_theta11_deg: f64,
    /// Table II pose, θ₁₂, degrees (θ₁₂ − θ₁₁ is held by the coupling).
    pub initial_theta12_deg: f64,
    /// Table II pose, θ₁₃, degrees (θ₁₃ − θ₁₁ is held by the coupling).
    pub initial_theta13_deg: f64,
    /// Table II pose, θ₂₁, degrees.
    pub initial_theta21_deg: f64,
    /// Table II pose, θ₂₂, degrees (θ₂₂ − θ₂₁ is held by the coupling).
    pub initial_theta22_deg: f64,
    /// Initial object orientation θ_o, degrees.
    pub initial_theta_o_deg: f64,
    /// Physics steps per control sample: the integrator's step is
    /// h = control_period / substeps (10 → 0.1 ms, `docs/model.md#integration`).
    pub substeps_per_sample: u32,
    /// Control sample period, ms (the zero-order hold of the torques).
    pub control_period_ms: f64,
    /// Time without a fresh command after which the plant applies its safe
    /// output, ms.
    pub watchdog_ms: f64,
    /// What stands behind `plant/state`: `sim` (the simulated hand) or
    /// `canopen` (motor drives, `[plant.canopen]`; real time only, and the
    /// control period must be the CAN cycle: see [`super::canopen`]).
    pub backend: PlantBackend,
    /// `[plant.canopen]`: the drives, the bus and the tendons of the
    /// `canopen` backend.
    pub canopen: CanopenTable,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            gravity_m_per_s2: 9.81,
            object_width_mm: 51.7,
            object_height_mm: 80.0,
            object_mass_g: 86.0,
            base_distance_mm: 130.0,
            fingertip_radius_mm: 10.0,
            young_modulus_mpa: 0.232,
            link_masses_index_g: [88.0, 88.0, 88.0, 60.0],
            link_masses_thumb_g: [88.0, 88.0, 60.0],
            link_lengths_index_mm: [50.0, 40.0, 40.0, 30.0],
            link_lengths_thumb_mm: [50.0, 50.0, 30.0],
            link_width_mm: 20.0,
            fingertip_damping_normal_ns_per_m: 10.0,
            fingertip_damping_tangential_ns_per_m: 10.0,
            joint_viscous_friction_nms_per_rad: 0.0,
            integral_joint_viscous_friction_nms_per_rad: 0.1,
            joint_stiffness_nm_per_rad: 0.0,
            integral_joint_stiffness_nm_per_rad: 5.0,
            index_fixed_joint_deg: 15.0,
            thumb_fixed_joint_deg: 10.0,
            initial_theta11_deg: -40.0,
            initial_theta12_deg: 40.0,
            initial_theta13_deg: 70.0,
            initial_theta21_deg: -40.0,
            initial_theta22_deg: 80.0,
            initial_theta_o_deg: 0.0,
            substeps_per_sample: 10,
            control_period_ms: 1.0,
            watchdog_ms: 20.0,
            backend: PlantBackend::Sim,
            canopen: CanopenTable::default(),
        }
    }
}

impl PlantConfig {
    /// Checks the hand, the timing, `[plant.canopen]` (also when the
    /// backend is `sim`, so that a file is refused for what it says,
    /// whichever backend it selects) and the backend against the control
    /// period, in that order.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_hand()?;
        self.validate_timing()?;
        self.canopen.validate()?;
        self.validate_backend_period()
    }

    /// The object, the links, the fingertips' and joints' dynamics and the
    /// initial pose.
    fn validate_hand(&self) -> Result<(), ConfigError> {
        let p = self;
        #[rustfmt::skip]
        let object: &[RangeRow] = &[
            ("plant.gravity_m_per_s2",    p.gravity_m_per_s2,    0.0,  100.0,    "m/s²"),
            ("plant.object_width_mm",     p.object_width_mm,     1.0,  500.0,    "mm"),
            ("plant.object_height_mm",    p.object_height_mm,    1.0,  1000.0,   "mm"),
            ("plant.object_mass_g",       p.object_mass_g,       0.1,  10_000.0, "g"),
            ("plant.base_distance_mm",    p.base_distance_mm,    1.0,  1000.0,   "mm"),
            ("plant.fingertip_radius_mm", p.fingertip_radius_mm, 0.1,  100.0,    "mm"),
            ("plant.young_modulus_mpa",   p.young_modulus_mpa,   1e-4, 1e4,      "MPa"),
        ];
        ranges(object)?;
        #[rustfmt::skip]
        let links: [(&str, &[f64], f64, f64, &str); 4] = [
            ("plant.link_masses_index_g",   &p.link_masses_index_g,   0.1, 10_000.0, "g"),
            ("plant.link_masses_thumb_g",   &p.link_masses_thumb_g,   0.1, 10_000.0, "g"),
            ("plant.link_lengths_index_mm", &p.link_lengths_index_mm, 1.0, 1000.0,   "mm"),
            ("plant.link_lengths_thumb_mm", &p.link_lengths_thumb_mm, 1.0, 1000.0,   "mm"),
        ];
        for (field, values, lo, hi, unit) in links {
            range_each(field, values, lo, hi, unit)?;
        }
        #[rustfmt::skip]
        let dynamics: &[RangeRow] = &[
            ("plant.link_width_mm", p.link_width_mm, 0.0, 500.0, "mm"),
            ("plant.fingertip_damping_normal_ns_per_m",
                p.fingertip_damping_normal_ns_per_m, 0.0, 1e5, "N·s/m"),
            ("plant.fingertip_damping_tangential_ns_per_m",
                p.fingertip_damping_tangential_ns_per_m, 0.0, 1e5, "N·s/m"),
            ("plant.joint_viscous_friction_nms_per_rad",
                p.joint_viscous_friction_nms_per_rad, 0.0, 100.0, "N·m·s/rad"),
            ("plant.integral_joint_viscous_friction_nms_per_rad",
                p.integral_joint_viscous_friction_nms_per_rad, 0.0, 100.0, "N·m·s/rad"),
            ("plant.joint_stiffness_nm_per_rad",
                p.joint_stiffness_nm_per_rad, 0.0, 1000.0, "N·m/rad"),
            ("plant.integral_joint_stiffness_nm_per_rad",
                p.integral_joint_stiffness_nm_per_rad, 0.0, 1000.0, "N·m/rad"),
        ];
        ranges(dynamics)?;
        #[rustfmt::skip]
        let pose: &[RangeRow] = &[
            ("plant.index_fixed_joint_deg", p.index_fixed_joint_deg, -180.0, 180.0, "degrees"),
            ("plant.thumb_fixed_joint_deg", p.thumb_fixed_joint_deg, -180.0, 180.0, "degrees"),
            ("plant.initial_theta11_deg",   p.initial_theta11_deg,   -180.0, 180.0, "degrees"),
            ("plant.initial_theta12_deg",   p.initial_theta12_deg,   -180.0, 180.0, "degrees"),
            ("plant.initial_theta13_deg",   p.initial_theta13_deg,   -180.0, 180.0, "degrees"),
            ("plant.initial_theta21_deg",   p.initial_theta21_deg,   -180.0, 180.0, "degrees"),
            ("plant.initial_theta22_deg",   p.initial_theta22_deg,   -180.0, 180.0, "degrees"),
            ("plant.initial_theta_o_deg",   p.initial_theta_o_deg,   -90.0,  90.0,  "degrees"),
        ];
        ranges(pose)
    }

    /// The integrator's substeps, the control period and the watchdog.
    fn validate_timing(&self) -> Result<(), ConfigError> {
        int_range(
            "plant.substeps_per_sample",
            self.substeps_per_sample.into(),
            1,
            100_000,
            "",
        )?;
        range(
            "plant.control_period_ms",
            self.control_period_ms,
            0.01,
            1000.0,
            "ms",
        )?;
        range("plant.watchdog_ms", self.watchdog_ms, 0.01, 60_000.0, "ms")?;
        if self.watchdog_ms < self.control_period_ms {
            return Err(ConfigError::invalid(
                "plant.watchdog_ms",
                self.watchdog_ms,
                format!(
                    "is shorter than plant.control_period_ms = {} (the watchdog would trip between two commands)",
                    self.control_period_ms
                ),
                "at least plant.control_period_ms, up to 60000 (ms)",
            ));
        }
        Ok(())
    }

    /// With backend `canopen` a control sample is one SYNC: the control
    /// period must be the CAN cycle (see [`super::canopen`]).
    fn validate_backend_period(&self) -> Result<(), ConfigError> {
        let cycle_ms = self.canopen.cycle_period_ms;
        if self.backend == PlantBackend::Canopen && self.control_period_ms != cycle_ms {
            return Err(ConfigError::invalid(
                "plant.control_period_ms",
                self.control_period_ms,
                format!(
                    "differs from plant.canopen.cycle_period_ms = {cycle_ms} (with backend \"canopen\" a control sample is one SYNC of the drives)"
                ),
                format!(
                    "{cycle_ms} (equal to plant.canopen.cycle_period_ms; `supervisor run --backend canopen` sets it)"
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canopen_needs_the_control_period_of_the_can_cycle() {
        let mut plant = PlantConfig {
            backend: PlantBackend::Canopen,
            ..PlantConfig::default()
        };
        let e = plant.validate().unwrap_err().to_string();
        assert!(
            e.contains(
                "plant.control_period_ms = 1 differs from plant.canopen.cycle_period_ms = 4"
            ),
            "{e}"
        );
        plant.control_period_ms = plant.canopen.cycle_period_ms;
        plant.validate().unwrap();
        // The same period with the simulated hand is no constraint.
        PlantConfig::default().validate().unwrap();
    }

    #[test]
    fn the_hand_is_checked_before_the_timing_and_the_drives() {
        let plant = PlantConfig {
            initial_theta_o_deg: 91.0,
            watchdog_ms: 0.5,
            backend: PlantBackend::Canopen,
            ..PlantConfig::default()
        };
        assert_eq!(
            plant.validate().unwrap_err().field(),
            Some("plant.initial_theta_o_deg")
        );
        let plant = PlantConfig {
            initial_theta_o_deg: 0.0,
            ..plant
        };
        assert_eq!(
            plant.validate().unwrap_err().field(),
            Some("plant.watchdog_ms")
        );
    }
}
