//! Elastic potential energy from curvature and torsion (paper section III.A: the bending and
//! torsion signals of the distributed FBG sensors give the energy E(s_a, s_p)).

use crate::shape::{ElasticEnergy, ElasticModel};

/// Bending and torsion energy of a rod whose curvature vector `kappa` (1/m) and torsion `tau`
/// (rad/m) are known at increasing arc lengths `s` (m) and vary linearly in between:
///
/// `E_b = integral 1/2 EI(s) |kappa|^2 ds`, `E_t = integral 1/2 GJ tau^2 ds`,
///
/// by the trapezoid rule on each interval, with EI taken at the interval's midpoint
/// ([`ElasticModel::bending_stiffness`]), so a node at the active/passive boundary splits the
/// stiffness exactly. Mismatched lengths use the shortest; fewer than 2 nodes give zero.
pub fn energy(kappa: &[[f64; 2]], tau: &[f64], s: &[f64], model: &ElasticModel) -> ElasticEnergy {
    let n = kappa.len().min(tau.len()).min(s.len());
    let mut e = ElasticEnergy::default();
    for i in 1..n {
        let h = s[i] - s[i - 1];
        if !h.is_finite() || h <= 0.0 {
            continue;
        }
        let ei = model.bending_stiffness(0.5 * (s[i] + s[i - 1]));
        let k2a = kappa[i - 1][0].powi(2) + kappa[i - 1][1].powi(2);
        let k2b = kappa[i][0].powi(2) + kappa[i][1].powi(2);
        e.bending_j += 0.5 * ei * 0.5 * (k2a + k2b) * h;
        e.torsion_j +=
            0.5 * model.torsional_stiffness_nm2 * 0.5 * (tau[i - 1].powi(2) + tau[i].powi(2)) * h;
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> ElasticModel {
        ElasticModel {
            active_bending_stiffness_nm2: 0.02,
            shaft_bending_stiffness_nm2: 0.2,
            torsional_stiffness_nm2: 0.1,
            active_length_m: 0.12,
            sensed_length_m: 1.0,
        }
    }

    #[test]
    fn constant_fields_give_analytic_energy() {
        let s = [0.0, 0.5, 0.88, 1.0];
        let k = [[3.0, 4.0]; 4];
        let t = [2.0; 4];
        let e = energy(&k, &t, &s, &model());
        let want_b = 0.5 * 0.2 * 25.0 * 0.88 + 0.5 * 0.02 * 25.0 * 0.12;
        assert!((e.bending_j - want_b).abs() < 1e-12, "{}", e.bending_j);
        assert!((e.torsion_j - 0.5 * 0.1 * 4.0).abs() < 1e-12);
        assert!((e.total() - want_b - 0.2).abs() < 1e-12);
    }
}
