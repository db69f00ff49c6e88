//! Tendon mapping of the wire-driven hand (Fig. 5 and Eq. (12) of the
//! paper): joint torques → 8 wire tensions → 8 motor torques, and motor
//! positions → joint angles, through one configurable geometry.
//!
//! The geometry is the moment-arm matrix R (8 wires × 5 joints): pulling
//! wire i with tension fᵢ puts the torque Rᵢⱼ fᵢ on joint j, so τ = Rᵀf, and
//! by virtual work the same matrix gives the wire each motor reels in when
//! the joints turn, s = R (θ − θ_zero). Wires can only pull, so every joint
//! is driven by an antagonistic pair whose two rows of R are opposite: the
//! agonist (odd motor, pulling toward grasping) and the antagonist (even
//! motor). Both wires are kept taut by a bias co-contraction f_b: with
//! Δ = f_agonist − f_antagonist the pair's net pull,
//!
//! ```text
//! f_agonist = f_b + Δ/2,  f_antagonist = f_b − Δ/2      (f = f_b ± τ/(2r))
//! ```
//!
//! while both stay within [f_min, f_max]; beyond that the pair's common mode
//! moves just enough to keep both in range (the slack wire at f_min: the
//! minimum-tension solution, or the taut wire at f_max if the bias sits in
//! the upper half of the range), and a pull |Δ| > f_max − f_min saturates
//! (taut at f_max, slack at f_min) and is reported. The law is continuous
//! in Δ everywhere, so a smoothly varying command never makes a wire jump.
//!
//! The paper's motor assignment (motors 1, 2: index MP; 3, 4: index PIP with
//! the DIP coupled by the figure-eight belt; 5, 6: thumb MP; 7, 8: thumb IP)
//! is [`TendonConfig::paper`], a table, not code: a different hand is a
//! different table.
//!
//! Joint order everywhere is θ₁₁, θ₁₂, θ₁₃, θ₂₁, θ₂₂ (as in `hand-bus`);
//! motor order is motors 1..8 of Fig. 5 (index 0..7).

// Index loops over joints, motors and pairs read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use std::fmt;

/// Actuated joints: θ₁₁, θ₁₂, θ₁₃, θ₂₁, θ₂₂.
pub const JOINTS: usize = 5;
/// Motors (and wires), 1..8 of Fig. 5.
pub const MOTORS: usize = 8;
/// Antagonistic pairs.
pub const PAIRS: usize = 4;

/// Joint names for messages.
pub const JOINT_NAMES: [&str; JOINTS] = [
    "θ11 (index MP)",
    "θ12 (index PIP)",
    "θ13 (index DIP)",
    "θ21 (thumb MP)",
    "θ22 (thumb IP)",
];

/// The geometry and limits of the tendon drive.
#[derive(Debug, Clone, PartialEq)]
pub struct TendonConfig {
    /// R: the moment arm of wire i (motor i + 1) about joint j, m; positive
    /// where pulling the wire turns the joint in its positive direction
    /// (toward grasping for both fingers, with the conventions of
    /// `docs/model.md#initial-grasp`).
    pub moment_arms: [[f64; JOINTS]; MOTORS],
    /// The antagonistic pairs as 0-based motor indices
    /// `[agonist, antagonist]`; the two rows of R must be opposite.
    pub pairs: [[usize; 2]; PAIRS],
    /// Bias co-contraction tension f_b, N.
    pub bias_tension: f64,
    /// Lowest tension any wire is given (keeps it taut on its pulleys), N.
    pub min_tension: f64,
    /// Highest tension any wire is given (wire, pulley and motor limit), N.
    pub max_tension: f64,
    /// Radius of the spool on each motor's output, m.
    pub spool_radius: [f64; MOTORS],
    /// Gear ratio of each motor: motor turns per spool turn.
    pub gear_ratio: [f64; MOTORS],
    /// +1 where a positive motor torque (and position) reels the wire in,
    /// −1 where the motor is wired or mounted the other way round.
    pub winding_sign: [f64; MOTORS],
    /// Joint angles at which every motor encoder reads zero (the pose the
    /// hand is homed at), rad.
    pub joint_zero: [f64; JOINTS],
}

