//! Rotary-wing propulsion power (paper eq. `energy`, from Zeng, Xu & Zhang, IEEE TWC 2019):
//! `P(v) = P0(1 + 3v²/U_tip²) + Pi·(sqrt(1 + v⁴/(4v0⁴)) − v²/(2v0²))^½ + ½·d0·ρ·s·A·v³`.
//! The paper prints ψ for ρ and drops s from the last term; Zeng's form, used here, keeps s.

use serde::{Deserialize, Serialize};

/// Parameters of the power model; [`PowerModel::zeng_table1`] gives Zeng et al.'s Table I.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PowerModel {
    /// Blade profile power in hover P0, W.
    pub p0_w: f64,
    /// Induced power in hover Pi, W.
    pub pi_w: f64,
    /// Rotor blade tip speed U_tip, m/s.
    pub u_tip: f64,
    /// Mean rotor induced velocity in hover v0, m/s.
    pub v0: f64,
    /// Fuselage drag ratio d0.
    pub d0: f64,
    /// Air density ρ, kg/m³.
    pub rho: f64,
    /// Rotor solidity s.
    pub solidity: f64,
    /// Rotor disc area A, m².
    pub disc_area: f64,
}

impl PowerModel {
    /// Zeng et al. Table I: W = 20 N, ρ = 1.225, R = 0.4 m, A = 0.503 m², Ω = 300 rad/s,
    /// U_tip = 120 m/s, s = 0.05, δ = 0.012, k = 0.1, d0 = 0.6, v0 = 4.03 m/s; P0 and Pi are
    /// derived from them as `P0 = (δ/8)ρsAΩ³R³` and `Pi = (1+k)W^{3/2}/sqrt(2ρA)`.
    pub fn zeng_table1() -> PowerModel {
        let (weight, rho, radius, area, omega) = (20.0_f64, 1.225, 0.4_f64, 0.503, 300.0_f64);
        let (delta, k, solidity) = (0.012, 0.1, 0.05);
        PowerModel {
            p0_w: delta / 8.0 * rho * solidity * area * omega.powi(3) * radius.powi(3),
            pi_w: (1.0 + k) * weight.powf(1.5) / (2.0 * rho * area).sqrt(),
            u_tip: 120.0,
            v0: 4.03,
            d0: 0.6,
            rho,
            solidity,
            disc_area: area,
        }
    }

    /// Propulsion power at horizontal speed `v` (m/s), watts.
    pub fn power_w(&self, v: f64) -> f64 {
        let v2 = v * v;
        let blade = self.p0_w * (1.0 + 3.0 * v2 / (self.u_tip * self.u_tip));
        let v0_2 = self.v0 * self.v0;
        let induced =
            self.pi_w * ((1.0 + v2 * v2 / (4.0 * v0_2 * v0_2)).sqrt() - v2 / (2.0 * v0_2)).sqrt();
        let parasite = 0.5 * self.d0 * self.rho * self.solidity * self.disc_area * v2 * v;
        blade + induced + parasite
    }

    /// Power while hovering, `P(0) = P0 + Pi`, watts.
    pub fn hover_power_w(&self) -> f64 {
        self.power_w(0.0)
    }
}

/// Cruise speed and hover power precomputed for a mission: energy of a leg and of a hover.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlightEnergy {
    /// Cruise speed between waypoints, m/s.
    pub speed_mps: f64,
    /// Power at cruise speed, W.
    pub cruise_power_w: f64,
    /// Power in hover, W.
    pub hover_power_w: f64,
}

impl FlightEnergy {
    /// Energy bookkeeping for flights at `speed_mps` under `model`.
    pub fn new(model: &PowerModel, speed_mps: f64) -> FlightEnergy {
        FlightEnergy {
            speed_mps,
            cruise_power_w: model.power_w(speed_mps),
            hover_power_w: model.hover_power_w(),
        }
    }

    /// Energy of a straight leg of `distance_m` flown at cruise speed (∫P dt with constant v;
    /// acceleration is not modelled, as in the paper), joules.
    pub fn cruise_j(&self, distance_m: f64) -> f64 {
        self.cruise_power_w * distance_m / self.speed_mps
    }

    /// Energy of hovering for `seconds`, joules.
    pub fn hover_j(&self, seconds: f64) -> f64 {
        self.hover_power_w * seconds
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table1_constants_match_zeng() {
        let m = PowerModel::zeng_table1();
        assert!((m.p0_w - 79.86).abs() < 0.01, "P0 = {}", m.p0_w);
        assert!((m.pi_w - 88.63).abs() < 0.01, "Pi = {}", m.pi_w);
        assert!((m.hover_power_w() - 168.49).abs() < 0.01);
    }

    #[test]
    fn power_curve_has_the_rotary_wing_bathtub_shape() {
        let m = PowerModel::zeng_table1();
        let (p0, p10, p20, p30) = (
            m.power_w(0.0),
            m.power_w(10.0),
            m.power_w(20.0),
            m.power_w(30.0),
        );
        assert!(p10 < p0, "induced power falls with speed first");
        assert!(
            p30 > p20 && p20 > p10,
            "then parasite and profile power dominate"
        );
        // Zeng et al. Fig. 3: about 160 W at 20 m/s for these parameters (hand-evaluated form).
        let by_hand = 79.86 * (1.0 + 3.0 * 400.0 / 14400.0)
            + 88.63
                * ((1.0 + 160000.0 / (4.0 * 4.03f64.powi(4))).sqrt()
                    - 400.0 / (2.0 * 4.03f64.powi(2)))
                .sqrt()
            + 0.5 * 0.6 * 1.225 * 0.05 * 0.503 * 8000.0;
        assert!((p20 - by_hand).abs() < 0.05, "{p20} vs {by_hand}");
    }

    #[test]
    fn leg_and_hover_energy_integrate_power_over_time() {
        let f = FlightEnergy::new(&PowerModel::zeng_table1(), 20.0);
        assert!((f.cruise_j(100.0) - f.cruise_power_w * 5.0).abs() < 1e-9);
        assert!((f.hover_j(3.0) - 3.0 * f.hover_power_w).abs() < 1e-9);
    }
}
