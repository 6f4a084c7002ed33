//! χ² quantiles for innovation gates (normalised innovation squared) and NEES consistency tests.

/// Tail probability of a gate or confidence bound.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Confidence {
    /// 95 % (P(χ² ≤ q) = 0.95).
    P95,
    /// 99 %.
    P99,
    /// 99.9 %.
    P999,
}

const Q95: [f64; 15] = [
    3.841, 5.991, 7.815, 9.488, 11.070, 12.592, 14.067, 15.507, 16.919, 18.307, 19.675, 21.026,
    22.362, 23.685, 24.996,
];
const Q99: [f64; 15] = [
    6.635, 9.210, 11.345, 13.277, 15.086, 16.812, 18.475, 20.090, 21.666, 23.209, 24.725, 26.217,
    27.688, 29.141, 30.578,
];
const Q999: [f64; 15] = [
    10.828, 13.816, 16.266, 18.467, 20.515, 22.458, 24.322, 26.124, 27.877, 29.588, 31.264, 32.909,
    34.528, 36.123, 37.697,
];

/// Upper quantile of the χ² distribution with `dof` degrees of freedom: tabulated for
/// `dof ≤ 15`, Wilson–Hilferty above. `dof = 0` gives 0.
pub fn quantile(dof: usize, confidence: Confidence) -> f64 {
    if dof == 0 {
        return 0.0;
    }
    let (table, z) = match confidence {
        Confidence::P95 => (&Q95, 1.644_853_6),
        Confidence::P99 => (&Q99, 2.326_347_9),
        Confidence::P999 => (&Q999, 3.090_232_3),
    };
    if dof <= table.len() {
        table[dof - 1]
    } else {
        wilson_hilferty(dof as f64, z)
    }
}

/// Wilson–Hilferty approximation of the χ² quantile with `dof` degrees of freedom at the standard
/// normal quantile `z` (negative `z` gives lower quantiles): `k (1 − 2/(9k) + z √(2/(9k)))³`.
pub fn wilson_hilferty(dof: f64, z: f64) -> f64 {
    let c = 2.0 / (9.0 * dof);
    let t = 1.0 - c + z * libm::sqrt(c);
    dof * t * t * t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_hilferty_is_close_to_the_table() {
        for dof in 5..=15 {
            let q = wilson_hilferty(dof as f64, 1.644_853_6);
            assert!(
                (q - quantile(dof, Confidence::P95)).abs() < 0.05,
                "dof {dof}: {q}"
            );
        }
    }
}