impl TendonConfig {
    /// The paper's hand (Fig. 5): four pairs, 10 mm joint pulleys, the
    /// index PIP pair also turning the DIP through the figure-eight belt
    /// (equal arm: the model couples the two joints rigidly, so only the
    /// sum of their torques matters), 5 mm spools on 20:1 gearheads, bias
    /// 20 N within [2, 80] N. The paper gives no dimensions; these are
    /// plausible for its size of hand and are the defaults.
    pub fn paper() -> Self {
        let r = 10e-3;
        let mut arms = [[0.0; JOINTS]; MOTORS];
        // Motors 1, 2: index MP θ₁₁.
        arms[0][0] = r;
        arms[1][0] = -r;
        // Motors 3, 4: index PIP θ₁₂, and DIP θ₁₃ through the belt.
        arms[2][1] = r;
        arms[2][2] = r;
        arms[3][1] = -r;
        arms[3][2] = -r;
        // Motors 5, 6: thumb MP θ₂₁.
        arms[4][3] = r;
        arms[5][3] = -r;
        // Motors 7, 8: thumb IP θ₂₂.
        arms[6][4] = r;
        arms[7][4] = -r;
        TendonConfig {
            moment_arms: arms,
            pairs: [[0, 1], [2, 3], [4, 5], [6, 7]],
            bias_tension: 20.0,
            min_tension: 2.0,
            max_tension: 80.0,
            spool_radius: [5e-3; MOTORS],
            gear_ratio: [20.0; MOTORS],
            winding_sign: [1.0; MOTORS],
            joint_zero: [0.0; JOINTS],
        }
    }
}

impl Default for TendonConfig {
    fn default() -> Self {
        Self::paper()
    }
}

/// A configuration the mapping cannot work with.
#[derive(Debug, Clone, PartialEq)]
pub struct TendonError(pub String);

impl fmt::Display for TendonError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "tendon mapping: {}", self.0)
    }
}

impl std::error::Error for TendonError {}

/// Tensions for one joint-torque command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tensions {
    /// Wire tensions, N, all within [f_min, f_max].
    pub tension: [f64; MOTORS],
    /// Per pair: the requested pull exceeded f_max − f_min and was cut.
    pub pair_saturated: [bool; PAIRS],
    /// The joint torques the tensions actually produce, Rᵀf, N·m.
    pub achieved: [f64; JOINTS],
}

impl Tensions {
    /// Any pair saturated.
    pub fn saturated(&self) -> bool {
        self.pair_saturated.iter().any(|&s| s)
    }
}

/// The mapping, with the pseudo-inverses precomputed.
#[derive(Debug, Clone)]
pub struct TendonMap {
    cfg: TendonConfig,
    /// P = (AᵀA)⁻¹Aᵀ, A = the agonists' rows as columns: the pulls
    /// Δ = P u, and (as Pᵀ) the joint motion from the pairs' wire motion.
    pair_pinv: [[f64; JOINTS]; PAIRS],
}

impl TendonMap {
    /// Checks the configuration and precomputes the inverses.
    pub fn new(cfg: TendonConfig) -> Result<Self, TendonError> {
        check_motors(&cfg)?;
        check_pairs(&cfg)?;
        let pair_pinv = pair_pseudo_inverse(&cfg)?;
        let err = |s: String| Err(TendonError(s));
        if let Some(j) = (0..JOINTS).find(|&j| (0..MOTORS).all(|i| cfg.moment_arms[i][j] == 0.0)) {
            return err(format!(
                "joint {} is crossed by no wire: it can be neither driven nor measured; give it a \
                 moment arm",
                JOINT_NAMES[j]
            ));
        }
        Ok(TendonMap { cfg, pair_pinv })
    }

    /// The configuration.
    pub fn config(&self) -> &TendonConfig {
        &self.cfg
    }

    /// Wire tensions for the joint torques `u` (N·m, joint order), by the
    /// bias co-contraction law of the module documentation. The pulls of
    /// the pairs are the least-squares solution of Rᵀf = u (exact where the
    /// pairs can produce `u`; for the paper's table a DIP torque is shared
    /// with the PIP, which the coupled model cannot tell apart).
    pub fn tensions(&self, u: &[f64; JOINTS]) -> Tensions {
        let c = &self.cfg;
        let mut tension = [c.bias_tension; MOTORS];
        let mut pair_saturated = [false; PAIRS];
        let span = c.max_tension - c.min_tension;
        for p in 0..PAIRS {
            let delta = dot(&self.pair_pinv[p], u);
            let pull = delta.abs();
            let (taut, slack) = if !pull.is_finite() {
                pair_saturated[p] = true;
                (c.bias_tension, c.bias_tension)
            } else if pull > span {
                pair_saturated[p] = true;
                (c.max_tension, c.min_tension)
            } else {
                let slack =
                    (c.bias_tension - 0.5 * pull).clamp(c.min_tension, c.max_tension - pull);
                (slack + pull, slack)
            };
            let [ag, an] = c.pairs[p];
            if delta >= 0.0 {
                tension[ag] = taut;
                tension[an] = slack;
            } else {
                tension[ag] = slack;
                tension[an] = taut;
            }
        }
        Tensions {
            tension,
            pair_saturated,
            achieved: self.joint_torques(&tension),
        }
    }

    /// Joint torques Rᵀf of the tensions `f`, N·m.
    pub fn joint_torques(&self, f: &[f64; MOTORS]) -> [f64; JOINTS] {
        std::array::from_fn(|j| (0..MOTORS).map(|i| self.cfg.moment_arms[i][j] * f[i]).sum())
    }

    /// Motor torques (at the motor shaft, before the gearhead) that produce
    /// the tensions `f`, N·m: τ = sign · f · spool radius / gear ratio.
    pub fn motor_torques(&self, f: &[f64; MOTORS]) -> [f64; MOTORS] {
        let c = &self.cfg;
        std::array::from_fn(|i| c.winding_sign[i] * f[i] * c.spool_radius[i] / c.gear_ratio[i])
    }

    /// Wire tensions produced by motor torques, N. A motor torque that would
    /// push its wire leaves the wire slack: zero tension, never negative.
    pub fn tensions_from_motor_torques(&self, t: &[f64; MOTORS]) -> [f64; MOTORS] {
        let c = &self.cfg;
        std::array::from_fn(|i| {
            (c.winding_sign[i] * t[i] * c.gear_ratio[i] / c.spool_radius[i]).max(0.0)
        })
    }

    /// Motor shaft angles (rad, zero at `joint_zero`) for the joint angles
    /// θ: each motor reels in s = R(θ − θ_zero) of its wire.
    pub fn motor_positions(&self, theta: &[f64; JOINTS]) -> [f64; MOTORS] {
        let c = &self.cfg;
        let d: [f64; JOINTS] = std::array::from_fn(|j| theta[j] - c.joint_zero[j]);
        std::array::from_fn(|i| {
            c.winding_sign[i] * dot(&c.moment_arms[i], &d) * c.gear_ratio[i] / c.spool_radius[i]
        })
    }

    /// Joint angles from the motor shaft angles (rad). Each pair measures
    /// y = aᵀ(θ − θ_zero) of its arm vector a, taken as the mean of what its
    /// two wires say (the agonist reels in what the antagonist pays out);
    /// the joints then follow as the minimum-norm solution A(AᵀA)⁻¹y of the
    /// four pair equations. Four pairs cannot tell five joints apart: for
    /// the paper's table the PIP pair sees θ₁₂ + θ₁₃ and the solution
    /// splits it evenly, which is exact for the coupled finger (its
    /// joints move together).
    pub fn joint_angles(&self, motor: &[f64; MOTORS]) -> [f64; JOINTS] {
        let c = &self.cfg;
        let s: [f64; MOTORS] = std::array::from_fn(|i| {
            c.winding_sign[i] * motor[i] * c.spool_radius[i] / c.gear_ratio[i]
        });
        let y: [f64; PAIRS] = std::array::from_fn(|p| {
            let [ag, an] = c.pairs[p];
            0.5 * (s[ag] - s[an])
        });
        std::array::from_fn(|j| {
            c.joint_zero[j] + (0..PAIRS).map(|p| self.pair_pinv[p][j] * y[p]).sum::<f64>()
        })
    }
}

/// Every number finite, the tension range ordered around the bias, each
/// motor's spool, gear and winding usable.
fn check_motors(cfg: &TendonConfig) -> Result<(), TendonError> {
    let err = |s: String| Err(TendonError(s));
    let all_finite = cfg.moment_arms.iter().flatten().all(|x| x.is_finite())
        && cfg.spool_radius.iter().all(|x| x.is_finite())
        && cfg.gear_ratio.iter().all(|x| x.is_finite())
        && cfg.joint_zero.iter().all(|x| x.is_finite())
        && [cfg.bias_tension, cfg.min_tension, cfg.max_tension]
            .iter()
            .all(|x| x.is_finite());
    if !all_finite {
        return err("every number of the configuration must be finite".into());
    }
    if !(cfg.min_tension >= 0.0 && cfg.min_tension < cfg.max_tension) {
        return err(format!(
            "tension range [{}, {}] N is invalid: need 0 <= min_tension < max_tension",
            cfg.min_tension, cfg.max_tension
        ));
    }
    if !(cfg.min_tension..=cfg.max_tension).contains(&cfg.bias_tension) {
        return err(format!(
            "bias_tension = {} N is outside [min_tension, max_tension] = [{}, {}] N",
            cfg.bias_tension, cfg.min_tension, cfg.max_tension
        ));
    }
    for i in 0..MOTORS {
        if cfg.spool_radius[i] <= 0.0 || cfg.gear_ratio[i] <= 0.0 {
            return err(format!(
                "motor {}: spool_radius ({} m) and gear_ratio ({}) must be > 0",
                i + 1,
                cfg.spool_radius[i],
                cfg.gear_ratio[i]
            ));
        }
        if cfg.winding_sign[i] != 1.0 && cfg.winding_sign[i] != -1.0 {
            return err(format!(
                "motor {}: winding_sign = {} must be +1 or -1",
                i + 1,
                cfg.winding_sign[i]
            ));
        }
    }
    Ok(())
}

/// Every motor in exactly one antagonistic pair, whose two rows of the
/// moment-arm matrix are opposite and not zero.
fn check_pairs(cfg: &TendonConfig) -> Result<(), TendonError> {
    let err = |s: String| Err(TendonError(s));
    let mut seen = [0usize; MOTORS];
    for (p, &[ag, an]) in cfg.pairs.iter().enumerate() {
        if ag >= MOTORS || an >= MOTORS || ag == an {
            return err(format!(
                "pair {}: motors [{}, {}] must be two different indices below {MOTORS}",
                p + 1,
                ag,
                an
            ));
        }
        seen[ag] += 1;
        seen[an] += 1;
        let (a, b) = (&cfg.moment_arms[ag], &cfg.moment_arms[an]);
        let scale = a.iter().map(|x| x.abs()).fold(0.0, f64::max);
        if scale == 0.0 {
            return err(format!(
                "pair {} (motors {} and {}): the wire crosses no joint; give it a moment arm",
                p + 1,
                ag + 1,
                an + 1
            ));
        }
        if a.iter().zip(b).any(|(x, y)| (x + y).abs() > 1e-9 * scale) {
            return err(format!(
                "pair {} (motors {} and {}): the two rows of the moment-arm matrix must be \
                 opposite (an antagonistic pair pulls the same joints the two ways); \
                 found {:?} and {:?}",
                p + 1,
                ag + 1,
                an + 1,
                a,
                b
            ));
        }
    }
    if let Some(m) = seen.iter().position(|&n| n != 1) {
        return err(format!(
            "motor {} belongs to {} pairs; every motor must be in exactly one",
            m + 1,
            seen[m]
        ));
    }
    Ok(())
}

/// P = (AᵀA)⁻¹Aᵀ, with A (5 × 4) the agonists' rows as columns.
fn pair_pseudo_inverse(cfg: &TendonConfig) -> Result<[[f64; JOINTS]; PAIRS], TendonError> {
    let col = |p: usize| cfg.moment_arms[cfg.pairs[p][0]];
    let mut ata = [[0.0; PAIRS]; PAIRS];
    for (p, row) in ata.iter_mut().enumerate() {
        for (q, x) in row.iter_mut().enumerate() {
            *x = dot(&col(p), &col(q));
        }
    }
    let ata_inv = invert(ata).ok_or_else(|| {
        TendonError(
            "the pairs' moment-arm rows are linearly dependent: two pairs drive the same \
             combination of joints, so their pulls cannot be told apart"
                .into(),
        )
    })?;
    let mut pair_pinv = [[0.0; JOINTS]; PAIRS];
    for p in 0..PAIRS {
        for j in 0..JOINTS {
            pair_pinv[p][j] = (0..PAIRS).map(|q| ata_inv[p][q] * col(q)[j]).sum();
        }
    }
    Ok(pair_pinv)
}

fn dot<const N: usize>(a: &[f64; N], b: &[f64; N]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Inverse of a small matrix by Gauss–Jordan elimination with partial
/// pivoting; `None` when it is singular (relative to its largest entry).
fn invert<const N: usize>(mut a: [[f64; N]; N]) -> Option<[[f64; N]; N]> {
    let scale = a.iter().flatten().map(|x| x.abs()).fold(0.0, f64::max);
    if scale == 0.0 {
        return None;
    }
    let mut inv = [[0.0; N]; N];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for c in 0..N {
        let p = (c..N).max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs()))?;
        if a[p][c].abs() <= 1e-12 * scale {
            return None;
        }
        a.swap(c, p);
        inv.swap(c, p);
        let d = a[c][c];
        for k in 0..N {
            a[c][k] /= d;
            inv[c][k] /= d;
        }
        for r in 0..N {
            if r != c {
                let m = a[r][c];
                if m != 0.0 {
                    for k in 0..N {
                        a[r][k] -= m * a[c][k];
                        inv[r][k] -= m * inv[c][k];
                    }
                }
            }
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> TendonMap {
        TendonMap::new(TendonConfig::paper()).unwrap()
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn zero_torque_is_pure_bias() {
        let m = map();
        let t = m.tensions(&[0.0; JOINTS]);
        assert_eq!(t.tension, [20.0; MOTORS]);
        assert!(!t.saturated());
        assert!(t.achieved.iter().all(|x| x.abs() < 1e-15));
    }

    #[test]
    fn in_range_follows_the_bias_law() {
        // f = f_b ± τ/(2r) with r = 10 mm: 0.1 N·m → ±5 N.
        let m = map();
        let t = m.tensions(&[0.1, 0.0, 0.0, -0.1, 0.2]);
        let f = t.tension;
        assert!(close(f[0], 25.0, 1e-12) && close(f[1], 15.0, 1e-12));
        assert!(close(f[4], 15.0, 1e-12) && close(f[5], 25.0, 1e-12));
        assert!(close(f[6], 30.0, 1e-12) && close(f[7], 10.0, 1e-12));
        assert_eq!((f[2], f[3]), (20.0, 20.0));
        let want = [0.1, 0.0, 0.0, -0.1, 0.2];
        for j in 0..JOINTS {
            assert!(
                close(t.achieved[j], want[j], 1e-12),
                "{j}: {:?}",
                t.achieved
            );
        }
    }

    #[test]
    fn pip_torque_is_shared_with_the_coupled_dip() {
        // The PIP pair also turns the DIP (figure-eight belt): a PIP torque
        // comes out split over both joints, with the same sum, which is all
        // the coupled finger feels.
        let m = map();
        let t = m.tensions(&[0.0, 0.3, 0.0, 0.0, 0.0]);
        assert!(close(t.achieved[1], 0.15, 1e-12));
        assert!(close(t.achieved[2], 0.15, 1e-12));
        assert!(close(t.achieved[1] + t.achieved[2], 0.3, 1e-12));
    }

    #[test]
    fn beyond_the_bias_the_slack_wire_sits_at_the_minimum() {
        // Δ = 0.5 N·m / 10 mm = 50 N > 2(f_b − f_min) = 36 N: the bias law
        // would need −5 N; the minimum-tension law gives (52, 2) N.
        let m = map();
        let t = m.tensions(&[0.5, 0.0, 0.0, 0.0, 0.0]);
        assert!(close(t.tension[0], 52.0, 1e-12), "{:?}", t.tension);
        assert_eq!(t.tension[1], 2.0);
        assert!(!t.saturated());
        assert!(close(t.achieved[0], 0.5, 1e-12));
        // The other way round the antagonist is taut.
        let t = m.tensions(&[-0.5, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(t.tension[0], 2.0);
        assert!(close(t.tension[1], 52.0, 1e-12));
        assert!(close(t.achieved[0], -0.5, 1e-12));
    }

    #[test]
    fn saturation_cuts_at_the_maximum_and_is_reported() {
        // Δ = 1 N·m / 10 mm = 100 N > f_max − f_min = 78 N.
        let m = map();
        let t = m.tensions(&[0.0, 0.0, 0.0, 1.0, 0.0]);
        assert_eq!(t.pair_saturated, [false, false, true, false]);
        assert_eq!((t.tension[4], t.tension[5]), (80.0, 2.0));
        assert!(close(t.achieved[3], 0.78, 1e-12));
        // A non-finite command never reaches a wire.
        let t = m.tensions(&[f64::NAN, 0.0, 0.0, 0.0, 0.0]);
        assert!(t.pair_saturated[0]);
        assert!(t.tension.iter().all(|f| f.is_finite()));
    }

    #[test]
    fn the_common_mode_shifts_down_when_the_bias_is_high() {
        let m = TendonMap::new(TendonConfig {
            bias_tension: 70.0,
            ..TendonConfig::paper()
        })
        .unwrap();
        // Δ = 30 N: the bias law gives 85 N > f_max; the shift gives (80, 50).
        let t = m.tensions(&[0.3, 0.0, 0.0, 0.0, 0.0]);
        assert!(close(t.tension[0], 80.0, 1e-12) && close(t.tension[1], 50.0, 1e-12));
        assert!(!t.saturated());
    }

    #[test]
    fn pull_only_and_continuous_over_a_sweep() {
        // Wires only pull: every tension stays within [f_min, f_max] for any
        // command, and the law has no jumps (a small change of command gives
        // a small change of tension).
        let m = map();
        let mut seed = 0x1234_5678_9abc_def0u64;
        let mut rnd = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for _ in 0..2000 {
            let u: [f64; JOINTS] = std::array::from_fn(|_| rnd() * 1.2);
            let t = m.tensions(&u);
            assert!(
                t.tension.iter().all(|&f| (2.0..=80.0).contains(&f)),
                "{u:?}"
            );
            let du: [f64; JOINTS] = std::array::from_fn(|j| u[j] + 1e-7);
            let t2 = m.tensions(&du);
            for i in 0..MOTORS {
                assert!((t.tension[i] - t2.tension[i]).abs() < 1e-4, "jump at {u:?}");
            }
            // Without saturation the achieved torques are the command (up to
            // the PIP/DIP sharing).
            if !t.saturated() {
                for j in [0, 3, 4] {
                    assert!(close(t.achieved[j], u[j], 1e-9));
                }
                assert!(close(t.achieved[1] + t.achieved[2], u[1] + u[2], 1e-9));
            }
        }
    }

    #[test]
    fn motor_torque_round_trip() {
        let m = TendonMap::new(TendonConfig {
            winding_sign: [1.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0, -1.0],
            ..TendonConfig::paper()
        })
        .unwrap();
        let t = m.tensions(&[0.2, -0.1, 0.05, 0.3, -0.25]);
        let tm = m.motor_torques(&t.tension);
        // 20 N on a 5 mm spool through 20:1 is 5 mN·m at the motor.
        assert!(close(m.motor_torques(&[20.0; MOTORS])[0], 5e-3, 1e-15));
        assert!(tm[1] <= 0.0 && tm[0] >= 0.0);
        let back = m.tensions_from_motor_torques(&tm);
        for i in 0..MOTORS {
            assert!(close(back[i], t.tension[i], 1e-12));
        }
        // A motor torque that would push leaves the wire slack.
        let slack = m.tensions_from_motor_torques(&[-1e-3, 1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(slack[0], 0.0);
        assert_eq!(slack[1], 0.0);
    }

    #[test]
    fn joint_angle_round_trip() {
        let zero = [-0.7, 0.7, 1.2, -0.7, 1.4];
        let m = TendonMap::new(TendonConfig {
            joint_zero: zero,
            winding_sign: [1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0],
            ..TendonConfig::paper()
        })
        .unwrap();
        let theta = [-0.65, 0.8, 1.1, -0.72, 1.5];
        let phi = m.motor_positions(&theta);
        // The antagonist turns the other way by the same amount.
        assert!(close(phi[0], -phi[1], 1e-12));
        // 0.05 rad at a 10 mm arm is 0.5 mm of wire: 0.1 rad of spool, 2 rad
        // of motor.
        assert!(close(phi[0], 2.0, 1e-12));
        let back = m.joint_angles(&phi);
        // The PIP pair sees only θ₁₂ + θ₁₃ (figure eight): its share is
        // split evenly, exact for the coupled finger, whose joints move
        // together.
        for j in [0, 3, 4] {
            assert!(close(back[j], theta[j], 1e-12), "{j}: {back:?}");
        }
        assert!(close(
            back[1] + back[2] - zero[1] - zero[2],
            theta[1] + theta[2] - zero[1] - zero[2],
            1e-12
        ));
        let coupled = [-0.65, 0.75, 1.25, -0.72, 1.5];
        let back = m.joint_angles(&m.motor_positions(&coupled));
        for j in 0..JOINTS {
            assert!(close(back[j], coupled[j], 1e-12), "{j}: {back:?}");
        }
    }

    #[test]
    fn eq12_assignment_leaves_the_mp_motors_at_bias() {
        // Eq. (12): the controller's torque goes to the PIP and IP joints; the
        // MP motors 1, 2, 5, 6 carry only the bias.
        let m = map();
        let t = m.tensions(&[0.0, 0.12, 0.0, 0.0, -0.08]);
        for i in [0, 1, 4, 5] {
            assert_eq!(t.tension[i], 20.0, "motor {}", i + 1);
        }
        // Odd motors pull toward grasping: a positive PIP torque tightens
        // motor 3 and slackens motor 4.
        assert!(t.tension[2] > 20.0 && t.tension[3] < 20.0);
        assert!(t.tension[6] < 20.0 && t.tension[7] > 20.0);
    }

    #[test]
    fn bad_configurations_say_what_to_fix() {
        let mut c = TendonConfig::paper();
        c.moment_arms[1][0] = -0.02;
        assert!(TendonMap::new(c).unwrap_err().0.contains("opposite"));
        let mut c = TendonConfig::paper();
        c.moment_arms[2][2] = 0.0;
        c.moment_arms[3][2] = 0.0;
        let e = TendonMap::new(c).unwrap_err().0;
        assert!(e.contains("θ13 (index DIP) is crossed by no wire"), "{e}");
        let c = TendonConfig {
            bias_tension: 1.0,
            ..TendonConfig::paper()
        };
        assert!(TendonMap::new(c).unwrap_err().0.contains("bias_tension"));
        let c = TendonConfig {
            pairs: [[0, 1], [2, 3], [4, 5], [6, 6]],
            ..TendonConfig::paper()
        };
        assert!(TendonMap::new(c).is_err());
    }
}
